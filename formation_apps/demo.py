"""``formation-env demo``: one episode with the feedback policy; metrics printed, figure, CSV and JSON written."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controllers import FeedbackPolicy
from formation_apps.arguments import (
    NONNEG,
    NONNEG_INT,
    OUT_HELP,
    POSITIVE_INT,
    SETTLE_HELP,
    EpisodeArgs,
    arg,
)
from formation_apps.figures import overview_figure
from formation_apps.records import output_folder, write_json, write_steps_csv
from formation_env.parallel import FormationParallelEnv
from formation_env.rollout import run_episode
from formation_env.scenarios import SCENARIOS, make_config


@dataclass(frozen=True)
class DemoArgs(EpisodeArgs):
    """``formation-env demo``: one episode with the feedback policy."""

    scenario: str = arg("paper-triangle", choices=sorted(SCENARIOS))
    seed: int = arg(0, "the episode's seed (env.reset)", check=NONNEG_INT)
    steps: int | None = arg(None, "episode length (default: the scenario's max_steps)", check=POSITIVE_INT)
    settle: float | None = arg(None, SETTLE_HELP, check=NONNEG)  # < the episode's duration
    out: Path = arg(Path("runs/demo"), OUT_HELP)

    @property
    def duration(self) -> float:
        """[s] the episode's length."""
        cfg = make_config(self.scenario)
        return (self.steps or cfg.max_steps) * cfg.dt


def run_demo(**kwargs: Any) -> dict[str, Any]:
    """Run the feedback policy on ``scenario``; return the summary written to ``metrics.json``.

    Takes the fields of :class:`DemoArgs` as keywords. The folder ``out`` is written whole: an
    interrupted run leaves the old one as it was.
    """
    return demo(DemoArgs(**kwargs))


def demo(args: DemoArgs) -> dict[str, Any]:
    """:func:`run_demo` of checked arguments."""
    from tqdm import tqdm

    args = args.resolved()
    args.check()
    scenario, seed, steps, settle, out = args.scenario, args.seed, args.steps, args.settle, args.out
    env = FormationParallelEnv(scenario=scenario, **({} if steps is None else {"max_steps": steps}))
    policy = FeedbackPolicy(env)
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
