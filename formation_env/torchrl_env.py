"""TorchRL env of many copies of the formation task, served by the batched simulator.

    from formation_env.torchrl_env import FormationTorchRLEnv

    env = FormationTorchRLEnv(num_envs=1000, scenario="paper-triangle")  # batch_size [1000]

is an :class:`~torchrl.envs.EnvBase` over :class:`formation_env.batch.FormationBatch`: one ``step``
advances every copy in one compiled call (no Python loop over copies or robots), with the multi-agent
layout of TorchRL's ``PettingZooWrapper`` (a group ``"robot"``). Only users of TorchRL import this module;
the package's ``__init__`` does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from formation_env.batch import FormationBatch
from formation_env.core.kernels.scenario_pool import check_pool
from formation_env.core.model.config import FormationConfig
from formation_env.core.model.discrete_actions import N_ACTIONS
from formation_env.parallel import ACTION_DIM, INFO_KEYS, FormationParallelEnv

__all__ = ["GROUP", "FormationTorchRLEnv"]

GROUP = "robot"  # the one agent group, named as PettingZooWrapper names robot_0..robot_{N-1}
VECTOR_INFOS = {"wheel_speeds": (3,), "pose": (3,)}  # the infos that are arrays per robot; the rest are floats


class FormationTorchRLEnv(EnvBase):
    """``num_envs`` copies of :class:`~formation_env.parallel.FormationParallelEnv` as one TorchRL env.

    Specs (``B = num_envs``, ``N`` robots, CPU, float32 unless said):

    | key | shape | meaning |
    | --- | --- | --- |
    | ``("robot", "observation")`` | ``(B, N, obs_dim)`` | each robot's observation, the parallel env's bounds |
    | ``("robot", "action")`` | ``(B, N, 4)`` | each robot's action, bounded in [-1, 1]; with ``action_type="discrete"``, ``(B, N)`` int64, ``Categorical(153)``: each robot's action index |
    | ``("robot", "reward")`` | ``(B, N, 1)`` | each robot's reward, ``termination_penalty`` included |
    | ``("robot", "done" / "terminated" / "truncated")`` | ``(B, N, 1)`` bool | the copy's episode end, per robot |
    | ``"done"``, ``"terminated"``, ``"truncated"`` | ``(B, 1)`` bool | the copy's episode end |
    | ``("robot", "info", key)`` | ``(B, N)`` or ``(B, N, 3)`` | the flat infos, ``formation_env.parallel.INFO_KEYS`` |

    Seeds: ``set_seed(s)`` seeds copy ``i`` with ``s + i`` at its next reset (as Gymnasium's
    ``SyncVectorEnv`` and :class:`formation_env.vector.FormationVectorEnv` do), so copy ``i`` runs as
    ``parallel_env(...)`` reset with ``seed=s + i``; later resets continue each copy's generator.
    Partial resets: ``reset`` with a ``"_reset"`` mask (``(B, 1)``, or ``("robot", "_reset")``
    ``(B, N, 1)``) resets only those copies; the others keep their state and observation.

    Args:
        num_envs: number of copies ``B``.
        device: only ``"cpu"`` (the simulator runs on numpy).
        pool: configs of one team size (a scenario family's training pool, see
            :class:`formation_env.batch.FormationBatch`): each copy draws one at every reset, and the
            observation bounds are the union of the pool's. Without it every copy runs ``kwargs``' env.
        **kwargs: the keyword arguments of the parallel env (``scenario``, ``max_steps``, ``config``, ...),
            the same for every copy; an unknown keyword is an error that names it.
    """

    def __init__(
        self,
        num_envs: int = 1,
        *,
        device: str | torch.device = "cpu",
        pool: Sequence[FormationConfig] | None = None,
        **kwargs: Any,
    ):
        if not (isinstance(num_envs, int | np.integer) and not isinstance(num_envs, bool) and num_envs >= 1):
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        if torch.device(device).type != "cpu":
            raise ValueError(f"device: only 'cpu' is supported (the simulator runs on numpy), got {device!r}")
        if kwargs.get("render_mode") is not None:
            raise ValueError("render_mode: the batched env does not render; render a single parallel env")
        if pool is not None and kwargs:
            raise ValueError(f"pool: give either a pool or the env's keyword arguments, got both ({', '.join(kwargs)})")
        view = FormationParallelEnv(**kwargs) if pool is None else None  # validates the keywords
        super().__init__(batch_size=torch.Size([int(num_envs)]), device="cpu")
        self.num_envs = int(num_envs)
        if pool is None:
            self.batch = FormationBatch(view.config, self.num_envs)
            view.close()
        else:
            self.batch = FormationBatch(check_pool(pool), self.num_envs, assignment="sample")
        self.config = self.batch.config
        self.n_robots = self.batch.n
        self._seeds: list[int | None] = [None] * self.num_envs  # applied at each copy's next reset
        self._make_specs(self.batch.observation_space())

    def _make_specs(self, obs_space: Any) -> None:
        b, n = self.num_envs, self.n_robots
        low = torch.from_numpy(np.broadcast_to(obs_space.low, (b, n, *obs_space.shape)).copy())
        high = torch.from_numpy(np.broadcast_to(obs_space.high, (b, n, *obs_space.shape)).copy())
        info = Composite(
            {k: Unbounded(shape=(b, n, *VECTOR_INFOS.get(k, ())), dtype=torch.float32) for k in INFO_KEYS},
            shape=(b, n),
        )
        self.observation_spec = Composite(
            {GROUP: Composite(observation=Bounded(low, high, dtype=torch.float32), info=info, shape=(b, n))},
            shape=(b,),
        )
        if self.batch.action_tables is None:
            action = Bounded(-1.0, 1.0, shape=(b, n, ACTION_DIM), dtype=torch.float32)
        else:  # one index per robot, as PettingZooWrapper lays out a Discrete space (categorical_actions=True)
            action = Categorical(N_ACTIONS, shape=(b, n), dtype=torch.int64)
        self.action_spec = Composite({GROUP: Composite(action=action, shape=(b, n))}, shape=(b,))
        self.reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded(shape=(b, n, 1), dtype=torch.float32), shape=(b, n))}, shape=(b,)
        )
        flags = ("done", "terminated", "truncated")
        group_done = Composite({k: Categorical(2, shape=(b, n, 1), dtype=torch.bool) for k in flags}, shape=(b, n))
        self.done_spec = Composite(
            {**{k: Categorical(2, shape=(b, 1), dtype=torch.bool) for k in flags}, GROUP: group_done}, shape=(b,)
        )

    # ------------------------------------------------------------------ TorchRL hooks
    def _set_seed(self, seed: int | None) -> None:
        self._seeds = [None if seed is None else int(seed) + i for i in range(self.num_envs)]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None if tensordict is None else self._reset_mask(tensordict)
        copies = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        if len(copies):
            self.batch.reset(copies, [self._seeds[b] for b in copies.tolist()])
            for b in copies.tolist():
                self._seeds[b] = None
        return self._output()

    def _reset_mask(self, tensordict: TensorDictBase) -> np.ndarray | None:
        """The copies to reset, from ``"_reset"`` and ``("robot", "_reset")`` (None: every copy)."""
        mask = None
        for key in self.reset_keys:
            part = tensordict.get(key, None)
            if part is None:
                continue
            part = part.reshape(self.num_envs, -1).any(-1).numpy()
            mask = part if mask is None else mask | part
        return mask

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get((GROUP, "action")).detach().numpy()
        self.batch.step(actions if self.batch.action_tables is None else self.batch.look_up(actions, "action"))
        return self._output(reward=True)

    def _output(self, reward: bool = False) -> TensorDictBase:
        """The batch's current arrays as a tensordict (reward only after a step)."""
        batch, b, n = self.batch, self.num_envs, self.n_robots
        terminated = torch.from_numpy(batch.terminated.copy()).unsqueeze(-1)
        truncated = torch.from_numpy(batch.truncated.copy()).unsqueeze(-1)
        done = terminated | truncated
        info = {k: torch.from_numpy(v.astype(np.float32)) for k, v in batch.info_arrays().items()}
        group: dict[str, Any] = {
            "observation": torch.from_numpy(batch.obs.copy()),
            "info": TensorDict(info, batch_size=(b, n)),
            "done": done.unsqueeze(1).expand(b, n, 1).clone(),
            "terminated": terminated.unsqueeze(1).expand(b, n, 1).clone(),
            "truncated": truncated.unsqueeze(1).expand(b, n, 1).clone(),
        }
        if reward:
            group["reward"] = torch.from_numpy(batch.reward.astype(np.float32)).unsqueeze(-1)
        out = {GROUP: TensorDict(group, batch_size=(b, n)), "done": done, "terminated": terminated}
        out["truncated"] = truncated
        return TensorDict(out, batch_size=(b,))
