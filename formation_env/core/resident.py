"""Worker threads that stay in compiled code between the vector steps of one batch.

A 1,000-copy vector step takes ~0.6 ms on two threads. Handing half of it to a sleeping worker
thread costs far more than it should on a virtual machine: the wake-up takes ~15 us of the caller's
time and the worker starts ~100 us later, and a worker back from compiled code must also win the
GIL from a caller that still holds it (another wake-up). So the episode step of a large batch
(:meth:`formation_env.core.sim.FormationSim.step_episodes`) has *resident* workers: threads that
run a compiled loop over the batch's own arrays, never taking the GIL. Between steps a resident
spins on the batch's mailbox for up to ``SPIN_SECONDS`` (OpenMP's active wait, for the same
reason), then returns to Python and sleeps on a queue until the next step wakes it.

A step: the caller writes the addresses of its actions, observation and info arrays and the new
generation into the mailbox (:func:`publish`), runs the step's kernel on the same claims array,
and waits until every copy is finished (:mod:`formation_env.core.claims`: a resident of an earlier
generation claims nothing of a later one). The arrays are the caller's for the whole step, which
returns only when no resident touches them any more.

Residents hold the batch's arrays, not the batch: when the sim that made them is collected, they
are stopped. A forked child, or a copy of the sim (pickle, deepcopy), makes residents of its own.
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numba
import numpy as np

from formation_env.core._jit import inline, kernel
from formation_env.core.claims import (
    DONE,
    END,
    GEN,
    NEXT,
    claims_for,
    exchange,
    fetch_add,
    finished,
    load_acquire,
    load_seq_cst,
)

# the mailbox: the step's generation (-1: stop), the addresses of its actions (float64), observation
# (float32) and info (float64) arrays, how many residents are in their compiled loop, and how many
# are inside a step (from before their first claim to after their last)
STEP, ACTIONS, OBS, INFO, AWAKE, BUSY = range(6)
_MAX_STEP = 2**31 - 1  # generations run 1.._MAX_STEP, then again from 1 (a claim keeps them in 32 bits)
SPIN_SECONDS = 5e-4  # a resident's spin for the next step before it sleeps (read when a batch starts its
# residents), and the caller's for the residents' last chunks
_SPINS = 10_000  # checks per call of the caller's spin for the residents' last chunks

__all__ = ["Residents", "SPIN_SECONDS", "arrays_at", "enter", "leave", "publish", "wait_for_step"]

if not numba.config.DISABLE_JIT:
    from numba import types
    from numba.extending import intrinsic
    from numba.np.arrayobj import make_array, populate_array

    @intrinsic
    def array_at(typingctx, address, like):
        """The array at ``address`` shaped and typed as the C-contiguous array ``like`` (held by the caller).

        What ``numba.carray`` does from a typed pointer, here from the integer address the mailbox
        holds, as one intrinsic (no numba runtime: the array owns nothing).
        """
        sig = like(types.int64, like)

        def codegen(context, builder, signature, args):
            arraytype = signature.return_type
            template = make_array(arraytype)(context, builder, args[1])
            view = make_array(arraytype)(context, builder)
            data = builder.inttoptr(args[0], template.data.type)
            populate_array(
                view,
                data=data,
                shape=template.shape,
                strides=template.strides,
                itemsize=template.itemsize,
                meminfo=None,
            )
            return view._getvalue()

        return sig, codegen


@inline
def arrays_at(mailbox: np.ndarray, actions_like, obs_like, info_like):
    """The step's actions, observation and info arrays, from their addresses in the mailbox."""
    return (
        array_at(mailbox[ACTIONS], actions_like),
        array_at(mailbox[OBS], obs_like),
        array_at(mailbox[INFO], info_like),
    )


@inline
def wait_for_step(mailbox: np.ndarray, seen: int, spins: int) -> int:
    """The generation after ``seen``, spinning up to ``spins`` loads; ``seen`` again if none came.

    A resident that gives up counts itself out of ``AWAKE`` and looks once more: with both sides'
    atomic operations in one order, either it sees the new step or the caller sees it asleep.
    """
    for _ in range(spins):
        step = load_acquire(mailbox, STEP)
        if step != seen:
            return step
    fetch_add(mailbox, AWAKE, -1)
    step = load_seq_cst(mailbox, STEP)
    if step != seen:
        fetch_add(mailbox, AWAKE, 1)
    return step


@inline
def enter(mailbox: np.ndarray) -> None:
    """A resident is inside a step from now on (before its first claim)."""
    fetch_add(mailbox, BUSY, 1)


@inline
def leave(mailbox: np.ndarray) -> None:
    """A resident is done with the step (after its last claim)."""
    fetch_add(mailbox, BUSY, -1)


@kernel
def publish(mailbox, claims, step, actions, obs, info) -> int:
    """Post step ``step`` to the residents; how many of them are awake (the others need waking)."""
    exchange(claims, DONE, 0)
    claims[GEN] = step
    exchange(claims, NEXT, step << 32)
    mailbox[ACTIONS] = actions.ctypes.data
    mailbox[OBS] = obs.ctypes.data
    mailbox[INFO] = info.ctypes.data
    exchange(mailbox, STEP, step)
    return load_seq_cst(mailbox, AWAKE)


@kernel
def _drain(mailbox, claims, step, failed) -> None:
    """Close step ``step`` to further claims, then wait until no resident is inside it (``failed`` died there)."""
    exchange(claims, NEXT, (step << 32) | claims[END])
    while load_seq_cst(mailbox, BUSY) > failed:
        pass


@kernel
def _stop(mailbox) -> None:
    exchange(mailbox, STEP, -1)


class Residents:
    """``n`` resident workers of one batch running ``loop``, and the caller's side of a step.

    ``loop(mailbox, claims, spins, seen, *args)`` is a compiled function that enters with
    ``mailbox[AWAKE]`` counted up, serves steps after ``seen`` until :func:`wait_for_step` gives up,
    and returns the last step it saw (-1 when stopped). ``args`` are the batch's arrays, the same for
    every step; ``key`` identifies them (the sim rebuilds its residents when they change).
    """

    def __init__(self, loop: Callable[..., int], n: int, chunk: int, batch: int, args: tuple, key: tuple):
        self.pid = os.getpid()
        self.n = n
        self.key = key
        self.mailbox = np.zeros(6, dtype=np.int64)
        self.claims = claims_for(batch, chunk)
        self.step_count = 0
        self.errors: list[BaseException] = []
        self._held: tuple = ()
        self._wakeups: queue.SimpleQueue = queue.SimpleQueue()
        spins = int(_loads_per_second() * SPIN_SECONDS)
        _drain(self.mailbox, claims_for(0, 1), 0, 0)  # compiled now, not when a step is interrupted
        self._threads = [
            threading.Thread(
                target=_serve,
                args=(loop, self.mailbox, self.claims, spins, args, self._wakeups, self.errors),
                name=f"formation_env-resident-{k}",
                daemon=True,
            )
            for k in range(n)
        ]
        for thread in self._threads:
            thread.start()

    def matches(self, n: int, key: tuple) -> bool:
        """Whether these are ``n`` residents holding the objects ``key`` in this process (a forked child has none)."""
        return (
            self.pid == os.getpid()
            and self.n == n
            and len(key) == len(self.key)
            and all(a is b for a, b in zip(key, self.key))
        )

    def run(self, kernel: Callable[..., None], actions: np.ndarray, obs: np.ndarray, info: np.ndarray, *args: Any):
        """One step: ``kernel(claims, actions, *args)`` here, alongside the residents; returns when every copy is done."""
        if self.errors:
            raise RuntimeError("a resident worker thread of the batch failed") from self.errors[0]
        self.step_count = self.step_count % _MAX_STEP + 1
        self._held = (actions, obs, info)  # the residents read them by address: alive until the next step
        awake = publish(self.mailbox, self.claims, self.step_count, actions, obs, info)
        for _ in range(self.n - awake):
            self._wakeups.put(None)
        try:
            kernel(self.claims, actions, *args)
            if finished(self.claims, _SPINS):
                return
            deadline = time.perf_counter() + SPIN_SECONDS
            while not finished(self.claims, _SPINS):
                if self.errors:  # a resident raised, perhaps in the middle of its chunk
                    raise RuntimeError("a resident worker thread of the batch failed") from self.errors[0]
                if time.perf_counter() > deadline:
                    time.sleep(1e-5)  # a resident held up (its core taken for a while): wait without spinning
        except BaseException:  # Ctrl-C included: no resident writes into this step once the error is raised
            _drain(self.mailbox, self.claims, self.step_count, len(self.errors))
            raise

    def stop(self) -> None:
        """Stop the residents (they let go of the batch's arrays)."""
        _stop(self.mailbox)
        for _ in self._threads:
            self._wakeups.put(None)


def _serve(loop, mailbox, claims, spins, args, wakeups, errors) -> None:
    seen = 0
    while True:
        try:
            _count_in(mailbox)  # before looking: a step posted from now on finds this thread awake
            seen = loop(mailbox, claims, spins, seen, *args)
        except BaseException as e:  # seen by the caller of the step, which raises it
            errors.append(e)
            return
        if seen < 0:
            return
        wakeups.get()


@kernel
def _count_in(mailbox) -> None:
    fetch_add(mailbox, AWAKE, 1)


_rate: float | None = None


def _loads_per_second() -> float:
    """How many mailbox checks a resident makes per second on this machine (measured once)."""
    global _rate
    if _rate is None:
        probe = np.zeros(6, dtype=np.int64)
        _spin_probe(probe, 1)
        n = 200_000
        best = np.inf
        for _ in range(3):
            start = time.perf_counter()
            _spin_probe(probe, n)
            best = min(best, time.perf_counter() - start)
        _rate = n / max(best, 1e-6)
    return _rate


@kernel
def _spin_probe(mailbox, spins) -> int:
    fetch_add(mailbox, AWAKE, 1)
    return wait_for_step(mailbox, 0, spins)
