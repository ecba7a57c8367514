"""Behaviour cloning and DAgger of the distributed NMPC into an SB3 policy.

Written here rather than taken from the ``imitation`` library, which pins old gymnasium and SB3
releases and cannot be installed beside SB3 2.x (../shared/REFERENCE.md). The student is the
policy of an SB3 ``PPO`` model, so it saves, loads and can be fine-tuned with PPO like any other.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch as th

from baselines.policies import LearnedPolicy
from formation_env.parallel import FormationParallelEnv

Task = tuple[FormationParallelEnv, Any]  # an env and the expert (reset/act) that labels it


class ScenarioTasks(Sequence[Task]):
    """Episode ``k``'s env and NMPC expert built from ``scenarios[k % len]`` on demand (the last one kept).

    A family's training scenarios are too many to hold an NMPC each; building one takes ~0.2 s,
    a labelled episode a few seconds.
    """

    def __init__(self, scenarios: Sequence[Any], expert: Callable[[FormationParallelEnv], Any]):
        if not scenarios:
            raise ValueError("scenarios: expected at least one scenario, got none")
        self.scenarios = list(scenarios)
        self.expert = expert
        self._last: tuple[int, Task] | None = None

    def __len__(self) -> int:
        return len(self.scenarios)

    def __getitem__(self, k: int) -> Task:  # type: ignore[override]
        if not -len(self.scenarios) <= k < len(self.scenarios):
            raise IndexError(f"task {k} of {len(self.scenarios)}")
        k %= len(self.scenarios)
        if self._last is None or self._last[0] != k:
            env = self.scenarios[k].make_env()
            self._last = (k, (env, self.expert(env)))
        return self._last[1]


def collect(
    tasks: Sequence[Task],
    episodes: int,
    seed: int,
    learner: Any = None,
    beta: float = 1.0,
    rng: np.random.Generator | None = None,
    desc: str = "NMPC labelling",
    first: int = 0,
    prior: str | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Observations and the expert's actions for them, one row per robot and step.

    Episode ``k`` (seed ``seed + k``) runs on ``tasks[(first + k) % len(tasks)]``. With a
    ``learner`` (an SB3 model), each step is driven by the expert with probability ``beta`` and by
    the learner otherwise (DAgger); the expert labels every visited state either way. With a
    ``prior`` (``baselines.policies.PRIORS``) the label is the expert's action minus the prior
    controller's, the correction the learner adds to it.
    """
    from tqdm import tqdm

    rng = rng or np.random.default_rng(seed)
    obs_rows, act_rows = [], []
    shared = None if learner is None else LearnedPolicy(learner, [], prior=prior)
    for ep in tqdm(range(episodes), desc=desc, unit="episode", leave=False):
        env, expert = tasks[(first + ep) % len(tasks)]
        student = None if shared is None else shared.for_env(env).act
        base = None if prior is None else LearnedPolicy.prior_controller(prior, env)
        obs, _ = env.reset(seed=seed + ep)
        expert.reset(seed=seed + ep)
        while env.agents:
            labels = expert.act(obs)
            rows = np.stack([obs[a] for a in env.agents])
            offset = 0.0 if base is None else base(rows, env.agents)
            obs_rows.append(rows)
            act_rows.append(np.stack([labels[a] for a in env.agents]) - offset)
            drive = labels if student is None or rng.random() < beta else student(obs)
            obs, *_ = env.step(drive)
    return np.concatenate(obs_rows, dtype=np.float32), np.concatenate(act_rows, dtype=np.float32)


def fit(
    policy: Any,
    obs: np.ndarray,
    actions: np.ndarray,
    epochs: int,
    batch_size: int,
    learning_rate: float | str,
    seed: int,
) -> list[float]:
    """Regress the policy's mean action onto the expert's (MSE), with Adam; returns the epoch losses.

    ``learning_rate`` ``"lin_<start>"`` decays the rate linearly from ``start`` at the first
    minibatch to 0 after the last (the notation of the PPO configs).
    """
    gen = th.Generator().manual_seed(seed)
    x, y = th.as_tensor(obs, device=policy.device), th.as_tensor(actions, device=policy.device)
    decay = isinstance(learning_rate, str) and learning_rate.startswith("lin_")
    rate = float(learning_rate.removeprefix("lin_")) if decay else float(learning_rate)
    opt = th.optim.Adam(policy.parameters(), lr=rate)
    steps = max(1, epochs * -(-len(x) // batch_size))
    schedule = th.optim.lr_scheduler.LambdaLR(opt, lambda k: 1.0 - k / steps) if decay else None
    losses = []
    policy.set_training_mode(True)
    for _ in range(epochs):
        order = th.randperm(len(x), generator=gen)
        total = 0.0
        for start in range(0, len(x), batch_size):
            idx = order[start : start + batch_size]
            mean = policy.get_distribution(x[idx]).distribution.mean
            loss = th.nn.functional.mse_loss(mean, y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            if schedule is not None:
                schedule.step()
            total += loss.item() * len(idx)
        losses.append(total / len(x))
    policy.set_training_mode(False)
    return losses


def behaviour_cloning(
    model: Any,
    tasks: Sequence[Task],
    cfg: dict[str, Any],
    seed: int,
    log: Callable[[str], None] = print,
    curve: Any = None,
) -> dict[str, Any]:
    """Label ``expert_episodes`` NMPC episodes (spread over ``tasks``) and fit the model's policy to them."""
    prior = cfg.get("prior")
    obs, act = collect(tasks, cfg["expert_episodes"], seed, prior=prior)
    losses = fit(model.policy, obs, act, cfg["epochs"], cfg["batch_size"], cfg["learning_rate"], seed)
    log(f"bc: {len(obs)} labelled robot-steps, loss {losses[0]:.4g} -> {losses[-1]:.4g}")
    if curve is not None:
        curve.record(len(obs), LearnedPolicy(model, [], prior=prior))
    return {"samples": len(obs), "loss_first": losses[0], "loss_last": losses[-1]}


def dagger(
    model: Any,
    tasks: Sequence[Task],
    cfg: dict[str, Any],
    seed: int,
    log: Callable[[str], None] = print,
    curve: Any = None,
) -> dict[str, Any]:
    """DAgger: BC on expert episodes, then rounds in which the learner drives and the NMPC labels.

    The episodes go round ``tasks`` in order across the expert episodes and the rounds, so a
    family's scenarios are each visited before any is visited twice. With a ``curve`` (a
    :class:`~baselines.curves.CurveRecorder` on the validation suite) the model ends with the
    weights of the fit that scored best there (success rate, then mean return), as SB3's
    ``EvalCallback`` keeps its best model: a round's fit can be worse than the one before it.
    """
    rng = np.random.default_rng(seed)
    episodes, prior = cfg["expert_episodes"], cfg.get("prior")
    obs, act = collect(tasks, episodes, seed, prior=prior)
    losses = fit(model.policy, obs, act, cfg["epochs"], cfg["batch_size"], cfg["learning_rate"], seed)
    best: tuple[tuple[float, float], int, Any] | None = None  # (score, round, weights) of the best fit so far

    def score(r: int) -> None:
        nonlocal best
        curve.record(len(obs), LearnedPolicy(model, [], prior=prior))  # environment steps: robot-steps labelled
        if best is None or curve.last_score() > best[0]:
            best = (curve.last_score(), r, copy.deepcopy(model.policy.state_dict()))

    if curve is not None:
        score(0)
    for r in range(1, cfg["rounds"] + 1):
        beta = 0.5**r
        o, a = collect(tasks, cfg["episodes_per_round"], seed + 1000 * r, model, beta, rng, first=episodes, prior=prior)
        episodes += cfg["episodes_per_round"]
        obs, act = np.concatenate([obs, o]), np.concatenate([act, a])
        losses = fit(model.policy, obs, act, cfg["epochs"], cfg["batch_size"], cfg["learning_rate"], seed + r)
        log(
            f"dagger round {r}/{cfg['rounds']}: beta {beta:.3f}, {len(obs)} labelled robot-steps, loss {losses[-1]:.4g}"
        )
        if curve is not None:
            score(r)
    result = {"samples": len(obs), "loss_last": losses[-1], "rounds": cfg["rounds"]}
    if best is not None:
        model.policy.load_state_dict(best[2])
        result["kept_round"] = best[1]
        log(f"dagger: kept round {best[1]}'s fit, the best on the validation curve (success {best[0][0]:.0%})")
    return result
