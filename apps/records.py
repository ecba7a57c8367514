"""Output folders and machine-readable files of a run: per-step CSV and JSON, each written atomically.

A file is written to a temporary sibling and moved into place, so a reader (or an interrupted
run) never sees half of it. A whole output folder is written the same way (``output_folder``):
into a hidden sibling, moved into place when the set is complete.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.rollout import METRICS, Episode

# An existing output folder is replaced whole, so it must be one this package wrote (or empty):
# it holds one of these files and no folders but these (the training run's logs).
OUTPUT_MARKERS = ("metrics.json", "summary.json", "model.zip")
OUTPUT_SUBFOLDERS = ("tb", "eval", "best", "checkpoints")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _target(path: str | Path) -> Path:
    path = Path(os.path.abspath(path))
    return path.resolve() if path.is_symlink() else path


def check_output_folder(path: str | Path) -> Path:
    """Check, before any work, that ``path`` can be written as a whole output folder; return it.

    ``path`` need not exist. If it does, it must be an empty folder or one this package wrote
    (it is replaced whole). Nothing is left behind by the check.

    Raises:
        ValueError: naming the folder and what is wrong.
    """
    target = _target(path)
    if target.parent == target:
        raise ValueError(f"{path}: expected a folder that can be replaced, got the file system root")
    if target.exists():
        if not target.is_dir():
            raise ValueError(f"{path}: exists and is not a folder")
        entries = list(target.iterdir())
        ours = any(e.name in OUTPUT_MARKERS for e in entries) and all(
            e.name in OUTPUT_SUBFOLDERS or not e.is_dir() for e in entries
        )
        if entries and not ours:
            raise ValueError(
                f"{path}: a non-empty folder that formation-env did not write (it would be replaced "
                f"whole); choose a new folder or empty it"
            )
    missing = []
    parent = target.parent
    while not parent.exists():
        missing.append(parent)
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{path}: cannot be created, {parent} is not a folder")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        for folder in reversed(missing):
            folder.mkdir()
        probe = tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".probe")
        os.rmdir(probe)
    except OSError as exc:
        raise ValueError(f"{path}: cannot be created ({exc.strerror or exc})") from None
    finally:
        for folder in missing:  # innermost first
            try:
                folder.rmdir()
            except OSError:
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


@contextmanager
def output_folder(path: str | Path) -> Iterator[Path]:
    """Write a run's whole output folder, atomically as a set.

    Yields a fresh hidden sibling folder to write into. When the block finishes, the sibling
    replaces ``path`` (an old folder's files go only then, all at once); when it raises (an
    error, Ctrl-C), the sibling is removed and ``path`` is left as it was.

    Raises:
        ValueError: ``path`` cannot be written (see ``check_output_folder``), before the block runs.
    """
    check_output_folder(path)
    target = _target(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".new"))
    os.chmod(staging, 0o777 & ~_umask())  # mkdtemp makes it private; the folder is for the user as mkdir makes it
    try:
        yield staging
        with _signals_held():  # the swap: both renames, or (if the first fails) neither
            old = None
            if target.exists():
                old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".old"))
                os.rmdir(old)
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


def write_json(data: Any, path: Path) -> Path:
    """Write ``data`` as indented JSON (numpy values as lists), creating the folder."""
    return write_text(
        json.dumps(data, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)), path
    )
