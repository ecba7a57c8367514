"""The layout of every array that crosses a module boundary: observation, metrics, reward terms, state.

Field names and positions are defined here once. The compiled kernels write through the integer
constants (numba freezes module globals at compile time); everyone else reads through
:class:`ObservationLayout` or the ``*_FIELDS`` tuples, never through a bare index.

Observation of robot ``i`` (length ``N_OWN + P + N_SLOT * D``, ``P`` preview points, ``D`` the
config's ``max_degree`` or else the maximum degree of the formation graph)::

    x_e y_e phi_e theta_e eta u_r s_dot progress kappa | kappa_ahead x P | (mask formation_error s_dot rel_x rel_y) x D
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# ---------------------------------------------------------------------- observation: own part
OWN_FIELDS = ("x_e", "y_e", "phi_e", "theta_e", "eta", "u_r", "s_dot", "progress", "kappa")
X_E, Y_E, PHI_E, THETA_E, ETA, U_R, S_DOT, PROGRESS, KAPPA = range(len(OWN_FIELDS))
N_OWN = len(OWN_FIELDS)
ERROR_STATE = slice(X_E, ETA + 1)  # (x_e, y_e, phi_e, theta_e, eta) of eq. (7)-(9)

# ---------------------------------------------------------------------- observation: one neighbour slot
SLOT_FIELDS = ("mask", "formation_error", "s_dot", "rel_x", "rel_y")
SLOT_MASK, SLOT_ERROR, SLOT_S_DOT, SLOT_REL_X, SLOT_REL_Y = range(len(SLOT_FIELDS))
N_SLOT = len(SLOT_FIELDS)

# ---------------------------------------------------------------------- geometric metrics (B, N, N_METRIC)
METRIC_FIELDS = ("formation_error", "cross_track_error", "heading_error", "speed_error", "speed")
FORMATION_ERROR, CROSS_TRACK_ERROR, HEADING_ERROR, SPEED_ERROR, SPEED = range(len(METRIC_FIELDS))
N_METRIC = len(METRIC_FIELDS)

# ---------------------------------------------------------------------- reward terms (B, N, N_TERM), eq. (10)
TERM_FIELDS = ("state", "input", "formation")
TERM_STATE, TERM_INPUT, TERM_FORMATION = range(len(TERM_FIELDS))
N_TERM = len(TERM_FIELDS)

# ---------------------------------------------------------------------- global state (B, N, N_STATE)
STATE_FIELDS = ("x", "y", "theta", "u", "v", "omega", "nu_1", "nu_2", "nu_3", "s", "s_dot")
N_STATE = len(STATE_FIELDS)
POSE, TWIST, WHEELS = slice(0, 3), slice(3, 6), slice(6, 9)


@dataclass(frozen=True)
class ObservationLayout:
    """Names and positions of a robot's observation vector.

    Args:
        n_preview: number of curvature preview points ``P``.
        n_slots: neighbour slots ``D`` (at least 1, padded with zeros where a robot has fewer).
    """

    n_preview: int
    n_slots: int

    @classmethod
    def of(cls, preview: tuple[float, ...], max_degree: int) -> ObservationLayout:
        return cls(len(preview), max(max_degree, 1))

    @property
    def dim(self) -> int:
        return N_OWN + self.n_preview + N_SLOT * self.n_slots

    @property
    def preview(self) -> slice:
        """``kappa_ahead`` entries: curvature at each preview distance."""
        return slice(N_OWN, N_OWN + self.n_preview)

    def slot(self, k: int) -> slice:
        """Entries of neighbour slot ``k`` (``SLOT_FIELDS`` in order)."""
        base = N_OWN + self.n_preview + N_SLOT * k
        return slice(base, base + N_SLOT)

    def slot_field(self, name: str) -> np.ndarray:
        """Index of field ``name`` (one of ``SLOT_FIELDS``) in every slot, shaped ``(D,)``."""
        base = N_OWN + self.n_preview + N_SLOT * np.arange(self.n_slots)
        return base + SLOT_FIELDS.index(name)

    @classmethod
    def of_size(cls, size: int, n_preview: int) -> ObservationLayout | None:
        """The layout of ``n_preview`` preview points whose observation has ``size`` entries, or None."""
        slots, rest = divmod(size - N_OWN - n_preview, N_SLOT)
        return cls(n_preview, slots) if rest == 0 and slots >= 1 else None

    def widen(self, obs: np.ndarray, n_slots: int) -> np.ndarray:
        """``obs`` (``(..., dim)``) with ``n_slots >= self.n_slots`` neighbour slots, the extra ones empty.

        The slots come last, so the extra slots are zeros appended (mask 0): bit for bit the
        observation the env gives when made with ``max_degree=n_slots``.
        """
        if n_slots < self.n_slots:
            raise ValueError(f"n_slots: expected at least this layout's {self.n_slots}, got {n_slots}")
        extra = np.zeros((*obs.shape[:-1], N_SLOT * (n_slots - self.n_slots)), dtype=obs.dtype)
        return np.concatenate([obs, extra], axis=-1)

    def reader_of(self, size: int, who: str) -> Callable[[np.ndarray], np.ndarray] | None:
        """How a reader of observations of ``size`` entries (a learned model) reads this layout's.

        Returns:
            None when ``size`` is this layout's; else the function padding this layout's
            observations with empty neighbour slots up to the reader's (:meth:`widen`).

        Raises:
            ValueError: naming ``who``: no layout with this preview has ``size`` entries, or the
                reader reads fewer neighbour slots than this layout has (then naming ``max_degree``).
        """
        theirs = ObservationLayout.of_size(size, self.n_preview)
        if theirs is None:
            raise ValueError(f"{who}: takes observations of size {size}; the env's robots observe {self.dim} entries")
        if theirs.n_slots < self.n_slots:
            raise ValueError(
                f"{who}: reads {theirs.n_slots} neighbour slots (observations of size {size}), the env gives "
                f"{self.n_slots} (size {self.dim}); make the env with max_degree={theirs.n_slots} if its graph "
                f"allows, or train the model with max_degree={self.n_slots}"
            )
        if theirs.n_slots == self.n_slots:
            return None
        return functools.partial(self.widen, n_slots=theirs.n_slots)

    def labels(self, preview: tuple[float, ...] | None = None) -> list[str]:
        """Name of every entry, in order (``preview`` distances name the look-ahead entries)."""
        ahead = [f"kappa_ahead_{d:g}m" for d in preview] if preview is not None else None
        if ahead is None or len(ahead) != self.n_preview:
            ahead = [f"kappa_ahead_{k}" for k in range(self.n_preview)]
        out = list(OWN_FIELDS) + ahead
        for k in range(self.n_slots):
            out += [f"neighbour_{k}.{f}" for f in SLOT_FIELDS]
        return out

    def field_of(self, index: int) -> str:
        """The field name behind entry ``index`` (``"kappa_ahead"`` for a preview entry)."""
        if index < N_OWN:
            return OWN_FIELDS[index]
        if index < N_OWN + self.n_preview:
            return "kappa_ahead"
        return SLOT_FIELDS[(index - N_OWN - self.n_preview) % N_SLOT]
