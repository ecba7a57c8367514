"""Machine-readable files of a run: per-step CSV and JSON, each written atomically.

A file is written to a temporary sibling and moved into place, so a reader (or an interrupted
run) never sees half of it.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.rollout import METRICS, Episode


def write_text(text: str, path: Path) -> Path:
    """Write ``text`` to ``path`` atomically, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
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
            w.writerow([f"{t:.3f}", i, *np.round(ep.pose[k, i], 6), round(float(ep.s[k, i]), 6),
                        *(round(float(ep.metrics[m][k, i]), 6) for m in METRICS), round(float(reward), 8)])  # fmt: skip
    return write_text(f.getvalue(), path)


def write_json(data: Any, path: Path) -> Path:
    """Write ``data`` as indented JSON (numpy values as lists), creating the folder."""
    return write_text(json.dumps(data, indent=2, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)), path)
