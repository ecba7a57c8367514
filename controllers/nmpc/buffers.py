"""CasADi functions evaluated on preallocated numpy arrays, without a conversion per call.

Calling a ``casadi.Function`` from Python converts every numpy argument to a ``DM`` and every
result back (10-25 us each: about 0.1 ms for one solve of problem (11), a quarter of an update at
horizon 3). A :class:`Buffered` function is bound once, through CasADi's ``FunctionBuffer``, to
numpy arrays that it reads and writes in place: the caller writes its inputs into
:attr:`Buffered.inputs`, calls it, and reads :attr:`Buffered.outputs` (overwritten by the next
call: copy what must outlive it). Functions with the same signature can share their arrays.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


def arrays(function: ca.Function, side: str) -> list[np.ndarray]:
    """Zeroed arrays for every input (``side="in"``) or output (``"out"``) of ``function``, one per
    nonzero (every input and output here is a dense vector)."""
    n = function.n_in() if side == "in" else function.n_out()
    nnz = function.nnz_in if side == "in" else function.nnz_out
    return [np.zeros(nnz(i)) for i in range(n)]


class Buffered:
    """``function`` bound to numpy ``inputs`` and ``outputs`` (new zeroed arrays unless given)."""

    def __init__(
        self,
        function: ca.Function,
        inputs: list[np.ndarray] | None = None,
        outputs: list[np.ndarray] | None = None,
    ):
        self.function = function
        self.inputs = arrays(function, "in") if inputs is None else inputs
        self.outputs = arrays(function, "out") if outputs is None else outputs
        for side, bound, nnz in (("input", self.inputs, function.nnz_in), ("output", self.outputs, function.nnz_out)):
            count = function.n_in() if side == "input" else function.n_out()
            if len(bound) != count:
                raise ValueError(f"{function.name()}: expected {count} {side} arrays, got {len(bound)}")
            for i, a in enumerate(bound):
                if not (a.dtype == np.float64 and a.flags.c_contiguous and a.size == nnz(i)):
                    raise ValueError(f"{function.name()}: {side} {i} needs a contiguous float64 array of {nnz(i)}")
        # the buffer reads and writes these arrays' memory: they live as long as this object
        self._buffer, self._eval = function.buffer()
        for i, a in enumerate(self.inputs):
            self._buffer.set_arg(i, memoryview(a))
        for i, a in enumerate(self.outputs):
            self._buffer.set_res(i, memoryview(a))

    def __call__(self) -> list[np.ndarray]:
        """Evaluate on the current inputs; raises ``RuntimeError`` if CasADi reports an error."""
        self._eval()
        if self._buffer.ret():
            raise RuntimeError(f"{self.function.name()}: evaluation failed (flag {self._buffer.ret()})")
        return self.outputs

    def stats(self) -> dict[str, Any]:
        """The statistics of the last evaluation (a solver's ``iter_count``, ``success``, ...)."""
        return self._buffer.stats()
