"""Command line: ``formation-env experiment`` (the paper's), ``demo`` (feedback policy), ``stability``."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from formation_env.scenarios import SCENARIOS


def _demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from controllers import FeedbackPolicy
    from formation_env.parallel import FormationParallelEnv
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


def _experiment(args: argparse.Namespace) -> int:
    from controllers.experiment import run_experiment

    run_experiment(scenario=args.scenario, horizon=args.horizon, duration=args.duration, solver=args.solver,
                   seed=args.seed, out=args.out, gif=not args.no_animation, settle=args.settle)  # fmt: skip
    return 0


def _stability(args: argparse.Namespace) -> int:
    from controllers.nmpc import check_stability_conditions

    print(check_stability_conditions(r=args.r, rho_max=args.rho_max, lipschitz=args.lipschitz, u_max=args.u_max))
    return 0


def _train(args: argparse.Namespace) -> int:
    from baselines.train import TrainArgs, parse_overrides, train

    train(TrainArgs(algo=args.algo, scenario=args.scenario, seed=args.seed, out=Path(args.out),
                    config=Path(args.config) if args.config else None, overrides=parse_overrides(args.set),
                    progress=not args.no_progress, export=Path(args.export) if args.export else None))  # fmt: skip
    return 0


def _bench(args: argparse.Namespace) -> int:
    from baselines.bench import BenchArgs, bench

    bench(BenchArgs(policies=args.policies or [], scenarios=args.scenarios or ["paper-triangle", "circle-square"],
                    seeds=args.seeds, duration=args.duration, settle=args.settle, workers=args.workers,
                    ray_address=args.ray_address, out=Path(args.out), quick=args.quick))  # fmt: skip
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

    exp = sub.add_parser("experiment", help="the paper's experiment with the distributed NMPC: metrics, Fig. 5-8, GIF")
    exp.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    exp.add_argument("--horizon", type=int, default=3, help="prediction horizon in control periods (paper: 3)")
    exp.add_argument("--duration", type=float, default=30.0, help="[s] simulated time")
    exp.add_argument(
        "--solver",
        default="auto",
        choices=["auto", "gauss-newton", "ipopt"],
        help="auto: Gauss-Newton SQP for horizons up to 5, IPOPT beyond",
    )
    exp.add_argument("--seed", type=int, default=0)
    exp.add_argument("--settle", type=float, default=10.0, help="[s] errors are summarised after this time")
    exp.add_argument("--out", default="runs/experiment", help="output folder")
    exp.add_argument("--no-animation", action="store_true", help="skip the GIF (faster)")
    exp.set_defaults(func=_experiment)

    tr = sub.add_parser("train", help="train an RL or imitation baseline (needs the rl extra)")
    tr.add_argument("--algo", required=True, choices=["ppo", "sac", "ppo-central", "bc", "dagger"])
    tr.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--config", default=None, help="YAML config (default: baselines/configs/<algo>.yaml)")
    tr.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config entry, e.g. --set total_timesteps=5000 --set hyperparams.n_steps=64",
    )
    tr.add_argument("--out", default="runs/train", help="parent of the run folder")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.add_argument(
        "--export", default=None, help="copy the trained model to <EXPORT>/<algo>-<scenario>/ (e.g. models)"
    )
    tr.set_defaults(func=_train)

    be = sub.add_parser("bench", help="NMPC, feedback, random and learned policies on the same episodes")
    be.add_argument(
        "--policies",
        nargs="+",
        default=None,
        help="nmpc, feedback, random and/or model folders (default: all, with every model in models/)",
    )
    be.add_argument(
        "--scenarios", nargs="+", default=None, choices=sorted(SCENARIOS), help="default: paper-triangle circle-square"
    )
    be.add_argument("--seeds", type=int, default=5)
    be.add_argument("--duration", type=float, default=30.0, help="[s] per episode")
    be.add_argument("--settle", type=float, default=10.0, help="[s] errors are summarised after this time")
    be.add_argument("--workers", type=int, default=0, help="worker processes (0: one per core)")
    be.add_argument("--ray-address", default=None, help="run on this Ray cluster ('local' starts one here)")
    be.add_argument("--out", default="runs/bench")
    be.add_argument("--quick", action="store_true", help="2 seeds, 8 s episodes, paper scenario: about a minute")
    be.set_defaults(func=_bench)

    stab = sub.add_parser("stability", help="evaluate the paper's stability conditions (14), Assumption 4, eq. (20)")
    stab.add_argument("--r", type=float, default=0.5)
    stab.add_argument("--rho-max", type=float, default=1.0)
    stab.add_argument("--lipschitz", type=float, default=1.0)
    stab.add_argument("--u-max", type=float, default=3.8)
    stab.set_defaults(func=_stability)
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
