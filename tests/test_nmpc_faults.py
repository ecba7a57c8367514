"""The NMPC under faults: bad observations, raising solvers, dead and stalled workers, and the
communication and timing faults of controllers.nmpc.comm_faults (bursts, switching topology, asynchrony)."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from controllers.nmpc import DistributedNMPC, Message, Network
from controllers.nmpc.comm_faults import BurstChannel, SwitchingTopology, UpdateSchedule
from formation_env import parallel_env
from formation_env.rollout import run_episode


def finite_in_range(actions):
    return all(a.shape == (4,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0) for a in actions.values())


def loop(env, policy, steps, seed=0, before=None):
    obs, _ = env.reset(seed=seed)
    policy.reset(seed=seed)
    for k in range(steps):
        if before is not None:
            obs = before(k, obs)
        actions = policy.act(obs)
        assert finite_in_range(actions)
        obs, *_ = env.step(actions)
    return obs


def test_nonfinite_observations_fall_back_to_the_shifted_plan_and_are_counted():
    env = parallel_env(max_steps=40)
    policy = DistributedNMPC(env)
    bad = {5: np.nan, 6: np.inf, 7: -np.inf}

    def poison(k, obs):
        obs = {a: o.copy() for a, o in obs.items()}
        if k in bad:
            obs["robot_1"][0] = bad[k]
        if k == 0:
            obs["robot_2"][:] = np.nan  # no plan yet: rest
        return obs

    loop(env, policy, 30, before=poison)
    stats = policy.stats
    assert stats["robot_1"]["nonfinite_observations"] == 3
    assert stats["robot_2"]["nonfinite_observations"] == 1
    assert stats["robot_0"]["nonfinite_observations"] == 0
    # fed directly: every field NaN or inf, or the wrong shape, for every robot
    obs, _ = env.reset(seed=1)
    policy.reset(seed=1)
    policy.act(obs)
    for value in (np.nan, np.inf):
        assert finite_in_range(policy.act({a: np.full_like(o, value) for a, o in obs.items()}))
    assert finite_in_range(policy.act({a: np.zeros(2) for a in obs}))
    # a robot without a plan rests (wheels and virtual vehicle stopped)
    policy.reset(seed=1)
    rest = policy.act({a: np.full_like(o, np.nan) for a, o in obs.items()})
    np.testing.assert_array_equal(rest["robot_0"], [0.0, 0.0, 0.0, -1.0])


class Weird(Exception):
    pass


@pytest.mark.parametrize("error", [ValueError, ZeroDivisionError, KeyError, Weird, MemoryError])
def test_any_solver_exception_falls_back_and_is_counted(monkeypatch, error):
    env = parallel_env(max_steps=12)
    policy = DistributedNMPC(env)

    def broken(*args, **kwargs):
        raise error("boom")

    for r in policy.robots:
        monkeypatch.setattr(r.problem, "solve", broken)
    loop(env, policy, 12)
    assert all(s["solver_exceptions"] == 12 and s["failures"] == 12 for s in policy.stats.values())


def test_nan_solutions_never_reach_the_env(monkeypatch):
    env = parallel_env(max_steps=12)
    policy = DistributedNMPC(env)
    real = policy.robots[0].problem.solve

    def nan_plan(*args, **kwargs):
        sol = real(*args, **kwargs)
        sol.z[:] = np.nan
        return sol

    monkeypatch.setattr(policy.robots[0].problem, "solve", nan_plan)
    loop(env, policy, 12)
    assert sum(s["nonfinite_actions"] for s in policy.stats.values()) > 0


def test_stale_messages_are_extrapolated_at_the_reference_speed_and_counted():
    net = Network([[1], [0]], delay=3, seed=0)
    net.send(Message(0, 1, np.array([1.0, 1.1, 1.2, 1.3])), now=0)
    net.deliver(now=3)
    got = net.received(1, now=3, horizon=3, step=0.05)
    np.testing.assert_allclose(got[0], [1.2, 1.3, 1.35, 1.4])
    assert net.counters["stale_uses"] == 1 and net.received(0, 3, 3, 0.05) == {}
    assert net.counters["missing_uses"] == 1


def test_burst_channel_has_the_stationary_share_and_mean_length():
    ch = BurstChannel(burst_loss=0.3, burst_length=5.0)
    ch.reset(np.random.default_rng(0))
    lost = np.array([ch.drops(0, 1) for _ in range(40_000)])
    assert abs(lost.mean() - 0.3) < 0.03
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0])))[::2]
    assert abs(runs.mean() - 5.0) < 0.5 and ch.bursts == len(runs)
    with pytest.raises(ValueError, match="burst_loss"):
        BurstChannel(burst_loss=0.6, burst_length=1.0)  # p_gb would exceed 1
    with pytest.raises(ValueError, match="burst_length"):
        BurstChannel(burst_loss=0.1, burst_length=0.5)


def test_network_bursts_and_topology_are_seeded_and_counted():
    def run(episode, **kw):
        net = Network([[1], [0, 2], [1]], burst_loss=0.3, burst_length=4, edge_down=0.3, **kw)
        net.reset(episode)
        for k in range(300):
            for i in range(3):
                net.send(Message(i, k, np.zeros(2)), now=k)
        return net.counters

    a, b, c = run(1), run(1), run(2)
    assert a == b and a != c
    assert a["bursts"] > 0 and a["dropped_burst"] > 0 and a["edges_down"] > 0 and a["dropped_topology"] > 0
    assert a["dropped"] == a["dropped_loss"] + a["dropped_burst"] + a["dropped_topology"]
    assert run(5, seed=9) == run(6, seed=9)  # an explicit seed wins over the episode's


def test_switching_topology_keeps_the_union_graph_connected():
    topo = SwitchingTopology([[1], [0, 2], [1]], edge_down=0.9, max_down=3)
    topo.reset(np.random.default_rng(0))
    history = []
    for k in range(2000):
        topo.advance(k)
        down = {e for e in topo.edges if topo.is_down(*e)}
        assert down != set(topo.edges)  # never the whole spanning tree at once
        history.append(down)
    for k in range(len(history) - 3):  # every edge up at least once in any max_down + 1 periods
        window = history[k : k + 4]
        assert all(any(e not in d for d in window) for e in topo.edges)
    assert topo.edges_down > 1000


def test_update_schedule_own_periods_skips_and_jitter():
    env = parallel_env(max_steps=30)
    sched = UpdateSchedule(update_every=(1, 2, 3), skip=0.2, jitter=0.5)
    policy = DistributedNMPC(env, schedule=sched)
    loop(env, policy, 30, seed=4)
    stats = policy.stats
    solves = [s["solves"] for s in stats.values()]
    assert solves[0] > solves[1] > solves[2] > 0
    assert stats["robot_0"]["idle_periods"] == 0 and stats["robot_2"]["idle_periods"] == 20
    assert sum(s["skipped_updates"] for s in stats.values()) == sched.skipped > 0
    first = [s["skipped_updates"] for s in stats.values()]
    policy.clear_stats()
    loop(env, policy, 30, seed=4)
    assert [s["skipped_updates"] for s in policy.stats.values()] == first  # seeded by the reset
    with pytest.raises(ValueError, match="update_every"):
        DistributedNMPC(env, schedule=UpdateSchedule(update_every=(1, 2)))
    with pytest.raises(ValueError, match="jitter"):
        UpdateSchedule(jitter=1.0)
    with pytest.raises(ValueError, match="deadline"):
        DistributedNMPC(env, deadline=0)


def test_jitter_changes_the_measurement_and_compensation_uses_the_plan():
    def rms(**kw):
        env = parallel_env(max_steps=60)
        policy = DistributedNMPC(env, schedule=UpdateSchedule(**kw))
        return run_episode(env, policy, seed=1).summary(settle=4.0)["formation_error_rms"]

    plain, raw, compensated = rms(), rms(jitter=0.5, compensate=False), rms(jitter=0.5)
    assert raw != plain and compensated != plain and raw != compensated
    assert compensated < raw


# ------------------------------------------------------------------ worker processes
def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead too
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


@pytest.mark.slow
def test_a_killed_worker_is_counted_replaced_and_later_updates_solve_again():
    env = parallel_env(max_steps=60)
    policy = DistributedNMPC(env, workers=2)
    try:
        victim = policy._pool.pids[0]

        def kill(k, obs):
            if k == 10:
                os.kill(victim, signal.SIGKILL)
                time.sleep(0.2)
            elif k > 10:
                time.sleep(0.12)  # real time: the replacement builds its solvers meanwhile
            return obs

        loop(env, policy, 60, before=kill)
        stats = policy.fault_stats
        assert stats["worker_failures"] >= 1 and stats["worker_deaths"] == 1 and stats["worker_restarts"] == 1
        assert victim not in policy._pool.pids
        assert np.isfinite(policy.robots[0].costs[-10:]).all()  # robot 0 (worker 0) solves again
    finally:
        policy.close()


@pytest.mark.slow
def test_a_stalled_worker_misses_the_deadline_and_act_returns():
    env = parallel_env(max_steps=20)
    policy = DistributedNMPC(env, workers=2, deadline=0.3)
    try:
        obs, _ = env.reset(seed=0)
        policy.reset(seed=0)
        obs, *_ = env.step(policy.act(obs))
        stalled = policy._pool.pids[1]
        os.kill(stalled, signal.SIGSTOP)
        start = time.monotonic()
        actions = policy.act(obs)
        assert time.monotonic() - start < 3.0 and finite_in_range(actions)  # 10x the deadline: it was not waited for
        assert policy.fault_stats["worker_timeouts"] == 1 and policy.stats["robot_1"]["worker_failures"] == 1
        time.sleep(0.2)
        assert not alive(stalled)
    finally:
        policy.close()


@pytest.mark.slow
def test_workers_die_with_their_parent():
    script = textwrap.dedent("""
        import sys, time
        from formation_env import parallel_env
        from controllers.nmpc import DistributedNMPC
        policy = DistributedNMPC(parallel_env(), workers=2)
        print(*policy._pool.pids, flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()}
    )
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2 and all(alive(p) for p in pids)
    proc.kill()
    proc.wait()
    end = time.monotonic() + 5.0
    while time.monotonic() < end and any(alive(p) for p in pids):
        time.sleep(0.1)
    assert not any(alive(p) for p in pids)
