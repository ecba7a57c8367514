"""Batched simulator of the formation task: pure numpy, arrays shaped ``(batch, n_robots, ...)``.

This is the whole environment minus the PettingZoo/Gymnasium plumbing: kinematics (eq. (5)-(6)),
virtual vehicles, error states (eq. (7)-(9)), stage cost (eq. (10)), geometric metrics and the
observation vector. The adapters in :mod:`formation_env.env` and :mod:`formation_env.gym_env`
only translate dicts and spaces.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_env.config import FormationConfig
from formation_env.core import step as kernels
from formation_env.core.formation import reference_pose
from formation_env.core.kinematics import WheelGeometry, wrap_angle
from formation_env.core.step import N_OWN, N_SLOT

FloatArray = NDArray[np.float64]

OWN_FIELDS = ("x_e", "y_e", "phi_e", "theta_e", "eta", "u_r", "s_dot", "progress", "kappa")
NEIGHBOUR_FIELDS = ("mask", "formation_error", "s_dot", "rel_x", "rel_y")
assert len(OWN_FIELDS) == N_OWN and len(NEIGHBOUR_FIELDS) == N_SLOT  # the kernel's layout
METRIC_FIELDS = ("formation_error", "cross_track_error", "heading_error", "speed_error", "speed")


def observation_labels(config: FormationConfig) -> list[str]:
    """Name of every component of a robot's observation vector, in order."""
    labels = list(OWN_FIELDS) + [f"kappa_ahead_{d:g}m" for d in config.preview]
    for k in range(max(config.graph.max_degree, 1)):
        labels += [f"neighbour_{k}.{f}" for f in NEIGHBOUR_FIELDS]
    return labels


@dataclass
class StepOutput:
    """What one step (or reset) of :class:`FormationSim` produces, batch-first."""

    obs: FloatArray  # (B, N, obs_dim)
    reward_terms: FloatArray  # (B, N, 3): state, input, formation parts of L_i * dt (>= 0)
    reward: FloatArray  # (B, N): -L_i * dt
    metrics: FloatArray  # (B, N, 5): METRIC_FIELDS
    terminated: NDArray[np.bool_]  # (B,): a robot strayed beyond max_tracking_error

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
        return self.obs, self.reward_terms, self.reward, self.metrics, self.terminated


class FormationSim:
    """The formation task over a batch of independent copies.

    Args:
        config: the episode definition.
        batch: number of independent copies simulated together.
    """

    def __init__(self, config: FormationConfig, batch: int = 1):
        self.config = config
        self.batch = batch
        self.path = config.resolved_path
        self.graph = config.graph
        self.geometry = WheelGeometry(config.wheel_alpha, config.wheel_base, config.wheel_speed_limit)
        n = config.n_robots
        self.n = n
        self.q = np.asarray(config.offsets)  # (N,)
        self.Q = np.asarray(config.state_weights)
        self.R = np.asarray(config.input_weights)
        self.nbr_idx, self.nbr_mask, self.nbr_p = self.graph.neighbour_table()  # (N, D)
        self.preview = np.asarray(config.preview)
        self._formation_positions = self.graph.formation_positions()  # s^c, leader at 0
        self._twist_per_action = self.geometry.inverse * config.wheel_speed_limit  # action -> twist
        self._s_dot_scale = 0.5 * config.virtual_speed_limit
        self.obs_dim = len(observation_labels(config))
        self.pose = np.zeros((batch, n, 3))
        self.twist = np.zeros((batch, n, 3))
        self.wheels = np.zeros((batch, n, 3))
        self.s = np.zeros((batch, n))
        self.s_dot = np.zeros((batch, n))
        self._phi = np.zeros((batch, n))
        self._eta = np.zeros((batch, n))
        self.s_proj = np.zeros((batch, n))  # robots projected onto the path (for the metrics)

    # ------------------------------------------------------------------ reset
    def initial_state(self, rng: np.random.Generator) -> dict[str, FloatArray]:
        """Seeded initial poses and virtual vehicles for one copy: near the formation at the start."""
        cfg, path = self.config, self.path
        sc = self._formation_positions
        lead = cfg.start_s if path.closed else cfg.start_s - sc.min() + cfg.init_s_noise
        s = path.wrap(lead + sc + rng.uniform(-cfg.init_s_noise, cfg.init_s_noise, self.n))
        ref = reference_pose(path.evaluate(s), self.q)
        half_width = np.array([cfg.init_position_noise, cfg.init_position_noise, cfg.init_heading_noise])
        poses = ref + rng.uniform(-1.0, 1.0, (self.n, 3)) * half_width
        poses[:, 2] = wrap_angle(poses[:, 2])
        return {"poses": poses, "s": s}

    def reset(self, states: list[dict[str, Any]], out: StepOutput | None = None) -> StepOutput:
        """Reset every copy from ``states[b]`` (keys ``poses`` (N, 3), ``s`` (N,), optional ``twists``).

        ``out``: arrays to write into (from :meth:`new_output`) instead of fresh ones.
        """
        for b, st in enumerate(states):
            self.pose[b] = st["poses"]
            self.s[b] = self.path.wrap(st["s"])
            self.twist[b] = st.get("twists", 0.0)
        self.wheels[:] = self.geometry.wheels_from_twist(self.twist)
        self.s_dot[:] = 0.0
        out = self.new_output() if out is None else out
        # the kernels read each robot's previous phi and eta before overwriting them: in place is safe
        kernels.observe(*self._observe_args(True), *out.arrays(), self._phi, self._eta, self.s_proj)
        return out

    # ------------------------------------------------------------------ step
    def step(self, actions: FloatArray, out: StepOutput | None = None) -> StepOutput:
        """Advance every copy by ``dt``.

        Args:
            actions: ``(B, N, 4)`` in ``[-1, 1]`` (clipped here): wheel speeds as fractions of
                the limit, then the virtual vehicle speed mapped onto ``[0, s_dot_max]``.
            out: arrays to write into (from :meth:`new_output`) instead of fresh ones.
        """
        cfg = self.config
        actions = np.ascontiguousarray(actions, dtype=np.float64)
        out = self.new_output() if out is None else out
        kernels.step(
            actions, self._twist_per_action, cfg.wheel_speed_limit, self._s_dot_scale, self.wheels,
            *self._observe_args(), *out.arrays(), self._phi, self._eta, self.s_proj,
        )  # fmt: skip
        return out

    # ------------------------------------------------------------------ observation
    def _observe_args(self, first: bool | None = None) -> tuple:
        """State and constants in the order of :func:`formation_env.core.step.observe`."""
        cfg = self.config
        state = (self.pose, self.twist, self.s, self.s_dot, self._phi, self._eta)
        return (
            *state, *(() if first is None else (first,)), *self.path.kernel_args, *self.path.search_args,
            self.q, self.Q, self.R, cfg.formation_weight, cfg.speed, cfg.dt, self.preview,
            self.nbr_idx, self.nbr_mask, self.nbr_p, cfg.max_tracking_error,
        )  # fmt: skip

    def new_output(self) -> StepOutput:
        """Fresh arrays for one step's outputs."""
        b, n = self.batch, self.n
        return StepOutput(
            np.empty((b, n, self.obs_dim)),
            np.empty((b, n, 3)),
            np.empty((b, n)),
            np.empty((b, n, len(METRIC_FIELDS))),
            np.empty(b, dtype=np.bool_),
        )

    def state(self) -> FloatArray:
        """Global state ``(B, N, 11)``: pose (3), body twist (3), wheel speeds (3), s, s_dot."""
        return np.concatenate([self.pose, self.twist, self.wheels, self.s[..., None], self.s_dot[..., None]], axis=-1)
