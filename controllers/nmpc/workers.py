"""Solve the robots' problems in worker processes, as separate robots would, in parallel.

Within one update of Algorithm 1 every robot solves from the same round of messages, so the
solves are independent. IPOPT is not thread-safe, hence processes; each worker builds its own
solvers once (CasADi functions are not sent over pipes) and then only receives numeric
arrays. Results are the same as solving in-process, bit for bit.

Faults are contained, as on separate robots: a worker exits when its parent dies (its pipe hits
EOF, or its parent pid changes, checked every :data:`POLL_S` seconds), each forked worker
closes the pipe ends it inherited from its siblings (else they keep each other alive), a worker
that died or missed the deadline of an update is killed and replaced, and its robots' results
for that update are reported missing so that the policy falls back. Nothing here raises once
the pool has started.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from typing import Any

from controllers.nmpc.kernels import compile_kernels
from controllers.nmpc.problem import LocalProblem, Solution

POLL_S = 0.5  # [s] how often an idle worker checks that its parent is alive


def _serve(conn: Any, specs: dict[int, dict[str, Any]], parent_pid: int, inherited: list[Any]) -> None:
    for other in inherited:  # the parent's ends of every pipe, copied by fork: drop them
        other.close()
    problems = {i: LocalProblem(**kw) for i, kw in specs.items()}
    compile_kernels()  # the solve's compiled read and write (loaded from numba's cache) before it is timed
    conn.send("ready")
    while True:
        try:
            if not conn.poll(POLL_S):
                if os.getppid() != parent_pid:  # orphaned (re-parented to init or a subreaper)
                    break
                continue
            batch = conn.recv()
        except (EOFError, OSError):  # the parent closed its end or died
            break
        if batch is None:
            break
        out: dict[int, Solution | None] = {}
        for i, args in batch.items():
            try:
                out[i] = problems[i].solve(*args)
            except Exception:  # any solver exception is a failed solve; the policy falls back
                out[i] = None
        try:
            conn.send(out)
        except (BrokenPipeError, OSError):
            break
    conn.close()


class SolverPool:
    """``workers`` processes, robots assigned round-robin.

    Args:
        specs: per robot, the keyword arguments of its :class:`LocalProblem`.
        workers: number of processes.

    Counters: ``deaths`` (workers found dead), ``timeouts`` (workers that missed a deadline and
    were killed), ``restarts`` (replacements started).
    """

    def __init__(self, specs: dict[int, dict[str, Any]], workers: int):
        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers: expected a positive number of processes, got {workers!r}")
        # fork where there is one (no main-module guard needed in user scripts; the workers build
        # their own solvers, nothing solver-related is shared); spawn elsewhere
        self._ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        self._specs = specs
        robots = sorted(specs)
        self._owner = {i: k % workers for k, i in enumerate(robots)}
        self._conns: list[Any] = [None] * workers
        self._procs: list[Any] = [None] * workers
        self._ready = [False] * workers
        self.deaths = self.timeouts = self.restarts = 0
        for w in range(workers):
            self._start(w)
        for w in range(workers):
            try:
                self._ready[w] = self._conns[w].poll(120.0) and self._conns[w].recv() == "ready"
            except (EOFError, OSError):
                pass
            if not self._ready[w]:
                self.close()
                raise RuntimeError("an NMPC worker failed to start")

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs if p is not None]

    def _start(self, w: int) -> None:
        parent, child = self._ctx.Pipe()
        mine = {i: self._specs[i] for i in sorted(self._specs) if self._owner[i] == w}
        inherited = [c for c in self._conns if c is not None] + [parent]
        if self._ctx.get_start_method() != "fork":
            inherited = []  # a spawned child inherits nothing; pickling the ends would duplicate them
        proc = self._ctx.Process(target=_serve, args=(child, mine, os.getpid(), inherited), daemon=True)
        proc.start()
        child.close()  # the parent keeps only its own end: the child's EOF is then the parent's death
        self._conns[w], self._procs[w], self._ready[w] = parent, proc, False

    def _replace(self, w: int) -> None:
        """Kill worker ``w`` (if it still runs) and start its replacement; it is ready a little later."""
        proc, conn = self._procs[w], self._conns[w]
        try:
            if proc.is_alive():
                proc.kill()
            proc.join(timeout=2.0)
        except Exception:
            pass
        try:
            conn.close()
        except Exception:
            pass
        self.restarts += 1
        self._start(w)

    def _usable(self, w: int) -> bool:
        """Worker ``w`` is alive and has built its solvers (a replacement reports ready once)."""
        if not self._procs[w].is_alive():
            self.deaths += 1
            self._replace(w)
            return False
        if not self._ready[w]:
            try:
                if self._conns[w].poll(0) and self._conns[w].recv() == "ready":
                    self._ready[w] = True
            except (EOFError, OSError):
                self.deaths += 1
                self._replace(w)
        return self._ready[w]

    def solve(
        self, requests: dict[int, tuple], deadline: float = float("inf")
    ) -> tuple[dict[int, Solution | None], set[int]]:
        """Solve ``{robot: LocalProblem.solve arguments}`` within ``deadline`` seconds.

        Returns:
            The results (``None`` marks a solver exception or a missing result) and the robots
            whose worker was dead, restarting or late (their results are ``None``).
        """
        end = time.monotonic() + deadline
        batches: list[dict[int, tuple]] = [{} for _ in self._conns]
        for i, args in requests.items():
            batches[self._owner[i]][i] = args
        out: dict[int, Solution | None] = {i: None for i in requests}
        lost: set[int] = set()
        busy = []
        for w, batch in enumerate(batches):
            if not batch:
                continue
            if not self._usable(w):
                lost.update(batch)
                continue
            try:
                self._conns[w].send(batch)
                busy.append(w)
            except (BrokenPipeError, OSError):
                self.deaths += 1
                self._replace(w)
                lost.update(batch)
        for w in busy:
            try:
                if self._conns[w].poll(max(end - time.monotonic(), 0.0)):
                    out.update(self._conns[w].recv())
                    continue
                self.timeouts += 1  # stalled or too slow: its answer would arrive out of turn
            except (EOFError, OSError):
                self.deaths += 1
            self._replace(w)
            lost.update(batches[w])
        return out, lost

    def close(self) -> None:
        for conn, proc in zip(self._conns, self._procs):
            if conn is None:
                continue
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=1)
            conn.close()
        self._conns, self._procs = [], []
