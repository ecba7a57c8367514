"""Copies of a batch claimed in chunks from a shared counter, by whichever thread is free.

A threaded kernel (:mod:`formation_env.core.runtime.threads`) does not get a fixed range of copies: every
thread runs the same kernel on the same ``claims`` array and takes ``CHUNK`` copies at a time with
an atomic add, until none is left. A thread that the operating system starts late, or that shares
its core with another process for a while, simply takes fewer chunks; the others never wait for
more than the chunk it is in. Each copy is stepped exactly once, by the same serial code, so the
results are those of one thread, bit for bit.

The kernels' loop::

    lo, hi = next_range(claims, 0, 0)
    while lo < hi:
        for b in range(lo, hi):
            ...  # copy b
        lo, hi = next_range(claims, lo, hi)

numba has no atomic operations outside CUDA, so the two used here (an atomic add and an acquire
load) are written as numba intrinsics, each one LLVM instruction. With ``NUMBA_DISABLE_JIT=1`` they
are plain Python, and batches run on one thread.
"""

from __future__ import annotations

import numba
import numpy as np

from formation_env.core.runtime.jit import helper, kernel

# the claims array: next unclaimed copy, copies finished, chunk, batch size
NEXT, DONE, CHUNK, END = range(4)

__all__ = ["CHUNK", "DONE", "END", "NEXT", "claims_for", "close", "finished", "next_range"]


def claims_for(batch: int, chunk: int) -> np.ndarray:
    """A fresh claims array over copies ``[0, batch)`` in chunks of ``chunk``."""
    if not 0 <= batch < 1 << 62:
        raise ValueError(f"batch: expected fewer than 2**62 copies, got {batch}")
    return np.array([0, 0, max(chunk, 1), batch], dtype=np.int64)


if numba.config.DISABLE_JIT:

    def fetch_add(a: np.ndarray, i: int, value: int) -> int:
        old = int(a[i])
        a[i] = old + value
        return old

    def load_acquire(a: np.ndarray, i: int) -> int:
        return int(a[i])

else:
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    @intrinsic
    def fetch_add(typingctx, a, i, value):
        """``a[i] += value`` as one atomic read-modify-write; the value before."""
        sig = types.int64(types.Array(types.int64, 1, "C"), types.intp, types.int64)

        def codegen(context, builder, signature, args):
            array, index, amount = args
            arraytype = signature.args[0]
            view = context.make_array(arraytype)(context, builder, array)
            pointer = cgutils.get_item_pointer(context, builder, arraytype, view, [index])
            return builder.atomic_rmw("add", pointer, amount, "seq_cst")

        return sig, codegen

    @intrinsic
    def load_acquire(typingctx, a, i):
        """``a[i]``, read atomically after every write another thread made before its release."""
        sig = types.int64(types.Array(types.int64, 1, "C"), types.intp)

        def codegen(context, builder, signature, args):
            array, index = args
            arraytype = signature.args[0]
            view = context.make_array(arraytype)(context, builder, array)
            pointer = cgutils.get_item_pointer(context, builder, arraytype, view, [index])
            return builder.load_atomic(pointer, "acquire", 8)

        return sig, codegen


@helper
def next_range(claims: np.ndarray, lo: int, hi: int) -> tuple[int, int]:
    """Count the copies ``[lo, hi)`` as finished, then claim the next chunk: ``(lo, hi)``, empty when none is left."""
    if hi > lo:
        fetch_add(claims, DONE, hi - lo)
    end = claims[END]
    if load_acquire(claims, NEXT) >= end:  # spent: no add (the counter stays far from overflowing)
        return end, end
    start = fetch_add(claims, NEXT, claims[CHUNK])
    if start >= end:
        return end, end
    return start, min(start + claims[CHUNK], end)


@kernel
def close(claims: np.ndarray) -> None:
    """No copy can be claimed from now on (an interrupted call; those claimed still finish)."""
    fetch_add(claims, NEXT, claims[END])


@kernel
def finished(claims: np.ndarray, spins: int) -> bool:
    """Whether every copy is finished, checked up to ``spins + 1`` times (a spin outside the GIL)."""
    for _ in range(spins + 1):
        if load_acquire(claims, DONE) >= claims[END]:
            return True
    return False
