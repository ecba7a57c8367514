"""Scenario families and their splits: seeded, plain data, consistent geometry, and a test suite that cannot drift."""

import json

import numpy as np
import pytest

from controllers import FeedbackPolicy
from formation_env import Scenario, generate
from formation_env.families import DEGREE, FAMILIES, GRAPHS, OFFSET_MARGIN, SPEEDS
from formation_env.splits import (
    TEST_SEED_BASE,
    VALIDATION_SEED_BASE,
    build_suite,
    load_suite,
    suite_file,
    suite_text,
    train_scenario,
)


@pytest.fixture(scope="module")
def suite():
    return load_suite("test")


def test_generation_is_deterministic_per_seed_and_varies_across_seeds():
    assert generate(None, 7) == generate(None, 7)
    assert generate("circle", 7, 5) == generate("circle", 7, 5)
    drawn = [generate(None, s) for s in range(40)]
    assert {s.family for s in drawn} == set(FAMILIES)
    assert {s.graph for s in drawn} == set(GRAPHS)
    assert {s.n_robots for s in drawn} == set(range(3, 9))
    assert len({s.to_json() for s in drawn}) == 40


@pytest.mark.parametrize("family", FAMILIES)
def test_scenario_round_trips_through_json_and_prints(family):
    s = generate(family, 11, 8)
    back = Scenario.from_json(s.to_json())
    assert back == s and back.to_json() == s.to_json()
    assert Scenario.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    text = str(s)
    assert s.name in text and "8 robots" in text and s.graph in text


@pytest.mark.parametrize("seed", range(24))
def test_geometry_is_consistent(seed):
    s = generate(None, seed)
    cfg = s.config()  # FormationConfig checks the graph (connected, cycle-consistent) and the offsets
    path = cfg.resolved_path
    kappa = path.curvature(np.linspace(0, path.length, 4000))
    assert np.min(1.0 - np.outer(s.offsets, kappa)) >= OFFSET_MARGIN - 1e-9  # away from centres of curvature
    sc = cfg.graph.formation_positions()
    for i, j, p in s.edges:
        assert abs(sc[j] - sc[i] - p) < 1e-6  # spacings agree around every cycle
    assert cfg.graph.max_degree <= DEGREE == cfg.observation_degree
    assert SPEEDS[0] <= s.speed <= SPEEDS[1]
    if not path.closed:  # the fastest virtual vehicle stays on the path for the whole episode
        assert path.length >= s.max_steps * cfg.virtual_speed_limit * cfg.dt + np.ptp(sc)


@pytest.mark.parametrize("name", ["test", "validation"])
def test_the_shipped_suites_are_the_generators(name):
    suite = load_suite(name)
    assert suite_file(name).read_text() == suite_text(name)  # regenerate: python -c "...write_suite(name)"
    assert suite == build_suite(name)
    assert len(suite) == 60
    for family in FAMILIES:
        members = [s for s in suite if s.family == family]
        assert len(members) == 10
    assert sorted(s.n_robots for s in suite) == sorted(list(range(3, 9)) * 10)


def test_the_validation_suite_lies_above_every_training_pool_and_below_the_test_suite(suite):
    from formation_apps.train import TrainArgs, load_config

    seeds = sorted(s.seed for s in load_suite("validation"))
    assert VALIDATION_SEED_BASE <= seeds[0] and seeds[-1] < TEST_SEED_BASE
    assert not {json.dumps({**s.to_dict(), "seed": 0}) for s in load_suite("validation")} & {
        json.dumps({**s.to_dict(), "seed": 0}) for s in suite
    }
    over = {"pool_size": VALIDATION_SEED_BASE + 1}
    with pytest.raises(ValueError, match="pool_size: expected at most 500000"):
        load_config(TrainArgs(algo="ppo", suite="train", overrides=over))


def test_train_seeds_never_meet_the_test_suite(suite):
    test_seeds = {s.seed for s in suite}
    assert min(test_seeds) >= TEST_SEED_BASE
    with pytest.raises(ValueError, match="test suite"):
        train_scenario(TEST_SEED_BASE)
    with pytest.raises(ValueError, match="seed"):
        train_scenario(True)
    test_tasks = {json.dumps({**s.to_dict(), "seed": 0}) for s in suite}
    for seed in range(200):
        t = train_scenario(seed)
        assert t.seed not in test_seeds and json.dumps({**t.to_dict(), "seed": 0}) not in test_tasks


def test_every_test_scenario_builds_resets_and_steps(suite):
    rng = np.random.default_rng(0)
    sizes = set()
    for s in suite:
        env = s.make_env()
        obs, _ = env.reset(seed=s.seed)
        space = env.observation_space("robot_0")
        sizes.add(space.shape)
        for _ in range(20):
            if not env.agents:
                break
            obs, *_ = env.step({a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents})
            for o in obs.values():
                assert np.all(np.isfinite(o)) and space.contains(o)
    assert sizes == {(9 + 3 + 5 * DEGREE,)}  # one observation layout for teams of 3 to 8


def test_the_feedback_policy_keeps_most_test_scenarios(suite):
    kept = 0
    for s in suite:
        env = s.make_env(max_steps=100)  # 12 s
        policy = FeedbackPolicy(env)
        obs, _ = env.reset(seed=s.seed)
        terminated = False
        while env.agents:
            obs, _, term, _, _ = env.step(policy.act(obs))
            terminated |= any(term.values())
        kept += not terminated
    print(f"feedback kept {kept} of {len(suite)} test scenarios for 12 s")
    assert kept >= 0.8 * len(suite)


def test_generate_checks_its_arguments():
    for bad in (dict(family="spiral"), dict(seed=-1), dict(seed=1.5), dict(n_robots=9), dict(n_robots=True)):
        with pytest.raises(ValueError):
            generate(**{"seed": 0, **bad})
