"""Threads over the copies of a large batch.

A compiled kernel releases the GIL (``nogil``) and each copy of a batch reads and writes only its
own rows, so a large batch is cut into contiguous parts, each run by the same serial kernel: the
results are those of one call over the whole batch, bit for bit, whichever thread runs which part.
The calling thread and a small pool of worker threads (made on first use) take the parts in turn,
``PARTS_PER_THREAD`` per thread, until none is left: a worker that the operating system starts late
(on a busy machine) finds the parts taken and the call is no slower than on one thread. Batches
below ``2 * MIN_COPIES_PER_THREAD`` copies, the single env among them, run in the calling thread
alone.

How many threads: ``numba.config.NUMBA_NUM_THREADS`` (the environment variable
``NUMBA_NUM_THREADS``, by default the number of cores), or what :func:`set_threads` sets.

(Why not ``numba.prange``: a parallel loop cannot take the kernels' named tuples of arrays; numba
lowers it, but writes through them go to the wrong arrays, numba issue 5872.)
"""

from __future__ import annotations

import itertools
import os
import queue
import threading
from collections.abc import Callable
from typing import Any

import numba
import numpy as np

from formation_env.core import checks

__all__ = ["MIN_COPIES_PER_THREAD", "PARTS_PER_THREAD", "run_on_parts", "run_on_ranges", "set_threads", "threads_for"]

PARTS_PER_THREAD = 1  # parts per thread, taken in turn: a thread that starts late leaves its part to the others
MIN_COPIES_PER_THREAD = 64  # a thread's share must outweigh handing it over (~20-40 us; a copy steps in ~1 us)

_threads: int | None = None  # set_threads; None: numba.config.NUMBA_NUM_THREADS
_pool: tuple[int, int, queue.SimpleQueue] | None = None  # (process id, workers, the workers' queue)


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


_pool_lock = threading.Lock()


def _after_fork() -> None:  # a child forked while another thread held the lock must not inherit it held
    global _pool_lock
    _pool_lock = threading.Lock()


os.register_at_fork(after_in_child=_after_fork)


def _worker(jobs: queue.SimpleQueue) -> None:
    while True:
        jobs.get()()


def _submit(n: int, work: Callable[[], None]) -> None:
    """``work`` on ``n`` worker threads, made anew in a forked child (whose copy has no threads).

    The workers are daemon threads waiting on one queue (a ``ThreadPoolExecutor``'s futures cost
    ~10 us per hand-over, a sixth of a part). They only grow in number: more are started when a call
    needs more. Getting the queue and putting to it happen under one lock, so batches of different
    sizes, or Python threads stepping batches side by side, share the workers safely.
    """
    global _pool
    with _pool_lock:
        if _pool is None or _pool[0] != os.getpid():
            _pool = (os.getpid(), 0, queue.SimpleQueue())
        pid, have, jobs = _pool
        for k in range(have, n):
            threading.Thread(target=_worker, args=(jobs,), name=f"formation_env-{k}", daemon=True).start()
        _pool = (pid, max(have, n), jobs)
        for _ in range(n):
            jobs.put(work)


def _run(kernel: Callable[..., None], calls: list[tuple[Any, ...]], n_threads: int) -> None:
    """``kernel(*c)`` for every ``c`` in ``calls``, taken in turn by this thread and ``n_threads - 1`` workers."""
    claim = itertools.count()  # next() under the GIL: each part is taken once
    finished = itertools.count(1)
    done = threading.Event()  # set by whichever thread finishes the last part
    errors: list[BaseException] = []

    def work() -> None:
        while (c := next(claim)) < len(calls):
            try:
                kernel(*calls[c])
            except BaseException as e:  # raised in the calling thread below
                errors.append(e)
            finally:
                if next(finished) == len(calls):
                    done.set()

    _submit(n_threads - 1, work)
    work()
    done.wait()  # the parts a worker took; not the workers themselves, which may start late
    if errors:
        raise errors[0]


def run_on_ranges(kernel: Callable[..., None], batch: int, *args: Any) -> None:
    """``kernel(lo, hi, *args)`` over ``[0, batch)`` cut into contiguous ranges (``PARTS_PER_THREAD`` per thread)."""
    t = threads_for(batch)
    if t == 1:
        kernel(0, batch, *args)
        return
    parts = t * PARTS_PER_THREAD
    bounds = [batch * k // parts for k in range(parts + 1)]
    _run(kernel, [(bounds[k], bounds[k + 1], *args) for k in range(parts)], t)


def run_on_parts(kernel: Callable[..., None], copies: np.ndarray, *args: Any) -> None:
    """``kernel(part, *args)`` over the index array ``copies`` cut into contiguous parts (as many as ranges)."""
    t = threads_for(len(copies))
    if t == 1:
        kernel(copies, *args)
        return
    _run(kernel, [(part, *args) for part in np.array_split(copies, t * PARTS_PER_THREAD)], t)
