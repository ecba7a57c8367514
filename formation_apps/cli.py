"""Command line: ``formation-env experiment`` (the paper's), ``demo``, ``train``, ``sweep``, ``bench``, ``curves``,
``faults``, ``stability``.

Every option is checked before any work (argparse errors naming the option, exit code 2); an
output folder is written whole or not at all; Ctrl-C exits with code 130 (``bench`` first writes
the episodes finished, marked partial).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from controllers.nmpc.checks import SOLVER_NAMES
from formation_apps import options as opt
from formation_apps.train import ALGOS
from formation_env.rollout import SETTLE_TIME
from formation_env.scenarios import SCENARIOS
from formation_env.splits import SUITES


def _demo(args: argparse.Namespace) -> int:
    from formation_apps.demo import run_demo

    run_demo(scenario=args.scenario, seed=args.seed, steps=args.steps, settle=args.settle, out=args.out)
    return 0


def _experiment(args: argparse.Namespace) -> int:
    from formation_apps.experiment import run_experiment

    run_experiment(
        scenario=args.scenario,
        horizon=args.horizon,
        duration=args.duration,
        solver=args.solver,
        seed=args.seed,
        out=args.out,
        gif=not args.no_animation,
        settle=args.settle,
    )
    return 0


def _stability(args: argparse.Namespace) -> int:
    from controllers.nmpc import check_stability_conditions

    print(check_stability_conditions(r=args.r, rho_max=args.rho_max, lipschitz=args.lipschitz, u_max=args.u_max))
    return 0


def _train_args(args: argparse.Namespace) -> object:
    from formation_apps.train import TrainArgs

    return TrainArgs(
        algo=args.algo,
        scenario=args.scenario,
        suite=args.suite,
        seed=args.seed,
        out=Path(args.out),
        config=Path(args.config) if args.config else None,
        overrides=dict(args.set),
        progress=not args.no_progress,
        export=Path(args.export) if args.export else None,
    )


def _train(args: argparse.Namespace) -> int:
    from formation_apps.train import train

    train(_train_args(args))
    return 0


def _sweep_args(args: argparse.Namespace) -> object:
    from formation_apps.sweep import SweepArgs

    return SweepArgs(
        algos=args.algos,
        seeds=args.seeds,
        scenarios=args.scenarios,
        suites=args.suites,
        overrides=dict(args.set),
        out=Path(args.out),
        workers=args.workers,
        ray_address=args.ray_address,
        resume=args.resume,
    )


def _sweep(args: argparse.Namespace) -> int:
    from formation_apps.sweep import sweep

    rows = sweep(_sweep_args(args), progress=not args.no_progress)
    return 1 if any(r["status"] == "failed" for r in rows) else 0


def _bench_args(args: argparse.Namespace) -> object:
    from formation_apps.bench import BenchArgs

    return BenchArgs(
        policies=args.policies or [],
        scenarios=args.scenarios,
        seeds=args.seeds,
        duration=args.duration,
        settle=args.settle,
        workers=args.workers,
        ray_address=args.ray_address,
        out=Path(args.out),
        quick=args.quick,
        suite=args.suite,
    )


def _bench(args: argparse.Namespace) -> int:
    from formation_apps.bench import bench

    bench(_bench_args(args))
    return 0


def _curves(args: argparse.Namespace) -> int:
    from formation_apps.curves import CurveArgs, curves

    try:
        curves(CurveArgs(runs=args.runs, out=args.out, workers=args.workers))
    except ValueError as exc:
        raise ValueError(f"--{exc}") from None  # the messages start with the field: runs: ...
    return 0


def _faults_args(args: argparse.Namespace) -> object:
    from formation_apps.fault_sweep import FaultArgs

    return FaultArgs(
        policies=args.policies or [],
        seeds=args.seeds,
        duration=args.duration,
        settle=args.settle,
        scenario=args.scenario,
        workers=args.workers,
        out=Path(args.out),
        quick=args.quick,
    )


def _faults(args: argparse.Namespace) -> int:
    from formation_apps.fault_sweep import run_faults

    run_faults(_faults_args(args))
    return 0


def _check_policies(check: Callable[[Any], None], resolved: Any) -> None:
    """``check(resolved)``, its ValueError reworded as one of the ``--policies`` option."""
    try:
        check(resolved)
    except ValueError as exc:
        raise ValueError(f"--policies: {str(exc).removeprefix('policies: ')}") from None


def _check(args: argparse.Namespace) -> None:
    """Checks across options, before any work; ValueError naming the option."""
    if args.command in ("experiment", "demo"):
        if args.command == "experiment":
            duration = args.duration
        else:
            from formation_env import make_config

            cfg = make_config(args.scenario)
            duration = (args.steps or cfg.max_steps) * cfg.dt
        if args.settle is None:  # the default, or half of a shorter episode
            args.settle = opt.default_settle(duration)
        if not args.settle < duration:
            raise ValueError(f"--settle: expected less than the episode's {duration:g} s, got {args.settle:g}")
    elif args.command == "bench":
        from formation_apps.bench import check_policies

        try:
            resolved = _bench_args(args).resolved()
        except ValueError as exc:
            raise ValueError(f"--{str(exc).replace('_', '-')}") from None
        _check_policies(check_policies, resolved)
    elif args.command == "faults":
        from formation_apps.fault_sweep import check_policies as check_fault_policies

        try:
            resolved = _faults_args(args).resolved()
        except ValueError as exc:
            raise ValueError(f"--{exc}") from None
        _check_policies(check_fault_policies, resolved)
    elif args.command == "sweep":
        try:
            _sweep_args(args).runs()
        except ValueError as exc:
            msg = str(exc)
            if msg.split(":")[0] in ("algos", "seeds", "scenarios", "suites", "workers"):
                msg = f"--{msg}"
            elif msg.startswith("suite:"):  # from the training config's check
                msg = f"--suites:{msg.removeprefix('suite:')}"
            elif not msg.startswith(("--", "config:")):
                msg = f"--out: {msg}"
            raise ValueError(msg) from None
    elif args.command == "stability":
        if not args.r < args.rho_max:
            raise ValueError(f"--r: expected less than --rho-max = {args.rho_max:g} (Theorem 1), got {args.r:g}")
        if args.lipschitz < 1:
            raise ValueError(f"--lipschitz: expected K >= 1 (Assumption 3b), got {args.lipschitz:g}")
    elif args.command == "train":
        from formation_apps.records import check_output_folder
        from formation_apps.train import load_config

        train_args = _train_args(args)
        try:
            load_config(train_args)
        except ValueError as exc:
            msg = str(exc)
            if msg.startswith("suite: "):
                raise ValueError(f"--suite: {msg.removeprefix('suite: ')}") from None
            raise ValueError(msg if msg.startswith("--set") else f"--config: {msg.removeprefix('config: ')}") from None
        check_output_folder(Path(args.out) / train_args.run_name())
        if args.export:
            check_output_folder(Path(args.export) / f"{args.algo}-{train_args.target}")


SETTLE_HELP = f"[s] errors are summarised after this time (default: {SETTLE_TIME:g}, or half a shorter episode)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="formation-env", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run one episode with the feedback policy; print metrics, write figures")
    demo.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    demo.add_argument("--seed", type=opt.nonneg_int, default=0)
    demo.add_argument(
        "--steps", type=opt.positive_int, default=None, help="episode length (default: the scenario's max_steps)"
    )
    demo.add_argument("--settle", type=opt.finite_nonneg_float, default=None, help=SETTLE_HELP)
    demo.add_argument("--out", type=opt.output_folder, default="runs/demo", help="output folder (replaced whole)")
    demo.set_defaults(func=_demo, parser=demo)

    exp = sub.add_parser("experiment", help="the paper's experiment with the distributed NMPC: metrics, Fig. 5-8, GIF")
    exp.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    exp.add_argument(
        "--horizon", type=opt.positive_int, default=3, help="prediction horizon in control periods (paper: 3)"
    )
    exp.add_argument("--duration", type=opt.positive_float, default=30.0, help="[s] simulated time")
    exp.add_argument(
        "--solver",
        default="auto",
        choices=SOLVER_NAMES,
        help="auto: the Gauss-Newton SQP (qrqp up to horizon 5, HPIPM beyond), IPOPT as its rescue",
    )
    exp.add_argument("--seed", type=opt.nonneg_int, default=0)
    exp.add_argument("--settle", type=opt.finite_nonneg_float, default=None, help=SETTLE_HELP)
    exp.add_argument("--out", type=opt.output_folder, default="runs/experiment", help="output folder (replaced whole)")
    exp.add_argument("--no-animation", action="store_true", help="skip the GIF (faster)")
    exp.set_defaults(func=_experiment, parser=exp)

    tr = sub.add_parser("train", help="train an RL or imitation baseline (needs the rl extra)")
    tr.add_argument("--algo", required=True, choices=ALGOS)
    tr.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    tr.add_argument(
        "--suite",
        default=None,
        help="train across the scenario families on this split instead of one scenario: 'train' (ppo, bc, dagger; "
        "team sizes 3-8, models exported as <algo>-suite)",
    )
    tr.add_argument("--seed", type=opt.nonneg_int, default=0)
    tr.add_argument(
        "--config",
        type=opt.yaml_file,
        default=None,
        help="YAML config (default: formation_apps/configs/<algo>.yaml, or <algo>-suite.yaml with --suite)",
    )
    tr.add_argument(
        "--set",
        type=opt.key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config entry, e.g. --set total_timesteps=5000 --set hyperparams.n_steps=64",
    )
    tr.add_argument("--out", type=opt.parent_folder, default="runs/train", help="parent of the run folder")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.add_argument(
        "--export",
        type=opt.parent_folder,
        default=None,
        help="copy the trained model to <EXPORT>/<algo>-<scenario>/, or <algo>-suite/ (e.g. models)",
    )
    tr.set_defaults(func=_train, parser=tr)

    sw = sub.add_parser("sweep", help="train runs over algorithms x seeds x scenarios or suites, in processes or Ray")
    sw.add_argument("--algos", nargs="+", required=True, choices=ALGOS)
    sw.add_argument("--seeds", nargs="+", type=opt.nonneg_int, default=[0], help="training seeds (default: 0)")
    sw.add_argument("--scenarios", nargs="+", default=["paper-triangle"], choices=sorted(SCENARIOS))
    sw.add_argument(
        "--suites", nargs="+", default=None, help="train across the families of these splits (train) instead"
    )
    sw.add_argument(
        "--set",
        type=opt.key_value,
        action="append",
        default=[],
        metavar="[ALGO:]KEY=VALUE",
        help="override a config entry of every algorithm (or of ALGO's only), e.g. --set ppo:total_timesteps=5000",
    )
    sw.add_argument("--out", type=opt.parent_folder, default="runs/sweep", help="parent of the run folders")
    sw.add_argument(
        "--workers", type=opt.nonneg_int, default=0, help="worker processes (0: one per core, 1: in this process)"
    )
    sw.add_argument("--ray-address", default=None, help="run on this Ray cluster ('local' starts one here)")
    sw.add_argument("--resume", action="store_true", help="keep complete run folders instead of training again")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.set_defaults(func=_sweep, parser=sw)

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
    be.add_argument(
        "--seeds", type=opt.positive_int, default=None, help="episodes per policy and scenario (default: 5)"
    )
    be.add_argument(
        "--suite",
        default=None,
        choices=SUITES,
        help="run every scenario of this suite of formation_env.splits instead (one episode each, its own seed; "
        "with --quick the first scenario of each family); adds a summary per family",
    )
    be.add_argument("--duration", type=opt.positive_float, default=None, help="[s] per episode (default: 30)")
    be.add_argument("--settle", type=opt.finite_nonneg_float, default=None, help=SETTLE_HELP)
    be.add_argument(
        "--workers", type=opt.nonneg_int, default=0, help="worker processes (0: one per core, 1: in this process)"
    )
    be.add_argument("--ray-address", default=None, help="run on this Ray cluster ('local' starts one here)")
    be.add_argument("--out", type=opt.output_folder, default="runs/bench", help="output folder (replaced whole)")
    be.add_argument(
        "--quick",
        action="store_true",
        help="defaults of 2 seeds, 8 s episodes (settle 4 s), paper scenario: about a minute",
    )
    be.set_defaults(func=_bench, parser=be)

    cu = sub.add_parser(
        "curves", help="learning curves of training runs: mean success and IQM cost / NMPC, bootstrap intervals"
    )
    cu.add_argument(
        "runs",
        nargs="+",
        type=Path,
        help="run folders of formation-env train --suite train with curve_freq set (each has curve.csv); "
        "labelled by the folder name without -s<seed>",
    )
    cu.add_argument(
        "--workers",
        type=opt.nonneg_int,
        default=0,
        help="processes for the NMPC's reference episodes (0: one per core)",
    )
    cu.add_argument("--out", type=opt.output_folder, default="runs/curves", help="output folder (replaced whole)")
    cu.set_defaults(func=_curves, parser=cu)

    fa = sub.add_parser("faults", help="NMPC and learned policies under loss, delay, asynchrony and sensing faults")
    fa.add_argument(
        "--policies",
        nargs="+",
        default=None,
        help="nmpc and/or model folders (default: nmpc + the models in models/ that fit the scenario)",
    )
    fa.add_argument("--seeds", type=opt.positive_int, default=None, help="seeds 1..SEEDS (default: 3)")
    fa.add_argument("--duration", type=opt.positive_float, default=None, help="[s] per episode (default: 30)")
    fa.add_argument("--settle", type=opt.finite_nonneg_float, default=None, help=SETTLE_HELP)
    fa.add_argument("--scenario", default="paper-triangle", choices=sorted(SCENARIOS))
    fa.add_argument("--workers", type=opt.nonneg_int, default=0, help="worker processes (0: one per core)")
    fa.add_argument("--out", type=opt.output_folder, default="runs/faults", help="output folder (replaced whole)")
    fa.add_argument(
        "--quick", action="store_true", help="defaults of 1 seed, 6 s episodes, a corner of each sweep (for tests)"
    )
    fa.set_defaults(func=_faults, parser=fa)

    stab = sub.add_parser("stability", help="evaluate the paper's stability conditions (14), Assumption 4, eq. (20)")
    stab.add_argument("--r", type=opt.positive_float, default=0.5)
    stab.add_argument("--rho-max", type=opt.positive_float, default=1.0)
    stab.add_argument("--lipschitz", type=opt.positive_float, default=1.0)
    stab.add_argument("--u-max", type=opt.positive_float, default=3.8)
    stab.set_defaults(func=_stability, parser=stab)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (2: bad input, 130: interrupted)."""
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        try:
            _check(args)
        except ValueError as exc:
            args.parser.error(str(exc))  # the subcommand's usage and one error line
    except SystemExit as exc:  # argparse: usage and one error line
        return int(exc.code or 0)
    except KeyboardInterrupt:
        print("formation-env: interrupted", file=sys.stderr)
        return 130
    try:
        return args.func(args)
    except ValueError as exc:  # configuration errors: one readable line, no traceback
        print(f"formation-env: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("formation-env: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
