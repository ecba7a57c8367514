"""Large batches on threads, and the bit-for-bit shortcuts of the kernels (wraps, reset draws)."""

import multiprocessing
import subprocess
import sys
import threading
import time

import gymnasium as gym
import numba
import numpy as np
import pytest
from test_core import trajectory
from test_vector import assert_same, rollout

import formation_env
from formation_env import make_config
from formation_env.core.model.kinematics import wrap_angle, wrap_angle1
from formation_env.core.model.path_tables import wrap_ds, wrap_s
from formation_env.core.runtime import threads
from formation_env.core.runtime.claims import next_range
from formation_env.core.sim import FormationSim


@pytest.fixture
def thread_count(monkeypatch):
    """Set the thread limit for one test, then give it back to NUMBA_NUM_THREADS.

    The limit is not capped by the machine's CPUs here: three threads on two cores still test the
    claims of a third thread.
    """
    import os

    monkeypatch.setattr(threads, "_usable", (os.getpid(), 64))
    yield threads.set_threads
    threads.set_threads(None)


def test_threads_per_batch_follow_the_limit_and_the_batch_size(thread_count):
    assert threads.threads_for(1) == 1
    assert threads.threads_for(10_000) == numba.config.NUMBA_NUM_THREADS
    thread_count(3)
    assert threads.threads_for(2 * threads.MIN_COPIES_PER_THREAD) == 2
    assert threads.threads_for(10_000) == 3
    thread_count(1)
    assert threads.threads_for(10_000) == 1
    with pytest.raises(ValueError, match="threads"):
        thread_count(0)


BIG = 3 * threads.MIN_COPIES_PER_THREAD + 5  # three threads' worth, in parts of unequal size


def threaded_trajectory(n_threads: int, scenario: str) -> dict[str, np.ndarray]:
    """Steps of ``BIG`` copies on ``n_threads`` threads, with a partial reset of every third copy midway."""
    threads.set_threads(n_threads)
    cfg = make_config(scenario)
    sim = FormationSim(cfg, batch=BIG)
    rng = np.random.default_rng(3)
    states = sim.initial_states([np.random.default_rng(s) for s in range(sim.batch)])
    actions = rng.uniform(-1, 1, (30, sim.batch, cfg.n_robots, 4))
    first = trajectory(sim, states, actions[:15])
    again = sim.initial_states([np.random.default_rng(100 + s) for s in range(0, sim.batch, 3)])
    copies = np.arange(0, sim.batch, 3)
    reset = [x[copies] for x in sim.reset(again, out=sim.new_output(), copies=copies)]  # the others: not written
    rest = [[x.copy() for x in sim.step(a)] for a in actions[15:]]
    second = {name: np.stack([r[k] for r in rest]) for k, name in enumerate(type(sim.new_output())._fields)}
    return {**{f"first/{k}": v for k, v in first.items()}, **{f"second/{k}": v for k, v in second.items()}} | {
        f"reset/{k}": v for k, v in zip(type(sim.new_output())._fields, reset)
    }


@pytest.mark.parametrize("scenario", ["paper-triangle", "figure8-column"])
def test_a_batch_on_threads_equals_one_thread_bit_for_bit(thread_count, scenario):
    one, three = threaded_trajectory(1, scenario), threaded_trajectory(3, scenario)
    assert threads.threads_for(BIG) == 3
    assert one.keys() == three.keys()
    for name in one:
        np.testing.assert_array_equal(three[name], one[name], err_msg=name)
    assert not np.array_equal(one["first/obs"][:, 0], one["first/obs"][:, -1])  # the copies differ


def test_make_vec_on_threads_equals_sync_across_autoresets(thread_count):
    thread_count(2)
    n = 2 * threads.MIN_COPIES_PER_THREAD + 3
    batched = rollout("vector_entry_point", n=n, steps=40, max_steps=20)
    assert_same(batched, rollout("sync", n=n, steps=40, max_steps=20))
    assert np.array([s[2] for s in batched[1:]]).any()  # autoresets happened


def _step_in_child(queue) -> None:
    envs = gym.make_vec(formation_env.ENV_ID, num_envs=4 * threads.MIN_COPIES_PER_THREAD)
    envs.reset(seed=0)
    queue.put(float(envs.step(np.zeros(envs.action_space.shape, np.float32))[1].sum()))


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="needs fork")
def test_a_forked_child_makes_its_own_worker_threads(thread_count):
    thread_count(2)
    envs = gym.make_vec(formation_env.ENV_ID, num_envs=4 * threads.MIN_COPIES_PER_THREAD)
    envs.reset(seed=0)
    expected = float(envs.step(np.zeros(envs.action_space.shape, np.float32))[1].sum())  # the pool exists now
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_step_in_child, args=(queue,))
    child.start()
    child.join(timeout=120)
    assert child.exitcode == 0
    assert queue.get(timeout=1) == expected


def test_reset_draws_are_the_uniform_draws_of_a_single_env():
    """One ``random(4N)`` per copy, scaled, is bit for bit ``uniform(-w, w, N)`` then ``uniform(-1, 1, (N, 3))``."""
    cfg = make_config("ellipse-chain-6", init_s_noise=0.37, init_position_noise=0.21, init_heading_noise=0.4)
    sim = FormationSim(cfg, batch=1)
    gens = [np.random.default_rng(seed) for seed in range(50)]
    poses, s = sim.initial_arrays(gens)
    for seed in range(50):
        rng = np.random.default_rng(seed)
        w, n = cfg.init_s_noise, cfg.n_robots
        ds, unit = rng.uniform(-w, w, n), rng.uniform(-1.0, 1.0, (n, 3))
        np.testing.assert_array_equal(s[seed], sim.path.wrap(cfg.start_s + sim._formation_positions + ds))
        ref = sim.path.evaluate(s[seed])
        expected = np.stack([ref[:, 0] - sim.q * np.sin(ref[:, 2]), ref[:, 1] + sim.q * np.cos(ref[:, 2])], axis=-1)
        np.testing.assert_allclose(poses[seed, :, :2], expected + unit[:, :2] * cfg.init_position_noise, atol=1e-12)
        assert gens[seed].random() == rng.random()  # both read the stream as far


@numba.njit
def _wraps(a, length):
    out = np.empty((a.shape[0], 4))
    for k in range(a.shape[0]):
        out[k, 0] = wrap_angle1(a[k])
        out[k, 1] = wrap_s(length, True, a[k])
        out[k, 2] = wrap_ds(length, True, a[k])
        out[k, 3] = wrap_s(length, False, a[k])
    return out


def test_the_scalar_wraps_are_the_modulo_bit_for_bit():
    length = 7.25
    # the ends of each shortcut: x in (0, w), [w, 2w), [-w, 0) of the modulo, for angles (w = 2 pi, x = a + pi),
    # arc lengths (w = L, x = s) and arc-length differences (w = L, x = ds + L / 2)
    edges = [0.0, -0.0, np.pi, -np.pi, 2 * np.pi, 3 * np.pi, -3 * np.pi, 5 * np.pi, -5 * np.pi]
    edges += [length, -length, 2 * length, -2 * length, 0.5 * length, -0.5 * length, 1.5 * length, -1.5 * length]
    a = np.concatenate([edges, np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf)])
    a = np.concatenate([a, np.random.default_rng(0).uniform(-30, 30, 1000), [np.inf, np.nan]])
    got = _wraps(a, length)
    with np.errstate(invalid="ignore"):
        expected = [wrap_angle(a), np.mod(a, length), np.mod(a + 0.5 * length, length) - 0.5 * length]
    for col, want in enumerate(expected):
        np.testing.assert_array_equal(np.signbit(got[:, col]), np.signbit(want))  # -0.0 stays -0.0
        np.testing.assert_array_equal(got[:, col], want)
    np.testing.assert_array_equal(got[:, 3], np.clip(a, 0.0, length))


def _recording_kernel(seen, fail_at=None, stall_at=None):
    """A Python kernel of the claims protocol that records the chunks it finished (thread, lo, hi)."""

    def kernel(claims):
        lo, hi = next_range(claims, 0, 0)
        while lo < hi:
            if lo == fail_at:
                raise RuntimeError(f"chunk {lo} failed")
            if lo == stall_at:
                time.sleep(0.2)  # far beyond the caller's spin: it blocks until this chunk is done
            seen.append((threading.get_ident(), lo, hi))
            lo, hi = next_range(claims, lo, hi)

    return kernel


@pytest.mark.parametrize("stall_at", [None, 0, threads.CHUNK])
def test_every_copy_is_claimed_once_and_the_call_waits_for_the_last(thread_count, stall_at):
    thread_count(2)
    batch = 4 * threads.MIN_COPIES_PER_THREAD + 1
    seen = []
    threads.run_on_ranges(_recording_kernel(seen, stall_at=stall_at), batch)
    covered = np.concatenate([np.arange(lo, hi) for _, lo, hi in sorted(seen, key=lambda c: c[1])])
    np.testing.assert_array_equal(covered, np.arange(batch))  # the stalled chunk included
    assert max(hi - lo for _, lo, hi in seen) == threads.CHUNK


def test_a_thread_that_raises_leaves_its_chunks_to_the_others_and_the_error_reaches_the_caller(thread_count):
    thread_count(2)
    batch = 4 * threads.MIN_COPIES_PER_THREAD + 1
    seen = []
    with pytest.raises(RuntimeError, match="chunk 0 failed"):
        threads.run_on_ranges(_recording_kernel(seen, fail_at=0), batch)
    covered = np.concatenate([np.arange(lo, hi) for _, lo, hi in sorted(seen, key=lambda c: c[1])])
    np.testing.assert_array_equal(covered, np.arange(threads.CHUNK, batch))  # every other chunk, once


def test_one_thread_claims_the_whole_batch_at_once(thread_count):
    thread_count(1)
    seen = []
    threads.run_on_ranges(_recording_kernel(seen), 1000)
    assert [(lo, hi) for _, lo, hi in seen] == [(0, 1000)]


def test_a_call_interrupted_while_waiting_returns_only_once_no_thread_writes_into_it(thread_count):
    """Ctrl-C (here an alarm) while the caller waits for a worker's slow chunk: that chunk finishes first."""
    import signal

    thread_count(2)
    done: list[tuple[int, float]] = []
    main = threading.get_ident()

    def kernel(claims):
        lo, hi = next_range(claims, 0, 0)
        while lo < hi:
            # the worker's chunk outlasts the alarm; the caller's are slow enough for the worker to join
            time.sleep(0.4 if threading.get_ident() != main else 0.005)
            done.append((lo, time.perf_counter()))
            lo, hi = next_range(claims, lo, hi)

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.15)
        with pytest.raises(KeyboardInterrupt):
            threads.run_on_ranges(kernel, 4 * threads.MIN_COPIES_PER_THREAD + 1)
        raised_at = time.perf_counter()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert all(t <= raised_at for _, t in done)
    count = len(done)
    time.sleep(0.5)
    assert len(done) == count  # nothing claimed after the call returned


CONCURRENT = """
import threading
import numpy as np
import gymnasium
import formation_env

envs = gymnasium.make_vec(formation_env.ENV_ID, num_envs=4096, vectorization_mode="vector_entry_point")
envs.reset(seed=0)
actions = np.zeros(envs.action_space.shape, dtype=np.float32)
refused, errors, start = [], [], threading.Barrier(2)

def hammer():
    try:
        steps()
    except BaseException as e:  # a thread's failure fails the script, below
        errors.append(e)

def steps():
    start.wait()
    for _ in range(200):
        try:
            obs = envs.step(actions)[0]
        except RuntimeError as e:
            assert "two threads at once" in str(e), e
            refused.append(1)
        else:
            assert np.isfinite(obs).all()

workers = [threading.Thread(target=hammer) for _ in range(2)]
for w in workers:
    w.start()
for w in workers:
    w.join()
assert not errors, errors
state = envs.unwrapped.batch.sim.state()
assert np.isfinite(state).all()
print("refused", len(refused))
"""


def test_two_python_threads_stepping_one_batch_get_an_error_not_a_crash():
    """Misuse, made safe: before the guard this crashed the interpreter (SIGSEGV, heap corruption) or left NaN."""
    proc = subprocess.run([sys.executable, "-c", CONCURRENT], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert int(proc.stdout.split()[-1]) > 0  # the threads did collide, and the second was refused


def test_threads_never_exceed_the_usable_cpus(thread_count, monkeypatch):  # the fixture's cap replaced below
    """NUMBA_NUM_THREADS=32 on 2 cores made a 4,096-copy step 3x slower: the usable CPUs cap the threads."""
    import os

    monkeypatch.setattr(threads, "_usable", (os.getpid(), 2))
    thread_count(32)
    assert threads.threads_for(4096) == 2
    monkeypatch.setattr(threads, "_usable", (os.getpid(), 1))
    assert threads.threads_for(4096) == 1
    assert threads._quota_v2("150000 100000\n", "") == 1.5  # a container's quota of 1.5 CPUs: 2 threads
    assert threads._quota_v2("max 100000\n", "") is None
    assert 1 <= threads.usable_cpus() <= (os.cpu_count() or 1)


def test_a_call_interrupted_while_handing_out_work_returns_only_once_no_thread_writes_into_it(
    thread_count, monkeypatch
):
    """Ctrl-C right after the jobs are queued, before the caller's own share: the worker's chunk finishes first."""
    thread_count(2)
    done: list[float] = []
    main = threading.get_ident()
    claimed = threading.Event()  # a worker is inside a chunk
    real_submit = threads._submit

    def submit_then_interrupt(n, work, queued):
        real_submit(n, work, queued)
        assert claimed.wait(30)  # the interrupt lands while the worker holds a chunk
        raise KeyboardInterrupt

    def kernel(claims):
        lo, hi = next_range(claims, 0, 0)
        while lo < hi:
            if threading.get_ident() != main:
                claimed.set()
            time.sleep(0.2)
            done.append(time.perf_counter())
            lo, hi = next_range(claims, lo, hi)

    monkeypatch.setattr(threads, "_submit", submit_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        threads.run_on_ranges(kernel, 4 * threads.MIN_COPIES_PER_THREAD + 1)
    raised_at = time.perf_counter()
    assert done and all(t <= raised_at for t in done)  # the worker's chunk ended before the call raised
    count = len(done)
    time.sleep(0.5)
    assert len(done) == count  # and it claimed nothing after
