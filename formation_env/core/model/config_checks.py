"""The ranges of :class:`formation_env.core.model.config.FormationConfig` (checked at construction) and of reset options.

The ranges keep the physics finite and the numbers meaningful; each has its reason beside it.
:func:`check_config` runs first in ``FormationConfig.__post_init__``: it raises a ``ValueError``
naming the field and the expected value, and otherwise stores every number as a Python
``float``/``int`` (numpy scalars are accepted) and every sequence as a tuple.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from formation_env.core.model.kinematics import WheelGeometry
from formation_env.core.model.validators import (
    MAX_COORDINATE,
    MAX_PATH_LENGTH,
    integer,
    real,
    real_array,
    real_sequence,
)

__all__ = [
    "ACTION_TYPES",
    "check_config",
    "check_reset_options",
    "MAX_DEGREE",
    "MAX_ROBOTS",
    "MAX_SPEED",
    "MAX_WEIGHT",
    "MAX_WHEEL_ALPHA",
    "MAX_WHEEL_CONDITION",
]

ACTION_TYPES = ("continuous", "discrete")  # the action spaces of FormationConfig.action_type
MAX_ROBOTS = 256  # the graph checks decompose an N x N Laplacian; a step's arrays grow with N * degree
MAX_SPEED = 10.0  # [m/s] path and wheel speeds (the paper's robots: 0.4 m/s on 1.9 m/s wheels)
MAX_WEIGHT = 1e6  # cost weights: with errors bounded by the coordinates the reward stays finite
# [rad] |alpha| of eq. (6): the wheel matrix is singular at +-pi/2 (alpha = pi/2 moved a robot at
# 1.5e16 m/s); at 1.4 its condition number is 7 (alpha > 0) to 740 (alpha < 0, wheel_base 0.2 m)
MAX_WHEEL_ALPHA = 1.4
MAX_WHEEL_CONDITION = 1e3  # body twists at most ~1e3 times the wheel speeds
MAX_DEGREE = 16  # neighbour slots of a padded observation: 9 + P + 5 * 16 entries at most
MAX_PREVIEW = 32  # curvature preview points
MAX_STEPS = 2**62  # steps of an episode: step counters are int64 (2**63 overflows them)
STEPS_PER_PATH = 10  # a virtual vehicle at s_dot_max covers at most 1/10 of the path per step


def check_config(cfg: Any) -> None:
    """Validate and normalise every field of a :class:`FormationConfig` in place (it is frozen)."""

    def put(name: str, value: Any) -> None:
        object.__setattr__(cfg, name, value)

    put("n_robots", integer("n_robots", cfg.n_robots, 1, MAX_ROBOTS))
    put("max_steps", integer("max_steps", cfg.max_steps, 1, MAX_STEPS))
    put("speed", real("speed", cfg.speed, 0.0, MAX_SPEED, open="lo", unit="m/s"))
    put("dt", real("dt", cfg.dt, 1e-6, 10.0, unit="s"))  # 1e-6: finite-difference tests of the model
    if cfg.s_dot_max is not None:  # the formation must be able to advance at the reference speed
        put("s_dot_max", real("s_dot_max", cfg.s_dot_max, cfg.speed, 2.0 * MAX_SPEED, unit="m/s"))
    put("wheel_alpha", real("wheel_alpha", cfg.wheel_alpha, -MAX_WHEEL_ALPHA, MAX_WHEEL_ALPHA, unit="rad"))
    put("wheel_base", real("wheel_base", cfg.wheel_base, 0.01, 10.0, unit="m"))
    put("wheel_speed_limit", real("wheel_speed_limit", cfg.wheel_speed_limit, 0.0, MAX_SPEED, open="lo", unit="m/s"))
    for name in ("formation_weight", "termination_penalty"):
        put(name, real(name, getattr(cfg, name), 0.0, MAX_WEIGHT))
    put("init_position_noise", real("init_position_noise", cfg.init_position_noise, 0.0, 100.0, unit="m"))
    put("init_heading_noise", real("init_heading_noise", cfg.init_heading_noise, 0.0, math.pi, unit="rad"))
    put("init_s_noise", real("init_s_noise", cfg.init_s_noise, 0.0, 100.0, unit="m"))
    put(
        "max_tracking_error",
        real("max_tracking_error", cfg.max_tracking_error, 0.0, MAX_COORDINATE, open="lo", unit="m"),
    )
    put("start_s", real("start_s", cfg.start_s, 0.0, MAX_PATH_LENGTH, unit="m"))
    put("offsets", real_sequence("offsets", cfg.offsets, cfg.n_robots, -MAX_PATH_LENGTH, MAX_PATH_LENGTH, unit="m"))
    put("state_weights", real_sequence("state_weights", cfg.state_weights, 5, 0.0, MAX_WEIGHT))
    put("input_weights", real_sequence("input_weights", cfg.input_weights, 4, 0.0, MAX_WEIGHT))
    put("preview", real_sequence("preview", cfg.preview, None, 0.0, MAX_PATH_LENGTH, unit="m", max_length=MAX_PREVIEW))
    if isinstance(cfg.faults, Mapping):  # faults={"pose_noise": 0.02, ...}
        from formation_env.core.model.injected_faults import FaultConfig

        known = set(FaultConfig.__dataclass_fields__)
        unknown = sorted(set(cfg.faults) - known, key=repr)
        if unknown:
            raise ValueError(f"faults: unknown key(s) {unknown}; expected some of {sorted(known)}")
        put("faults", FaultConfig(**cfg.faults))
    elif cfg.faults is not None and type(cfg.faults).__name__ != "FaultConfig":
        raise ValueError(f"faults: expected a FaultConfig, a dict of its fields or None, got {cfg.faults!r}")
    if not (isinstance(cfg.action_type, str) and cfg.action_type in ACTION_TYPES):
        raise ValueError(f"action_type: expected one of {ACTION_TYPES}, got {cfg.action_type!r}")
    put("action_type", str(cfg.action_type))
    if cfg.scenario is not None and not isinstance(cfg.scenario, str):
        raise ValueError(f"scenario: expected a preset name or None, got {cfg.scenario!r}")

    geometry = WheelGeometry(cfg.wheel_alpha, cfg.wheel_base, cfg.wheel_speed_limit)
    condition = float(np.linalg.cond(geometry.matrix))
    if condition > MAX_WHEEL_CONDITION:
        raise ValueError(
            f"wheel_alpha, wheel_base: the wheel matrix of eq. (6) is near singular (condition number "
            f"{condition:.3g} > {MAX_WHEEL_CONDITION:g}) for wheel_alpha = {cfg.wheel_alpha} rad and wheel_base = "
            f"{cfg.wheel_base} m; expected wheel_alpha away from -pi/2 or a larger wheel_base"
        )

    path = cfg.resolved_path  # validates the path (a name or a Path object)
    graph = cfg.graph  # validates the edges
    if cfg.max_degree is not None:  # padded neighbour slots: at least every robot's neighbours
        put("max_degree", integer("max_degree", cfg.max_degree, 1, MAX_DEGREE))
        if cfg.max_degree < graph.max_degree:
            raise ValueError(
                f"max_degree: expected at least the formation graph's maximum degree {graph.max_degree} (and at most "
                f"{MAX_DEGREE}), got {cfg.max_degree}"
            )
    step = cfg.virtual_speed_limit * cfg.dt
    if step > path.length / STEPS_PER_PATH:
        raise ValueError(
            f"speed, s_dot_max, dt: a virtual vehicle may advance s_dot_max * dt = {step:.3g} m per step, expected at "
            f"most 1/{STEPS_PER_PATH} of the path length {path.length:.3g} m (lower speed or dt, or a longer path)"
        )
    if path.closed:
        if cfg.start_s >= path.length:
            raise ValueError(f"start_s: expected an arc length in [0, {path.length:.6g}) m, got {cfg.start_s}")
    else:  # on an open path the whole formation starts on the path, at least one step from its end
        sc = graph.formation_positions()
        front = cfg.start_s + float(sc.max() - sc.min()) + 2.0 * cfg.init_s_noise
        if front + step > path.length:
            raise ValueError(
                f"start_s: the formation starting at start_s = {cfg.start_s} m reaches {front:.3g} m (its span plus "
                f"2 init_s_noise), expected at most the open path's length {path.length:.3g} m minus one step "
                f"({step:.3g} m)"
            )


RESET_KEYS = ("poses", "s", "twists")


def check_reset_options(cfg: Any, options: Any, geometry: WheelGeometry) -> dict[str, np.ndarray]:
    """Validated copies of ``reset(options=...)``: ``poses`` (N, 3), ``s`` (N,), ``twists`` (N, 3).

    Called before the env touches its random generator, so a rejected call changes nothing.
    Unknown keys warn rather than raise: generic tools (PettingZoo's api test) pass options of
    their own.
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"options: expected a dict or None, got {type(options).__name__}")
    unknown = sorted(set(options) - set(RESET_KEYS), key=repr)
    if unknown:
        warnings.warn(
            f"reset options: ignoring unknown key(s) {unknown}; this env reads 'poses', 's' and 'twists'", stacklevel=3
        )
    n, out = cfg.n_robots, {}
    for key, shape in (("poses", (n, 3)), ("s", (n,)), ("twists", (n, 3))):
        if key in options:
            out[key] = real_array(f"options[{key!r}]", options[key], shape, MAX_COORDINATE)
    if "twists" in out:
        wheels = geometry.wheels_from_twist(out["twists"])
        if np.max(np.abs(wheels)) > cfg.wheel_speed_limit + 1e-9:
            raise ValueError("options['twists']: the twists need wheel speeds beyond wheel_speed_limit")
    return out
