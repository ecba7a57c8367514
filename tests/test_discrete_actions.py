"""``action_type="discrete"``: the table, the spaces of every view, and steps equal to the continuous actions they stand for."""

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import formation_env
from formation_env import ENV_ID, FormationConfig, make_config, parallel_env
from formation_env.batch import FormationBatch
from formation_env.core.model.discrete_actions import N_ACTIONS, discrete_action_table, discrete_commands
from formation_env.core.model.kinematics import WheelGeometry

FORWARD = 9 * 1 + 3 * 1 + 1  # motion 1 (straight ahead at 0.5 u_o), no turn, s_dot = u_o


def geometry(cfg):
    return WheelGeometry(cfg.wheel_alpha, cfg.wheel_base, cfg.wheel_speed_limit)


def test_the_table_is_the_documented_grid_through_eq_6():
    cfg = make_config()
    table, commands = discrete_action_table(cfg), discrete_commands(cfg)
    assert N_ACTIONS == 153 and table.shape == commands.shape == (153, 4) and not table.flags.writeable
    u_o, omega_o = cfg.speed, cfg.speed / (2 * cfg.wheel_base)
    np.testing.assert_allclose(commands[FORWARD], [0.5 * u_o, 0.0, 0.0, u_o])
    np.testing.assert_allclose(commands[9 * (1 + 8 + 2) + 3 * 2 + 0], [0.0, 1.5 * u_o, omega_o, 0.5 * u_o])  # fast left
    np.testing.assert_allclose(commands[9 * 0 + 3 * 0 + 2], [0.0, 0.0, -omega_o, 1.5 * u_o])  # stop, turn right
    np.testing.assert_allclose(commands[9 * 7 + 3 * 1 + 1][:2], [0.0, -0.5 * u_o], atol=1e-15)  # slow right
    assert np.abs(table).max() <= 1.0
    # the wheels of the table give back each command's twist (no saturation at the defaults: 0.8 of 1.9 m/s at most)
    twists = geometry(cfg).twist_from_wheels(table[:, :3] * cfg.wheel_speed_limit)
    np.testing.assert_allclose(twists, commands[:, :3], atol=1e-12)
    assert np.abs(table[:, :3]).max() * cfg.wheel_speed_limit == pytest.approx(0.8)
    np.testing.assert_allclose((table[:, 3] + 1) / 2 * cfg.virtual_speed_limit, commands[:, 3])
    assert sorted(set(np.round(commands[:, 3], 12))) == pytest.approx([0.5 * u_o, u_o, 1.5 * u_o])


def test_the_wheel_limit_scales_a_command_and_s_dot_max_caps_the_virtual_speed():
    cfg = make_config(wheel_speed_limit=0.3, s_dot_max=0.5)  # u_o = 0.4: 1.5 u_o = 0.6 m/s needs more than 0.3
    table, commands = discrete_action_table(cfg), discrete_commands(cfg)
    assert np.abs(table[:, :3]).max() == pytest.approx(1.0)
    twists = geometry(cfg).twist_from_wheels(table[:, :3] * cfg.wheel_speed_limit)
    for twist, command in zip(twists, commands[:, :3]):  # the same direction of motion, never faster
        if np.any(command):
            scale = np.linalg.norm(twist) / np.linalg.norm(command)
            assert 0.0 < scale <= 1.0 + 1e-12
            np.testing.assert_allclose(twist, scale * command, atol=1e-12)
    assert commands[:, 3].max() == 0.5 and table[:, 3].max() == 1.0


def test_action_type_is_a_checked_config_field():
    assert make_config().action_type == "continuous"
    assert FormationConfig(action_type=np.str_("discrete")).action_type == "discrete"
    for bad in ("Discrete", "box", None, 1):
        with pytest.raises(ValueError, match="action_type"):
            make_config(action_type=bad)


def test_the_parallel_env_takes_indices_and_steps_their_continuous_actions():
    env = parallel_env(action_type="discrete")
    assert env.action_space("robot_0") == spaces.Discrete(153)
    assert parallel_env().action_table is None  # the default is continuous, unchanged
    parallel_api_test(env, num_cycles=200)
    parallel_seed_test(lambda: parallel_env(action_type="discrete"), num_cycles=50)
    reference = parallel_env()
    env.reset(seed=4)
    reference.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(30):
        picks = {a: int(rng.integers(N_ACTIONS)) for a in env.agents}
        picks["robot_1"] = np.int64(picks["robot_1"])  # numpy integers too
        obs, rew, term, trunc, info = env.step(picks)
        ref_obs, ref_rew, ref_term, ref_trunc, ref_info = reference.step(
            {a: env.action_table[k] for a, k in picks.items()}
        )
        for a in env.possible_agents:  # bit for bit: the table's rows are the continuous actions stepped
            np.testing.assert_array_equal(obs[a], ref_obs[a])
            assert (rew[a], term[a], trunc[a]) == (ref_rew[a], ref_term[a], ref_trunc[a])
            np.testing.assert_array_equal(info[a]["wheel_speeds"], ref_info[a]["wheel_speeds"])
        if not env.agents:
            break


def test_bools_are_indices_0_and_1_as_gymnasium_s_discrete_takes_them():
    env, reference = parallel_env(action_type="discrete"), parallel_env(action_type="discrete")
    env.reset(seed=0)
    reference.reset(seed=0)
    obs, *_ = env.step({"robot_0": True, "robot_1": False, "robot_2": True})
    ref_obs, *_ = reference.step({"robot_0": 1, "robot_1": 0, "robot_2": 1})
    for a in env.possible_agents:
        np.testing.assert_array_equal(obs[a], ref_obs[a])


def test_a_forward_action_moves_the_robot_ahead_at_half_the_speed():
    env = parallel_env(action_type="discrete", init_position_noise=0.0, init_heading_noise=0.0)
    env.reset(seed=0)
    for _ in range(3):
        *_, infos = env.step(dict.fromkeys(env.agents, FORWARD))
    for a in env.possible_agents:
        assert infos[a]["speed"] == pytest.approx(0.5 * env.config.speed)
        np.testing.assert_allclose(infos[a]["wheel_speeds"], env.action_table[FORWARD, :3] * 1.9)


@pytest.mark.parametrize("bad", [-1, 153, 2.0, np.float32(3), np.array([3]), "3", None])
def test_a_bad_index_is_a_value_error_naming_the_agent_and_changes_nothing(bad):
    env = parallel_env(action_type="discrete")
    env.reset(seed=0)
    before = env.state()
    with pytest.raises(ValueError, match=r"actions\['robot_2'\]: expected an integer in \[0, 153\)"):
        env.step({"robot_0": 0, "robot_1": 5, "robot_2": bad})
    np.testing.assert_array_equal(env.state(), before)
    with pytest.raises(ValueError, match="missing action"):
        env.step({"robot_0": 0})


def test_the_aec_form_asserts_discrete_actions():
    api_test(formation_env.env(action_type="discrete", max_steps=40), num_cycles=100)
    aec = formation_env.env(action_type="discrete")
    aec.reset(seed=0)
    with pytest.raises(AssertionError):
        aec.step(153)


def test_the_gymnasium_view_is_multi_discrete():
    env = gymnasium.make(ENV_ID, action_type="discrete")
    assert env.action_space == spaces.MultiDiscrete([153, 153, 153])
    gym_check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=0)
    _, reward, *_ = env.step(np.array([FORWARD] * 3))
    assert np.isfinite(reward)
    with pytest.raises(ValueError, match="3 action indices"):
        env.step(np.zeros(12))
    with pytest.raises(ValueError, match="expected an integer"):
        env.step(np.array([0, 1.5, 2]))


def test_the_vector_env_takes_indices_and_steps_as_the_single_views():
    kwargs = {"action_type": "discrete", "max_steps": 20}
    vec = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    sync = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync", **kwargs)
    assert vec.single_action_space == spaces.MultiDiscrete([153, 153, 153])
    # batched as Gymnasium's batch_space batches a MultiDiscrete: an integer box
    assert vec.action_space == spaces.Box(0, 152, (3, 3), np.int64) == sync.action_space
    obs, _ = vec.reset(seed=1)
    ref, _ = sync.reset(seed=1)
    np.testing.assert_array_equal(obs, ref)
    rng = np.random.default_rng(0)
    for _ in range(45):  # through NEXT_STEP autoresets
        actions = rng.integers(N_ACTIONS, size=(3, 3))
        got, want = vec.step(actions), sync.step(actions)
        for g, w in zip(got[:4], want[:4]):
            np.testing.assert_allclose(g, w, rtol=1e-6, atol=1e-6)
    for bad in (np.full((3, 3), 153), np.zeros((3, 3)), np.zeros((3, 12), dtype=np.int64)):
        with pytest.raises(ValueError, match="action indices"):
            vec.step(bad)
    vec.close()
    sync.close()


def test_a_batch_of_a_pool_looks_up_each_copy_s_own_table():
    pool = [make_config(action_type="discrete"), make_config(action_type="discrete", speed=0.3)]
    batch = FormationBatch(pool, 2)
    assert batch.action_tables.shape == (2, 153, 4)
    got = batch.look_up(np.full((2, 3), FORWARD))
    np.testing.assert_array_equal(got[0], np.tile(discrete_action_table(pool[0])[FORWARD], (3, 1)))
    np.testing.assert_array_equal(got[1], np.tile(discrete_action_table(pool[1])[FORWARD], (3, 1)))
    with pytest.raises(ValueError, match=r"config\[1\]\.action_type"):
        FormationBatch([pool[0], make_config(speed=0.3)], 2)
    with pytest.raises(ValueError, match="continuous"):
        FormationBatch(make_config(), 1).look_up(np.zeros((1, 3), dtype=np.int64))


def test_torchrl_env_has_a_categorical_action_spec():
    pytest.importorskip("torchrl")
    import torch
    from torchrl.data import Categorical
    from torchrl.envs.utils import check_env_specs

    from formation_env.torchrl_env import GROUP, FormationTorchRLEnv

    env = FormationTorchRLEnv(2, action_type="discrete", max_steps=30)
    spec = env.action_spec[GROUP, "action"]
    assert isinstance(spec, Categorical) and spec.shape == (2, 3) and spec.space.n == 153
    check_env_specs(env, seed=0)
    frames = env.rollout(40, break_when_any_done=False)
    assert frames[GROUP, "action"].dtype == torch.int64 and torch.isfinite(frames["next", GROUP, "reward"]).all()


def test_sb3_dqn_on_the_shared_policy_vec_env():
    dqn = pytest.importorskip("stable_baselines3").DQN
    from baselines.vec_env import SharedPolicyVecEnv

    venv = SharedPolicyVecEnv(lambda: parallel_env(action_type="discrete", max_steps=30), n_envs=2)
    assert venv.action_space == spaces.Discrete(153) and venv.num_envs == 6
    model = dqn("MlpPolicy", venv, learning_starts=60, train_freq=10, buffer_size=1000, batch_size=32, seed=0)
    model.learn(total_timesteps=600)
    assert model.num_timesteps == 600 and model._n_updates > 0
    venv.close()
