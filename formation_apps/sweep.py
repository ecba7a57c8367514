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
import csv
import io
import json
import math
import os
import shutil
import signal
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from formation_apps.pool import run_pool, run_ray
from formation_apps.records import check_output_folder, write_text
from formation_apps.train import ALGOS, TrainArgs, load_config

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


@dataclass
class SweepArgs:
    """Options of a sweep; every run gets the same config overrides (``algo:key`` for one algorithm's)."""

    algos: list[str]  # each one of formation_apps.train.ALGOS
    seeds: list[int] = field(default_factory=lambda: [0])
    scenarios: list[str] = field(default_factory=lambda: ["paper-triangle"])  # named presets to train on
    suites: list[str] | None = None  # train on these suites instead (needs TrainArgs.suite)
    overrides: dict[str, Any] = field(default_factory=dict)  # {"epochs": 5, "ppo:total_timesteps": 2000}
    out: Path = Path("runs/sweep")  # parent of the run folders
    workers: int = 0  # processes; 0 = one per core (at most one per run), 1 = in this process
    ray_address: str | None = None  # run on this Ray cluster instead ("local" starts one here)
    resume: bool = False  # keep run folders that are complete (hold summary.json) instead of training again

    def runs(self) -> list[TrainArgs]:
        """The training runs, checked (config, overrides, run folders) before any work; ValueError naming the field."""
        if not self.algos:
            raise ValueError(f"algos: expected at least one of {ALGOS}")
        for algo in self.algos:
            if algo not in ALGOS:
                raise ValueError(f"algos: expected each one of {ALGOS}, got {algo!r}")
        if not self.seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in self.seeds):
            raise ValueError(f"seeds: expected integers >= 0, got {self.seeds!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise ValueError(f"workers: expected an integer >= 0, got {self.workers!r}")
        for key in self.overrides:
            algo, sep, _ = key.partition(":")
            if sep and algo not in self.algos:
                raise ValueError(f"--set {key}: {algo!r} is not an algorithm of this sweep ({', '.join(self.algos)})")
        if self.suites is not None and "suite" not in {f.name for f in fields(TrainArgs)}:
            raise ValueError("suites: this version of formation-env train does not train on suites")
        targets = [{"suite": s} for s in self.suites] if self.suites is not None else []
        targets = targets or [{"scenario": s} for s in self.scenarios]
        if not targets:
            raise ValueError("scenarios: expected at least one")
        out = []
        for algo in self.algos:
            mine = {k: v for k, v in self.overrides.items() if ":" not in k}  # for every algorithm
            mine.update({k.split(":", 1)[1]: v for k, v in self.overrides.items() if k.startswith(f"{algo}:")})
            for target in targets:
                for seed in self.seeds:
                    run = TrainArgs(algo=algo, seed=seed, out=Path(self.out), overrides=mine, progress=False, **target)
                    try:
                        load_config(run)
                    except ValueError as exc:
                        raise ValueError(f"{exc} (for {algo})") from None
                    check_output_folder(Path(self.out) / run.run_name())
                    out.append(run)
        names = [r.run_name() for r in out]
        if len(set(names)) < len(names):
            raise ValueError("seeds: each run needs its own folder; a seed, scenario or suite is repeated")
        return out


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


def markdown(rows: list[dict[str, Any]], partial: str | None) -> str:
    lines = [f"**Partial**: {partial}.", ""] if partial else []
    lines += [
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
    todo = [r for r in runs if not (args.resume and complete(Path(args.out) / r.run_name()))]
    rows = [_result(r, "kept", math.nan) for r in runs if r not in todo]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="sweep runs", unit="run")

    def done(row: dict[str, Any]) -> None:
        rows.append(row)
        if bar is not None:
            bar.update(1)
            bar.write(f"{row['run']}: {row['status']} in {row['wall_s']:.1f} s {row['error']}".rstrip())

    stopped: BaseException | None = None
    try:
        if args.ray_address:
            run_ray([(r, True) for r in todo], args.ray_address, done, task=run_one)
        elif args.workers == 1:
            for r in todo:
                done(run_one(r, worker=False))
        else:
            workers = min(args.workers or os.cpu_count() or 1, max(len(todo), 1))
            run_pool([(r, True) for r in todo], workers, done, task=run_one)
    except BaseException as exc:  # Ctrl-C or a worker's crash: keep the runs that finished
        stopped = exc
        remove_staging(args.out, todo)
    finally:
        if bar is not None:
            bar.close()
    order = {r.run_name(): i for i, r in enumerate(runs)}
    rows.sort(key=lambda r: order[r["run"]])
    partial = None
    if stopped is not None:
        why = "interrupted (Ctrl-C)" if isinstance(stopped, KeyboardInterrupt) else type(stopped).__name__
        partial = f"{why} after {len(rows)} of {len(runs)} runs"
    table = markdown(rows, partial)
    out = Path(args.out)
    write_text(table, out / "sweep.md")
    f = io.StringIO()
    w = csv.DictWriter(f, fieldnames=list(SUMMARY_FIELDS))
    w.writeheader()
    w.writerows(rows)
    write_text(f.getvalue(), out / "sweep.csv")
    record = {"partial": partial is not None, "args": {**asdict(args), "out": str(out)}, "runs": rows}
    write_text(json.dumps(record, indent=2, default=str), out / "sweep.json")
    print("\n" + table)
    print(f"wrote {out}/sweep.md, sweep.csv, sweep.json and the run folders")
    if stopped is not None:
        raise stopped
    return rows
