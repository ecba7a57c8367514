"""The episode definition: one frozen dataclass whose fields are the env's keyword arguments."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from formation_env.core.model.config_checks import check_config
from formation_env.core.model.formation import FormationGraph, check_offsets
from formation_env.core.model.injected_faults import FaultConfig
from formation_env.core.model.reference_paths import Path, make_path

__all__ = ["FormationConfig"]

PAPER_Q = (0.05, 0.05, 1e-4, 1e-4, 0.05)  # Sec. IV: state weights of eq. (10)
PAPER_R = (1e-5, 1e-5, 1e-5, 5e-6)  # Sec. IV: input weights of eq. (10)


@dataclass(frozen=True)
class FormationConfig:
    """Everything that defines an episode. Field names are the env's keyword arguments.

    Every field is checked at construction (``formation_env/core/model/config_checks.py``): a wrong type, NaN,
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
    max_steps: int = 250  # steps before truncation (30 s at the default dt), in [1, 2**62]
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
    # neighbour slots D of the observation, in [the graph's max degree, 16], padded with zero slots (mask 0), so that
    # teams of different sizes share one layout; None: the graph's maximum degree
    max_degree: int | None = None
    faults: FaultConfig | None = None  # sensing, actuation and timing faults (core.model.injected_faults); None: none
    # "continuous": Box(-1, 1, (4,)) per robot; "discrete": Discrete(153), a grid of body-frame motions, turns and
    # virtual-vehicle speeds (formation_env.core.model.discrete_actions), looked up into the continuous actions
    action_type: str = "continuous"
    scenario: str | None = field(default=None, compare=False)  # name of the preset it came from

    def __post_init__(self) -> None:
        check_config(self)  # types and ranges first (formation_env/core/model/config_checks.py), numbers normalised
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
            cached = FormationGraph(self.n_robots, self.edges)  # FormationGraph checks and normalises the edges
            object.__setattr__(self, "_graph", cached)
        return cached

    @property
    def observation_degree(self) -> int:
        """Neighbour slots ``D`` of the observation: ``max_degree``, or the graph's maximum degree (at least 1)."""
        return max(self.graph.max_degree if self.max_degree is None else self.max_degree, 1)

    @property
    def start_error(self) -> float:
        """[m] the farthest a reset puts a robot from its reference point (the initial noise may exceed
        ``max_tracking_error``, whose first step then ends the episode): ``max(max_tracking_error,
        sqrt(2) init_position_noise)``."""
        return max(self.max_tracking_error, math.sqrt(2.0) * self.init_position_noise)

    @property
    def virtual_speed_limit(self) -> float:
        """``s_dot_max`` [m/s] after applying its default."""
        return 2.0 * self.speed if self.s_dot_max is None else float(self.s_dot_max)
