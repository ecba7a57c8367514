"""The first compilation says so once, and its result is cached, even where the package folder is read-only."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import formation_env

NOTICE = "formation_env: compiling the simulator"
# one small compiled function of the core: compiling it is enough to see where numba caches it
SCRIPT = """
import formation_env
from formation_env.core.model.arith import modulo
assert formation_env.__file__.startswith({root!r}), formation_env.__file__
print(modulo(5.0, 3.0))
"""


def _run(env: dict[str, str], root: str, read_only: str | None = None) -> subprocess.CompletedProcess:
    """The script in a fresh interpreter; ``read_only``: a folder mounted read-only for it (root writes anywhere else)."""
    argv = [sys.executable, "-c", SCRIPT.format(root=root)]
    if read_only is not None:
        mount = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"'
        argv = ["unshare", "-m", "sh", "-c", mount, read_only, *argv]
    # run from the copy's folder: the source tree on the working directory would be imported instead
    cwd = str(Path(root).parent)
    return subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=300)


def test_the_first_compilation_prints_one_line_and_the_next_process_loads_the_cache(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    env.pop("NUMBA_DISABLE_JIT", None)
    root = str(Path(formation_env.__file__).parent)
    first = _run(env, root)
    assert first.returncode == 0, first.stderr
    assert first.stdout.strip() == "2.0"
    assert first.stderr.count(NOTICE) == 1, first.stderr
    assert any((tmp_path / "numba").rglob("*.nbi")), "nothing was cached"
    second = _run(env, root)
    assert second.returncode == 0, second.stderr
    assert NOTICE not in second.stderr  # loaded from the cache: nothing compiled, nothing said


def test_a_read_only_install_caches_in_the_user_wide_folder(tmp_path):
    """A non-editable install into a site-packages the user cannot write: numba's user-wide cache serves."""
    site = tmp_path / "site"
    shutil.copytree(
        Path(formation_env.__file__).parent, site / "formation_env", ignore=shutil.ignore_patterns("__pycache__")
    )
    cache_home = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "NUMBA_DISABLE_JIT")}
    env.update(PYTHONPATH=str(site), XDG_CACHE_HOME=str(cache_home))
    read_only = None
    if os.geteuid() == 0:  # root writes through permissions: the copy is mounted read-only instead
        if shutil.which("unshare") is None or _run(env, str(site), str(site)).returncode != 0:
            pytest.skip("no read-only mount here (unshare -m)")
        shutil.rmtree(cache_home, ignore_errors=True)
        read_only = str(site)
    else:
        for folder in [site, *site.rglob("*")]:
            if folder.is_dir():
                folder.chmod(0o555)
    try:
        first = _run(env, str(site), read_only)
        assert first.returncode == 0, first.stderr
        assert first.stderr.count(NOTICE) == 1, first.stderr
        assert not list(site.rglob("*.nbi")), "numba wrote into the read-only package"
        assert list((cache_home / "numba").rglob("*.nbi")), "numba cached nothing in the user-wide folder"
        second = _run(env, str(site), read_only)
        assert second.returncode == 0, second.stderr
        assert NOTICE not in second.stderr
    finally:
        for folder in [site, *site.rglob("*")]:
            if folder.is_dir():
                folder.chmod(0o755)


TWO_MODULES = """
import sys
from pathlib import Path
sys.path.insert(0, {pkg!r})
import formation_env.core.runtime.jit as jit
if {whole_tree}:
    jit.ROOTS.append(Path({pkg!r}).resolve())
import caller
print(caller.kernel_calling_a_helper())
"""


@pytest.mark.parametrize("whole_tree", [True, False], ids=["whole-tree stamp", "numba's own stamp"])
def test_a_kernel_is_recompiled_when_a_helper_in_another_file_changes(tmp_path, whole_tree):
    """numba keys a cached kernel on its own file; the core keys it on every file of its folder."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "callee.py").write_text(
        "from formation_env.core.runtime.jit import helper\n\n@helper\ndef h():\n    return 1.0\n"
    )
    (pkg / "caller.py").write_text(
        "from formation_env.core.runtime.jit import kernel\nfrom callee import h\n\n"
        "@kernel\ndef kernel_calling_a_helper():\n    return h()\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    env.pop("NUMBA_DISABLE_JIT", None)

    def run():
        script = TWO_MODULES.format(pkg=str(pkg), whole_tree=whole_tree)
        done = subprocess.run(
            [sys.executable, "-c", script],
            env=env,
            capture_output=True,
            text=True,
            stdin=subprocess.DEVNULL,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr
        return done.stdout.strip()

    assert run() == "1.0"
    (pkg / "callee.py").write_text(
        "from formation_env.core.runtime.jit import helper\n\n@helper\ndef h():\n    return 2.0\n"
    )
    assert run() == ("2.0" if whole_tree else "1.0")  # without it, the stale kernel of the cache answers


MOVED_TUPLE = """
import sys
from pathlib import Path
sys.path.insert(0, {pkg!r})
import formation_env.core.runtime.jit as jit
if {whole_tree}:
    jit.ROOTS.append(Path({pkg!r}).resolve())
import caller
print(caller.first_of(caller.Pair(3.0, 4.0)))
"""
CALLER = "from formation_env.core.runtime.jit import kernel\nfrom {module} import Pair\n\n@kernel\ndef first_of(p):\n    return p.a\n"


@pytest.mark.parametrize("whole_tree", [True, False], ids=["whole-tree stamp", "numba's own stamp"])
def test_a_kernel_still_loads_after_the_module_of_its_named_tuple_moved(tmp_path, whole_tree):
    """numba's index of a cached kernel pickles its argument types by module: after a move it names a module gone.

    The kernel's own file stays (as ``core/sim.py`` did when the core got its subpackages) while the module
    of the named tuple it takes moves: the core treats the old index as stale and compiles the kernel
    again; numba alone fails to unpickle the index and raises.
    """
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "shapes.py").write_text(
        "from typing import NamedTuple\n\nclass Pair(NamedTuple):\n    a: float\n    b: float\n"
    )
    (pkg / "caller.py").write_text(CALLER.format(module="shapes"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    env.pop("NUMBA_DISABLE_JIT", None)

    def run() -> subprocess.CompletedProcess:
        script = MOVED_TUPLE.format(pkg=str(pkg), whole_tree=whole_tree)
        argv = [sys.executable, "-c", script]
        return subprocess.run(argv, env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=300)

    first = run()
    assert first.returncode == 0 and first.stdout.strip() == "3.0", first.stderr
    (pkg / "shapes.py").rename(pkg / "moved_shapes.py")
    (pkg / "caller.py").write_text(CALLER.format(module="moved_shapes"))
    second = run()
    if whole_tree:
        assert second.returncode == 0 and second.stdout.strip() == "3.0", second.stderr
    else:  # what every existing cache of the core would have met after the move
        assert second.returncode != 0 and "No module named 'shapes'" in second.stderr


HOLD = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDONLY | os.O_CREAT, 0o644)
fcntl.flock(fd, fcntl.LOCK_EX)
print("held", flush=True)
sys.stdin.readline()
"""


def _probe_core(x):
    return x + 1.0


def _probe_other(x):
    return x + 2.0


def _cached(py_func, module: str):
    """``py_func`` compiled with numba's disk cache as if it were a function of ``module``."""
    import numba

    py_func.__module__ = module
    return numba.njit(py_func, cache=True)


@pytest.mark.skipif(sys.platform == "win32", reason="no advisory file locks")
def test_a_compilation_of_the_core_waits_for_the_compile_lock_of_its_cache_folder(tmp_path, monkeypatch):
    import threading

    import numba

    import formation_env.core.runtime.jit as jit

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(jit, "_announced", set(jit._announced))  # the probe's notice stays in this test
    core, other = _cached(_probe_core, "formation_env.core.probe"), _cached(_probe_other, "elsewhere")
    path = jit.lock_path(core)
    assert path is not None and path.is_relative_to(tmp_path) and jit.lock_path(other) is None
    threads = {f: threading.Thread(target=f, args=(1.0,)) for f in (core, other)}  # compiled at the first call
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        threads[other].start()
        threads[other].join(60)
        assert not threads[other].is_alive()  # not the core's: no lock taken
        threads[core].start()
        threads[core].join(1.0)
        assert threads[core].is_alive() and not core.overloads  # waits for the other process
        holder.stdin.write("\n")
        holder.stdin.flush()
        threads[core].join(60)
        assert not threads[core].is_alive() and core.overloads  # compiled once the lock was free
    finally:
        holder.kill()
        holder.wait(timeout=10)
    assert jit._locks.held() == []


def test_a_compile_lock_that_cannot_be_taken_or_is_interrupted_is_left_free(tmp_path, monkeypatch):
    import errno

    import numba

    import formation_env.core.runtime.jit as jit

    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(jit, "_announced", set(jit._announced))
    flock = jit.fcntl.flock

    def no_locks(fd, op):  # a file system without flock (Lustre without -o flock)
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(jit.fcntl, "flock", no_locks)
    assert _cached(_probe_core, "formation_env.core.probe")(1.0) == 2.0  # compiled without the lock
    assert jit._locks.held() == []

    def interrupted(fd, op):  # Ctrl-C while waiting for another process
        raise KeyboardInterrupt

    monkeypatch.setattr(jit.fcntl, "flock", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _cached(_probe_other, "formation_env.core.probe")(1.0)
    assert jit._locks.held() == []  # nothing left held: the next compilation locks again
    calls = []
    monkeypatch.setattr(jit.fcntl, "flock", lambda fd, op: calls.append(op) or flock(fd, op))
    assert _cached(_probe_other, "formation_env.core.probe")(1.0) == 3.0
    assert calls == [jit.fcntl.LOCK_EX, jit.fcntl.LOCK_UN]


TWO = """
from numba.core import event
compiled = []
class Seen(event.Listener):
    def on_start(self, ev): compiled.append(ev.data["dispatcher"].py_func.__qualname__)
    def on_end(self, ev): pass
event.register("numba:compile", Seen())
import formation_env
assert formation_env.__file__.startswith({root!r}), formation_env.__file__
env = formation_env.parallel_env()
env.reset(seed=0)
env.step({{a: env.action_space(a).sample() for a in env.agents}})
print(compiled.count("run_copies"))
"""


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="no advisory file locks")
def test_two_processes_starting_on_one_empty_cache_compile_the_simulator_once(tmp_path):
    """Two cold processes at once (a sweep's workers): one compiles, the other waits and loads its result."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    env.pop("NUMBA_DISABLE_JIT", None)
    root = str(Path(formation_env.__file__).parent)
    argv = [sys.executable, "-c", TWO.format(root=root)]
    runs = [
        subprocess.Popen(argv, env=env, cwd=str(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [run.communicate(timeout=600) for run in runs]
    for run, (_, err) in zip(runs, outs, strict=True):
        assert run.returncode == 0, err
    assert sorted(int(out.strip()) for out, _ in outs) == [0, 1]
