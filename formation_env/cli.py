"""Command line: ``formation-env demo`` (and, as they land, the experiment, training and benchmark)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from formation_env.config import SCENARIOS


def _demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from controllers import FeedbackPolicy
    from formation_env.env import FormationParallelEnv
    from formation_env.plots import overview_figure, write_json, write_steps_csv
    from formation_env.rollout import run_episode

    kwargs = {} if args.steps is None else {"max_steps": args.steps}
    env = FormationParallelEnv(scenario=args.scenario, **kwargs)
    policy = FeedbackPolicy(env)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tqdm(total=env.config.max_steps, desc=f"{args.scenario} (feedback policy)", unit="step") as bar:
        ep = run_episode(env, policy, seed=args.seed, progress=bar)
    summary = ep.summary(settle=args.settle)
    duration = len(ep.reward) * env.config.dt
    files = [
        overview_figure(env.config, ep, [0.0, duration / 2, duration], out / "overview.png"),
        write_steps_csv(ep, out / "steps.csv"),
        write_json({"scenario": args.scenario, "seed": args.seed, "policy": "feedback",
                    "config": dataclasses.asdict(env.config), "summary": summary}, out / "metrics.json"),
    ]  # fmt: skip
    print(f"\n{args.scenario}, seed {args.seed}, {summary['steps']} steps ({duration:.1f} s), feedback policy")
    print(f"  formation reached (errors < 0.05 m) at: {summary['formation_time_s']} s")
    print(f"  after {args.settle:g} s   {'RMS':>10s} {'max':>10s}")
    for name in ("formation_error", "cross_track_error", "heading_error", "speed_error"):
        print(f"  {name:18s} {summary[name + '_rms']:10.4f} {summary[name + '_max']:10.4f}")
    print(f"  mean speed per robot [m/s]: {summary['mean_speed_per_robot']}")
    print(f"  episode return (mean over robots): {summary['return']:.4f}")
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="formation-env", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run one episode with the feedback policy; print metrics, write figures")
    demo.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--steps", type=int, default=None, help="episode length (default: the scenario's max_steps)")
    demo.add_argument("--settle", type=float, default=10.0, help="[s] errors are summarised after this time")
    demo.add_argument("--out", default="runs/demo", help="output folder")
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:  # configuration errors: one readable line, no traceback
        print(f"formation-env: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
