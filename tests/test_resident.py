"""Resident workers of the episode step: the same results as one thread, asleep or awake, and their lifecycle."""

import copy
import dataclasses
import gc
import pickle
import threading
import time

import numpy as np
import pytest

from formation_env import make_config
from formation_env.batch import FormationBatch
from formation_env.core import resident, threads
from formation_env.core.claims import next_range
from formation_env.core.resident import Residents, enter, leave, wait_for_step
from formation_env.splits import train_pool

BIG = 3 * threads.MIN_COPIES_PER_THREAD + 7  # two threads' worth, not a whole number of chunks


@pytest.fixture
def two_threads():
    threads.set_threads(2)
    yield
    threads.set_threads(None)


def episode_run(batch: FormationBatch, steps: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    seen = []
    for _ in range(steps):
        batch.step_episodes(rng.uniform(-1, 1, (batch.batch, batch.n, 4)))
        seen += [batch.obs.copy(), batch.reward_sum.copy(), batch.restart.copy(), batch.info_block()]
    return seen


def fresh_batch(seed: int = 3) -> FormationBatch:
    batch = FormationBatch(make_config(max_steps=25), BIG)
    batch.reset(seeds=list(range(seed, seed + BIG)))
    return batch


@pytest.mark.parametrize("spin", [resident.SPIN_SECONDS, 0.0])
def test_residents_give_the_one_thread_results_across_autoresets_awake_or_asleep(two_threads, monkeypatch, spin):
    """With no spin the residents sleep after every step and each step wakes them."""
    monkeypatch.setattr(resident, "SPIN_SECONDS", spin)
    batch = fresh_batch()
    got = episode_run(batch, 60)
    assert batch.sim._residents is not None and all(t.is_alive() for t in batch.sim._residents._threads)
    threads.set_threads(1)
    want = episode_run(fresh_batch(), 60)
    for k, (a, b) in enumerate(zip(got, want)):
        np.testing.assert_array_equal(a, b, err_msg=f"output {k}")
    assert np.concatenate(got[2::4]).any()  # autoresets happened


@pytest.mark.parametrize("n_threads", [2, 3])
def test_residents_of_a_pool_batch_give_the_one_thread_results(n_threads):
    """Copies on the scenarios of a pool (``assignment="cycle"``): the pooled episode kernel on residents."""
    pool = [dataclasses.replace(s.config(), max_steps=20) for s in train_pool(5, 3, first_seed=0)]
    runs = []
    for threads_now in (n_threads, 1):
        threads.set_threads(threads_now)
        try:
            batch = FormationBatch(pool, BIG)
            batch.reset(seeds=list(range(BIG)))
            runs.append(episode_run(batch, 45))
            assert (batch.sim._residents is not None) == (threads_now > 1)
        finally:
            threads.set_threads(None)
    for k, (a, b) in enumerate(zip(*runs)):
        np.testing.assert_array_equal(a, b, err_msg=f"output {k}")
    assert np.concatenate(runs[1][2::4]).any()  # autoresets happened


def test_residents_stop_with_their_batch(two_threads):
    batch = fresh_batch()
    episode_run(batch, 2)
    workers = list(batch.sim._residents._threads)
    assert all(t.is_alive() for t in workers)
    del batch
    gc.collect()
    for t in workers:
        t.join(timeout=10)
    assert not any(t.is_alive() for t in workers)


@pytest.mark.parametrize("duplicate", [copy.deepcopy, lambda b: pickle.loads(pickle.dumps(b))])
def test_a_copy_of_a_batch_with_residents_steps_on_residents_of_its_own(two_threads, duplicate):
    batch = fresh_batch()
    episode_run(batch, 3)
    twin = duplicate(batch)
    assert twin.sim._residents is None
    got, want = episode_run(twin, 20, seed=9), episode_run(batch, 20, seed=9)
    assert twin.sim._residents is not batch.sim._residents
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)


def _claim_all(claims, step, seen, pause=0.0):
    lo, hi = next_range(claims, step, 0, 0)
    while lo < hi:
        if pause:
            time.sleep(pause)  # the GIL is free meanwhile
        seen.append((lo, hi))
        lo, hi = next_range(claims, step, lo, hi)


def _arrays():
    return np.zeros((BIG, 3, 4)), np.zeros((BIG, 3, 2), np.float32), np.zeros((2, BIG, 3))


def test_the_caller_waits_for_a_resident_that_is_held_up_and_each_copy_runs_once_per_step():
    """A Python resident that sleeps in each chunk: the step returns only when its chunks are done."""
    seen: list[tuple[int, int]] = []

    def slow_loop(mailbox, claims, spins, last):  # the compiled loops' protocol, in Python
        while True:
            step = wait_for_step(mailbox, last, spins)
            if step < 0 or step == last:
                return step
            enter(mailbox)
            _claim_all(claims, step, seen, pause=0.02)
            leave(mailbox)
            last = step

    crew = Residents(slow_loop, 1, threads.CHUNK, BIG, (), ())
    crew.step_count = resident._MAX_STEP - 1  # the generations wrap round on the way
    try:
        for step in range(1, 4):
            seen.clear()
            crew.run(lambda claims, actions: _claim_all(claims, int(claims[4]), seen), *_arrays())
            covered = np.concatenate([np.arange(lo, hi) for lo, hi in sorted(seen)])
            np.testing.assert_array_equal(covered, np.arange(BIG), err_msg=f"step {step}")
    finally:
        crew.stop()


def test_an_interrupted_step_returns_only_once_no_resident_writes_into_it():
    """Ctrl-C in the caller's share: the step closes to further claims and waits for the resident's chunk."""
    finished_at: list[float] = []

    def slow_loop(mailbox, claims, spins, last):
        while True:
            step = wait_for_step(mailbox, last, spins)
            if step < 0 or step == last:
                return step
            enter(mailbox)
            lo, hi = next_range(claims, step, 0, 0)
            while lo < hi:
                time.sleep(0.1)
                finished_at.append(time.perf_counter())
                lo, hi = next_range(claims, step, lo, hi)
            leave(mailbox)
            last = step

    def interrupted(claims, actions):
        time.sleep(0.02)  # the resident has taken its first chunk by now
        raise KeyboardInterrupt

    crew = Residents(slow_loop, 1, threads.CHUNK, BIG, (), ())
    try:
        crew.run(lambda claims, actions: None, *_arrays())  # a whole step on the resident: compiled, and spinning
        finished_at.clear()
        with pytest.raises(KeyboardInterrupt):
            crew.run(interrupted, *_arrays())
        raised_at = time.perf_counter()
        assert finished_at and all(t <= raised_at for t in finished_at)  # its chunks finished before the raise
        count = len(finished_at)
        time.sleep(0.3)
        assert len(finished_at) == count  # and none claimed after it
    finally:
        crew.stop()


def test_a_failed_resident_is_raised_by_the_step():
    def broken_loop(mailbox, claims, spins, last):
        raise ValueError("resident broke")

    crew = Residents(broken_loop, 1, threads.CHUNK, BIG, (), ())
    try:
        with pytest.raises(RuntimeError, match="resident worker thread") as info:
            for _ in range(100):  # the resident fails on its first call; the next step raises
                crew.run(lambda claims, actions: _claim_all(claims, int(claims[4]), []), *_arrays())
                time.sleep(0.01)
        assert isinstance(info.value.__cause__, ValueError)
    finally:
        crew.stop()


def test_residents_are_rebuilt_when_the_batch_arrays_change(two_threads):
    batch = fresh_batch()
    episode_run(batch, 2)
    first = batch.sim._residents
    batch.sim._args = (None, ())  # as if stepping into new output arrays
    batch.out = batch.sim.new_output()
    episode_run(batch, 2)
    assert batch.sim._residents is not first
    for t in first._threads:
        t.join(timeout=10)
    assert not any(t.is_alive() for t in first._threads)
    assert threading.active_count() < 50
