"""Working examples with TorchRL: its PettingZoo wrapper with a MAPPO-style collection and update, and GymEnv.

Skipped when TorchRL is absent: ``pip install -e ".[torchrl]"``. RLlib's example is in tests/test_rllib.py.
"""

import pytest

import formation_env


def test_torchrl_pettingzoo_wrapper_specs_and_a_mappo_loop():
    pytest.importorskip("torchrl", reason="TorchRL is not installed (pip install -e '.[torchrl]')")
    import torch
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.collectors import Collector
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    torch.manual_seed(0)
    env = PettingZooWrapper(env=formation_env.parallel_env(max_steps=60), use_mask=False, seed=0)
    check_env_specs(env, seed=0)
    group, n = "robot", 3  # TorchRL groups robot_0..robot_2 by their name's prefix
    assert env.group_map == {group: ["robot_0", "robot_1", "robot_2"]}
    info_spec = env.observation_spec[group, "info"]
    assert info_spec["formation_error"].shape == (n,) and info_spec["pose"].shape == (n, 3)
    obs_dim = env.observation_spec[group, "observation"].shape[-1]

    actor_net = torch.nn.Sequential(
        MultiAgentMLP(obs_dim, 2 * 4, n, centralised=False, share_params=True, depth=1, num_cells=16),
        NormalParamExtractor(),
    )
    policy = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[(group, "observation")], out_keys=[(group, "loc"), (group, "scale")]),
        spec=env.full_action_spec[group, "action"],
        in_keys=[(group, "loc"), (group, "scale")],
        out_keys=[(group, "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
        log_prob_key=(group, "sample_log_prob"),
    )
    critic = ValueOperator(  # MAPPO: a centralised critic over every robot's observation
        MultiAgentMLP(obs_dim, 1, n, centralised=True, share_params=True, depth=1, num_cells=16),
        in_keys=[(group, "observation")],
        out_keys=[(group, "state_value")],
    )
    loss = ClipPPOLoss(actor_network=policy, critic_network=critic, normalize_advantage=False)
    loss.set_keys(
        reward=(group, "reward"),
        action=(group, "action"),
        sample_log_prob=(group, "sample_log_prob"),
        value=(group, "state_value"),
        done=(group, "done"),
        terminated=(group, "terminated"),
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.9)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    collector = Collector(env, policy, frames_per_batch=100, total_frames=300)
    frames = 0
    for batch in collector:
        for key in ("done", "terminated"):  # per-robot copies of the env's flags, as the loss reads them
            batch.set(
                ("next", group, key),
                batch.get(("next", key)).unsqueeze(-1).expand(batch.get_item_shape(("next", group, "reward"))),
            )
        with torch.no_grad():
            loss.value_estimator(
                batch, params=loss.critic_network_params, target_params=loss.target_critic_network_params
            )
        losses = loss(batch)
        total = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
        assert torch.isfinite(total)
        optim.zero_grad()
        total.backward()
        optim.step()
        frames += batch.numel()
        assert torch.all(batch["next", group, "info", "reward/state"] >= 0)
    collector.shutdown()
    assert frames == 300


def test_torchrl_gym_env_probes_keywords():
    pytest.importorskip("torchrl", reason="TorchRL is not installed (pip install -e '.[torchrl]')")
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    env = GymEnv(formation_env.ENV_ID)  # probes frameskip=..., which must fail as a TypeError
    check_env_specs(env, seed=0)
    assert env.rollout(20)["next", "reward"].shape == (20, 1)
