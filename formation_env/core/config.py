"""The episode definition: one frozen dataclass whose fields are the env's keyword arguments."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from formation_env.core.formation import FormationGraph, check_offsets
from formation_env.core.paths import Path, make_path

__all__ = ["FormationConfig"]

PAPER_Q = (0.05, 0.05, 1e-4, 1e-4, 0.05)  # Sec. IV: state weights of eq. (10)
PAPER_R = (1e-5, 1e-5, 1e-5, 5e-6)  # Sec. IV: input weights of eq. (10)


@dataclass(frozen=True)
class FormationConfig:
    """Everything that defines an episode. Field names are the env's keyword arguments."""

    n_robots: int = 3  # number of robots N
    path: str | Path = "ellipse"  # a name in formation_env.paths.PATHS or a Path object
    offsets: tuple[float, ...] = (-0.4, 0.4, -0.4)  # [m] lateral offsets q_i, left positive
    edges: tuple[tuple[int, int, float], ...] = ((0, 1, -0.4), (1, 2, -0.4))  # (i, j, p_ij [m])
    speed: float = 0.4  # [m/s] u_o, desired forward speed along the reference path
    dt: float = 0.12  # [s] control period delta
    max_steps: int = 250  # steps before truncation (30 s at the default dt)
    s_dot_max: float | None = None  # [m/s] top virtual-vehicle speed; None means 2 * speed
    wheel_alpha: float = math.pi / 6  # [rad] alpha of eq. (6)
    wheel_base: float = 0.2  # [m] L_w of eq. (6)
    wheel_speed_limit: float = 1.9  # [m/s] nu_max = -nu_min
    state_weights: tuple[float, ...] = PAPER_Q  # diag Q of eq. (10)
    input_weights: tuple[float, ...] = PAPER_R  # diag R of eq. (10)
    formation_weight: float = 0.05  # W of eq. (10)
    preview: tuple[float, ...] = (0.3, 0.6, 0.9)  # [m] look-ahead distances of the curvature preview
    init_position_noise: float = 0.25  # [m] half-width of the uniform initial position error
    init_heading_noise: float = 0.4  # [rad] half-width of the uniform initial heading error
    init_s_noise: float = 0.2  # [m] half-width of the uniform initial virtual-vehicle spread
    start_s: float = 0.0  # [m] arc length at which the formation's leader starts
    max_tracking_error: float = 1.5  # [m] terminate when a robot is farther than this from its reference
    termination_penalty: float = 1.0  # subtracted from every robot's reward on the terminating step
    scenario: str | None = field(default=None, compare=False)  # name of the preset it came from

    def __post_init__(self) -> None:
        def positive(name: str, value: Any) -> None:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")

        for name in ("speed", "dt", "wheel_base", "wheel_speed_limit", "max_tracking_error"):
            positive(name, getattr(self, name))
        if self.s_dot_max is not None:
            positive("s_dot_max", self.s_dot_max)
        for name in ("formation_weight", "init_position_noise", "init_heading_noise", "init_s_noise",
                     "termination_penalty"):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a non-negative finite number, got {value!r}")
        if not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ValueError(f"max_steps: expected a positive integer, got {self.max_steps!r}")
        if not isinstance(self.n_robots, int) or self.n_robots < 1:
            raise ValueError(f"n_robots: expected a positive integer, got {self.n_robots!r}")
        object.__setattr__(self, "offsets", _floats("offsets", self.offsets, self.n_robots))
        object.__setattr__(self, "state_weights", _floats("state_weights", self.state_weights, 5, nonneg=True))
        object.__setattr__(self, "input_weights", _floats("input_weights", self.input_weights, 4, nonneg=True))
        object.__setattr__(self, "preview", _floats("preview", self.preview, None))
        object.__setattr__(self, "edges", self.graph.edges)  # validates the graph, normalises types
        check_offsets(self.resolved_path, self.offsets)

    @property
    def resolved_path(self) -> Path:
        """The :class:`Path` object (built once per config)."""
        cached = self.__dict__.get("_path")
        if cached is None:
            cached = make_path(self.path)
            object.__setattr__(self, "_path", cached)
        return cached

    @property
    def graph(self) -> FormationGraph:
        cached = self.__dict__.get("_graph")
        if cached is None:
            cached = FormationGraph(self.n_robots, tuple(self.edges))
            object.__setattr__(self, "_graph", cached)
        return cached

    @property
    def virtual_speed_limit(self) -> float:
        """``s_dot_max`` [m/s] after applying its default."""
        return 2.0 * self.speed if self.s_dot_max is None else float(self.s_dot_max)


def _floats(name: str, values: Any, length: int | None, nonneg: bool = False) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a sequence of numbers, got {values!r}") from exc
    if length is not None and len(out) != length:
        raise ValueError(f"{name}: expected {length} values, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: values must be finite, got {out}")
    if nonneg and any(v < 0 for v in out):
        raise ValueError(f"{name}: values must be non-negative, got {out}")
    return out
