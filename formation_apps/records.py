"""Output folders and machine-readable files of a run: per-step CSV and JSON, each written atomically.

A file is written to a temporary sibling and moved into place, so a reader (or an interrupted
run) never sees half of it. A whole output folder is written the same way (``output_folder``):
into a hidden sibling, moved into place when the set is complete.

Every output folder carries a marker file (``MARKER``) naming this package, what wrote the folder and
the process that staged it. An existing folder is replaced only if it carries the marker (or is
empty), so a user's own files are never deleted; the staging folders of killed runs are found by the
same record and removed by the next run into the same place.
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import shlex
import shutil
import signal
import socket
import stat
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.rollout import METRICS, Episode

PACKAGE = "formation_env"
# Written into every output folder (first, into its staging folder): one JSON line with the package,
# what wrote the folder and the staging process. Only folders holding it are ever replaced.
MARKER = ".formation_env-output"
# Hidden siblings of an output folder <name>: .<name>.<token>.new (staging), .<name>.<token>.old (the
# replaced set, during and just after the swap; same token as its staging) and .<name>.<token>.probe
# (check_output_folder). The token is mkdtemp's: 8 characters, never a dot, so <name> is unambiguous.
_SIBLING = re.compile(r"(?P<token>[a-z0-9_]{8})\.(?P<kind>new|old|probe)")
# A leftover holding no owner record is removed only when empty and older than this: an owner writes
# its record right after making the folder, so an unmarked young one may be about to be marked.
STALE_AFTER_S = 3600.0


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _target(path: str | Path) -> Path:
    path = Path(os.path.abspath(path))
    return path.resolve() if path.is_symlink() else path


# --- the marker and the staging process ----------------------------------------------------------------


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """State and start time (clock ticks after boot) of process ``pid`` from /proc, or None where unreadable."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            text = f.read().decode("ascii", "replace")
        fields = text[text.rindex(")") + 2 :].split()  # after the command name, which may hold spaces
        return fields[0], int(fields[19])  # fields 3 and 22 of proc(5)
    except (OSError, ValueError, IndexError):
        return None


def _pid_namespace() -> str | None:
    try:
        return os.readlink("/proc/self/ns/pid")
    except OSError:
        return None


def _owner() -> dict[str, Any]:
    """This process, as recorded in the staging folders it makes.

    The start time tells a live owner from a later process given the same pid; the host name and pid
    namespace tell processes this one cannot see (another machine or container sharing the folder).
    """
    stat_ = _proc_stat(os.getpid())
    return {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "start": None if stat_ is None else stat_[1],
        "pidns": _pid_namespace(),
    }


def _owner_alive(owner: Any) -> bool:
    """Whether the process recorded as ``owner`` may still run: False only when it surely does not."""
    if not isinstance(owner, dict):
        return True
    me = _owner()
    if owner.get("host") != me["host"] or owner.get("pidns") != me["pidns"]:
        return True  # not visible from here
    pid = owner.get("pid")
    if os.name == "nt" or type(pid) is not int or pid <= 0:
        return True  # no signal-0 probe on Windows (os.kill would kill); pid <= 0 means process groups
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it exists, as another user's process
    except (OSError, OverflowError):
        return True
    now = _proc_stat(pid)
    if now is None:
        return True
    state, start = now
    if state == "Z":
        return False  # a zombie runs no code: it was killed and only waits to be reaped
    recorded = owner.get("start")
    return recorded is None or recorded == start  # another start time: the pid was reused


def _version() -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(PACKAGE)
    except PackageNotFoundError:
        return None


def _marker_text(writer: str | None) -> str:
    if writer is None:
        argv = sys.argv or [""]
        writer = shlex.join([Path(argv[0]).name or "python", *argv[1:]])
    record = {"package": PACKAGE, "version": _version(), "writer": writer, "owner": _owner()}
    return json.dumps(record) + "\n"


def _read_marker(folder: Path) -> dict[str, Any] | None:
    """The record in ``folder``'s marker file, or None if it has none this package wrote."""
    path = folder / MARKER
    try:
        if not stat.S_ISREG(path.lstat().st_mode):  # a link or folder of that name is not our marker
            return None
        with open(path, "rb") as f:
            record = json.loads(f.read(1 << 16).decode("utf-8").splitlines()[0])
    except (OSError, ValueError, IndexError):
        return None
    return record if isinstance(record, dict) and record.get("package") == PACKAGE else None


def _refuse_foreign(path: str | Path, target: Path) -> None:
    """Raise unless ``target`` is missing, an empty folder or one carrying this package's marker."""
    if not target.exists():
        return
    if not target.is_dir():
        raise ValueError(f"{path}: exists and is not a folder")
    if any(target.iterdir()) and _read_marker(target) is None:
        raise ValueError(
            f"{path}: a non-empty folder that formation-env did not write (it has no {MARKER} marker file), "
            f"so it is not replaced and nothing in it was touched; folders written by formation-env versions "
            f"before that marker are refused too: remove it or choose another --out"
        )


def check_output_folder(path: str | Path) -> Path:
    """Check, before any work, that ``path`` can be written as a whole output folder; return it.

    ``path`` need not exist. If it does, it must be an empty folder or one this package wrote, known
    by its marker file ``MARKER`` (it is replaced whole). Nothing is left behind by the check.

    Raises:
        ValueError: naming the folder and what is wrong.
    """
    target = _target(path)
    if target.parent == target:
        raise ValueError(f"{path}: expected a folder that can be replaced, got the file system root")
    _refuse_foreign(path, target)
    missing = []
    parent = target.parent
    while not parent.exists():
        missing.append(parent)
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{path}: cannot be created, {parent} is not a folder")
    created: list[Path] = []  # only these are removed again: runs started side by side share the parents
    try:
        for attempt in range(2):
            try:
                for folder in reversed(missing):
                    try:
                        folder.mkdir()
                        created.append(folder)
                    except FileExistsError:  # made meanwhile by a run started beside this one
                        if not folder.is_dir():
                            raise
                probe = tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".probe")
                os.rmdir(probe)
                break
            except FileNotFoundError:  # a parent another run had made was removed by its own check: once more
                if attempt:
                    raise
    except OSError as exc:
        raise ValueError(f"{path}: cannot be created ({exc.strerror or exc})") from None
    finally:
        for folder in reversed(created):  # innermost first
            try:
                folder.rmdir()
            except OSError:  # not empty: another run is writing into it
                pass
    return Path(path)


@contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back (delivered afterwards) while a folder is swapped into place."""
    hold = hasattr(signal, "pthread_sigmask") and threading.current_thread() is threading.main_thread()
    if hold:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        if hold:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _remove_stale_siblings(target: Path) -> None:
    """Remove what killed runs left beside ``target``: staging folders of dead owners and their debris.

    A staging folder (``.new``) goes when the owner in its marker is surely dead; one whose owner
    may be alive, or is unknown, stays (unless it is an empty, old leftover). A swap killed between
    its two renames (``.old`` and ``.new`` of one token, no ``target``) is rolled back: the old set
    is put back, as an interrupted run leaves it. An ``.old`` without its ``.new`` is a replaced set
    whose removal was cut short. Best effort: what cannot be removed is left for the next run.
    """
    try:
        entries = list(os.scandir(target.parent))
    except OSError:
        return
    prefix = f".{target.name}."
    found: dict[str, dict[str, Path]] = {}
    for entry in entries:
        match = _SIBLING.fullmatch(entry.name[len(prefix) :]) if entry.name.startswith(prefix) else None
        try:
            is_folder = entry.is_dir(follow_symlinks=False)  # never follow a link out of the parent
        except OSError:
            is_folder = False
        if match and is_folder:
            found.setdefault(match["token"], {})[match["kind"]] = Path(entry.path)
    for kinds in found.values():
        new, old, probe = kinds.get("new"), kinds.get("old"), kinds.get("probe")
        try:
            if new is not None:
                record = _read_marker(new)
                if record is None:
                    if old is None and _is_stale(new):
                        os.rmdir(new)  # killed before its marker was written; only ever empty
                elif not _owner_alive(record.get("owner")):
                    if old is not None:
                        if os.path.lexists(target):
                            shutil.rmtree(old, ignore_errors=True)
                        else:
                            os.rename(old, target)
                    shutil.rmtree(new, ignore_errors=True)
            elif old is not None:
                shutil.rmtree(old, ignore_errors=True)  # its owner, if alive, only removes it too
            if probe is not None and _is_stale(probe):
                os.rmdir(probe)
        except OSError:
            pass


def _is_stale(folder: Path) -> bool:
    try:
        return time.time() - folder.lstat().st_mtime > STALE_AFTER_S and not any(folder.iterdir())
    except OSError:
        return False


@contextmanager
def output_folder(path: str | Path, *, writer: str | None = None) -> Iterator[Path]:
    """Write a run's whole output folder, atomically as a set.

    Yields a fresh hidden sibling folder to write into, already holding the marker file ``MARKER``
    (the package, ``writer`` and this process). When the block finishes, the sibling replaces
    ``path`` (an old folder's files go only then, all at once); when it raises (an error, Ctrl-C),
    the sibling is removed and ``path`` is left as it was. Staging folders that killed runs left
    beside ``path`` are removed first (see ``_remove_stale_siblings``).

    Args:
        path: The output folder: missing, empty, or written by this package.
        writer: What writes the folder, recorded in its marker; by default the command line.

    Raises:
        ValueError: ``path`` cannot be written (see ``check_output_folder``), before the block runs;
            or, after it, ``path`` was meanwhile filled by something else (it is then kept, the new set
            dropped).
    """
    target = _target(path)
    if target.parent != target and target.parent.is_dir():
        _remove_stale_siblings(target)  # first: a rolled-back swap puts a folder back, checked next
    check_output_folder(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".new"))
    try:
        os.chmod(staging, 0o777 & ~_umask())  # mkdtemp makes it private; the folder is for the user as mkdir makes it
        write_text(_marker_text(writer), staging / MARKER)  # at once: it names the owner to later runs
        yield staging
        with _signals_held():  # the swap: both renames, or (if the first fails) neither
            _refuse_foreign(path, target)  # again: a run can take hours, and the folder can change meanwhile
            old = None
            if target.exists():
                old = staging.with_name(staging.name[: -len(".new")] + ".old")  # its token pairs it with staging
                os.rename(target, old)
            try:
                os.rename(staging, target)
            except OSError:
                if old is not None:
                    os.rename(old, target)
                raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def write_text(text: str, path: Path) -> Path:
    """Write ``text`` to ``path`` atomically, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; the file is as open() would make it
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_steps_csv(ep: Episode, path: Path) -> Path:
    """One row per step and robot: time, pose, virtual vehicle, metrics, reward."""
    f = io.StringIO()
    w = csv.writer(f)
    w.writerow(["t", "robot", "x", "y", "theta", "s", *METRICS, "reward"])
    for k, t in enumerate(ep.time):
        for i in range(ep.pose.shape[1]):
            reward = ep.reward[k - 1, i] if k > 0 else 0.0
            w.writerow(
                [
                    f"{t:.3f}",
                    i,
                    *np.round(ep.pose[k, i], 6),
                    round(float(ep.s[k, i]), 6),
                    *(round(float(ep.metrics[m][k, i]), 6) for m in METRICS),
                    round(float(reward), 8),
                ]
            )
    return write_text(f.getvalue(), path)


def json_text(data: Any) -> str:
    """``data`` as indented JSON: numpy values as lists, paths and other objects as their text."""
    return json.dumps(data, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))


def write_json(data: Any, path: Path) -> Path:
    """Write ``data`` as indented JSON (:func:`json_text`), creating the folder."""
    return write_text(json_text(data), path)


def csv_text(rows: list[dict[str, Any]], fields: Sequence[str] | None = None) -> str:
    """``rows`` as CSV with the columns ``fields`` (others left out), by default every key seen (missing: empty)."""
    f = io.StringIO()
    fields = list(dict.fromkeys(k for r in rows for k in r)) if fields is None else list(fields)
    w = csv.DictWriter(f, fieldnames=fields, restval="", extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    return f.getvalue()
