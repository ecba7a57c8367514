"""The on-disk cache of the NMPC's compiled libraries, and the C compiler that builds them.

The compiler is ``$CC``, else ``cc`` or ``gcc`` on the ``PATH`` (:func:`compiler`). It runs in a
process group of its own and may run :func:`compile_timeout` seconds per call
(``$FORMATION_ENV_CC_TIMEOUT`` seconds, else ``COMPILE_TIMEOUT_S``): a compiler that runs longer is
killed with everything it started, and after one timeout a process compiles nothing more
(:func:`~controllers.nmpc.codegen.compile_function` then keeps CasADi's evaluation, with one warning).

Libraries are cached under ``$FORMATION_ENV_CACHE`` (default ``$XDG_CACHE_HOME/formation_env`` or
``~/.cache/formation_env``), in ``nmpc-<casadi version>/``: a problem is compiled once per machine
(about 1.5 s at horizon 3), then loaded. The cache is content-addressed and checked before anything
in it is loaded (a library runs in this process, and a damaged one used to kill it in ``dlopen`` or
in the self-check):

* ``<function>-<key>.json``, the record: ``key`` hashes everything the library depends on (the
  function's name and the shapes of its inputs and outputs, so its horizon; the generated source;
  CasADi's version; the compiler's path and ``--version``; the flags; the machine); the record holds
  the library's ``sha256``, written once the library is complete (temporary files in the same
  folder, then ``os.replace``: a record only ever names a whole library);
* ``<function>-<key>-<sha256[:16]>.so``, the library, loaded only if its bytes hash to its record's
  ``sha256``, and only if its signature (inputs, outputs, their sparsity) is the function's
  (:func:`~controllers.nmpc.codegen.load_library`).

A missing or unreadable record, a missing or damaged library, or one that does not load or fit, is
rebuilt once, with one warning. The cache folders, records and libraries must be owned by this user
and not writable by group or others (a library another user can plant would run in this process):
otherwise nothing is compiled or loaded (folders are created with mode ``0o700``).
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import platform
import re
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import casadi as ca

# -Bsymbolic: each library binds its own symbols (every solver exports the same names); macOS's
# linker binds them so by default and has no such flag
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off") + (() if sys.platform == "darwin" else ("-Wl,-Bsymbolic",))
# seconds the compiler may run per call (an SQP takes about 1.5 s at horizon 3, 3 s at 5): a hung
# compiler must not block every construction; $FORMATION_ENV_CC_TIMEOUT overrides it
COMPILE_TIMEOUT_S = 60.0
CACHE_LAYOUT = 2  # part of every key: a change of the cache's layout or key never reuses old files
_TIMED_OUT: dict[str, float] = {}  # compilers that timed out in this process (and after how long): not run again


class UnsafeCacheError(OSError):
    """A cache folder or file that another user owns or can write: nothing in it is loaded."""


class LibraryError(RuntimeError):
    """A library that passed its hash check but does not load, or does not fit its function."""


def cache_dir() -> Path:
    """Where compiled libraries are kept (see the module docstring).

    Returns:
        ``$FORMATION_ENV_CACHE/nmpc-<casadi version>`` (or under the default folder); not created.
    """
    root = os.environ.get("FORMATION_ENV_CACHE")
    if not root:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "formation_env")
    return Path(root) / f"nmpc-{ca.__version__}"


def compiler() -> str | None:
    """The C compiler's path, or ``None``."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and (path := shutil.which(name)):
            return path
    return None


def compile_timeout() -> float:
    """Seconds the C compiler may run per call.

    Returns:
        ``$FORMATION_ENV_CC_TIMEOUT`` if it is a positive, finite number, else ``COMPILE_TIMEOUT_S``
        (with one warning if the variable is set to something else).
    """
    value = os.environ.get("FORMATION_ENV_CC_TIMEOUT", "").strip()
    if not value:
        return COMPILE_TIMEOUT_S
    try:
        timeout = float(value)
    except ValueError:
        timeout = math.nan
    if not (math.isfinite(timeout) and timeout > 0):
        _warn_once(
            f"NMPC: FORMATION_ENV_CC_TIMEOUT={value!r} is not a positive number of seconds; "
            f"the compiler gets {COMPILE_TIMEOUT_S:g} s"
        )
        return COMPILE_TIMEOUT_S
    return timeout


def _run(argv: list[str], timeout: float) -> subprocess.CompletedProcess:
    """Run ``argv`` (the compiler) with its output captured, in a process group of its own.

    Args:
        argv: the command.
        timeout: seconds it may take.

    Returns:
        Its exit status, standard output and error (text).

    Raises:
        subprocess.TimeoutExpired: it ran longer than ``timeout``; the whole group is killed first
            (gcc runs cc1, as and ld, which hold its pipes: killing the driver alone would leave
            them running and this call waiting on them).
        OSError: it could not be started.
    """
    with subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    ) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except BaseException:  # the timeout, or Ctrl-C: nothing the compiler started outlives the call
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (OSError, AttributeError):  # already gone, or no process groups (Windows)
                proc.kill()
            proc.communicate()
            raise
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


@functools.cache
def _compiler_version(cc: str) -> str:
    """The compiler's ``--version`` banner (part of a library's cache key: a changed compiler rebuilds).

    Raises:
        subprocess.TimeoutExpired: the compiler hangs (not cached: the caller stops using it).
    """
    try:
        return _run([cc, "--version"], compile_timeout()).stdout
    except OSError:
        return ""


_WARNED: set[str] = set()


def _warn_once(message: str, stacklevel: int = 3) -> None:
    """Warn ``message`` once per process (a controller compiles several functions, workers more)."""
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, stacklevel=stacklevel)


def _check_private(path: Path, st: os.stat_result, what: str) -> None:
    """Refuse ``path`` (stat ``st``) unless this user owns it and nobody else can write it.

    Raises:
        UnsafeCacheError: another user owns it, or its group or others can write it.
    """
    if not hasattr(os, "geteuid"):  # Windows: no POSIX owners and modes to check
        return
    uid = os.geteuid()
    if st.st_uid != uid:
        raise UnsafeCacheError(f"{what} {path} is owned by uid {st.st_uid}, not by this user (uid {uid})")
    if st.st_mode & 0o022:
        raise UnsafeCacheError(f"{what} {path} is writable by group or others (mode {stat.S_IMODE(st.st_mode):#o})")


def private_cache_dir() -> Path:
    """:func:`cache_dir`, created (mode ``0o700``) if needed and checked to be this user's alone.

    Raises:
        UnsafeCacheError: it or its parent (``$FORMATION_ENV_CACHE``) is another user's, or writable
            by group or others (another user could replace what is in it).
        OSError: it cannot be created.
    """
    folder = cache_dir()
    folder.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    folder.mkdir(mode=0o700, exist_ok=True)
    for path in (folder.parent, folder):
        _check_private(path, os.stat(path), "the cache folder")
    return folder


def _read_private(path: Path, what: str) -> bytes:
    """The bytes of ``path``, checked as :func:`_check_private` through the descriptor they are read
    from (the file checked is the file read; a symbolic link is refused).

    Raises:
        FileNotFoundError: there is no such file.
        UnsafeCacheError: another user owns it, or others can write it.
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as f:
        _check_private(path, os.fstat(fd), what)
        return f.read()


def _signature(function: ca.Function) -> dict[str, Any]:
    """The name of ``function`` and the shape (rows, columns, nonzeros, a hash of the pattern) of each
    input and output: the problem's dimensions and horizon, in a cache key."""

    def shape(sp: ca.Sparsity) -> list:
        return [sp.size1(), sp.size2(), sp.nnz(), hashlib.sha256(str(sp.compress()).encode()).hexdigest()[:16]]

    return {
        "name": function.name(),
        "in": [shape(function.sparsity_in(i)) for i in range(function.n_in())],
        "out": [shape(function.sparsity_out(i)) for i in range(function.n_out())],
    }


def cache_key(function: ca.Function, source: str, cc: str) -> tuple[str, dict[str, Any]]:
    """The cache key of ``function``'s library compiled from ``source`` by ``cc``.

    Args:
        function: the CasADi function (its name and signature).
        source: its generated (and patched) C source.
        cc: the compiler's path.

    Returns:
        The key (24 hex digits) and what it hashes: the cache layout, the function's signature, the
        source's sha256, CasADi's version, the compiler and its ``--version``, the flags, the machine.

    Raises:
        subprocess.TimeoutExpired: ``cc --version`` hangs.
    """
    parts = {
        "layout": CACHE_LAYOUT,
        "signature": _signature(function),
        "source_sha256": hashlib.sha256(source.encode()).hexdigest(),
        "casadi": ca.__version__,
        "compiler": cc,
        "compiler_version": _compiler_version(cc),
        "cflags": list(CFLAGS),
        "machine": platform.machine(),
        "platform": sys.platform,
    }
    key = hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:24]
    return key, parts


class _Stale(Exception):
    """A cached library to rebuild: ``why``, and the file concerned (for the warning and to discard)."""

    def __init__(self, why: str, path: Path):
        super().__init__(why)
        self.why, self.path = why, path


def _cached(folder: Path, stem: str) -> Path | None:
    """The library of ``stem`` in ``folder`` if its record and bytes check out.

    Returns:
        Its path, or ``None`` if it was never built (no record, no library).

    Raises:
        _Stale: it is to be rebuilt (no or an unreadable record, missing, or damaged).
        UnsafeCacheError: its record or library is another user's, or writable by others.
    """
    record = folder / f"{stem}.json"
    try:
        text = _read_private(record, "the hash record")
    except FileNotFoundError:
        # a library without a record: a build cut short between the two, or a lost record
        orphans = sorted(folder.glob(f"{stem}-*.so"))
        if orphans:
            raise _Stale("it has no hash record", orphans[0]) from None
        return None
    try:
        sha = json.loads(text)["sha256"]
        valid = isinstance(sha, str) and re.fullmatch(r"[0-9a-f]{64}", sha) is not None
    except (ValueError, KeyError, TypeError):
        valid = False
    if not valid:
        raise _Stale("its hash record is unreadable", record)
    lib = folder / f"{stem}-{sha[:16]}.so"
    try:
        data = _read_private(lib, "the compiled library")
    except FileNotFoundError:
        raise _Stale("it is missing", lib) from None
    if hashlib.sha256(data).hexdigest() != sha:
        raise _Stale(f"its sha256 does not match its record ({len(data)} bytes): it is damaged", lib)
    # loaded by name below: only this user can replace it in between (checked), with the same bytes
    return lib


def build_library(folder: Path, stem: str, source: str, cc: str, parts: dict[str, Any]) -> Path:
    """Compile ``source`` into ``folder`` as ``<stem>-<sha256[:16]>.so`` and record its hash.

    Args:
        folder: the (private) cache folder.
        stem: ``<function>-<key>``.
        source: the C source.
        cc: the compiler's path.
        parts: what the key hashes (kept in the record, to read).

    Returns:
        The library's path.

    Raises:
        subprocess.TimeoutExpired: the compiler ran longer than :func:`compile_timeout`.
        RuntimeError: it failed.
    """
    with tempfile.TemporaryDirectory(dir=folder, prefix=".build-") as tmp:  # same file system: atomic renames
        src, out, record = Path(tmp, "f.c"), Path(tmp, "f.so"), Path(tmp, "f.json")
        src.write_text(source)
        argv = [cc, *CFLAGS, str(src), "-o", str(out), "-lm"]
        done = _run(argv, compile_timeout())
        if done.returncode != 0:
            last = (done.stderr.strip().splitlines() or [""])[-1]
            raise RuntimeError(
                f"the C compiler {cc} failed (exit status {done.returncode}){': ' if last else ''}{last}"
            )
        with open(out, "rb") as f:
            data = f.read()
            os.fsync(f.fileno())  # on disk before any record names it (a power cut leaves no short file)
        sha = hashlib.sha256(data).hexdigest()
        os.chmod(out, 0o700)  # this user's alone, whatever the umask (a group-writable one would be refused)
        lib = folder / f"{stem}-{sha[:16]}.so"
        os.replace(out, lib)  # concurrent builders (worker processes) write the same bytes, or another name
        fd = os.open(record, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump({"sha256": sha, "library": lib.name, **parts}, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(record, folder / f"{stem}.json")  # last: a record only ever names a complete library
    return lib


def _timed_out(cc: str) -> str:
    """The fallback's reason once ``cc`` timed out (the same words for every function: one warning)."""
    return (
        f"the C compiler {cc} timed out after {_TIMED_OUT[cc]:g} s; not run again in this process "
        "(FORMATION_ENV_CC_TIMEOUT sets the limit)"
    )
