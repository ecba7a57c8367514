"""Batches whose copies run different scenarios: equal to single-scenario runs, pools, the family VecEnv."""

import dataclasses

import numpy as np
import pytest

from formation_env import FormationParallelEnv
from formation_env.batch import FormationBatch
from formation_env.core.kernels.scenario_pool import check_pool
from formation_env.core.sim import FormationSim
from formation_env.splits import TEST_SEED_BASE, train_pool


@pytest.fixture(scope="module")
def pool():
    """Four training scenarios of 5 robots (closed and open paths, several graphs and speeds)."""
    return [s.config() for s in train_pool(5, 4, first_seed=0)]


def test_each_copy_steps_as_a_single_scenario_sim(pool):
    batch = 8
    mixed = FormationSim(pool, batch=batch)
    assert mixed.scenario.tolist() == [b % 4 for b in range(batch)]
    singles = [FormationSim(pool[b % 4], 1) for b in range(batch)]
    out = mixed.reset(mixed.initial_states([np.random.default_rng(b) for b in range(batch)]))
    outs = [s.reset([s.initial_state(np.random.default_rng(b))]) for b, s in enumerate(singles)]
    rng = np.random.default_rng(5)
    for t in range(120):
        actions = rng.uniform(-0.3, 0.3, (batch, 5, 4))
        out = mixed.step(actions, out=out)
        for b, single in enumerate(singles):
            mine = single.step(actions[b : b + 1], out=outs[b])
            for name in ("obs", "reward_terms", "metrics", "terminated"):
                assert np.array_equal(getattr(out, name)[b], getattr(mine, name)[0]), (t, b, name)
    # a copy moved to another scenario and reset alone runs that scenario; the others carry on
    mixed.assign([2], 0)
    single = FormationSim(pool[0], 1)
    mixed.reset(mixed.initial_states([np.random.default_rng(9)], [2]), out=out, copies=[2])
    mine = single.reset([single.initial_state(np.random.default_rng(9))])
    assert np.array_equal(out.obs[2], mine.obs[0])
    actions = rng.uniform(-0.3, 0.3, (batch, 5, 4))
    out = mixed.step(actions, out=out)
    assert np.array_equal(out.obs[2], single.step(actions[2:3]).obs[0])
    assert np.array_equal(out.obs[3], singles[3].step(actions[3:4], out=outs[3]).obs[0])


def test_sampled_pool_copies_match_single_envs_across_resets(pool):
    """Copy b seeded s runs its first episode as the single env of the scenario it drew, seeded alike;
    each reset draws a scenario again."""
    batch = FormationBatch([dataclasses.replace(c, max_steps=15) for c in pool], 3, assignment="sample")
    batch.reset(seeds=[10, 11, 12])
    envs = [FormationParallelEnv(config=batch.pool[c]) for c in batch.scenario]
    for b, env in enumerate(envs):
        obs, _ = env.reset(seed=10 + b)
        assert np.array_equal(batch.obs[b], np.stack([obs[a] for a in env.agents]))
    rng = np.random.default_rng(0)
    for _ in range(15):
        actions = rng.uniform(-0.2, 0.2, (3, 5, 4))
        batch.step(actions)
        for b, env in enumerate(envs):
            obs, rewards, *_ = env.step({a: actions[b, i] for i, a in enumerate(env.possible_agents)})
            assert np.array_equal(batch.obs[b], np.stack([obs[a] for a in env.possible_agents]))
            assert np.allclose(batch.reward[b], [rewards[a] for a in env.possible_agents], rtol=1e-6, atol=0)
    assert batch.truncated.all()
    drawn = {tuple(batch.scenario)}
    for _ in range(5):
        batch.reset()
        drawn.add(tuple(batch.scenario))
    assert len(drawn) > 1  # the copies moved between scenarios


def test_sampled_assignment_is_seeded(pool):
    a = FormationBatch(pool, 6, assignment="sample")
    b = FormationBatch(pool, 6, assignment="sample")
    seeds = list(range(6))
    a.reset(seeds=seeds)
    b.reset(seeds=seeds)
    assert np.array_equal(a.scenario, b.scenario) and np.array_equal(a.obs, b.obs)
    assert np.array_equal(a.steps, b.steps)


def test_pool_errors_name_the_field(pool):
    other = train_pool(6, 1)[0].config()
    with pytest.raises(ValueError, match=r"pool\[1\]\.n_robots: expected 5"):
        check_pool([pool[0], other])
    with pytest.raises(ValueError, match=r"pool\[1\]\.dt"):
        check_pool([pool[0], dataclasses.replace(pool[1], dt=0.05)])
    with pytest.raises(ValueError, match=r"pool\[2\]\.wheel_speed_limit"):
        check_pool([pool[0], pool[1], dataclasses.replace(pool[2], wheel_speed_limit=0.5)])
    with pytest.raises(ValueError, match="pool: expected at least one"):
        check_pool([])
    with pytest.raises(TypeError, match=r"pool\[0\]: expected a FormationConfig"):
        check_pool(["paper-triangle"])
    with pytest.raises(TypeError, match="config: expected a sequence of FormationConfig, got str"):
        FormationBatch("paper-triangle", 2)
    with pytest.raises(ValueError, match=r"config\[1\]\.n_robots"):
        FormationBatch([pool[0], other], 2)
    with pytest.raises(ValueError, match="assignment: expected one of"):
        FormationBatch(pool, 2, assignment="random")
    with pytest.raises(ValueError, match=r"scenario: expected indices in \[0, 4\)"):
        FormationSim(pool, 2).assign([0], 4)
    with pytest.raises(ValueError, match="first_seed"):
        train_pool(3, 10, first_seed=TEST_SEED_BASE - 5)  # would reach the test suite's seeds


def test_family_vec_env_trains_one_policy_for_every_team_size():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from baselines.family import ConcatVecEnv, family_vec_env

    venv = family_vec_env(1, pool_size=2, team_sizes=(3, 4))
    assert isinstance(venv, ConcatVecEnv) and venv.num_envs == 7
    venv.seed(0)
    first = venv.reset()
    assert first.shape == (7, *venv.observation_space.shape) and venv.observation_space.contains(first[0])
    again = family_vec_env(1, pool_size=2, team_sizes=(3, 4))
    again.seed(0)
    assert np.array_equal(again.reset(), first)
    assert venv.get_attr("possible_agents", indices=[0, 6]) == [
        ["robot_0", "robot_1", "robot_2"],
        ["robot_0", "robot_1", "robot_2", "robot_3"],
    ]
    obs, rewards, dones, infos = venv.step(np.zeros((7, 4), dtype=np.float32))
    assert obs.shape == first.shape and rewards.shape == (7,) and len(infos) == 7
    assert len(venv.reset_infos) == 7
    model = PPO("MlpPolicy", VecNormalize(VecMonitor(venv)), n_steps=32, batch_size=112, seed=0, device="cpu")
    model.learn(224)
    assert model.num_timesteps >= 224


def test_torchrl_env_over_a_pool(pool):
    pytest.importorskip("torchrl")
    from torchrl.envs.utils import check_env_specs

    from formation_env.torchrl_env import FormationTorchRLEnv

    env = FormationTorchRLEnv(num_envs=6, pool=[dataclasses.replace(c, max_steps=20) for c in pool])
    check_env_specs(env)
    env.set_seed(0)
    rollout = env.rollout(60, break_when_any_done=False)  # every copy ends and draws a scenario again twice
    assert rollout["next", "robot", "observation"].shape == (6, 60, 5, 32)
    assert rollout["next", "done"].sum() == 6 * 3
    with pytest.raises(ValueError, match="pool: give either a pool or the env's keyword arguments"):
        FormationTorchRLEnv(num_envs=2, pool=pool, max_steps=5)


def test_a_large_pool_batch_on_threads_equals_one_thread(pool, monkeypatch):
    import os

    from formation_env.core.runtime import threads

    monkeypatch.setattr(threads, "_usable", (os.getpid(), 64))  # three threads, whatever the machine's CPUs

    copies = 3 * threads.MIN_COPIES_PER_THREAD + 5
    results = []
    for n_threads in (1, 3):
        threads.set_threads(n_threads)
        try:
            assert threads.threads_for(copies) == n_threads
            batch = FormationBatch(pool, copies, assignment="sample")
            batch.reset(seeds=range(copies))
            rng = np.random.default_rng(1)
            for _ in range(30):
                batch.step(rng.uniform(-0.5, 0.5, (copies, 5, 4)))
                ended = np.flatnonzero(batch.terminated | batch.truncated)
                if len(ended):
                    batch.reset(ended)
            results.append((batch.obs.copy(), batch.reward.copy(), batch.scenario.copy()))
        finally:
            threads.set_threads(None)
    for a, b in zip(*results):
        assert np.array_equal(a, b)


def test_scenario_tasks_build_an_env_and_expert_per_scenario():
    pytest.importorskip("stable_baselines3")
    from baselines.imitation import ScenarioTasks

    scenarios = train_pool(3, 2)
    built = []
    tasks = ScenarioTasks(scenarios, lambda env: built.append(env) or "expert")
    assert len(tasks) == 2 and len(list(tasks)) == 2  # a finite sequence
    built.clear()
    env, expert = tasks[1]
    assert expert == "expert" and env.config.scenario == scenarios[1].name
    assert tasks[1][0] is env and len(built) == 0  # the last task is kept, not built again
    assert tasks[-2][0].config.scenario == scenarios[0].name
    with pytest.raises(IndexError):
        tasks[2]


def test_pool_copies_with_latency_faults_match_single_batches(pool):
    """The latency path (a split step per copy) on a pool: copy b as a one-copy batch of its scenario."""
    from formation_env.core.model.injected_faults import FaultConfig

    faults = FaultConfig(latency=0.3, latency_jitter=0.4, pose_noise=0.01)
    configs = [dataclasses.replace(c, faults=faults) for c in pool]
    mixed = FormationBatch(configs, 4)
    mixed.reset(seeds=[3, 4, 5, 6])
    singles = [FormationBatch(configs[b % 4], 1) for b in range(4)]
    for b, single in enumerate(singles):
        single.reset(seeds=[3 + b])
    rng = np.random.default_rng(2)
    for _ in range(20):
        actions = rng.uniform(-0.3, 0.3, (4, 5, 4))
        mixed.step(actions)
        for b, single in enumerate(singles):
            single.step(actions[b : b + 1])
            assert np.array_equal(mixed.obs[b], single.obs[0]) and np.array_equal(mixed.reward[b], single.reward[0])
