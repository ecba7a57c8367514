"""``formation-env demo``: one episode with the feedback policy; metrics printed, figure, CSV and JSON written."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from controllers import FeedbackPolicy
from formation_apps.figures import overview_figure
from formation_apps.records import check_output_folder, output_folder, write_json, write_steps_csv
from formation_env.parallel import FormationParallelEnv
from formation_env.rollout import SETTLE_TIME, run_episode


def run_demo(
    scenario: str = "paper-triangle",
    seed: int = 0,
    steps: int | None = None,
    settle: float = SETTLE_TIME,
    out: str | Path = "runs/demo",
) -> dict[str, Any]:
    """Run the feedback policy on ``scenario``; return the summary written to ``metrics.json``.

    The folder ``out`` is written whole: an interrupted run leaves the old one as it was.
    """
    from tqdm import tqdm

    check_output_folder(out)
    env = FormationParallelEnv(scenario=scenario, **({} if steps is None else {"max_steps": steps}))
    policy = FeedbackPolicy(env)
    out = Path(out)
    with tqdm(total=env.config.max_steps, desc=f"{scenario} (feedback policy)", unit="step") as bar:
        ep = run_episode(env, policy, seed=seed, progress=bar)
    summary = ep.summary(settle=settle)
    duration = len(ep.reward) * env.config.dt
    record = {
        "scenario": scenario,
        "seed": seed,
        "policy": "feedback",
        "config": dataclasses.asdict(env.config),
        "summary": summary,
    }
    with output_folder(out) as staging:
        overview_figure(env.config, ep, [0.0, duration / 2, duration], staging / "overview.png")
        write_steps_csv(ep, staging / "steps.csv")
        write_json(record, staging / "metrics.json")
    files = [out / "overview.png", out / "steps.csv", out / "metrics.json"]
    print(f"\n{scenario}, seed {seed}, {summary['steps']} steps ({duration:.1f} s), feedback policy")
    print(f"  formation reached (errors < 0.05 m) at: {summary['formation_time_s']} s")
    print(f"  after {settle:g} s   {'RMS':>10s} {'max':>10s}")
    for name in ("formation_error", "cross_track_error", "heading_error", "speed_error"):
        print(f"  {name:18s} {summary[name + '_rms']:10.4f} {summary[name + '_max']:10.4f}")
    print(f"  mean speed per robot [m/s]: {summary['mean_speed_per_robot']}")
    print(f"  episode return (mean over robots): {summary['return']:.4f}")
    print("wrote " + ", ".join(str(f) for f in files))
    return record
