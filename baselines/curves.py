"""Learning curves: a training run's policy on the validation suite, every so many environment steps.

A :class:`CurveRecorder` runs a policy, deterministic, on the validation scenarios (one episode
each, seeded as ``formation-env bench --suite validation`` seeds it) and records one row per
scenario: the environment steps so far (robot steps), the training's wall and CPU seconds so far
(the evaluations left out), and the episode's return, success and formation RMS.
:class:`ValidationCurve` records a point every ``every`` slot steps of an SB3 run; BC and DAgger
record one after every fit (``baselines.imitation``). ``formation-env curves`` turns the rows of several runs into the curves, with the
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

__all__ = ["CURVE_FIELDS", "CurveRecorder", "ValidationCurve", "episode_row"]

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


class CurveRecorder:
    """The rows of a learning curve: :meth:`record` evaluates a policy on ``scenarios`` and rewrites ``path``.

    Its clock starts at :meth:`start`; the wall and CPU seconds it records leave out the time spent
    in its own evaluations. ``path`` (a CSV of :data:`CURVE_FIELDS`) is rewritten whole after every
    evaluation, so an interrupted run keeps the points it reached.
    """

    def __init__(self, scenarios: Sequence[Any], path: str | Path):
        self.scenarios, self.path = list(scenarios), Path(path)
        self.rows: list[dict[str, Any]] = []
        self.start()

    def start(self) -> None:
        self._start = (time.perf_counter(), time.process_time())
        self._spent = (0.0, 0.0)  # wall and CPU seconds spent evaluating

    def record(self, steps: int, policy: LearnedPolicy) -> None:
        """One point: ``policy`` (acting through ``for_env``) on every scenario, after ``steps`` environment steps."""
        began = (time.perf_counter(), time.process_time())
        wall, cpu = (began[0] - self._start[0] - self._spent[0], began[1] - self._start[1] - self._spent[1])
        for scenario in self.scenarios:
            row = episode_row(policy.for_env, scenario)
            self.rows.append({"steps": int(steps), "wall_s": wall, "cpu_s": cpu, **row})
        self._write()
        self._spent = (
            self._spent[0] + time.perf_counter() - began[0],
            self._spent[1] + time.process_time() - began[1],
        )

    def last_score(self) -> tuple[float, float]:
        """The last point's ``(success rate, mean return)`` over the scenarios: larger is better, in that order."""
        steps = self.last_steps
        if steps is None:
            raise RuntimeError("no point recorded yet")
        rows = [row for row in self.rows if row["steps"] == steps]
        return sum(row["success"] for row in rows) / len(rows), sum(row["return"] for row in rows) / len(rows)

    @property
    def last_steps(self) -> int | None:
        return self.rows[-1]["steps"] if self.rows else None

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


class ValidationCurve(BaseCallback):
    """An SB3 callback: a :class:`CurveRecorder` point every ``every`` slot steps, at the start and at the end.

    The policy is the model's deterministic action with the observation statistics of that moment
    (``VecNormalize``'s, if the env normalises).
    """

    def __init__(self, scenarios: Sequence[Any], every: int, path: str | Path):
        super().__init__()
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every: expected a positive number of slot steps, got {every!r}")
        self.recorder, self.every = CurveRecorder(scenarios, path), every
        self._next = 0

    def _on_training_start(self) -> None:
        self.recorder.start()
        self._evaluate()

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._evaluate()
        return True

    def _on_training_end(self) -> None:
        if self.recorder.last_steps != self.num_timesteps:
            self._evaluate()

    def _evaluate(self) -> None:
        self.recorder.record(self.num_timesteps, LearnedPolicy(self.model, [], normalizer=self._normalizer()))
        self._next = self.num_timesteps + self.every

    def _normalizer(self) -> ObsNormalization | None:
        from stable_baselines3.common.vec_env import VecNormalize

        venv = self.model.get_env()
        if isinstance(venv, VecNormalize) and venv.norm_obs:
            rms = venv.obs_rms
            return ObsNormalization(rms.mean.copy(), rms.var.copy(), float(venv.clip_obs), float(venv.epsilon))
        return None
