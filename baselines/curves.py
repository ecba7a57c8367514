"""Learning curves: a training run's policy on the validation suite, every so many environment steps.

:class:`ValidationCurve` is an SB3 callback. Every ``every`` slot steps (SB3's timesteps: one
robot's step) it runs the current policy, deterministic and with the observation statistics of
that moment, on the validation scenarios (one episode each, seeded as ``formation-env bench
--suite validation`` seeds it) and records one row per scenario: the steps so far, the training's
wall and CPU seconds so far (the evaluations left out), and the episode's return, success and
formation RMS. ``formation-env curves`` turns the rows of several runs into the curves, with the
NMPC's cost on the same scenarios as the reference.
"""

from __future__ import annotations

import csv
import io
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from baselines.policies import LearnedPolicy, ObsNormalization
from formation_env.rollout import run_episode, succeeded

__all__ = ["CURVE_FIELDS", "ValidationCurve", "episode_row"]

CURVE_FIELDS = (
    "steps",
    "wall_s",
    "cpu_s",
    "scenario",
    "family",
    "n_robots",
    "return",
    "success",
    "formation_error_rms",
)


def episode_row(make_policy: Callable[[Any], Any], scenario: Any) -> dict[str, Any]:
    """One validation episode of ``make_policy(env)`` (``reset``/``act``), seeded by the scenario: the curve's entries."""
    env = scenario.make_env()
    summary = run_episode(env, make_policy(env), seed=scenario.seed).summary()
    return {
        "scenario": scenario.name,
        "family": scenario.family,
        "n_robots": scenario.n_robots,
        "return": summary["return"],
        "success": float(succeeded(summary)),
        "formation_error_rms": summary["formation_error_rms"],
    }


class ValidationCurve(BaseCallback):
    """Evaluate on ``scenarios`` every ``every`` slot steps (and at the start and the end); rows to ``path``.

    ``path`` (a CSV of :data:`CURVE_FIELDS`) is rewritten whole after every evaluation, so an
    interrupted run keeps the points it reached.
    """

    def __init__(self, scenarios: Sequence[Any], every: int, path: str | Path):
        super().__init__()
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every: expected a positive number of slot steps, got {every!r}")
        self.scenarios, self.every, self.path = list(scenarios), every, Path(path)
        self.rows: list[dict[str, Any]] = []
        self._next = 0
        self._spent = (0.0, 0.0)  # wall and CPU seconds spent evaluating, left out of the curve's clock

    def _on_training_start(self) -> None:
        self._start = (time.perf_counter(), time.process_time())
        self._evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._evaluate()
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1]["steps"] != self.num_timesteps:
            self._evaluate()

    def _evaluate(self) -> None:
        began = (time.perf_counter(), time.process_time())
        wall, cpu = (began[0] - self._start[0] - self._spent[0], began[1] - self._start[1] - self._spent[1])
        policy = LearnedPolicy(self.model, [], normalizer=self._normalizer())
        for scenario in self.scenarios:
            row = episode_row(policy.for_env, scenario)
            self.rows.append({"steps": self.num_timesteps, "wall_s": wall, "cpu_s": cpu, **row})
        self._write()
        self._next = self.num_timesteps + self.every
        self._spent = (
            self._spent[0] + time.perf_counter() - began[0],
            self._spent[1] + time.process_time() - began[1],
        )

    def _normalizer(self) -> ObsNormalization | None:
        from stable_baselines3.common.vec_env import VecNormalize

        venv = self.model.get_env()
        if isinstance(venv, VecNormalize) and venv.norm_obs:
            rms = venv.obs_rms
            return ObsNormalization(rms.mean.copy(), rms.var.copy(), float(venv.clip_obs), float(venv.epsilon))
        return None

    def _write(self) -> None:
        """The rows as CSV, atomically: into a temporary sibling, then ``os.replace``."""
        buf = io.StringIO()
        writer = csv.writer(buf)
        writer.writerow(CURVE_FIELDS)
        writer.writerows([row[k] for k in CURVE_FIELDS] for row in self.rows)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        tmp.write_text(buf.getvalue())
        os.replace(tmp, self.path)
