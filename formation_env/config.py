"""Environment configuration: one frozen dataclass, and named scenarios as plain data."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from formation_env.config_checks import MAX_ROBOTS, check_config
from formation_env.core.checks import integer
from formation_env.core.formation import FormationGraph, check_offsets
from formation_env.core.paths import Path, make_path

__all__ = ["FormationConfig", "SCENARIOS", "make_config", "default_formation"]

PAPER_Q = (0.05, 0.05, 1e-4, 1e-4, 0.05)  # Sec. IV: state weights of eq. (10)
PAPER_R = (1e-5, 1e-5, 1e-5, 5e-6)  # Sec. IV: input weights of eq. (10)


@dataclass(frozen=True)
class FormationConfig:
    """Everything that defines an episode. Field names are the env's keyword arguments.

    Every field is checked at construction (``formation_env/config_checks.py``): a wrong type, NaN,
    infinity or a value outside the range in its comment raises a ``ValueError`` naming the field.
    Numbers may be numpy scalars (stored as Python numbers); ``bool`` is not a number, and a string
    or a dict is not a sequence. Beyond the per-field ranges: ``s_dot_max * dt`` is at most a tenth
    of the path length, and on an open path the whole formation starts at least one step before
    the end.
    """

    n_robots: int = 3  # number of robots N, in [1, 256]
    path: str | Path = "ellipse"  # a name in formation_env.paths.PATHS or a Path object
    offsets: tuple[float, ...] = (-0.4, 0.4, -0.4)  # [m] lateral offsets q_i, left positive; N values, |q_i| <= 1000
    edges: tuple[tuple[int, int, float], ...] = ((0, 1, -0.4), (1, 2, -0.4))  # (i, j, p_ij [m]), |p_ij| <= 1000
    speed: float = 0.4  # [m/s] u_o, desired forward speed along the reference path, in (0, 10]
    dt: float = 0.12  # [s] control period delta, in [1e-6, 10]
    max_steps: int = 250  # steps before truncation (30 s at the default dt), >= 1
    s_dot_max: float | None = None  # [m/s] top virtual-vehicle speed, in [speed, 20]; None means 2 * speed
    wheel_alpha: float = math.pi / 6  # [rad] alpha of eq. (6), in [-1.4, 1.4] (singular at +-pi/2)
    wheel_base: float = 0.2  # [m] L_w of eq. (6), in [0.01, 10]
    wheel_speed_limit: float = 1.9  # [m/s] nu_max = -nu_min, in (0, 10]
    state_weights: tuple[float, ...] = PAPER_Q  # diag Q of eq. (10), 5 values in [0, 1e6]
    input_weights: tuple[float, ...] = PAPER_R  # diag R of eq. (10), 4 values in [0, 1e6]
    formation_weight: float = 0.05  # W of eq. (10), in [0, 1e6]
    preview: tuple[float, ...] = (0.3, 0.6, 0.9)  # [m] curvature look-ahead, <= 32 in [0, 1000]
    init_position_noise: float = 0.25  # [m] half-width of the uniform initial position error, in [0, 100]
    init_heading_noise: float = 0.4  # [rad] half-width of the uniform initial heading error, in [0, pi]
    init_s_noise: float = 0.2  # [m] half-width of the uniform initial virtual-vehicle spread, in [0, 100]
    start_s: float = 0.0  # [m] arc length at which the formation's leader starts, in [0, path length)
    max_tracking_error: float = 1.5  # [m] terminate when a robot is farther than this from its reference; (0, 1e6]
    termination_penalty: float = 1.0  # subtracted from every robot's reward on the terminating step; [0, 1e6]
    scenario: str | None = field(default=None, compare=False)  # name of the preset it came from

    def __post_init__(self) -> None:
        check_config(self)  # types and ranges first (formation_env/config_checks.py), numbers normalised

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


def default_formation(n: int, spacing: float = 0.4, offset: float = 0.4) -> dict[str, Any]:
    """The paper's flexible triangle generalised to ``n`` robots: a zig-zag chain.

    Robot ``i`` sits ``i * spacing`` behind robot 0, alternately ``offset`` to the right and to
    the left of the path, and each robot is linked to the next.
    """
    return {
        "offsets": tuple(-offset if i % 2 == 0 else offset for i in range(n)),
        "edges": tuple((i, i + 1, -spacing) for i in range(n - 1)),
    }


# Named presets: keyword arguments over the defaults above. "paper-triangle" is the paper's Sec. IV.
SCENARIOS: dict[str, dict[str, Any]] = {
    "paper-triangle": {},
    "line-triangle": {"path": "line"},
    "circle-square": {
        "n_robots": 4,
        "path": "circle",
        "offsets": (-0.3, 0.3, 0.3, -0.3),
        "edges": ((0, 1, 0.0), (1, 2, -0.5), (2, 3, 0.0), (3, 0, 0.5)),
    },
    "figure8-column": {
        "n_robots": 4,
        "path": "figure8",
        "offsets": (0.0,) * 4,
        "max_steps": 400,
        "edges": ((0, 1, -0.5), (1, 2, -0.5), (2, 3, -0.5)),
    },
    "ellipse-chain-6": {"n_robots": 6, **default_formation(6)},
}


def make_config(scenario: str | None = None, **kwargs: Any) -> FormationConfig:
    """Build a config from a named preset overridden by keyword arguments.

    If ``n_robots`` is given without ``offsets`` and ``edges`` and differs from the preset's,
    the zig-zag chain of :func:`default_formation` is used for the new size.

    Raises:
        ValueError: for an unknown scenario or keyword, naming it.
    """
    name = "paper-triangle" if scenario is None else scenario
    if name not in SCENARIOS:
        raise ValueError(f"scenario: expected one of {sorted(SCENARIOS)}, got {scenario!r}")
    known = {f.name for f in dataclasses.fields(FormationConfig)} - {"scenario"}
    unknown = sorted(set(kwargs) - known)
    if unknown:
        raise ValueError(f"unknown keyword argument(s) {unknown}; expected some of {sorted(known)}")
    merged: dict[str, Any] = {**SCENARIOS[name]}
    n_preset = merged.get("n_robots", FormationConfig.n_robots)
    n = kwargs.get("n_robots", n_preset)
    if "n_robots" in kwargs:  # before a chain of n robots is generated (np.int64 is fine, 10**9 is not)
        n = integer("n_robots", n, 1, MAX_ROBOTS)
    if n != n_preset:
        generated = default_formation(n) if isinstance(n, int) and n >= 1 else {}
        for key in ("offsets", "edges"):
            if key not in kwargs:
                merged[key] = generated.get(key, merged.get(key))
    merged.update(kwargs)
    return FormationConfig(**merged, scenario=name)
