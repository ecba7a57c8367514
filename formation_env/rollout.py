"""Run a policy through an episode and summarise it (shared by the CLI, tests and benchmarks)."""

from __future__ import annotations

import operator
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from formation_env.core.model.layout import METRIC_FIELDS
from formation_env.parallel import FormationParallelEnv

METRICS = METRIC_FIELDS  # the scalar metrics in every robot's info
SETTLE_TIME = 10.0  # [s] episode summaries report errors after this time (the transient is left out)
SUCCESS_ERROR = 0.1  # [m] a successful episode keeps formation and cross-track errors below this after SETTLE_TIME


def succeeded(summary: dict[str, Any]) -> bool:
    """An episode (its :meth:`Episode.summary`) that outlasted the settling time, never terminated and kept
    both errors below ``SUCCESS_ERROR`` after it."""
    return (
        summary["settled"]
        and not summary["terminated"]
        and summary["formation_error_max"] < SUCCESS_ERROR
        and summary["cross_track_error_max"] < SUCCESS_ERROR
    )


@dataclass
class Episode:
    """Per-step records of one episode, arrays shaped ``(T + 1, N, ...)`` (T steps plus the reset)."""

    dt: float
    pose: np.ndarray  # (T+1, N, 3)
    s: np.ndarray  # (T+1, N) virtual vehicles
    metrics: dict[str, np.ndarray]  # name -> (T+1, N)
    reward: np.ndarray  # (T, N)
    wheel_speeds: np.ndarray  # (T+1, N, 3)
    observations: np.ndarray  # (T+1, N, obs_dim): what the robots saw (error states, u_r, ...)
    terminated: bool
    wheel_speed_limit: float  # [m/s] for the saturation figure
    act_seconds: list[float] = field(default_factory=list)  # time spent in policy.act per step

    @property
    def time(self) -> np.ndarray:
        return np.arange(len(self.pose)) * self.dt

    def formation_time(self, tol: float = 0.05) -> float | None:
        """First time after which every robot's formation and cross-track errors stay below ``tol``."""
        ok = (self.metrics["formation_error"] < tol) & (self.metrics["cross_track_error"] < tol)
        bad = np.flatnonzero(~ok.all(axis=1))
        if len(bad) == 0:
            return 0.0
        if bad[-1] == len(ok) - 1:
            return None
        return round(float((bad[-1] + 1) * self.dt), 6)

    def summary(self, settle: float = SETTLE_TIME) -> dict[str, Any]:
        """Episode return, RMS and max errors after ``settle`` seconds, saturation, timing."""
        k = min(int(round(settle / self.dt)), len(self.pose) - 1)
        out: dict[str, Any] = {
            "steps": int(len(self.reward)),
            "terminated": bool(self.terminated),
            "return": float(self.reward.sum(axis=0).mean()),
            "formation_time_s": self.formation_time(),
            "settled": bool(int(round(settle / self.dt)) < len(self.reward)),  # steps after the settling time
        }
        for name in ("formation_error", "cross_track_error", "heading_error", "speed_error"):
            tail = self.metrics[name][k:]
            out[f"{name}_rms"] = float(np.sqrt(np.mean(tail**2)))
            out[f"{name}_max"] = float(tail.max())
        out["wheel_saturation"] = float(np.mean(np.abs(self.wheel_speeds[1:]) > 0.999 * self.wheel_speed_limit))
        out["mean_speed_per_robot"] = self.metrics["speed"][k:].mean(axis=0).round(4).tolist()
        if self.act_seconds:
            out["act_ms_median"] = 1e3 * float(np.median(self.act_seconds))
        return out


def run_episode(
    env: FormationParallelEnv, policy: Any, seed: int | None = None, options: dict | None = None, progress: Any = None
) -> Episode:
    """Roll ``policy`` (``reset``/``act``) through one episode of ``env``."""
    obs, infos = env.reset(seed=seed, options=options)
    policy.reset(seed=seed)
    agents = list(env.possible_agents)
    sim = env.sim
    metric_values = operator.itemgetter(*METRICS)  # one call per robot and step
    observations: list = []
    metrics: list = []  # per step, per robot: the METRICS of its info
    # poses, wheel speeds and virtual vehicles from the sim's arrays (what the infos copy per robot)
    poses: list = []
    wheels: list = []
    s: list = []
    rewards: list = []
    act_seconds: list[float] = []

    def record(obs: dict, infos: dict) -> None:
        observations.append([obs[a] for a in agents])
        metrics.append([metric_values(infos[a]) for a in agents])
        poses.append(sim.pose[0].copy())
        wheels.append(sim.wheels[0].copy())
        s.append(sim.s[0].copy())

    record(obs, infos)
    terminated = False
    clock = time.perf_counter
    while env.agents:
        start = clock()
        actions = policy.act(obs)
        act_seconds.append(clock() - start)
        obs, rew, term, _trunc, infos = env.step(actions)
        rewards.append([rew[a] for a in agents])
        terminated = terminated or any(term.values())
        record(obs, infos)
        if progress is not None:
            progress.update(1)
    table = np.asarray(metrics, dtype=np.float64)  # (T+1, N, len(METRICS))
    ep = Episode(
        dt=env.config.dt,
        pose=np.asarray(poses),
        s=np.asarray(s),
        metrics={name: table[..., k].copy() for k, name in enumerate(METRICS)},
        reward=np.asarray(rewards).reshape(-1, len(agents)),
        wheel_speeds=np.asarray(wheels),
        observations=np.asarray(observations, dtype=np.float64),
        terminated=terminated,
        wheel_speed_limit=env.config.wheel_speed_limit,
        act_seconds=act_seconds,
    )
    return ep
