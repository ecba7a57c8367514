"""A grid of tasks (cases x seeds) run to rows: the skeleton of ``bench`` (and its suites), ``faults`` and ``sweep``.

:func:`run_grid` runs every task in worker processes (:mod:`formation_apps.pool`: one thread each),
in this process (``workers=1``, one BLAS thread as a worker has) or as Ray tasks given a cluster's
address, with a tqdm progress bar. Ctrl-C or a failing task stops it at once (pending tasks
cancelled, workers terminated); the rows finished so far come back in the :class:`Outcome` with
what stopped the run, which the command writes, marked partial, before :meth:`Outcome.finish`
raises it again. :func:`write_results` writes the tables (CSV, JSON, Markdown), each file
atomically, or as a whole output folder (:func:`formation_apps.records.output_folder`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from formation_apps.pool import run_pool, run_ray
from formation_apps.records import output_folder, write_text


@dataclass
class Outcome:
    """The rows of the tasks that finished (in the order they did), of ``planned``; ``stopped``: what ended the run
    early (None if nothing did)."""

    rows: list[dict[str, Any]]
    planned: int
    stopped: BaseException | None = None

    @property
    def partial(self) -> bool:
        return self.stopped is not None

    @property
    def stopped_by(self) -> str | None:
        """``interrupted (Ctrl-C)`` or the error (``RuntimeError: ...``) that stopped the run; None if none did."""
        if self.stopped is None:
            return None
        if isinstance(self.stopped, KeyboardInterrupt):
            return "interrupted (Ctrl-C)"
        return f"{type(self.stopped).__name__}: {self.stopped}"

    def status(self, noun: str = "episodes") -> dict[str, Any]:
        """For the JSON record: ``partial``, ``<noun>_done``, ``<noun>_planned`` and, if partial, ``stopped_by``."""
        out: dict[str, Any] = {"partial": self.partial, f"{noun}_done": len(self.rows), f"{noun}_planned": self.planned}
        if self.partial:
            out["stopped_by"] = self.stopped_by
        return out

    def note(self, noun: str = "episodes", done: int | None = None, planned: int | None = None) -> str:
        """The Markdown line that heads a partial table (with a blank line after it), or ``""``."""
        if not self.partial:
            return ""
        done, planned = len(self.rows) if done is None else done, self.planned if planned is None else planned
        return f"**Partial**: {self.stopped_by} after {done} of {planned} {noun}.\n\n"

    def finish(self, table: str, wrote: str) -> None:
        """Print the table and what was written; raise again what stopped the run, if anything did."""
        print("\n" + table)
        print("wrote " + wrote)
        if self.stopped is not None:
            raise self.stopped


def run_grid(
    tasks: list[tuple],
    task: Callable[..., dict[str, Any]],
    *,
    workers: int = 0,
    ray_address: str | None = None,
    desc: str = "tasks",
    unit: str = "task",
    progress: bool = True,
    in_process: Callable[..., dict[str, Any]] | None = None,
    note: Callable[[dict[str, Any]], str] | None = None,
) -> Outcome:
    """``task(*t)`` for every ``t`` in ``tasks``; each returns one row.

    Args:
        workers: Processes: 0 one per core, 1 in this process (with ``in_process`` if given, else ``task``).
        ray_address: Run on this Ray cluster instead (``"local"`` starts one here).
        desc, unit: The progress bar's label and unit.
        progress: Show the progress bar.
        note: A line printed above the bar for every row (``progress`` only).

    Returns:
        The rows finished and what stopped the run early (Ctrl-C or a task's error), never raised here.
    """
    from tqdm import tqdm

    rows: list[dict[str, Any]] = []
    bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=not progress)

    def done(row: dict[str, Any]) -> None:
        rows.append(row)
        bar.update(1)
        if note is not None and progress:
            bar.write(note(row))

    stopped = None
    try:
        if not tasks:
            pass
        elif ray_address:
            run_ray(tasks, ray_address, done, task=task)
        elif workers == 1:  # one BLAS thread, as a worker has (formation_apps.pool.init_worker)
            from threadpoolctl import threadpool_limits

            with threadpool_limits(1):
                for t in tasks:
                    done((in_process or task)(*t))
        else:
            run_pool(tasks, workers or os.cpu_count() or 1, done, task=task)
    except BaseException as exc:  # Ctrl-C or a task's error: keep what finished
        stopped = exc
    finally:
        bar.close()
    return Outcome(rows, len(tasks), stopped)


def write_results(
    out: Path, files: dict[str, str], *, whole: bool = True, figures: Callable[[Path], list[str]] | None = None
) -> list[str]:
    """Write ``files`` (name -> text) into ``out``, then ``figures(folder)`` (it returns the names it wrote).

    ``whole``: as one output folder, replaced whole; otherwise each file atomically beside what ``out`` holds
    (a sweep's run folders). Returns the names written.
    """
    names = list(files)
    if not whole:
        for name, text in files.items():
            write_text(text, Path(out) / name)
        return names + (figures(Path(out)) if figures else [])
    with output_folder(out) as staging:
        for name, text in files.items():
            write_text(text, staging / name)
        names += figures(staging) if figures else []
    return names
