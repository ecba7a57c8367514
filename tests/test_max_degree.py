"""A fixed neighbour degree (``max_degree``): one observation layout for teams of different sizes."""

import numpy as np
import pytest

from controllers import DistributedNMPC, FeedbackPolicy
from formation_env import make_config, parallel_env


def _rollout(env, steps=15, seed=4):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step({a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents})
        out.append(obs)
    return out


def test_teams_of_3_and_8_share_one_observation_size():
    small, large = parallel_env(n_robots=3, max_degree=4), parallel_env(n_robots=8, max_degree=4)
    assert small.observation_space("robot_0") == large.observation_space("robot_0")
    assert small.observation_space("robot_0").shape == (9 + 3 + 5 * 4,)
    assert small.observation_labels == large.observation_labels


def test_padded_slots_are_zero_and_the_rest_is_the_unpadded_observation():
    padded, plain = parallel_env(n_robots=5, max_degree=4), parallel_env(n_robots=5)
    dim = plain.observation_space("robot_0").shape[0]
    mask = padded.layout.slot_field("mask")
    for a, b in zip(_rollout(padded), _rollout(plain)):
        for agent in b:
            assert padded.observation_space(agent).contains(a[agent])
            np.testing.assert_array_equal(a[agent][:dim], b[agent])  # bit for bit
            assert np.all(a[agent][dim:] == 0.0)  # slots 2 and 3 of a chain: never used
        degrees = [len(nb) for nb in padded.config.graph.neighbours]
        assert [int(a[f"robot_{i}"][mask].sum()) for i in range(5)] == degrees


def test_none_is_the_graph_degree():
    cfg = make_config(scenario="circle-square")
    assert cfg.max_degree is None and cfg.observation_degree == cfg.graph.max_degree == 2
    explicit = parallel_env(scenario="circle-square", max_degree=np.int64(2))
    assert explicit.config.max_degree == 2 and type(explicit.config.max_degree) is int
    for a, b in zip(_rollout(explicit), _rollout(parallel_env(scenario="circle-square"))):
        for agent in b:
            np.testing.assert_array_equal(a[agent], b[agent])


@pytest.mark.parametrize("bad", [True, 1, 17, 2.5, "4"])
def test_max_degree_is_checked(bad):
    with pytest.raises(ValueError, match="max_degree"):
        make_config(max_degree=bad)  # the triangle's chain has degree 2


def test_neighbour_table_width():
    graph = make_config().graph
    idx, mask, p = graph.neighbour_table(4)
    assert idx.shape == mask.shape == p.shape == (3, 4)
    assert np.all(mask[:, 2:] == 0) and np.all(idx[:, 2:] == np.arange(3)[:, None])
    with pytest.raises(ValueError, match="width"):
        graph.neighbour_table(1)


@pytest.mark.parametrize("make", [FeedbackPolicy, DistributedNMPC])
def test_controllers_act_on_padded_observations(make):
    env = parallel_env(n_robots=6, max_degree=5)
    policy = make(env)
    policy.reset(seed=0)
    obs, _ = env.reset(seed=2)
    errors = []
    for _ in range(40):
        obs, _, term, _, info = env.step(policy.act(obs))
        assert not any(term.values())
        errors.append(max(i["formation_error"] for i in info.values()))
    assert errors[-1] < errors[0] + 0.05


def test_a_shared_model_with_more_slots_reads_the_env_padded_exactly_as_with_its_max_degree():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from baselines import LearnedPolicy, SharedPolicyVecEnv

    wide = parallel_env(max_degree=4)  # the suite's layout; the paper triangle's own graph has degree 2
    model = PPO("MlpPolicy", SharedPolicyVecEnv(lambda: wide), seed=0, device="cpu")
    plain = parallel_env()
    assert plain.layout.n_slots == 2 and wide.layout.n_slots == 4
    policy, reference = LearnedPolicy(model, []).for_env(plain), LearnedPolicy(model, []).for_env(wide)
    for a, b in zip(_rollout(plain, steps=5), _rollout(wide, steps=5)):
        assert a.keys() == b.keys()
        got, want = policy.act(a), reference.act(b)
        for agent in want:
            np.testing.assert_array_equal(got[agent], want[agent])
    with pytest.raises(ValueError, match="reads 2 neighbour slots .*make the env with max_degree=2"):
        LearnedPolicy(PPO("MlpPolicy", SharedPolicyVecEnv(lambda: plain), device="cpu"), []).for_env(wide)
