"""Worker pools of the commands: sized by the tasks and the CPUs, and gone when their parent dies."""

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


ORPHAN = """
import time
from formation_apps.pool import run_pool

def nap(k):
    time.sleep(60)
    return k

run_pool([(k,) for k in range(8)], 2, print, task=nap)
"""


def test_pool_workers_exit_when_their_parent_is_killed():
    """SIGKILL of a command left its workers running (PPID 1 ten minutes later)."""
    import formation_apps.pool

    assert formation_apps.pool.pool_size(8, 3) <= 3 and formation_apps.pool.pool_size(1, 100) == 1
    proc = subprocess.Popen([sys.executable, "-c", ORPHAN], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    children: list[int] = []
    deadline = time.monotonic() + 60
    while len(children) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
        children = [
            int(p)
            for p in subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
        ]
    assert len(children) >= 1, "no worker started"
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 20  # a deadline (40x the workers' check period), not a speed
    alive = children
    while alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = [p for p in alive if os.path.exists(f"/proc/{p}") and "Z" not in _state(p)]
    assert not alive, f"workers {alive} outlived their parent"


def _state(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "Z"


def _blas_threads(_):
    from threadpoolctl import threadpool_info

    return sorted({pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"})


def test_workers_run_one_blas_thread():
    """numpy's BLAS sized its thread pool at import, before the fork: the workers limit it to one."""
    import numpy as np  # noqa: F401  (BLAS loaded in the parent, as in the commands)
    from threadpoolctl import threadpool_info

    from formation_apps.pool import run_pool

    if os.cpu_count() == 1 or all(p["num_threads"] == 1 for p in threadpool_info() if p["user_api"] == "blas"):
        import pytest

        pytest.skip("BLAS runs one thread here anyway")
    seen = []
    run_pool([(k,) for k in range(2)], 2, seen.append, task=_blas_threads)
    assert seen == [[1], [1]]


def _row_or_ctrl_c(k):
    if k == 2:
        raise KeyboardInterrupt
    return {"k": k}


def test_a_grid_stopped_early_returns_the_rows_finished_and_why():
    from formation_apps.grid import run_grid

    outcome = run_grid([(k,) for k in range(4)], _row_or_ctrl_c, workers=1, progress=False)
    assert outcome.rows == [{"k": 0}, {"k": 1}] and outcome.planned == 4 and outcome.partial
    assert outcome.status() == {
        "partial": True,
        "episodes_done": 2,
        "episodes_planned": 4,
        "stopped_by": "interrupted (Ctrl-C)",
    }
    assert outcome.note("runs") == "**Partial**: interrupted (Ctrl-C) after 2 of 4 runs.\n\n"
    complete = run_grid([(k,) for k in (0, 1)], _row_or_ctrl_c, workers=2, progress=False)
    assert sorted(r["k"] for r in complete.rows) == [0, 1] and not complete.partial and complete.note() == ""
