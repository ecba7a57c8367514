"""Command line: ``formation-env experiment`` (the paper's), ``demo``, ``train``, ``bench``, ``stability``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from formation_env.rollout import SETTLE_TIME
from formation_env.scenarios import SCENARIOS


def _demo(args: argparse.Namespace) -> int:
    from apps.demo import run_demo

    run_demo(scenario=args.scenario, seed=args.seed, steps=args.steps, settle=args.settle, out=args.out)
    return 0


def _experiment(args: argparse.Namespace) -> int:
    from apps.experiment import run_experiment

    run_experiment(scenario=args.scenario, horizon=args.horizon, duration=args.duration, solver=args.solver,
                   seed=args.seed, out=args.out, gif=not args.no_animation, settle=args.settle)  # fmt: skip
    return 0


def _stability(args: argparse.Namespace) -> int:
    from controllers.nmpc import check_stability_conditions

    print(check_stability_conditions(r=args.r, rho_max=args.rho_max, lipschitz=args.lipschitz, u_max=args.u_max))
    return 0


def _train(args: argparse.Namespace) -> int:
    from apps.train import TrainArgs, parse_overrides, train

    train(TrainArgs(algo=args.algo, scenario=args.scenario, seed=args.seed, out=Path(args.out),
                    config=Path(args.config) if args.config else None, overrides=parse_overrides(args.set),
                    progress=not args.no_progress, export=Path(args.export) if args.export else None))  # fmt: skip
    return 0


def _bench(args: argparse.Namespace) -> int:
    from apps.compare import BenchArgs, bench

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
    demo.add_argument("--settle", type=float, default=SETTLE_TIME, help="[s] errors are summarised after this time")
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
    exp.add_argument("--settle", type=float, default=SETTLE_TIME, help="[s] errors are summarised after this time")
    exp.add_argument("--out", default="runs/experiment", help="output folder")
    exp.add_argument("--no-animation", action="store_true", help="skip the GIF (faster)")
    exp.set_defaults(func=_experiment)

    tr = sub.add_parser("train", help="train an RL or imitation baseline (needs the rl extra)")
    tr.add_argument("--algo", required=True, choices=["ppo", "sac", "ppo-central", "bc", "dagger"])
    tr.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--config", default=None, help="YAML config (default: apps/configs/<algo>.yaml)")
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
    be.add_argument("--settle", type=float, default=SETTLE_TIME, help="[s] errors are summarised after this time")
    be.add_argument("--workers", type=int, default=0, help="worker processes (0: one per core)")
    be.add_argument("--ray-address", default=None, help="run on this Ray cluster ('local' starts one here)")
    be.add_argument("--out", default="runs/bench")
    be.add_argument("--quick", action="store_true", help="2 seeds, 8 s episodes, paper scenario: about a minute")
    be.set_defaults(func=_bench)

    fa = sub.add_parser("faults", help="NMPC and learned policies under loss, delay, asynchrony and sensing faults")
    fa.add_argument("--policies", nargs="+", default=None, help="nmpc and/or model folders (default: nmpc + models/)")
    fa.add_argument("--seeds", type=int, default=3, help="seeds 1..SEEDS")
    fa.add_argument("--duration", type=float, default=30.0, help="[s] per episode")
    fa.add_argument("--settle", type=float, default=10.0, help="[s] the formation RMS is taken after this time")
    fa.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    fa.add_argument("--workers", type=int, default=0, help="worker processes (0: one per core)")
    fa.add_argument("--out", default="runs/faults")
    fa.add_argument("--quick", action="store_true", help="1 seed, 6 s episodes, a corner of each sweep")
    def _faults(args: argparse.Namespace) -> int:  # here, so the faults command is one hunk of this file
        from apps.faults import FaultArgs, run_faults

        run_faults(FaultArgs(policies=args.policies or [], seeds=args.seeds, duration=args.duration,
                             settle=args.settle, scenario=args.scenario, workers=args.workers, out=Path(args.out),
                             quick=args.quick))  # fmt: skip
        return 0

    fa.set_defaults(func=_faults)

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
