"""Episodes in parallel: a process pool (one thread per worker) or a Ray cluster, stopped at once on Ctrl-C.

The back ends of :func:`formation_apps.grid.run_grid` (``bench``, ``faults``, ``sweep``, the curves' NMPC reference).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

WATCH_S = 0.5  # [s] how often a worker checks that its parent is alive


def init_worker() -> None:
    """A worker process: one thread, Ctrl-C left to the parent, and an exit when the parent dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent stops the workers
    # a parent killed (SIGKILL, SIGTERM) cannot stop its workers: they watch it and exit, as the NMPC's do
    threading.Thread(target=_exit_with, args=(os.getppid(),), name="parent-watch", daemon=True).start()
    os.environ["OMP_NUM_THREADS"] = "1"
    # numpy's BLAS read its thread count when numpy was imported (before the fork): set it now. Left at
    # one per core, a matrix product of eight or more rows (an eight-robot team's policy) spreads over the
    # cores and, on a loaded machine, takes milliseconds instead of microseconds
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    from formation_env.core.runtime import threads

    threads.set_threads(1)  # the core's threads over large batches, as torch's below
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _exit_with(parent: int) -> None:
    while True:
        time.sleep(WATCH_S)
        if os.getppid() != parent:  # orphaned: re-parented to init or a subreaper
            os._exit(1)


def pool_size(workers: int, tasks: int) -> int:
    """Worker processes for ``tasks`` tasks: at most ``workers``, the tasks and the usable CPUs."""
    from formation_env.core.runtime.threads import usable_cpus

    return max(1, min(workers, tasks, usable_cpus()))


def run_pool(tasks: list[tuple], workers: int, done: Callable[[Any], None], task: Callable[..., Any]) -> None:
    """``task(*t)`` for every ``t`` in :func:`pool_size` processes (one thread each), ``done(result)`` as each ends.

    On any exception (Ctrl-C included) the episodes finished meanwhile are passed on, the pending
    ones cancelled and the workers terminated at once, then the exception is raised again.
    """
    import multiprocessing as mp

    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    pool = ProcessPoolExecutor(max_workers=pool_size(workers, len(tasks)), mp_context=ctx, initializer=init_worker)
    futures = [pool.submit(task, *t) for t in tasks]
    seen = set()
    try:
        for fut in as_completed(futures):
            seen.add(fut)
            done(fut.result())
    except BaseException:
        for fut in futures:  # episodes that finished meanwhile
            if fut not in seen and fut.done() and not fut.cancelled() and fut.exception() is None:
                done(fut.result())
        processes = list((pool._processes or {}).values())  # no public handle: stop them rather than wait
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            proc.terminate()
        for proc in processes:
            proc.join(timeout=2.0)
        raise
    pool.shutdown()


def run_ray(tasks: list[tuple], address: str, done: Callable[[Any], None], task: Callable[..., Any]) -> None:
    """:func:`run_pool` on a Ray cluster (``"local"`` starts one here); pending tasks are cancelled on any exception."""
    import ray

    ray.init(
        address=None if address == "local" else address,
        ignore_reinit_error=True,
        include_dashboard=False,
        log_to_driver=False,
    )
    remote = ray.remote(num_cpus=1)(task)
    pending = [remote.remote(*t) for t in tasks]
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            done(ray.get(ready[0]))
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
