"""Threads over the copies of a large batch.

A compiled kernel releases the GIL (``nogil``) and each copy of a batch reads and writes only its
own rows, so the calling thread and a small pool of worker threads (made on first use) run the same
serial kernel side by side, each claiming ``CHUNK`` copies at a time until none is left
(:mod:`formation_env.core.runtime.claims`): the results are those of one call over the whole batch, bit for
bit, whichever thread steps which copy. The calling thread starts at once and a worker joins when
the operating system wakes it (tens of microseconds); a worker that starts late, or a core that is
busy with another process for a while, only means fewer chunks for that thread. Batches below
``2 * MIN_COPIES_PER_THREAD`` copies, the single env among them, run in the calling thread alone.

How many threads: ``numba.config.NUMBA_NUM_THREADS`` (the environment variable
``NUMBA_NUM_THREADS``, by default the number of cores), or what :func:`set_threads` sets, and never
more than the CPUs the process may use (:func:`usable_cpus`: affinity and CPU quota). With
``NUMBA_DISABLE_JIT=1`` the kernels are Python, which holds the GIL: one thread.

Why this and not numba's ``prange``: measured side by side on 2 cores (vector steps of 1,000 and
10,000 copies), a ``prange`` loop over the same per-copy step gave 0.72-0.95x of this pool's
throughput on each threading layer (workqueue, omp, tbb), and 0.6-0.9x at 100 copies, where this
module stays on one thread; it also cannot take the kernels' named tuples (numba's parfor lowering
fails on tuple variables in the loop body), so it needed a generated wrapper with every array as an
argument. Worker threads that stay in compiled code between steps were within 5% of this pool.
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numba

from formation_env.core.model import validators
from formation_env.core.runtime.claims import claims_for, close, finished

__all__ = ["CHUNK", "MIN_COPIES_PER_THREAD", "run_on_ranges", "set_threads", "threads_for", "usable_cpus"]

CHUNK = 32  # copies per claim (~30 us of work): a thread waits at most this long for another's last chunk
MIN_COPIES_PER_THREAD = 64  # a thread's share must outweigh handing it over (~20-40 us; a copy steps in ~1 us)
SPIN_SECONDS = 5e-4  # how long the caller spins for the other threads' last chunks before blocking on an event
_SPINS = 10_000  # checks per call of the caller's spin (~5-50 us)

_threads: int | None = None  # set_threads; None: numba.config.NUMBA_NUM_THREADS
_pool: tuple[int, int, queue.SimpleQueue] | None = None  # (process id, workers, the workers' queue)


def set_threads(n: int | None) -> None:
    """Use at most ``n`` threads per batch (1: no worker threads); ``None``: ``NUMBA_NUM_THREADS`` again."""
    global _threads
    if n is not None:
        n = validators.integer("threads", n, lo=1)
    _threads = n


def usable_cpus() -> int:
    """The CPUs this process may run on: its affinity, and a container's CPU quota (cgroup v2 or v1).

    numba's default thread count and ``os.cpu_count()`` see neither a quota nor, before Python 3.13,
    the affinity; threads beyond the usable CPUs only wait for each other (a 4,096-copy step took 3x
    as long on 32 threads as on 2 with 2 cores).
    """
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    for path, parse in (("/sys/fs/cgroup/cpu.max", _quota_v2), ("/sys/fs/cgroup/cpu/cpu.cfs_quota_us", _quota_v1)):
        try:
            with open(path) as f:
                quota = parse(f.read(), path)
        except (OSError, ValueError):
            continue
        if quota is not None:
            n = min(n, max(1, math.ceil(quota)))
        break
    return max(1, n)


def _quota_v2(text: str, path: str) -> float | None:
    limit, period = text.split()[:2]
    return None if limit == "max" else int(limit) / int(period)


def _quota_v1(text: str, path: str) -> float | None:
    limit = int(text)
    if limit <= 0:
        return None
    with open(path.replace("cfs_quota_us", "cfs_period_us")) as f:
        return limit / int(f.read())


def threads_for(copies: int) -> int:
    """Threads a batch of ``copies`` copies runs on: at most the limit, the usable CPUs and one per 64 copies."""
    if numba.config.DISABLE_JIT:
        return 1
    limit = numba.config.NUMBA_NUM_THREADS if _threads is None else _threads
    return max(1, min(limit, _cpus(), copies // MIN_COPIES_PER_THREAD))


_usable: tuple[int, int] | None = None  # (process id, usable_cpus()), read once per process


def _cpus() -> int:
    global _usable
    if _usable is None or _usable[0] != os.getpid():
        _usable = (os.getpid(), usable_cpus())
    return _usable[1]


_pool_lock = threading.Lock()


def _after_fork() -> None:  # a child forked while another thread held the lock must not inherit it held
    global _pool_lock
    _pool_lock = threading.Lock()


os.register_at_fork(after_in_child=_after_fork)


def _worker(jobs: queue.SimpleQueue) -> None:
    while True:
        jobs.get()()


def _submit(n: int, work: Callable[[], None], queued: list[int]) -> None:
    """``work`` on ``n`` worker threads, made anew in a forked child (whose copy has no threads).

    ``queued[0]`` counts the jobs put so far, so that a caller interrupted in here knows how many
    threads to wait for.

    The workers are daemon threads waiting on one queue (a ``ThreadPoolExecutor``'s futures cost
    ~10 us per hand-over). They only grow in number: more are started when a call needs more.
    Getting the queue and putting to it happen under one lock, so batches of different sizes, or
    Python threads stepping batches side by side, share the workers safely.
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
            queued[0] += 1


def _spin(claims) -> bool:
    """Whether every copy of ``claims`` finished within ``SPIN_SECONDS``."""
    if finished(claims, _SPINS):
        return True
    deadline = time.perf_counter() + SPIN_SECONDS
    while time.perf_counter() < deadline:
        if finished(claims, _SPINS):
            return True
    return False


def run_on_ranges(kernel: Callable[..., None], batch: int, *args: Any) -> None:
    """``kernel(claims, *args)`` over the copies ``[0, batch)``, on as many threads as :func:`threads_for` gives.

    ``claims`` is a :func:`formation_env.core.runtime.claims.claims_for` array: the kernel steps the copies it
    claims from it with :func:`formation_env.core.runtime.claims.next_range`. On one thread the first claim
    is the whole batch. The call returns when every copy is finished; if a thread raised, once
    every thread has stopped, with the first error.
    """
    n_threads = threads_for(batch)
    if n_threads == 1:
        kernel(claims_for(batch, batch), *args)
        return
    claims = claims_for(batch, CHUNK)  # a fresh one per call: a worker that starts late finds it used up
    errors: list[BaseException] = []
    ended = threading.Event()  # every copy finished, or a thread raised
    stopped = threading.Semaphore(0)  # released by each worker's job as it ends
    queued = [0]  # worker jobs put on the queue

    def claim() -> None:
        try:
            kernel(claims, *args)
        except BaseException as e:  # raised in the calling thread below
            errors.append(e)
        if errors or finished(claims, 0):
            ended.set()

    def job() -> None:
        try:
            claim()
        finally:
            stopped.release()

    def wait_for_workers() -> None:
        for _ in range(queued[0]):
            stopped.acquire()

    try:
        _submit(n_threads - 1, job, queued)
        claim()
        # the other threads' last chunks: a short spin outside the GIL (waking from an event takes tens of
        # microseconds), then, for a thread held up, blocking
        if not errors and not _spin(claims):
            ended.wait()
    except BaseException:  # Ctrl-C anywhere in the call: no thread writes into it once it is raised
        close(claims)
        wait_for_workers()
        raise
    if errors:
        wait_for_workers()  # no thread writes after the call returns
        raise errors[0]
