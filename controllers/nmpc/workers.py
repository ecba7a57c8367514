"""Solve the robots' problems in worker processes, as separate robots would, in parallel.

Within one update of Algorithm 1 every robot solves from the same round of messages, so the
solves are independent. IPOPT is not thread-safe, hence processes; each worker builds its own
solvers once (CasADi functions are not sent over pipes) and then only receives numeric
arrays. Results are the same as solving in-process, bit for bit.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any

from controllers.nmpc.problem import LocalProblem, Solution


def _serve(conn: Any, specs: dict[int, dict[str, Any]]) -> None:
    problems = {i: LocalProblem(**kw) for i, kw in specs.items()}
    conn.send("ready")
    while True:
        batch = conn.recv()
        if batch is None:
            break
        out: dict[int, Solution | None] = {}
        for i, args in batch.items():
            try:
                out[i] = problems[i].solve(*args)
            except RuntimeError:  # reported as a failed solve; the policy falls back
                out[i] = None
        conn.send(out)
    conn.close()


class SolverPool:
    """``workers`` processes, robots assigned round-robin.

    Args:
        specs: per robot, the keyword arguments of its :class:`LocalProblem`.
        workers: number of processes.
    """

    def __init__(self, specs: dict[int, dict[str, Any]], workers: int):
        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers: expected a positive number of processes, got {workers!r}")
        # fork where there is one (no main-module guard needed in user scripts; the workers build
        # their own solvers, nothing solver-related is shared); spawn elsewhere
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        robots = sorted(specs)
        self._owner = {i: k % workers for k, i in enumerate(robots)}
        self._conns, self._procs = [], []
        for w in range(workers):
            parent, child = ctx.Pipe()
            mine = {i: specs[i] for i in robots if self._owner[i] == w}
            proc = ctx.Process(target=_serve, args=(child, mine), daemon=True)
            proc.start()
            self._conns.append(parent)
            self._procs.append(proc)
        for conn in self._conns:
            if conn.recv() != "ready":
                raise RuntimeError("an NMPC worker failed to start")

    def solve(self, requests: dict[int, tuple]) -> dict[int, Solution | None]:
        """Solve ``{robot: LocalProblem.solve arguments}``; ``None`` marks a solver exception."""
        batches: list[dict[int, tuple]] = [{} for _ in self._conns]
        for i, args in requests.items():
            batches[self._owner[i]][i] = args
        busy = [w for w, b in enumerate(batches) if b]
        for w in busy:
            self._conns[w].send(batches[w])
        out: dict[int, Solution | None] = {}
        for w in busy:
            out.update(self._conns[w].recv())
        return out

    def close(self) -> None:
        for conn, proc in zip(self._conns, self._procs):
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []
