"""``formation-env sweep``: ``formation-env train`` over algorithms x seeds x scenarios (or suites).

Every run is :func:`formation_apps.train.train` into ``<out>/<run name>/`` (the names of ``formation-env
train``), in worker processes (one thread each) or as Ray tasks given a cluster's address. A run
folder is complete or absent: each run trains into a hidden sibling that is moved into place only
when training and its evaluation have finished, so a run that fails or is interrupted leaves no
folder (and its hidden sibling is removed), while the others are complete. A failing run does
not stop the others; Ctrl-C stops all at once. The sweep ends with a table per run (algorithm,
seed, scenario, status, wall time, the final evaluation's return, formation RMS and, for a suite,
success rate), printed and written to ``<out>/sweep.md``, ``sweep.csv`` and ``sweep.json``.

``--set KEY=VALUE`` overrides a config entry of every algorithm of the sweep (it must be an entry
of each); ``--set ALGO:KEY=VALUE`` of one of them.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import signal
import time
from dataclasses import asdict, dataclass, fields
from functools import partial
from pathlib import Path
from typing import Any

from formation_apps.arguments import NONNEG_INT, RAY_HELP, WORKERS_HELP, CommandArgs, FieldError, arg
from formation_apps.grid import run_grid, write_results
from formation_apps.records import csv_text, json_text
from formation_apps.train import ALGOS, TrainArgs
from formation_env.scenarios import SCENARIOS

SUMMARY_FIELDS = (
    "algo",
    "seed",
    "target",
    "run",
    "status",
    "wall_s",
    "eval_return",
    "eval_formation_rms",
    "eval_success",
    "error",
)


# TrainArgs' fields as the sweep's options name them (its errors name the option of the sweep)
TRAIN_FIELDS = {"algo": "algos", "seed": "seeds", "scenario": "scenarios", "suite": "suites", "out": "out"}


@dataclass(frozen=True)
class SweepArgs(CommandArgs):
    """``formation-env sweep``: every run gets the same config overrides (``algo:key`` for one algorithm's)."""

    algos: list[str] = arg(help="algorithms to train", choices=ALGOS)
    seeds: list[int] = arg([0], "training seeds", check=NONNEG_INT)
    scenarios: list[str] = arg(["paper-triangle"], "named presets to train on", choices=sorted(SCENARIOS))
    suites: list[str] | None = arg(None, "train across the families of these splits (train) instead")
    overrides: dict[str, Any] = arg(
        {},
        "override a config entry of every algorithm (or of ALGO's only), e.g. --set ppo:total_timesteps=5000",
        flag="--set",
        metavar="[ALGO:]KEY=VALUE",
    )
    out: Path = arg(Path("runs/sweep"), "parent of the run folders")
    workers: int = arg(0, WORKERS_HELP, check=NONNEG_INT)  # at most one process per run
    ray_address: str | None = arg(None, RAY_HELP)
    resume: bool = arg(False, "keep complete run folders (holding summary.json) instead of training again")
    progress: bool = arg(True, "no progress bar")  # a progress bar, and a line per run that ends

    def runs(self) -> list[TrainArgs]:
        """The training runs, checked (config, overrides, run folders) before any work; FieldError naming the field."""
        for key in self.overrides:
            algo, sep, _ = key.partition(":")
            if sep and algo not in self.algos:
                msg = f"{algo!r} is not an algorithm of this sweep ({', '.join(self.algos)})"
                raise FieldError("overrides", msg, where=f"--set {key}")
        if self.suites is not None and "suite" not in {f.name for f in fields(TrainArgs)}:
            raise FieldError("suites", "this version of formation-env train does not train on suites")
        targets = [{"suite": s} for s in self.suites] if self.suites is not None else []
        targets = targets or [{"scenario": s} for s in self.scenarios]
        out = []
        for algo in self.algos:
            mine = {k: v for k, v in self.overrides.items() if ":" not in k}  # for every algorithm
            mine.update({k.split(":", 1)[1]: v for k, v in self.overrides.items() if k.startswith(f"{algo}:")})
            for target in targets:
                for seed in self.seeds:
                    run = TrainArgs(algo=algo, seed=seed, out=self.out, overrides=mine, progress=False, **target)
                    try:
                        run.check()
                    except FieldError as exc:  # named as the sweep's option (a config's: for which algorithm)
                        field = TRAIN_FIELDS.get(exc.field, exc.field)
                        message = exc.message if field == "out" else f"{exc.message} (for {algo})"
                        raise FieldError(field, message, where=exc.where) from None
                    out.append(run)
        names = [r.run_name() for r in out]
        if len(set(names)) < len(names):
            raise FieldError("seeds", "each run needs its own folder; a seed, scenario or suite is repeated")
        return out

    def check(self) -> None:
        """The runs' configs, overrides and folders (:meth:`runs`)."""
        self.runs()


def target_of(run: TrainArgs) -> str:
    return getattr(run, "suite", None) or run.scenario


def complete(folder: Path) -> bool:
    """A run folder that ``train`` finished (it writes ``summary.json`` last, then moves the folder into place)."""
    return (folder / "summary.json").is_file() and (folder / "model.zip").is_file()


def _result(run: TrainArgs, status: str, wall: float, error: str = "") -> dict[str, Any]:
    row: dict[str, Any] = {
        "algo": run.algo,
        "seed": run.seed,
        "target": target_of(run),
        "run": run.run_name(),
        "status": status,
        "wall_s": wall,
        "eval_return": math.nan,
        "eval_formation_rms": math.nan,
        "eval_success": math.nan,  # the validation scenarios' success rate of a suite's run
        "error": error,
    }
    folder = Path(run.out) / run.run_name()
    if status in ("done", "kept") and complete(folder):
        ev = json.loads((folder / "summary.json").read_text()).get("evaluation", {})
        row["eval_return"] = float(ev.get("return", math.nan))
        row["eval_formation_rms"] = float(ev.get("formation_error_rms", math.nan))
        row["eval_success"] = float(ev.get("success_rate", math.nan))
    return row


class Terminated(BaseException):
    """SIGTERM in a worker (the pool stopping it): unwinds the run, whose output folder removes its sibling."""


def _terminate(signum: int, frame: Any) -> None:
    raise Terminated


def run_one(run: TrainArgs, worker: bool = True) -> dict[str, Any]:
    """Train one run; a failure is a row, not an error.

    In a worker (``worker``), its prints are dropped and SIGTERM unwinds the run (removing its
    hidden sibling), then ends the process.
    """
    from formation_apps.train import train

    old = None
    if worker:
        try:
            old = signal.signal(signal.SIGTERM, _terminate)
        except ValueError:  # not the main thread
            pass
    start = time.perf_counter()
    try:
        with contextlib.ExitStack() as quiet:
            if worker:  # many runs at once: their prints and progress bars would interleave
                quiet.enter_context(contextlib.redirect_stdout(io.StringIO()))
                quiet.enter_context(contextlib.redirect_stderr(io.StringIO()))
            train(run)
        return _result(run, "done", time.perf_counter() - start)
    except Exception as exc:  # the run failed: its folder is absent (train wrote into a sibling it removed)
        return _result(run, "failed", time.perf_counter() - start, f"{type(exc).__name__}: {exc}")
    except Terminated:
        os._exit(128 + signal.SIGTERM)  # never take the next task of a pool that is shutting down
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def remove_staging(out: Path, runs: list[TrainArgs]) -> None:
    """Remove the hidden siblings of runs whose workers were stopped before they could (Ctrl-C, Ray's cancel)."""
    for run in runs:
        for leftover in Path(out).glob(f".{run.run_name()}.*.new"):
            shutil.rmtree(leftover, ignore_errors=True)


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| algo | seed | scenario or suite | status | wall [s] | eval return | eval formation RMS [m] | eval success |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        status = r["status"] if not r["error"] else f"{r['status']}: {r['error'][:120]}"
        lines.append(
            f"| {r['algo']} | {r['seed']} | {r['target']} | {status} | {r['wall_s']:.1f} | "
            f"{r['eval_return']:.4g} | {r['eval_formation_rms']:.4g} | {r['eval_success']:.0%} |"
        )
    return "\n".join(lines) + "\n"


def sweep(args: SweepArgs, progress: bool = True) -> list[dict[str, Any]]:
    """Run the sweep; returns one row per run (``status``: done, failed or kept).

    Raises:
        ValueError: a bad option, config entry or run folder, before any training.
        KeyboardInterrupt: after removing the interrupted runs' hidden siblings and writing the table of
            the runs finished so far, marked partial.
    """
    runs = args.runs()
    todo = [r for r in runs if not (args.resume and complete(args.out / r.run_name()))]
    kept = [_result(r, "kept", math.nan) for r in runs if r not in todo]

    def note(row: dict[str, Any]) -> str:
        return f"{row['run']}: {row['status']} in {row['wall_s']:.1f} s {row['error']}".rstrip()

    outcome = run_grid(
        [(r,) for r in todo],
        run_one,
        workers=args.workers,
        ray_address=args.ray_address,
        desc="sweep runs",
        unit="run",
        progress=progress and args.progress,
        in_process=partial(run_one, worker=False),
        note=note,
    )
    if outcome.partial:
        remove_staging(args.out, todo)  # of runs whose workers were stopped before they could
    order = {r.run_name(): i for i, r in enumerate(runs)}
    rows = sorted(kept + outcome.rows, key=lambda r: order[r["run"]])
    table = outcome.note("runs", done=len(rows), planned=len(runs)) + markdown(rows)
    record = {"partial": outcome.partial, "args": {**asdict(args), "out": str(args.out)}, "runs": rows}
    files = {"sweep.md": table, "sweep.csv": csv_text(rows, SUMMARY_FIELDS), "sweep.json": json_text(record)}
    names = write_results(args.out, files, whole=False)
    outcome.finish(table, f"{args.out}/" + ", ".join(names) + " and the run folders")
    return rows
