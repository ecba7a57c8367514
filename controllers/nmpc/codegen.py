"""CasADi functions compiled to C once, cached on disk, and called on numpy arrays through ctypes.

CasADi's ``sqpmethod`` with the ``qrqp`` QP solver (problem (11) up to ``QRQP_MAX_HORIZON``
intervals) generates self-contained C. Compiled with ``cc -O2 -ffp-contract=off`` (no fused
multiply-adds, which CasADi's own evaluation does not make either) it makes the same iterates as
CasADi's evaluation of the same solver, bit for bit, in about half the time at horizon 3. The
``hpipm``, ``daqp`` and ``osqp`` plugins generate C that includes and links those libraries (whose
headers and shared objects CasADi's wheel ships); HPIPM's compiles that way, but its iterates differ
from CasADi's in the last digits, so :class:`~controllers.nmpc.problem.LocalProblem` compiles only
the qrqp SQP (and, at every horizon, its post-solve evaluation of ``J_i*`` and the tail: plain
expressions, bit for bit too).

The generated solver reports neither its iterations nor whether it converged, and it iterates on
whatever its functions return, where CasADi's evaluation fails the solve as soon as the cost, the
constraints, their derivatives or the Hessian at an iterate are not finite (NaN or inf in the
parameters or the warm start). Its source is patched at its main loop, found by exact text (if one
anchor is missing, nothing is compiled): those evaluations fail the call when an output is not
finite, as CasADi's do, and the convergence test and the iteration counter are recorded in an
exported array, ``nmpc_report = (iterations, converged)``. The test is CasADi's own
(``pr_inf < tol_pr && du_inf < tol_du`` on the iterate it returns), so "converged" means what
``stats()["success"]`` means for CasADi's ``sqpmethod``. Functions compiled from the same source
share one library and its memory and report: calls must be sequential (one thread per process, as
the controller's solves and its worker processes are).

:func:`compile_function` returns a :class:`Compiled` (the interface of
:class:`~controllers.nmpc.buffers.Buffered`) or ``None`` when there is no C compiler
(``$CC``, else ``cc`` or ``gcc`` on the ``PATH``), the code cannot be generated or compiled, the
compiler runs longer than :func:`compile_timeout` (``$FORMATION_ENV_CC_TIMEOUT`` seconds, else
``COMPILE_TIMEOUT_S``; after one timeout a process compiles nothing more), the cache is not private
to this user, or the compiled function does not reproduce CasADi's outputs on a check input: the
caller then keeps CasADi's evaluation, with one warning saying why.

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
  ``sha256``, and only if its signature (inputs, outputs, their sparsity) is the function's.

A missing or unreadable record, a missing or damaged library, or one that does not load or fit, is
rebuilt once, with one warning. The cache folders, records and libraries must be owned by this user
and not writable by group or others (a library another user can plant would run in this process):
otherwise nothing is compiled or loaded (folders are created with mode ``0o700``).
"""

from __future__ import annotations

import ctypes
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
import threading
import warnings
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

# -Bsymbolic: each library binds its own symbols (every solver exports the same names); macOS's
# linker binds them so by default and has no such flag
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off") + (() if sys.platform == "darwin" else ("-Wl,-Bsymbolic",))
# seconds the compiler may run per call (an SQP takes about 1.5 s at horizon 3, 3 s at 5): a hung
# compiler must not block every construction; $FORMATION_ENV_CC_TIMEOUT overrides it
COMPILE_TIMEOUT_S = 60.0
CACHE_LAYOUT = 2  # part of every key: a change of the cache's layout or key never reuses old files
_PTR = ctypes.POINTER(ctypes.c_double)
_LOADED: dict[Path, ctypes.CDLL] = {}  # one handle per library file (dlopen shares it anyway)
_LOCKS: dict[Path, threading.Lock] = {}  # one per library: its functions share a memory and a report
_CHECKED_OUT: dict[tuple[Path, str], int] = {}  # one CasADi memory per function and library: calls are sequential
_TIMED_OUT: dict[str, float] = {}  # compilers that timed out in this process (and after how long): not run again

# the generated sqpmethod's main loop (CasADi 3.8): its convergence test and iteration counter
_CONVERGED = re.compile(r"if \(iter_count >= 0 && pr_inf < [^&]+ && du_inf < [^)]+\) break;")
_COUNTER = "    iter_count++;\n"
_REPORT = (
    "CASADI_SYMBOL_EXPORT casadi_int nmpc_report[2];  /* (iterations, converged) of the last solve */\n"
    "static int nmpc_finite(const casadi_real* x, casadi_int n) {\n"
    "  casadi_int i;\n"
    "  for (i = 0; i < n; ++i) if (!isfinite(x[i])) return 0;\n"
    "  return 1;\n"
    "}\n"
)
# the evaluations of f, its gradient, g and its Jacobian, and of the Hessian at each iterate: CasADi's
# own evaluation fails the solve when one of their outputs is not finite, the generated code does not
_EVALUATION = re.compile(
    r"    d->res\[3\] = d->Jk;\n    if \(casadi_f\d+\(d->arg, d->res, d->iw, d->w, 0\)\) return 1;\n"
)
_HESSIAN = re.compile(r"    d->res\[0\] = d->Bk;\n    if \(casadi_f\d+\(d->arg, d->res, d->iw, d->w, 0\)\) return 1;\n")
_EVALUATION_CHECK = (
    "    if (!nmpc_finite(&d_nlp.objective, 1) || !nmpc_finite(d->gf, p_nlp.nx)\n"
    "        || !nmpc_finite(d_nlp.z + p_nlp.nx, p_nlp.ng) || !nmpc_finite(d->Jk, p.sp_a[2 + p.sp_a[1]])) return 1;\n"
)
_HESSIAN_CHECK = "    if (!nmpc_finite(d->Bk, p.sp_h[2 + p.sp_h[1]])) return 1;\n"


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


def generate(function: ca.Function, solver: bool = False) -> str:
    """C source of ``function`` (its entry point named as the function); if ``solver`` (a ``sqpmethod``), patched
    to report its iterations and convergence. Raises ``RuntimeError`` if the patch's anchors are missing."""
    name = function.name()  # CasADi's function names are C identifiers
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        gen.add(function)
        gen.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c").read_text()
    if not solver:
        return source
    hits = _CONVERGED.findall(source)
    if len(hits) != 1 or source.count(_COUNTER) != 1:
        raise RuntimeError(f"{name}: the generated solver's loop is not the one this module patches")
    source = source.replace(hits[0], hits[0].replace("break;", "{ nmpc_report[1] = 1; break; }"))
    for anchor, check in ((_EVALUATION, _EVALUATION_CHECK), (_HESSIAN, _HESSIAN_CHECK)):
        found = anchor.findall(source)
        if len(found) != 1:
            raise RuntimeError(f"{name}: the generated solver's evaluations are not the ones this module patches")
        source = source.replace(found[0], found[0] + check)
    source = source.replace(_COUNTER, _COUNTER + "    nmpc_report[0] = iter_count;\n")
    # the report is reset where the solver's body starts: after its local declarations
    head = re.search(r"struct casadi_sqpmethod_data\* d=&casadi_f\d+_mem\[mem\];\n", source)
    if head is None:
        raise RuntimeError(f"{name}: the generated solver's entry is not the one this module patches")
    source = source[: head.end()] + "  nmpc_report[0] = 0; nmpc_report[1] = 0;\n" + source[head.end() :]
    # the report is declared after the preamble's symbol-visibility block, before every function
    preamble = source.find("/* Symbol visibility in DLLs */")
    end = source.find("\n#endif\n", preamble)
    if preamble < 0 or end < 0:
        raise RuntimeError(f"{name}: the generated file's preamble is not the one this module patches")
    end += len("\n#endif\n")
    return source[:end] + _REPORT + source[end:]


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


def _fall_back(reason: str) -> None:
    """Say once per reason that CasADi's own evaluation is used (about 2x slower at horizon 3)."""
    _warn_once(f"NMPC: the SQP is not compiled ({reason}); using CasADi's evaluation", stacklevel=4)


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


def _dlopen(path: Path) -> ctypes.CDLL:
    """``dlopen`` of ``path`` (a function of its own: tests make it fail)."""
    return ctypes.CDLL(str(path))


def _sparsity(pointer: Any, rows: int, cols: int, nnz: int) -> tuple | None:
    """A library's compressed sparsity pattern at ``pointer`` as ``(rows, cols, colind, row)``, read
    no further than a pattern of the expected ``rows``, ``cols`` and ``nnz`` (the library's own
    array may be shorter); ``None`` if its size is not that."""
    if not pointer or (pointer[0], pointer[1]) != (rows, cols):
        return None
    if pointer[2] == 1:  # CasADi's short form of a dense pattern: (rows, cols, 1)
        if rows * cols != nnz:
            return None
        return rows, cols, tuple(j * rows for j in range(cols + 1)), tuple(range(rows)) * cols
    colind = tuple(pointer[2 + j] for j in range(cols + 1))
    if colind[-1] != nnz:
        return None
    return rows, cols, colind, tuple(pointer[3 + cols + k] for k in range(nnz))


def _check_signature(lib: ctypes.CDLL, function: ca.Function) -> None:
    """Refuse a library whose entry points or signature (inputs, outputs, their sparsity) are not
    those of ``function``: the self-check alone passes a library of another size on zero inputs.

    Raises:
        LibraryError: they differ.
    """
    name = function.name()
    try:
        counts = [getattr(lib, f"{name}_{side}") for side in ("n_in", "n_out")]
        patterns = [getattr(lib, f"{name}_sparsity_{side}") for side in ("in", "out")]
        for symbol in (name, f"{name}_work", f"{name}_checkout", f"{name}_incref"):
            getattr(lib, symbol)
    except AttributeError as e:
        raise LibraryError(f"it does not define {name}: {e}") from e
    for count in counts:
        count.argtypes, count.restype = [], ctypes.c_longlong
    for pattern in patterns:
        pattern.argtypes, pattern.restype = [ctypes.c_longlong], ctypes.POINTER(ctypes.c_longlong)
    got, want = (counts[0](), counts[1]()), (function.n_in(), function.n_out())
    if got != want:
        raise LibraryError(f"it has {got[0]} inputs and {got[1]} outputs, {name} {want[0]} and {want[1]}")
    for side, pattern, n, expected in (
        ("input", patterns[0], want[0], function.sparsity_in),
        ("output", patterns[1], want[1], function.sparsity_out),
    ):
        for i in range(n):
            sp = expected(i)
            rows, cols = sp.size1(), sp.size2()
            if _sparsity(pattern(i), rows, cols, sp.nnz()) != (rows, cols, tuple(sp.colind()), tuple(sp.row())):
                p = pattern(i)
                size = f"{p[0]}x{p[1]}" if p else "undefined"
                raise LibraryError(f"its {side} {i} is {size}, {name}'s {rows}x{cols} ({sp.nnz()} nonzeros)")


def _open(path: Path, function: ca.Function) -> ctypes.CDLL:
    """The loaded library at ``path`` (one handle per file), checked to fit ``function``.

    Raises:
        LibraryError: it does not load or fit.
    """
    lib = _LOADED.get(path)
    if lib is None:
        try:
            lib = _dlopen(path)
        except OSError as e:
            raise LibraryError(str(e)) from e
    _check_signature(lib, function)
    _LOADED.setdefault(path, lib)
    return lib


def _discard(old: Path | None, new: Path) -> None:
    """Remove ``old``, a damaged library ``new`` replaces under another name (best effort: a process
    that has it loaded keeps its mapping)."""
    if old is not None and old != new and old.suffix == ".so":
        try:
            old.unlink()
        except OSError:
            pass


def load_library(function: ca.Function, source: str, cc: str, folder: Path) -> tuple[ctypes.CDLL, Path]:
    """``function``'s library compiled from ``source``: from the cache if it checks out, else built.

    A library to rebuild (see :func:`_cached`), or a cached one that does not load or fit, is
    rebuilt once, with a warning saying why.

    Args:
        function: the CasADi function.
        source: its C source (:func:`generate`).
        cc: the compiler's path.
        folder: the cache folder (:func:`private_cache_dir`).

    Returns:
        The loaded library and its path.

    Raises:
        LibraryError: the library built here does not load or fit.
        UnsafeCacheError: a record or library is not this user's alone.
        subprocess.TimeoutExpired: the compiler hangs.
        RuntimeError: the compiler fails.
    """
    key, parts = cache_key(function, source, cc)
    stem = f"{function.name()}-{key}"
    try:
        path, old = _cached(folder, stem), None
    except _Stale as stale:
        _warn_once(f"NMPC: rebuilding the compiled library {stale.path}: {stale.why}", stacklevel=4)
        path, old = None, stale.path
    if path is None:
        path = build_library(folder, stem, source, cc, {"key": key, **parts})
        _discard(old, path)
        return _open(path, function), path
    try:
        return _open(path, function), path
    except LibraryError as e:  # a stale file that checks out (say, built elsewhere): rebuilt once
        _warn_once(f"NMPC: rebuilding the compiled library {path}: it could not be loaded ({e})", stacklevel=4)
    new = build_library(folder, stem, source, cc, {"key": key, **parts})
    _discard(path, new)
    return _open(new, function), new


class Compiled:
    """A compiled CasADi function bound to numpy ``inputs`` and ``outputs``, as
    :class:`~controllers.nmpc.buffers.Buffered` (same arrays, same call, same ``stats()`` keys a
    solver's caller reads: ``success``, ``iter_count``, ``return_status``)."""

    def __init__(
        self,
        lib: ctypes.CDLL,
        path: Path,
        name: str,
        function: ca.Function,
        inputs: list[np.ndarray],
        outputs: list[np.ndarray],
        max_iter: int | None = None,
    ):
        self.function, self.name, self.inputs, self.outputs = function, name, inputs, outputs
        for side, bound, nnz in (("input", inputs, function.nnz_in), ("output", outputs, function.nnz_out)):
            for i, a in enumerate(bound):
                if not (a.dtype == np.float64 and a.flags.c_contiguous and a.size == nnz(i)):
                    raise ValueError(f"{name}: {side} {i} needs a contiguous float64 array of {nnz(i)}")
        n_arg, n_res, n_iw, n_w = (ctypes.c_longlong() for _ in range(4))
        getattr(lib, f"{name}_work")(*(ctypes.byref(v) for v in (n_arg, n_res, n_iw, n_w)))
        if n_arg.value < len(inputs) or n_res.value < len(outputs):
            raise ValueError(f"{name}: the library's signature does not fit the arrays")
        key = (path, name)
        if key not in _CHECKED_OUT:
            getattr(lib, f"{name}_incref")()
            mem = getattr(lib, f"{name}_checkout")()
            if mem < 0:
                raise RuntimeError(f"{name}: no CasADi memory to check out")
            _CHECKED_OUT[key] = mem
        self._iw, self._w = np.zeros(max(n_iw.value, 1), dtype=np.int64), np.zeros(max(n_w.value, 1))
        # pointer tables to the bound arrays (extra slots, e.g. for nested functions, stay NULL)
        self._arg = (_PTR * max(n_arg.value, 1))(*[a.ctypes.data_as(_PTR) for a in inputs])
        self._res = (_PTR * max(n_res.value, 1))(*[a.ctypes.data_as(_PTR) for a in outputs])
        entry = getattr(lib, name)
        entry.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        entry.restype = ctypes.c_int
        self._call = entry
        self._args = (
            ctypes.cast(self._arg, ctypes.c_void_p),
            ctypes.cast(self._res, ctypes.c_void_p),
            ctypes.c_void_p(self._iw.ctypes.data),
            ctypes.c_void_p(self._w.ctypes.data),
            _CHECKED_OUT[key],
        )
        self._lib, self._path, self._flag, self.max_iter = lib, path, 0, max_iter
        self._report, self._last = None, (0, False)
        _LOCKS.setdefault(path, threading.Lock())
        if max_iter is not None:  # a patched solver: (iterations, converged) of its last call
            report = (ctypes.c_longlong * 2).in_dll(lib, "nmpc_report")
            self._report = np.ctypeslib.as_array(report)

    def __call__(self) -> list[np.ndarray]:
        """Evaluate on the current inputs; raises ``RuntimeError`` if the compiled code reports an error.

        Functions of one library share its memory and report, and ctypes releases the GIL during
        the call: calls on one library from several Python threads take turns on its lock.
        """
        with _LOCKS[self._path]:
            self._flag = self._call(*self._args)
            if self._report is not None:
                self._last = (int(self._report[0]), bool(self._report[1]))
        if self._flag:
            raise RuntimeError(f"{self.name}: evaluation failed (flag {self._flag})")
        return self.outputs

    def stats(self) -> dict[str, Any]:
        """A solver's ``success``, ``iter_count`` and ``return_status`` after its last call (as CasADi's
        ``sqpmethod`` names them); an empty dict for other functions."""
        if self._report is None:
            return {}
        iterations, converged = self._last
        if converged:
            status = "Solve_Succeeded"
        elif iterations >= self.max_iter:
            status = "Maximum_Iterations_Exceeded"
        else:  # an evaluation that was not finite, or a step too short: the patched loop does not say which
            status = "Solve_Failed"
        return {"success": converged, "iter_count": iterations, "return_status": status}


def _timed_out(cc: str) -> str:
    """The fallback's reason once ``cc`` timed out (the same words for every function: one warning)."""
    return (
        f"the C compiler {cc} timed out after {_TIMED_OUT[cc]:g} s; not run again in this process "
        "(FORMATION_ENV_CC_TIMEOUT sets the limit)"
    )


def compile_function(
    function: ca.Function,
    inputs: list[np.ndarray],
    outputs: list[np.ndarray],
    max_iter: int | None = None,
) -> Compiled | None:
    """``function`` compiled (or loaded from the cache) and bound to ``inputs`` and ``outputs``.

    The compiled outputs must equal CasADi's on the current ``inputs`` (a solver's ``lam_p`` aside:
    CasADi's is NaN with ``calc_lam_p`` off, the generated code computes it anyway); the bound
    arrays are left as they were.

    Args:
        function: the CasADi function.
        inputs: its input arrays (contiguous float64, one per input, of its nonzeros).
        outputs: its output arrays.
        max_iter: the iteration cap of a ``sqpmethod`` solver (``None``: not a solver).

    Returns:
        The :class:`Compiled` function, or ``None`` (with one warning per reason) when CasADi's
        evaluation is to be kept: see the module docstring.
    """
    cc = compiler()
    if cc is None:
        _fall_back("no C compiler: set CC or install cc/gcc")
        return None
    if cc in _TIMED_OUT:  # it hung once: every other function would wait as long
        _fall_back(_timed_out(cc))
        return None
    name = function.name()
    try:
        folder = private_cache_dir()  # before any work: nothing is built where others can write
        source = generate(function, solver=max_iter is not None)
        lib, path = load_library(function, source, cc, folder)
        compiled = Compiled(lib, path, name, function, inputs, outputs, max_iter)
    except subprocess.TimeoutExpired as e:
        _TIMED_OUT[cc] = e.timeout
        _fall_back(_timed_out(cc))
        return None
    except UnsafeCacheError as e:
        _fall_back(f"{e}: the cache must be this user's alone (chmod go-w, or set FORMATION_ENV_CACHE)")
        return None
    except (RuntimeError, OSError, ValueError, subprocess.SubprocessError, AttributeError) as e:
        _fall_back(f"{type(e).__name__}: {e}")
        return None
    values = [a.copy() for a in inputs]
    saved = [a.copy() for a in inputs], [a.copy() for a in outputs]
    expected = function.call([ca.DM(v) for v in values])
    for a, v in zip(inputs, values):
        a[:] = v
    try:
        compiled()
        same = all(
            np.array_equal(np.asarray(e).ravel(), o, equal_nan=True)
            for i, (e, o) in enumerate(zip(expected, outputs))
            if not (max_iter is not None and function.name_out(i) == "lam_p")
        )
    except RuntimeError:
        same = False
    for a, v in zip((*inputs, *outputs), (*saved[0], *saved[1])):
        a[:] = v
    if not same:
        _fall_back(f"{name}: the compiled code does not reproduce CasADi's outputs")
    return compiled if same else None
