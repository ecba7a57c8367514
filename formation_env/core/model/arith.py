"""Scalar arithmetic shared by the compiled kernels."""

from __future__ import annotations

from formation_env.core.runtime.jit import helper


@helper
def modulo(x: float, w: float) -> float:
    """Python's ``x % w`` for ``w > 0``, bit for bit, without its ``fmod`` call (~15 ns) for ``-w <= x < 2 w``.

    There the remainder is one subtraction or addition: for ``w <= x < 2 w``, ``x - w`` is exact
    (Sterbenz's lemma), as ``fmod`` is; for ``-w <= x < 0``, Python's modulo itself adds ``w`` to
    ``fmod(x, w) = x`` (and ``-w + w`` is ``+0.0``, as Python gives). Angles measured from a path's
    unwrapped tangent land in these ranges on every lap after the first.
    """
    if 0.0 < x < w:
        return x
    if w <= x < 2.0 * w:
        return x - w
    if -w <= x < 0.0:
        return x + w
    return x % w
