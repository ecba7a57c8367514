"""The numpy form of a learned policy's action equals SB3's ``predict``; unknown policies fall back to it."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC  # noqa: E402

from baselines.numpy_actor import numpy_actor  # noqa: E402
from baselines.policies import LearnedPolicy  # noqa: E402
from formation_env import parallel_env  # noqa: E402


@pytest.mark.parametrize(
    ("algo", "kwargs"),
    [
        (PPO, {"policy_kwargs": {"net_arch": [16, 8]}}),
        (PPO, {"policy_kwargs": {"net_arch": [16], "activation_fn": __import__("torch").nn.ReLU}}),
        (SAC, {"policy_kwargs": {"net_arch": [16, 16]}}),
    ],
)
def test_numpy_actor_matches_predict(algo, kwargs):
    from stable_baselines3.common.env_util import make_vec_env

    from formation_env import FormationGymEnv

    model = algo("MlpPolicy", make_vec_env(FormationGymEnv, 1), seed=0, device="cpu", **kwargs)
    obs = np.random.default_rng(0).normal(scale=3.0, size=(64, *model.observation_space.shape)).astype(np.float32)
    actor = numpy_actor(model)
    assert actor is not None
    expected, _ = model.predict(obs, deterministic=True)
    got = actor(obs)
    assert got.dtype == np.float32 and got.shape == expected.shape
    np.testing.assert_allclose(got, expected, atol=2e-6)
    assert np.abs(got).max() <= 1.0  # clipped or squashed onto the action box


def test_unknown_policies_fall_back_to_predict():
    import torch
    from stable_baselines3.common.env_util import make_vec_env

    from formation_env import FormationGymEnv

    class Swish(torch.nn.Module):
        def forward(self, x):
            return x * torch.sigmoid(x)

    model = PPO("MlpPolicy", make_vec_env(FormationGymEnv, 1), device="cpu", policy_kwargs={"activation_fn": Swish})
    assert numpy_actor(model) is None
    sde = PPO("MlpPolicy", make_vec_env(FormationGymEnv, 1), device="cpu", use_sde=True)
    assert numpy_actor(sde) is None
    env = parallel_env()
    obs, _ = env.reset(seed=0)
    policy = LearnedPolicy(model, env.possible_agents, central=True)
    assert policy._actor is None
    joint, _ = model.predict(np.concatenate([obs[a] for a in env.possible_agents]), deterministic=True)
    np.testing.assert_array_equal(np.concatenate(list(policy.act(obs).values())), joint)
