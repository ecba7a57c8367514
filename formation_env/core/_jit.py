"""The one compiler switch of the core.

The core is numpy code over batch-first arrays, but a formation step touches ~3 robots: numpy's
per-call overhead (~0.5-1 us per ufunc on tiny arrays, ~100 calls per step) would make a single
env 5x slower than the peers. numba compiles the same loops to machine code (cached on disk
after the first run). With ``NUMBA_DISABLE_JIT=1`` everything runs as plain Python, bit for bit
the same algorithm, which is handy for debugging.
"""

from __future__ import annotations

from numba import njit

jit = njit(cache=True, nogil=True)
# small per-equation helpers: inlined into their callers at numba's IR level (named tuples of arrays
# passed across a call boundary cost about a microsecond per step)
inline = njit(cache=True, nogil=True, inline="always")
# the kernels: functions that read and write the arrays they are given and allocate none; they
# return no array to Python (the ``_unpack`` helpers return the caller's arrays to other kernels). Compiled without numba's runtime (``_nrt=False``), so without its reference counts: numba
# keeps one on every array of a named tuple bound to an inlined helper that has a loop (about 5 ns
# per array and call, a third of a step's cost), and these arrays are all owned by the caller.
kernel = njit(cache=True, nogil=True, _nrt=False)

__all__ = ["inline", "jit", "kernel"]
