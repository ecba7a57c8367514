"""Threads over the copies of a large batch.

A compiled kernel releases the GIL (``nogil``) and each copy of a batch reads and writes only its
own rows, so a large batch is cut into contiguous parts, one per thread, each run by the same
serial kernel: the results are those of one call over the whole batch, bit for bit, whatever the
number of threads. The calling thread runs the first part, a small pool of worker threads (made on
first use) the others. Batches below ``2 * MIN_COPIES_PER_THREAD`` copies, the single env among
them, run in the calling thread alone.

How many threads: ``numba.config.NUMBA_NUM_THREADS`` (the environment variable
``NUMBA_NUM_THREADS``, by default the number of cores), or what :func:`set_threads` sets.

(Why not ``numba.prange``: a parallel loop cannot take the kernels' named tuples of arrays; numba
lowers it, but writes through them go to the wrong arrays, numba issue 5872.)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numba
import numpy as np

from formation_env.core import checks

__all__ = ["MIN_COPIES_PER_THREAD", "run_on_parts", "run_on_ranges", "set_threads", "threads_for"]

MIN_COPIES_PER_THREAD = 64  # a thread's share must outweigh handing it over (~30-50 us; a copy steps in ~1.5 us)

_threads: int | None = None  # set_threads; None: numba.config.NUMBA_NUM_THREADS
_pool: tuple[int, int, ThreadPoolExecutor] | None = None  # (process id, workers, pool)


def set_threads(n: int | None) -> None:
    """Use at most ``n`` threads per batch (1: no worker threads); ``None``: ``NUMBA_NUM_THREADS`` again."""
    global _threads
    if n is not None:
        n = checks.integer("threads", n, lo=1)
    _threads = n


def threads_for(copies: int) -> int:
    """Threads a batch of ``copies`` copies runs on."""
    limit = numba.config.NUMBA_NUM_THREADS if _threads is None else _threads
    return max(1, min(limit, copies // MIN_COPIES_PER_THREAD))


def _workers(n: int) -> ThreadPoolExecutor:
    """A pool of ``n`` worker threads, made anew in a forked child (whose copy of the pool has no threads)."""
    global _pool
    if _pool is None or _pool[0] != os.getpid() or _pool[1] != n:
        if _pool is not None and _pool[0] == os.getpid():
            _pool[2].shutdown(wait=False)
        _pool = (os.getpid(), n, ThreadPoolExecutor(max_workers=n, thread_name_prefix="formation_env"))
    return _pool[2]


def _run(calls: list[tuple[Any, ...]], kernel: Callable[..., None]) -> None:
    """``kernel(*calls[0])`` here and the others on worker threads; returns once all are done."""
    futures = [_workers(len(calls) - 1).submit(kernel, *c) for c in calls[1:]]
    try:
        kernel(*calls[0])
    finally:
        for f in futures:
            f.result()  # waits, and raises a worker's error here


def run_on_ranges(kernel: Callable[..., None], batch: int, *args: Any) -> None:
    """``kernel(lo, hi, *args)`` over ``[0, batch)`` cut into one contiguous range per thread."""
    t = threads_for(batch)
    if t == 1:
        kernel(0, batch, *args)
        return
    bounds = [batch * k // t for k in range(t + 1)]
    _run([(bounds[k], bounds[k + 1], *args) for k in range(t)], kernel)


def run_on_parts(kernel: Callable[..., None], copies: np.ndarray, *args: Any) -> None:
    """``kernel(part, *args)`` over the index array ``copies`` cut into one contiguous part per thread."""
    t = threads_for(len(copies))
    if t == 1:
        kernel(copies, *args)
        return
    _run([(part, *args) for part in np.array_split(copies, t)], kernel)
