"""The compiler switches of the core.

The core is numpy code over batch-first arrays, but a formation step touches ~3 robots: numpy's
per-call overhead (~0.5-1 us per ufunc on tiny arrays, ~100 calls per step) would make a single
env 5x slower than the peers. numba compiles the same loops to machine code (cached on disk
after the first run). With ``NUMBA_DISABLE_JIT=1`` everything runs as plain Python, bit for bit
the same algorithm, which is handy for debugging.

Compilation time is part of the speed a user sees (the first ``reset()`` waits for it), so
helpers are compiled once each and called, and LLVM inlines the small ones; only a few helpers
with long named-tuple arguments are inlined at numba's IR level (``inline``), which costs
compilation time in every caller: measured, inlining every helper made the first step compile
for ~70 s instead of ~14 s, while inlining none made a copy's step ~25% slower.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path
from typing import Any

from numba import njit
from numba.core import caching, event, sigutils
from numba.core.compiler_lock import global_compiler_lock
from numba.core.dispatcher import Dispatcher

try:
    import fcntl
except ImportError:  # Windows: no advisory file locks; processes compile side by side as before
    fcntl = None

# functions called from Python that may allocate (numba's runtime counts the references of their arrays)
jit = njit(cache=True, nogil=True)
# the kernels and their helpers: functions that read and write the arrays they are given and
# allocate none; a kernel returns no array to Python. Compiled without numba's runtime (``_nrt=False``), so without its
# reference counts: numba keeps one on every array of a named tuple passed to a function with a
# loop (about 5 ns per array and call, a third of a step's cost), and these arrays are all owned
# by the caller.
kernel = njit(cache=True, nogil=True, _nrt=False)
helper = kernel
# the per-copy step's big pieces (a robot's observation, reward and metrics writers, a copy's
# projection and tracking): inlined into the one kernel that calls them, which then passes no named
# tuples of arrays across calls per copy
inline = njit(cache=True, nogil=True, _nrt=False, inline="always")

__all__ = ["compiled", "helper", "inline", "jit", "kernel", "lock_path"]


# numba's disk cache keys a compiled function on its own source file only: a kernel in kernels/step.py
# that inlines or calls a helper of kernels/reward.py would load stale machine code after reward.py alone
# changed (a `git pull` into an editable install does that), silently running the old physics. Every
# function compiled from the folders below is keyed on all their sources instead: the whole core tree
# (formation_env/core and its subpackages, this file's grandparent) and the NMPC's kernels.
_CORE = Path(__file__).resolve().parents[1]
ROOTS = [_CORE, _CORE.parents[1] / "controllers" / "nmpc"]
_stamps: dict[tuple[str, ...], bytes] = {}


def sources_stamp(root: Path) -> bytes:
    """sha256 of every ``.py`` file under ``root`` (names and contents), computed once per process."""
    files = sorted(root.rglob("*.py"))
    key = tuple(str(f) for f in files)
    if key not in _stamps:
        h = hashlib.sha256()
        for f in files:
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
        _stamps[key] = h.digest()
    return _stamps[key]


def _root_of(py_file: str) -> Path | None:
    path = Path(py_file).resolve()
    return next((root for root in ROOTS if path.is_relative_to(root)), None)


class _WholeTreeStamp:
    """A cache locator stamping a function with the sources of its whole folder (see ``ROOTS``)."""

    @classmethod
    def from_function(cls, py_func, py_file):
        return super().from_function(py_func, py_file) if _root_of(py_file) is not None else None

    def get_source_stamp(self):
        return super().get_source_stamp(), sources_stamp(_root_of(self._py_file))


def _numba(name: str) -> type:  # numba 0.68 dropped the underscore of the locators' names
    return getattr(caching, name, None) or getattr(caching, "_" + name)


def _whole_tree(stamp: object) -> bool:
    """Whether ``stamp`` is one :meth:`_WholeTreeStamp.get_source_stamp` made."""
    return isinstance(stamp, tuple) and len(stamp) == 2 and stamp[1] in _stamps.values()


_numba_load_index = caching.IndexDataCacheFile._load_index


def _load_index(self):
    """numba's index of a function's cached overloads, empty (stale) where it names a module or class now gone.

    An index pickles its overloads' argument types together with the source stamp, so numba unpickles it
    before it can see that the stamp is stale, and the named tuples among those types are pickled by their
    module: after a module of the core moved or a class was renamed (a ``git pull`` into an editable
    install does that), the index of a kernel whose own file stayed (the NMPC's, which take
    ``PathTables``) names what no longer imports, and numba raises instead of compiling anew. For the
    functions under ``ROOTS`` such an index is stale, as it is when the stamp differs: the function is
    compiled again and the index rewritten.
    """
    try:
        return _numba_load_index(self)
    except (ImportError, AttributeError):
        if not _whole_tree(self._source_stamp):
            raise
        return {}


caching.IndexDataCacheFile._load_index = _load_index
caching.CacheImpl._locator_classes[:0] = [
    type(f"WholeTree{base.__name__}", (_WholeTreeStamp, base), {})
    for base in map(_numba, ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator"))
]


# The first compilation of a group of kernels in a process says so on stderr, once: on a fresh
# machine the first reset() (or NMPC controller) waits for it, and silence reads as a hang. numba
# fires "numba:compile" only when it compiles (not when it loads a function from its disk cache).
_GROUPS = {  # module prefix (the first that matches): what is compiled, and roughly how long on a 2-core machine [s]
    "formation_env.": ("the simulator", 15),
    "controllers.feedback": ("the feedback controller", 1),
    "controllers.": ("the NMPC controller's kernels", 10),
}
_announced: set[str] = set()
_depth = [0]


# Processes compiling the same kernels into one cache at once (the workers of a sweep, Ray workers,
# parallel CI jobs on a fresh machine) race on numba's cache files: numba writes each function's
# index without any lock between processes, and one such race left a process with only a literal-typed
# overload of a helper and a TypingError at its first reset(). numba offers no lock of its own, so
# every compilation of a function of the core or of the NMPC (its cache look-up, compilation and
# save, ``Dispatcher.compile``) holds an advisory file lock in the folder numba caches that function
# in: a process that waited finds what the first one compiled and loads it. Calls between the folders
# only point down (kernels -> model, controllers -> core), so nested compilations take the locks in
# one order and cannot deadlock; processes compiling in different folders (the experiment's
# controller warm-up beside the simulator's kernel) still overlap.
LOCK_NAME = "formation_env.compile.lock"


def lock_path(dispatcher: Any) -> Path | None:
    """The compile lock of a compiled function of the core or the NMPC: in its cache folder (None otherwise, or uncached)."""
    module = getattr(dispatcher.py_func, "__module__", "") or ""
    folder = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
    if folder is None or not module.startswith(tuple(_GROUPS)):
        return None
    return Path(folder) / LOCK_NAME


class _FileLocks:
    """Compile locks by path: reentrant in a process (taken under numba's compiler lock), exclusive across processes."""

    def __init__(self) -> None:
        self._held: dict[Path, list] = {}  # path -> [count, file descriptor or None]

    def acquire(self, path: Path) -> None:
        entry = self._held.get(path)
        if entry is not None:
            entry[0] += 1
            return
        fd = None
        if fcntl is not None:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)  # flock needs no write access
            except OSError:  # an unwritable folder: compile without the lock, as numba alone would
                fd = None
            if fd is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX)
                except OSError:  # a file system without locks (Lustre without -o flock): no lock
                    os.close(fd)
                    fd = None
                except BaseException:  # Ctrl-C while waiting: nothing held
                    os.close(fd)
                    raise
        self._held[path] = [1, fd]

    def release(self, path: Path) -> None:
        entry = self._held[path]
        entry[0] -= 1
        if entry[0] == 0:
            del self._held[path]
            if entry[1] is not None:
                fcntl.flock(entry[1], fcntl.LOCK_UN)
                os.close(entry[1])

    def held(self) -> list[Path]:
        """The paths this process holds (for tests)."""
        return list(self._held)


_locks = _FileLocks()
_numba_compile = Dispatcher.compile


def _compile(self, sig):
    """numba's ``Dispatcher.compile``, under the function's compile lock (see ``lock_path``) unless already compiled."""
    path = lock_path(self)
    if path is None or tuple(sigutils.normalize_signature(sig)[0]) in self.overloads:
        return _numba_compile(self, sig)
    with global_compiler_lock:  # numba's first, then the file lock: one order in every thread
        _locks.acquire(path)
        try:
            return _numba_compile(self, sig)
        finally:
            _locks.release(path)


Dispatcher.compile = _compile


class _FirstCompile(event.Listener):
    def on_start(self, ev: event.Event) -> None:
        _depth[0] += 1
        if _depth[0] > 1:
            return
        module = getattr(ev.data["dispatcher"].py_func, "__module__", "") or ""
        prefix = next((p for p in _GROUPS if module.startswith(p)), None)
        if prefix is not None and prefix not in _announced:
            _announced.add(prefix)
            what, seconds = _GROUPS[prefix]
            print(f"formation_env: compiling {what} (first run only, about {seconds} s)", file=sys.stderr, flush=True)

    def on_end(self, ev: event.Event) -> None:
        _depth[0] -= 1


event.register("numba:compile", _FirstCompile())


def compiled(prefix: str = "formation_env.") -> bool:
    """Whether this process has compiled a function of the modules under ``prefix`` (not only loaded them)."""
    return prefix in _announced
