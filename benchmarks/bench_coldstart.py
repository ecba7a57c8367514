"""Seconds from a cold start to the first step: each phase in a fresh process with empty caches.

    python benchmarks/bench_coldstart.py [--skip-experiment] [--out runs/bench_coldstart.json]

Every phase runs in a fresh subprocess whose numba cache (``NUMBA_CACHE_DIR``), code-generation cache
(``FORMATION_ENV_CACHE``) and matplotlib cache (``MPLCONFIGDIR``) are new, empty folders, so what it
measures is what a new user, a new CI machine or a Ray worker on a new node pays. CPU seconds are the
process's and its children's (the C compiler of the NMPC's code generation), so that the load of
other processes does not count; wall seconds are given beside them.

- ``chain``: one process that imports the package, then makes the single env and steps it once, then
  steps ``make_vec`` once, then takes one NMPC action: the cumulative seconds at each point, and the
  compile time of each compiled function by name (numba's own compile events, exclusive of the
  functions it compiled inside).
- ``make_vec``, ``nmpc``, ``pool batch``: each first step alone after the import, from empty caches.
- ``experiment``: ``formation-env experiment`` cold (empty caches), then warm (the same caches again).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

# The child's script: prints one JSON line per milestone (CPU of the process and its children, wall
# since the script started), then the compile times of the functions numba compiled.
_CHILD = r"""
import json, resource, sys, time
from collections import defaultdict
from numba.core import event

start = time.perf_counter()
compile_times = defaultdict(float)
stack = []

class Timer(event.Listener):
    def on_start(self, ev):
        now = time.perf_counter()
        if stack:
            compile_times[stack[-1][0]] += now - stack[-1][1]
        f = ev.data["dispatcher"].py_func
        stack.append([f"{f.__module__}.{f.__qualname__}", now])

    def on_end(self, ev):
        now = time.perf_counter()
        name, since = stack.pop()
        compile_times[name] += now - since
        if stack:
            stack[-1][1] = now

event.register("numba:compile", Timer())

def mark(name):
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime
    print(json.dumps({"mark": name, "cpu": cpu, "wall": time.perf_counter() - start}), flush=True)

import numpy as np
import formation_env
mark("import")
phases = sys.argv[1].split(",")
for phase in phases:
    if phase == "single":
        env = formation_env.parallel_env()
        env.reset(seed=0)
        env.step({a: np.zeros(4, dtype=np.float32) for a in env.agents})
        mark("first reset + step")
    elif phase == "make_vec":
        import gymnasium
        envs = gymnasium.make_vec(formation_env.ENV_ID, num_envs=1000, vectorization_mode="vector_entry_point")
        envs.reset(seed=0)
        envs.step(np.zeros(envs.action_space.shape, dtype=np.float32))
        mark("first make_vec step")
    elif phase == "nmpc":
        from controllers import DistributedNMPC
        env = formation_env.parallel_env()
        obs, _ = env.reset(seed=0)
        policy = DistributedNMPC(env, horizon=3)
        policy.reset(seed=0)
        env.step(policy.act(obs))
        mark("first NMPC action")
    elif phase == "pool":
        from formation_env.batch import FormationBatch
        from formation_env.splits import train_pool
        pool = [s.config() for s in train_pool(5, 4, first_seed=0)]
        batch = FormationBatch(pool, 64, assignment="sample")
        batch.reset(seeds=list(range(64)))
        batch.step_episodes(np.zeros((64, 5, 4)))
        mark("first FormationBatch step with a pool")
print(json.dumps({"compile": dict(compile_times)}), flush=True)
"""


def _fresh_env(caches: Path) -> dict[str, str]:
    env = dict(os.environ)
    for name, sub in (("NUMBA_CACHE_DIR", "numba"), ("FORMATION_ENV_CACHE", "codegen"), ("MPLCONFIGDIR", "mpl")):
        (caches / sub).mkdir(parents=True, exist_ok=True)
        env[name] = str(caches / sub)
    return env


def run_phases(phases: str, caches: Path) -> tuple[list[dict[str, Any]], dict[str, float]]:
    """The milestones and compile times of one fresh child running ``phases`` (comma-separated)."""
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, phases],
        env=_fresh_env(caches),
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"phase {phases!r} failed:\n{proc.stderr[-3000:]}")
    marks, compiled = [], {}
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            item = json.loads(line)
            if "compile" in item:
                compiled = item["compile"]
            else:
                marks.append(item)
    return marks, compiled


def run_command(argv: list[str], caches: Path) -> dict[str, float]:
    """CPU (the command's and its children's) and wall seconds of a command."""
    before = os.times()
    start = time.perf_counter()
    proc = subprocess.run(argv, env=_fresh_env(caches), capture_output=True, text=True, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = os.times()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed:\n{proc.stderr[-3000:]}")
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return {"cpu": cpu, "wall": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-experiment", action="store_true", help="leave out formation-env experiment")
    parser.add_argument("--out", type=Path, default=None, help="write the figures to this JSON file")
    args = parser.parse_args()
    results: dict[str, Any] = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cores": os.cpu_count(),
    }
    rows: list[tuple[str, float, float]] = []
    try:
        with tempfile.TemporaryDirectory(prefix="coldstart-") as tmp:
            root = Path(tmp)
            print("chain: import, single env, make_vec, NMPC (one process, cumulative) ...", flush=True)
            marks, compiled = run_phases("single,make_vec,nmpc", root / "chain")
            rows += [(f"{m['mark']} (cumulative)", m["cpu"], m["wall"]) for m in marks]
            results["chain"] = marks
            results["compile_seconds"] = dict(sorted(compiled.items(), key=lambda kv: -kv[1]))
            for phase in ("make_vec", "nmpc", "pool"):
                print(f"{phase} alone ...", flush=True)
                marks, _ = run_phases(phase, root / phase)
                rows.append((f"{marks[-1]['mark']} (alone, after the import)", marks[-1]["cpu"], marks[-1]["wall"]))
                results[phase] = marks
            if not args.skip_experiment:
                command = [sys.executable, "-m", "formation_apps.cli", "experiment", "--out", str(root / "run")]
                for label in ("cold", "warm"):
                    print(f"formation-env experiment, {label} ...", flush=True)
                    timing = run_command(command, root / "experiment")
                    rows.append((f"formation-env experiment ({label})", timing["cpu"], timing["wall"]))
                    results[f"experiment_{label}"] = timing
    except KeyboardInterrupt:
        print("interrupted: the phases measured so far follow", file=sys.stderr)
    print(f"\n{'phase':58s} {'CPU s':>8s} {'wall s':>8s}")
    for name, cpu, wall in rows:
        print(f"{name:58s} {cpu:8.1f} {wall:8.1f}")
    if "compile_seconds" in results:
        print(f"\n{'compiled function (chain, exclusive)':58s} {'s':>8s}")
        for name, seconds in list(results["compile_seconds"].items())[:25]:
            print(f"{name:58s} {seconds:8.2f}")
        print(f"{'all compiled functions':58s} {sum(results['compile_seconds'].values()):8.2f}")
    if args.out:
        from formation_apps.records import write_json

        print(f"wrote {write_json(results, args.out)}")


if __name__ == "__main__":
    main()
