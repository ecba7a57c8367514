"""The compiled core: batches, the plain-Python path, the named layout, and which package imports which."""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation_env import make_config
from formation_env.core.model.layout import N_OWN, N_SLOT, OWN_FIELDS, SLOT_FIELDS, ObservationLayout
from formation_env.core.sim import FormationSim

ROOT = Path(__file__).resolve().parents[1]


def trajectory(sim: FormationSim, states: list, actions: np.ndarray) -> dict[str, np.ndarray]:
    """Every output of ``len(actions)`` steps from ``states``, stacked over time."""
    first = sim.reset(states)
    rows = [[a.copy() for a in first]]
    for a in actions:
        rows.append([x.copy() for x in sim.step(a)])
    return {name: np.stack([r[k] for r in rows]) for k, name in enumerate(type(first)._fields)}


@pytest.mark.parametrize("scenario", ["paper-triangle", "circle-square", "line-triangle"])
def test_a_batch_steps_like_its_copies_one_by_one(scenario):
    cfg = make_config(scenario)
    batch = 5
    rng = np.random.default_rng(1)
    sim = FormationSim(cfg, batch=batch)
    states = [sim.initial_state(rng) for _ in range(batch)]
    actions = rng.uniform(-1, 1, (40, batch, cfg.n_robots, 4))
    together = trajectory(sim, states, actions)
    for b in range(batch):
        alone = trajectory(FormationSim(cfg, batch=1), [states[b]], actions[:, b : b + 1])
        for name, value in alone.items():
            np.testing.assert_array_equal(together[name][:, b : b + 1], value, err_msg=name)
    assert not np.array_equal(together["obs"][:, 0], together["obs"][:, 1])  # the copies differ


PARITY_SCRIPT = """
import json, sys, numpy as np
sys.path.insert(0, {tests!r})
from test_core import trajectory
from formation_env import make_config
from formation_env.core.sim import FormationSim
cfg = make_config("circle-square")
sim = FormationSim(cfg, batch=2)
rng = np.random.default_rng(4)
states = [sim.initial_state(rng) for _ in range(2)]
out = trajectory(sim, states, rng.uniform(-1, 1, (25, 2, cfg.n_robots, 4)))
print(json.dumps({{k: v.astype(float).tolist() for k, v in out.items()}}))
"""


def run_core(disable_jit: bool) -> dict[str, np.ndarray]:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1" if disable_jit else "0", PYTHONPATH=str(ROOT))
    script = PARITY_SCRIPT.format(tests=str(ROOT / "tests"))
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, check=True)
    return {k: np.asarray(v) for k, v in json.loads(res.stdout).items()}


def test_plain_python_gives_the_compiled_results():
    """``NUMBA_DISABLE_JIT=1`` runs the same kernels as Python: same outputs to rounding."""
    compiled, plain = run_core(False), run_core(True)
    assert set(compiled) == set(plain) == {"obs", "reward_terms", "reward", "metrics", "terminated"}
    for name in compiled:
        np.testing.assert_allclose(plain[name], compiled[name], rtol=1e-9, atol=1e-12, err_msg=name)


def test_the_layout_names_every_entry_once():
    cfg = make_config("circle-square", preview=(0.5, 1.0))
    layout = ObservationLayout.of(cfg.preview, cfg.graph.max_degree)
    labels = layout.labels(cfg.preview)
    assert len(labels) == layout.dim == N_OWN + 2 + N_SLOT * 2 == len(set(labels))
    assert labels[: len(OWN_FIELDS)] == list(OWN_FIELDS) and labels[layout.preview] == [
        "kappa_ahead_0.5m",
        "kappa_ahead_1m",
    ]
    assert [labels[k] for k in layout.slot_field("mask")] == ["neighbour_0.mask", "neighbour_1.mask"]
    assert labels[layout.slot(1)] == [f"neighbour_1.{f}" for f in SLOT_FIELDS]
    assert all(layout.field_of(k) == labels[k].split(".")[-1] for k in range(N_OWN))
    obs = FormationSim(cfg).reset([FormationSim(cfg).initial_state(np.random.default_rng(0))]).obs
    assert obs.shape[-1] == layout.dim
    assert np.all(obs[0][:, layout.slot_field("mask")] == 1.0)  # every robot of the square has two neighbours


LAYERS = ["formation_env", "controllers", "baselines", "formation_apps"]  # each may import only those before it


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names & set(LAYERS)


@pytest.mark.parametrize("layer", LAYERS)
def test_imports_only_point_down(layer):
    allowed = set(LAYERS[: LAYERS.index(layer) + 1])
    files = sorted((ROOT / layer).rglob("*.py"))
    assert files
    bad = {str(f.relative_to(ROOT)): sorted(imported_packages(f) - allowed) for f in files}
    assert {f: up for f, up in bad.items() if up} == {}
    if layer == "formation_env":  # the core imports nothing of the adapters, gymnasium or pettingzoo
        for f in (ROOT / "formation_env" / "core").rglob("*.py"):
            modules = {n.module for n in ast.walk(ast.parse(f.read_text())) if isinstance(n, ast.ImportFrom)}
            modules |= {
                a.name for n in ast.walk(ast.parse(f.read_text())) if isinstance(n, ast.Import) for a in n.names
            }
            outside = {m for m in modules if m and m.split(".")[0] in ("gymnasium", "pettingzoo", "formation_env")}
            assert all(m.startswith("formation_env.core") for m in outside), (f, outside)


# what each folder of the core may import of the core (a prefix names a module or a package)
CORE_LAYERS = {
    "runtime": ("formation_env.core.runtime", "formation_env.core.model.validators"),  # set_threads checks its n
    "model": ("formation_env.core.model", "formation_env.core.runtime.jit"),
    "kernels": ("formation_env.core.kernels", "formation_env.core.model", "formation_env.core.runtime"),
}


def core_imports(path: Path) -> set[str]:
    """The modules (or names in them) of ``formation_env.core`` that the file imports."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names |= {f"{node.module}.{a.name}" for a in node.names}
    return {n for n in names if n.startswith("formation_env.core.")}


@pytest.mark.parametrize("folder", sorted(CORE_LAYERS))
def test_the_core_folders_import_down(folder):
    """``sim`` -> ``kernels`` -> ``model`` -> ``runtime.jit``: no folder imports ``sim`` or a folder above it."""
    files = sorted((ROOT / "formation_env" / "core" / folder).glob("*.py"))
    assert len(files) > 3
    allowed = CORE_LAYERS[folder]
    up = {
        f.name: sorted(m for m in core_imports(f) if not any(m == a or m.startswith(a + ".") for a in allowed))
        for f in files
    }
    assert {f: m for f, m in up.items() if m} == {}


def test_the_core_has_no_loose_modules():
    """The core's files are in its folders, but for the simulator on top of them."""
    core = ROOT / "formation_env" / "core"
    assert sorted(f.name for f in core.glob("*.py")) == ["__init__.py", "sim.py"]
    assert {d.name for d in core.iterdir() if (d / "__init__.py").exists()} == set(CORE_LAYERS)
