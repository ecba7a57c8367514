"""The compiled NMPC's disk cache (controllers/nmpc/codecache.py, codegen.py) under damage, foreign files and
bad compilers: a damaged or unloadable library is rebuilt, a cache others can write is refused, a hanging
compiler times out with a warning, and every problem size gets its own library."""

import hashlib
import json
import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from controllers import DistributedNMPC
from controllers.nmpc import codecache, codegen
from controllers.nmpc.buffers import Buffered
from formation_env import parallel_env
from formation_env.rollout import run_episode

needs_cc = pytest.mark.skipif(codecache.compiler() is None, reason="no C compiler")
ROOT = Path(__file__).resolve().parents[1]

# a fresh interpreter builds (or loads) the controller's libraries, runs a short episode and reports
# which functions are compiled and what it warned (a damaged library used to kill it: SIGBUS, SIGSEGV)
CONTROLLER = """
import json, warnings
import numpy as np
from controllers import DistributedNMPC
from controllers.nmpc import codegen
from formation_env import parallel_env
from formation_env.rollout import run_episode
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    env = parallel_env(max_steps=3)
    policy = DistributedNMPC(env)
    episode = run_episode(env, policy, seed=0)
print(json.dumps({
    "compiled": [isinstance(f, codegen.Compiled) for r in policy.robots for f in (r.problem.fast, r.problem.post)],
    "warnings": [str(w.message) for w in caught if "NMPC" in str(w.message)],
    "finite": bool(np.isfinite(episode.reward).all()),
}))
"""


def run_controller(cache: Path) -> dict:
    """The controller in a fresh interpreter with ``cache`` as its ``FORMATION_ENV_CACHE``; it must exit 0."""
    env = {**os.environ, "FORMATION_ENV_CACHE": str(cache)}
    done = subprocess.run(
        [sys.executable, "-c", CONTROLLER],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        timeout=600,
    )
    assert done.returncode == 0, f"exit {done.returncode}\n{done.stderr[-3000:]}"
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["finite"]
    return report


@pytest.fixture(scope="module")
def built_cache(tmp_path_factory) -> Path:
    """A cache the controller's libraries were built into by another process (never mapped by this one)."""
    if codecache.compiler() is None:
        pytest.skip("no C compiler")
    cache = tmp_path_factory.mktemp("built") / "cache"
    report = run_controller(cache)
    assert all(report["compiled"]) and report["warnings"] == []
    return cache


def libraries(cache: Path) -> list[Path]:
    return sorted(cache.rglob("*.so"))


def test_a_truncated_or_bit_flipped_library_is_rebuilt_and_the_next_process_runs(built_cache, tmp_path):
    """Half a library (SIGBUS in dlopen) and one with a flipped bit in its code (SIGSEGV or SIGILL in
    the self-check, or a mismatch): each is found by its hash, rebuilt with one warning, and the
    controller runs compiled; a third process loads them without a word."""
    cache = tmp_path / "cache"
    shutil.copytree(built_cache, cache)
    largest = sorted(libraries(cache), key=lambda p: p.stat().st_size)[-2:]  # the two SQP solvers
    truncated, flipped = largest
    with open(truncated, "r+b") as f:
        f.truncate(truncated.stat().st_size // 2)
    data = bytearray(flipped.read_bytes())
    data[len(data) // 3] ^= 0x10  # in the code (.text is most of the file)
    flipped.write_bytes(bytes(data))
    report = run_controller(cache)
    assert all(report["compiled"]), report
    rebuilt = [w for w in report["warnings"] if "rebuilding" in w]
    assert len(rebuilt) == 2 and all("sha256" in w for w in rebuilt), report["warnings"]
    named = {Path(re.match(r"NMPC: rebuilding the compiled library (\S+): ", w)[1]).name for w in rebuilt}
    assert named == {truncated.name, flipped.name}, rebuilt
    assert report["warnings"] == rebuilt  # and nothing else (no fallback)
    again = run_controller(cache)
    assert all(again["compiled"]) and again["warnings"] == []


def small(n: int = 3, name: str = "scaled") -> tuple[ca.Function, list[np.ndarray], list[np.ndarray]]:
    """A small function of size ``n`` and its arrays (quick to compile)."""
    x = ca.SX.sym("x", n)
    f = ca.Function(name, [x], [2 * x + ca.sin(x)])
    return f, [np.zeros(n)], [np.zeros(n)]


def record_of(library: Path) -> Path:
    """The hash record beside ``library`` (``<name>-<key>.json`` beside ``<name>-<key>-<sha>.so``)."""
    return library.with_name(library.name.rsplit("-", 1)[0] + ".json")


def evaluate(compiled: codegen.Compiled, f: ca.Function, x: np.ndarray) -> None:
    compiled.inputs[0][:] = x
    compiled()
    np.testing.assert_array_equal(compiled.outputs[0], np.asarray(f(x)).ravel())


@needs_cc
def test_a_missing_or_unreadable_record_rebuilds_with_one_warning(monkeypatch, tmp_path):
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(tmp_path))
    f, ins, outs = small()
    assert codegen.compile_function(f, ins, outs) is not None
    (lib,) = libraries(tmp_path)
    record = record_of(lib)
    assert json.loads(record.read_text())["sha256"] == hashlib.sha256(lib.read_bytes()).hexdigest()
    record.unlink()
    with pytest.warns(UserWarning, match=r"rebuilding .*: it has no hash record") as caught:
        again = codegen.compile_function(f, *small()[1:])
    assert again is not None and len(caught) == 1 and record.exists()
    record.write_text('{"sha256": ')  # cut short
    with pytest.warns(UserWarning, match=r"rebuilding .*: its hash record is unreadable"):
        again = codegen.compile_function(f, *small()[1:])
    evaluate(again, f, np.array([0.5, -1.0, 2.0]))


@needs_cc
def test_a_library_that_does_not_load_is_rebuilt_once(monkeypatch, tmp_path):
    """A file that matches its record but is no library (dlopen fails) is rebuilt, and the rebuilt
    one is then loaded as it is; if loading keeps failing, one rebuild, then CasADi's evaluation."""
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(tmp_path))
    f, ins, outs = small()
    assert codegen.compile_function(f, ins, outs) is not None
    (lib,) = libraries(tmp_path)
    junk = b"not a shared library\n"
    sha = hashlib.sha256(junk).hexdigest()
    record = record_of(lib)
    planted = lib.with_name(f"{record.stem}-{sha[:16]}.so")
    planted.write_bytes(junk)
    record.write_text(json.dumps({"sha256": sha}))
    with pytest.warns(UserWarning, match=r"rebuilding .*: it could not be loaded"):
        again = codegen.compile_function(f, *small()[1:])
    assert again is not None and not planted.exists()  # the junk is gone
    evaluate(again, f, np.array([1.0, 2.0, -3.0]))
    assert json.loads(record.read_text())["sha256"] == hashlib.sha256(lib.read_bytes()).hexdigest()
    built = record.stat().st_mtime_ns
    assert codegen.compile_function(f, *small()[1:]) is not None
    assert record.stat().st_mtime_ns == built  # loaded now, not rebuilt again

    builds = []
    real_build = codecache.build_library

    def counted(*args, **kwargs):
        builds.append(args)
        return real_build(*args, **kwargs)

    def no_dlopen(path):
        raise OSError(f"{path}: cannot open shared object file")

    monkeypatch.setattr(codegen, "build_library", counted)  # the global codegen.load_library reads
    monkeypatch.setattr(codegen, "_dlopen", no_dlopen)
    g, ins, outs = small(4, name="never_loads")
    with pytest.warns(UserWarning, match="not compiled .*cannot open shared object file"):
        assert codegen.compile_function(g, ins, outs) is None
    assert len(builds) == 1  # the first build, loaded once: no rebuild of a fresh library
    with pytest.warns(UserWarning, match="rebuilding .*: it could not be loaded"):
        assert codegen.compile_function(g, ins, outs) is None
    assert len(builds) == 2  # the cached one failed: rebuilt once, then CasADi's evaluation


@needs_cc
def test_a_library_of_another_size_under_a_key_is_refused_by_its_signature(monkeypatch, tmp_path):
    """Same name, other size: zero inputs would pass the self-check (2 * 0 == 0 on the third output
    the smaller library never writes); its signature does not fit, so it is rebuilt."""
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(tmp_path))
    (f2, *arrays2), (f3, *arrays3) = small(2, name="same"), small(3, name="same")
    assert codegen.compile_function(f2, *arrays2) is not None
    assert codegen.compile_function(f3, *arrays3) is not None
    by_size = {json.loads(record_of(p).read_text())["signature"]["in"][0][0]: p for p in libraries(tmp_path)}
    assert set(by_size) == {2, 3}
    lib2, lib3 = by_size[2], by_size[3]
    record3 = record_of(lib3)
    planted = lib3.with_name(f"{record3.stem}-{lib2.name.rsplit('-', 1)[1]}")
    shutil.copy(lib2, planted)
    record3.write_text(
        json.dumps({**json.loads(record3.read_text()), "sha256": json.loads(record_of(lib2).read_text())["sha256"]})
    )
    with pytest.warns(UserWarning, match=r"rebuilding .*: it could not be loaded .*input 0 is 2x1"):
        again = codegen.compile_function(f3, *small(3, name="same")[1:])
    assert again is not None
    evaluate(again, f3, np.array([1.0, 2.0, 3.0]))


@needs_cc
def test_two_horizons_get_their_own_libraries(monkeypatch, tmp_path):
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(tmp_path))
    env = parallel_env(max_steps=3)
    seen = []
    for horizon in (2, 3):
        policy = DistributedNMPC(env, horizon=horizon)
        assert all(isinstance(r.problem.fast, codegen.Compiled) for r in policy.robots)
        assert all(isinstance(r.problem.post, codegen.Compiled) for r in policy.robots)
        seen.append({r.problem.fast._path for r in policy.robots} | {r.problem.post._path for r in policy.robots})
    assert len(seen[0]) == len(seen[1]) == 4 and not seen[0] & seen[1]
    assert set(libraries(tmp_path)) == seen[0] | seen[1]
    sizes = {json.loads(record_of(p).read_text())["signature"]["in"][0][0] for p in seen[0] | seen[1]}
    assert len(sizes) >= 2  # the decision variables of horizon 2 and 3 (and the keys say so)


def test_the_cache_key_covers_size_source_casadi_compiler_and_flags(monkeypatch):
    f2, f3 = small(2, name="same")[0], small(3, name="same")[0]
    source = codegen.generate(f2)
    key = codecache.cache_key(f2, source, "cc")[0]
    assert codecache.cache_key(f3, source, "cc")[0] != key  # the size alone
    assert codecache.cache_key(f2, source + " ", "cc")[0] != key
    assert codecache.cache_key(f2, source, "gcc")[0] != key
    monkeypatch.setattr(codecache, "CFLAGS", (*codecache.CFLAGS, "-g"))
    assert codecache.cache_key(f2, source, "cc")[0] != key
    monkeypatch.undo()
    monkeypatch.setattr(codecache.ca, "__version__", "0.0.0")
    assert codecache.cache_key(f2, source, "cc")[0] != key


@needs_cc
@pytest.mark.parametrize("which", ["root", "version"])
def test_a_cache_folder_others_can_write_is_refused(monkeypatch, tmp_path, which):
    """A shared ``FORMATION_ENV_CACHE`` (mode 0o777): nothing is built or loaded there, one warning says
    why, and the controller runs on CasADi's evaluation."""
    root = tmp_path / "shared"
    folder = root / f"nmpc-{ca.__version__}"
    folder.mkdir(parents=True)
    os.chmod(root if which == "root" else folder, 0o777)
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(root))
    env = parallel_env(max_steps=3)
    with pytest.warns(UserWarning, match="writable by group or others") as caught:
        policy = DistributedNMPC(env)
    assert len([w for w in caught if "NMPC" in str(w.message)]) == 1
    assert all(isinstance(r.problem.fast, Buffered) and isinstance(r.problem.post, Buffered) for r in policy.robots)
    assert np.isfinite(run_episode(env, policy, seed=0).reward).all()
    assert not list(root.rglob("*.so"))


@needs_cc
def test_the_cache_is_created_private(monkeypatch, tmp_path):
    root = tmp_path / "new" / "cache"
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(root))
    old = os.umask(0o002)  # a group-writable default: the cache stays private anyway
    try:
        assert codegen.compile_function(*small()) is not None
    finally:
        os.umask(old)
    (lib,) = libraries(root)
    for path in (root, lib.parent):
        assert stat.S_IMODE(path.stat().st_mode) == 0o700, path
    for path in (lib, record_of(lib)):
        assert path.stat().st_uid == os.geteuid() and not path.stat().st_mode & 0o077, path


@needs_cc
@pytest.mark.parametrize("change", ["chmod", "chmod record", "chown", "chown folder"])
def test_a_library_others_own_or_can_write_is_refused(monkeypatch, tmp_path, change):
    """A library or record others can write, or one (or its folder) another user owns (a planted
    library would run in this process): refused with a warning, left where it is."""
    if change.startswith("chown") and os.geteuid() != 0:
        pytest.skip("only root can give a file to another user")
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(tmp_path))
    f, ins, outs = small(name=f"owned_{change.replace(' ', '_')}")
    assert codegen.compile_function(f, ins, outs) is not None
    (lib,) = libraries(tmp_path)
    if change == "chmod":
        os.chmod(lib, 0o666)
        match = "the compiled library .* is writable by group or others"
    elif change == "chmod record":
        os.chmod(record_of(lib), 0o622)
        match = "the hash record .* is writable by group or others"
    elif change == "chown":
        os.chown(lib, 65534, 65534)
        match = "owned by uid 65534"
    else:
        os.chown(lib.parent, 65534, 65534)
        match = "owned by uid 65534"
    with pytest.warns(UserWarning, match=match):
        assert codegen.compile_function(f, *small(name=f.name())[1:]) is None
    assert libraries(tmp_path) == [lib]  # left alone: not deleted, not replaced


def fake_compiler(tmp_path: Path) -> Path:
    """A "compiler" that hangs, in a child of its own (as gcc runs cc1): the whole group must be killed."""
    script = tmp_path / "hanging-cc"
    script.write_text(f"#!/bin/sh\necho called >> {tmp_path / 'calls'}\nsleep 60 &\nwait\n")
    script.chmod(0o755)
    return script


@pytest.mark.parametrize("variable", ["env", "constant"])
def test_a_hanging_compiler_times_out_with_a_warning(monkeypatch, tmp_path, variable):
    monkeypatch.setenv("FORMATION_ENV_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(fake_compiler(tmp_path)))
    if variable == "env":
        monkeypatch.setenv("FORMATION_ENV_CC_TIMEOUT", "0.5")
    else:
        monkeypatch.delenv("FORMATION_ENV_CC_TIMEOUT", raising=False)
        monkeypatch.setattr(codecache, "COMPILE_TIMEOUT_S", 0.5)
    env = parallel_env(max_steps=3)
    with pytest.warns(UserWarning, match=r"the C compiler .*hanging-cc timed out after 0.5 s") as caught:
        policy = DistributedNMPC(env)
    # one timeout for the process, not one per function: the hanging compiler was started once
    assert (tmp_path / "calls").read_text().count("called") == 1
    assert len([w for w in caught if "NMPC" in str(w.message)]) == 1
    assert all(isinstance(r.problem.fast, Buffered) and isinstance(r.problem.post, Buffered) for r in policy.robots)
    assert np.isfinite(run_episode(env, policy, seed=0).reward).all()
    assert not list((tmp_path / "cache").rglob("*.so"))


@pytest.mark.parametrize("value", ["soon", "0", "-3", "nan"])
def test_a_bad_timeout_variable_falls_back_to_the_default_with_a_warning(monkeypatch, value):
    monkeypatch.setenv("FORMATION_ENV_CC_TIMEOUT", value)
    with pytest.warns(UserWarning, match=f"FORMATION_ENV_CC_TIMEOUT={value!r}"):
        assert codecache.compile_timeout() == codecache.COMPILE_TIMEOUT_S
    monkeypatch.setenv("FORMATION_ENV_CC_TIMEOUT", "7.5")
    assert codecache.compile_timeout() == 7.5
