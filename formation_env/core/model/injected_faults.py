"""Sensing, actuation and timing faults, applied by the env to every policy alike (off by default).

The paper's robots localise with a camera, talk over a wireless link and take most of their
0.12 s period to compute an update; its future work lists noise, delay and asynchrony. Each
fault here is named, seeded from the episode's seed, and off unless set:

- ``pose_noise`` [m] and ``heading_noise`` [rad]: Gaussian noise on the robot's own pose (every noise
  here is truncated at ``NOISE_TRUNCATION`` = 4 standard deviations, a 6e-5 tail, so that the
  observation space can bound it). Position
  noise that is isotropic in the world frame is isotropic in any frame, so it is added to
  ``(x_e, y_e)`` directly; heading noise shifts ``phi_e`` and ``theta_e`` alike.
- ``neighbour_noise`` [m]: Gaussian noise on the neighbour part (formation error and relative
  position of each used slot), as from a neighbour's noisy self-localisation.
- ``neighbour_delay`` [steps]: the neighbour part is this many periods old (the first steps of an
  episode see the reset's values).
- ``wheel_noise`` [m/s]: Gaussian noise on the wheel speeds applied, then clipped to the limit.
- ``latency`` [periods]: the action computed from the observation at ``t_k`` takes effect at
  ``t_k + latency dt``. A fraction of a period splits the period: the previous action runs for
  ``latency dt``, then the new one.
- ``latency_jitter`` [periods]: asynchronous updates. The computation's time varies: each period
  the new action takes effect a further ``U(0, latency_jitter)`` periods late (drawn per period),
  as on robots whose update takes a varying part of the period. Before the first action arrives the robots are commanded to
  rest (wheels and virtual vehicles stopped).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from formation_env.core.model.kinematics import wrap_angle
from formation_env.core.model.layout import PHI_E, SLOT_FIELDS, THETA_E, X_E, Y_E, ObservationLayout
from formation_env.core.model.validators import integer, real

__all__ = ["NOISE_TRUNCATION", "FaultConfig", "FaultModel", "REST_ACTION"]

REST_ACTION = np.array([0.0, 0.0, 0.0, -1.0])  # wheels stopped, virtual vehicle stopped (s_dot = 0)
MAX_DELAY = 1000  # [steps]
NOISE_TRUNCATION = 4.0  # [standard deviations] the widest noise drawn; the observation bounds add this much


@dataclass(frozen=True)
class FaultConfig:
    """Faults of the env's sensing, actuation and timing (all off by default); see the module docstring."""

    pose_noise: float = 0.0  # [m] std of the noise on x_e, y_e, in [0, 10]
    heading_noise: float = 0.0  # [rad] std of the noise on phi_e, theta_e, in [0, pi]
    neighbour_noise: float = (
        0.0  # [m] std of the noise on each slot's formation error and relative position, in [0, 10]
    )
    neighbour_delay: int = 0  # [steps] age of the neighbour part of the observation, 0 to 1000
    wheel_noise: float = 0.0  # [m/s] std of the noise on the applied wheel speeds, in [0, 10]
    latency: float = 0.0  # [periods] from the observation to the action taking effect, in [0, 1000]
    latency_jitter: float = (
        0.0  # [periods] a further U(0, this) of latency drawn each period; with latency's fraction < 1
    )

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "pose_noise", real("faults.pose_noise", self.pose_noise, 0.0, 10.0, unit="m"))
        put(self, "heading_noise", real("faults.heading_noise", self.heading_noise, 0.0, math.pi, unit="rad"))
        put(self, "neighbour_noise", real("faults.neighbour_noise", self.neighbour_noise, 0.0, 10.0, unit="m"))
        put(self, "neighbour_delay", integer("faults.neighbour_delay", self.neighbour_delay, 0, MAX_DELAY))
        put(self, "wheel_noise", real("faults.wheel_noise", self.wheel_noise, 0.0, 10.0, unit="m/s"))
        put(self, "latency", real("faults.latency", self.latency, 0.0, float(MAX_DELAY)))
        put(self, "latency_jitter", real("faults.latency_jitter", self.latency_jitter, 0.0, 1.0, open="hi"))
        if self.latency % 1.0 + self.latency_jitter >= 1.0:
            raise ValueError(
                f"faults.latency_jitter: expected the fraction of latency ({self.latency % 1.0:g}) plus the jitter "
                f"below one period, got {self.latency_jitter}"
            )

    @property
    def active(self) -> bool:
        return any(
            (
                self.pose_noise,
                self.heading_noise,
                self.neighbour_noise,
                self.neighbour_delay,
                self.wheel_noise,
                self.latency,
                self.latency_jitter,
            )
        )


class FaultModel:
    """The faults of one batch of ``batch`` copies with ``n`` robots, over the batch-first arrays of the sim.

    Args:
        config: which faults, how strong.
        layout: the observation layout (which entries are the own pose and the neighbour part).
        batch, n: copies and robots.
        wheel_limit: [m/s] to express wheel noise as a fraction of the action range.
    """

    def __init__(self, config: FaultConfig, layout: ObservationLayout, batch: int, n: int, wheel_limit: float):
        self.config, self.layout, self.batch, self.n = config, layout, batch, n
        self._wheel_scale = config.wheel_noise / wheel_limit
        slots = [layout.slot(k) for k in range(layout.n_slots)]
        self._neighbour = np.concatenate([np.arange(s.start, s.stop) for s in slots])  # every slot entry
        noisy = [SLOT_FIELDS.index(f) for f in ("formation_error", "rel_x", "rel_y")]
        self._neighbour_noisy = np.array([s.start + f for s in slots for f in noisy])
        self._mask = layout.slot_field("mask")
        self._whole, self._fraction = divmod(config.latency, 1.0)
        self.rng = np.random.default_rng(0)
        self._past_neighbour: deque[np.ndarray] = deque()
        self._actions: deque[np.ndarray] = deque()
        self._applied = np.broadcast_to(REST_ACTION, (batch, n, 4)).copy()

    def reset(self, rng: np.random.Generator, obs: np.ndarray) -> None:
        """Start an episode: a generator of the faults' own, and the reset's observation ``(B, N, D)``."""
        self.rng = rng
        self._past_neighbour = deque([obs[..., self._neighbour].copy()] * self.config.neighbour_delay)
        self._actions = deque()
        self._applied = np.broadcast_to(REST_ACTION, (self.batch, self.n, 4)).copy()

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """The observation the robots see, from the true one ``(B, N, D)`` (a new array)."""
        cfg, seen = self.config, obs.copy()
        if cfg.neighbour_delay:
            self._past_neighbour.append(obs[..., self._neighbour].copy())
            seen[..., self._neighbour] = self._past_neighbour.popleft()
        if cfg.pose_noise:
            seen[..., [X_E, Y_E]] += self._noise(cfg.pose_noise, obs.shape[:-1] + (2,))
        if cfg.heading_noise:
            seen[..., [PHI_E, THETA_E]] += self._noise(cfg.heading_noise, obs.shape[:-1])[..., None]
            seen[..., [PHI_E, THETA_E]] = wrap_angle(seen[..., [PHI_E, THETA_E]])
        if cfg.neighbour_noise:
            used = np.repeat(seen[..., self._mask], 3, axis=-1)  # noise only on the slots in use
            noise = self._noise(cfg.neighbour_noise, obs.shape[:-1] + (len(self._neighbour_noisy),))
            seen[..., self._neighbour_noisy] += noise * used
        return seen

    def _noise(self, std: float, shape: tuple[int, ...]) -> np.ndarray:
        """Gaussian noise of ``std``, truncated at ``NOISE_TRUNCATION`` standard deviations (clipped: same draws)."""
        bound = NOISE_TRUNCATION * std
        return np.clip(self.rng.normal(0.0, std, shape), -bound, bound)

    def actuate(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """What the robots apply over the coming period: ``(first, second, fraction)``.

        ``first`` runs for ``fraction dt``, then ``second`` for the rest of the period (``fraction``
        is 0 without a fractional latency). Actions are ``(B, N, 4)``.
        """
        cfg = self.config
        new = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        if cfg.wheel_noise:
            new = new.copy()
            new[..., :3] = np.clip(new[..., :3] + self._noise(self._wheel_scale, new.shape[:-1] + (3,)), -1.0, 1.0)
        if not cfg.latency and not cfg.latency_jitter:
            return new, new, 0.0
        self._actions.append(new)
        arrived = self._actions.popleft() if len(self._actions) > self._whole else None
        previous = self._applied
        if arrived is not None:
            self._applied = arrived
        jitter = self.rng.uniform(0.0, cfg.latency_jitter) if cfg.latency_jitter else 0.0
        return previous, self._applied, self._fraction + jitter
