"""Named splits of the scenario families: ``train`` (any seed below ``TEST_SEED_BASE``), and two fixed suites.

A suite is 60 scenarios, 10 per family of :data:`formation_env.families.FAMILIES`, team sizes 3
to 8 ten times each:

- ``test``, the held-out suite: generator seeds ``TEST_SEED_BASE + k``, which
  :func:`train_scenario` refuses, so no training run sees them;
- ``validation``, for model selection: generator seeds ``VALIDATION_SEED_BASE + k``, in the
  training split but above every training pool (:func:`train_pool` pools start at seed 0, and
  ``formation-env train`` keeps them below this base).

Each ships as ``formation_env/suites/<name>.json``; :func:`build_suite` regenerates it (a test
checks that the file and the generator agree, so a suite cannot drift) and :func:`write_suite`
rewrites it::

    python -c "from formation_env.splits import write_suite; write_suite('test')"
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from formation_env.families import FAMILIES, TEAM_SIZES, Scenario, generate

__all__ = [
    "SUITES",
    "TEST_SEED_BASE",
    "VALIDATION_SEED_BASE",
    "train_scenario",
    "train_pool",
    "build_suite",
    "load_suite",
    "write_suite",
]

SUITES = ("test", "validation")
TEST_SEED_BASE = 1_000_000_000  # generator seeds from here on are the test suite's
VALIDATION_SEED_BASE = 500_000  # the validation suite's generator seeds start here; training pools stay below
_SEED_BASES = {"test": TEST_SEED_BASE, "validation": VALIDATION_SEED_BASE}
PER_FAMILY = 10


def train_scenario(seed: int, family: str | None = None) -> Scenario:
    """The training scenario of ``seed`` (any integer in ``[0, TEST_SEED_BASE)``), family drawn unless given."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < TEST_SEED_BASE:
        raise ValueError(
            f"seed: expected an integer in [0, {TEST_SEED_BASE}) (seeds from {TEST_SEED_BASE} on are the test "
            f"suite's), got {seed!r}"
        )
    return generate(family, seed)


def train_pool(n_robots: int, size: int, first_seed: int = 0) -> list[Scenario]:
    """``size`` training scenarios of ``n_robots`` robots, families drawn: generator seeds ``first_seed + k``."""
    if isinstance(size, bool) or not isinstance(size, int) or size < 1:
        raise ValueError(f"size: expected a positive integer, got {size!r}")
    if isinstance(first_seed, bool) or not isinstance(first_seed, int) or not 0 <= first_seed <= TEST_SEED_BASE - size:
        raise ValueError(
            f"first_seed: expected an integer in [0, {TEST_SEED_BASE - size}] (the pool stays below the test "
            f"suite's seeds), got {first_seed!r}"
        )
    return [generate(None, first_seed + k, n_robots) for k in range(size)]


def build_suite(name: str = "test") -> list[Scenario]:
    """The scenarios of a named suite, generated afresh: family ``f`` (index ``a``), scenario ``k``
    has ``3 + (a + k) % 6`` robots and generator seed ``base + PER_FAMILY * a + k`` (``TEST_SEED_BASE``
    or ``VALIDATION_SEED_BASE``)."""
    _check(name)
    base = _SEED_BASES[name]
    lo, hi = TEAM_SIZES
    sizes = hi - lo + 1
    return [
        generate(family, base + PER_FAMILY * a + k, lo + (a + k) % sizes)
        for a, family in enumerate(FAMILIES)
        for k in range(PER_FAMILY)
    ]


def suite_text(name: str = "test") -> str:
    """The JSON of a suite as shipped: one scenario per line."""
    header = json.dumps({"name": name, "generated_by": f"formation_env.splits.build_suite({name!r})"})[:-1]
    rows = ",\n".join("  " + s.to_json() for s in build_suite(name))
    return f'{header}, "scenarios": [\n{rows}\n]}}\n'


def suite_file(name: str = "test") -> Path:
    _check(name)
    return Path(str(resources.files("formation_env") / "suites" / f"{name}.json"))


def write_suite(name: str = "test") -> Path:
    """Rewrite the shipped file of a suite from the generator (after a deliberate change of the families)."""
    path = suite_file(name)
    path.write_text(suite_text(name))
    return path


def load_suite(name: str = "test") -> list[Scenario]:
    """The scenarios of a named suite, read from its shipped file."""
    data = json.loads(suite_file(name).read_text())
    return [Scenario.from_dict(d) for d in data["scenarios"]]


def _check(name: str) -> None:
    if name not in SUITES:
        raise ValueError(f"suite: expected one of {SUITES}, got {name!r}")
