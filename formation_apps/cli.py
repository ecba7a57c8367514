"""Command line: ``formation-env experiment`` (the paper's), ``demo``, ``train``, ``sweep``, ``bench``, ``curves``,
``faults``, ``stability``.

Each command is one frozen dataclass of arguments (:mod:`formation_apps.arguments`), its parser made
from the dataclass. Every option is checked before any work (argparse errors naming the option,
exit code 2); an output folder is written whole or not at all; Ctrl-C exits with code 130
(``bench``, ``faults`` and ``sweep`` first write what finished, marked partial).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from formation_apps.arguments import POSITIVE, CommandArgs, FieldError, add_arguments, arg, from_namespace, option
from formation_apps.bench import BenchArgs, bench
from formation_apps.curves import CurveArgs, curves
from formation_apps.demo import DemoArgs, demo
from formation_apps.experiment import ExperimentArgs, experiment
from formation_apps.fault_sweep import FaultArgs, run_faults
from formation_apps.sweep import SweepArgs, sweep
from formation_apps.train import TrainArgs, train


@dataclass(frozen=True)
class StabilityArgs(CommandArgs):
    """``formation-env stability``: the paper's stability conditions for these constants."""

    r: float = arg(0.5, "radius of the ball of Theorem 1, 0 < r < rho_max", check=POSITIVE)
    rho_max: float = arg(1.0, "the bound of Assumption 2", check=POSITIVE)
    lipschitz: float = arg(1.0, "Lipschitz constant K >= 1 of Assumption 3(b)", check=POSITIVE)
    u_max: float = arg(3.8, "bound on the stacked input norm", check=POSITIVE)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.r < self.rho_max:
            raise FieldError("r", f"expected less than --rho-max = {self.rho_max:g} (Theorem 1), got {self.r:g}")
        if self.lipschitz < 1:
            raise FieldError("lipschitz", f"expected K >= 1 (Assumption 3b), got {self.lipschitz:g}")


def _stability(args: StabilityArgs) -> int:
    from controllers.nmpc import check_stability_conditions

    print(check_stability_conditions(**asdict(args)))
    return 0


def _sweep(args: SweepArgs) -> int:
    return 1 if any(r["status"] == "failed" for r in sweep(args)) else 0


def _done(run: Callable[[Any], Any]) -> Callable[[Any], int]:
    """``run(args)``, exit code 0."""

    def command(args: Any) -> int:
        run(args)
        return 0

    return command


# name: (arguments, what runs them and returns the exit code, help)
COMMANDS: dict[str, tuple[type, Callable[[Any], int], str]] = {
    "demo": (DemoArgs, _done(demo), "run one episode with the feedback policy; print metrics, write figures"),
    "experiment": (
        ExperimentArgs,
        _done(experiment),
        "the paper's experiment with the distributed NMPC: metrics, Fig. 5-8, GIF",
    ),
    "train": (TrainArgs, _done(train), "train an RL or imitation baseline (needs the rl extra)"),
    "sweep": (SweepArgs, _sweep, "train runs over algorithms x seeds x scenarios or suites, in processes or Ray"),
    "bench": (BenchArgs, _done(bench), "NMPC, feedback, random and learned policies on the same episodes"),
    "curves": (
        CurveArgs,
        _done(curves),
        "learning curves of training runs: mean success and IQM cost / NMPC, bootstrap intervals",
    ),
    "faults": (
        FaultArgs,
        _done(run_faults),
        "NMPC and learned policies under loss, delay, asynchrony and sensing faults",
    ),
    "stability": (
        StabilityArgs,
        _stability,
        "evaluate the paper's stability conditions (14), Assumption 4, eq. (20)",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="formation-env", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (cls, run, help_) in COMMANDS.items():
        command = sub.add_parser(name, help=help_, description=help_)
        add_arguments(command, cls)
        command.set_defaults(args_class=cls, run=run, parser=command)
    return parser


def _message(exc: FieldError, cls: type) -> str:
    """The error as the command line names it: ``--settle: expected ...``."""
    return f"{exc.where or option(cls, exc.field)}: {exc.message}"


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (2: bad input, 130: interrupted)."""
    try:
        parser = build_parser()
        namespace = parser.parse_args(argv)
        cls = namespace.args_class
        try:
            args = from_namespace(cls, namespace)
            args.resolved().check()  # before any work
        except FieldError as exc:
            namespace.parser.error(_message(exc, cls))  # the subcommand's usage and one error line
        except ValueError as exc:
            namespace.parser.error(str(exc))
    except SystemExit as exc:  # argparse: usage and one error line
        return int(exc.code or 0)
    except KeyboardInterrupt:
        print("formation-env: interrupted", file=sys.stderr)
        return 130
    try:
        return namespace.run(args)
    except ValueError as exc:  # configuration errors found late: one readable line, no traceback
        text = _message(exc, cls) if isinstance(exc, FieldError) else str(exc)
        print(f"formation-env: error: {text}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("formation-env: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
