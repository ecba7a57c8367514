"""Argument types of the command line, in one place: each checks one value and names what it expects.

Used as argparse ``type=`` functions, so a bad value is an argparse error naming the option
(usage, one error line, exit code 2), before any work starts.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from formation_env.rollout import SETTLE_TIME


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def finite_nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    value = _number(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def nonneg_int(text: str) -> int:
    """An integer >= 0."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def output_folder(text: str) -> Path:
    """A folder that can be written whole (created, or replaced if formation-env wrote it)."""
    from formation_apps.records import check_output_folder

    try:
        return check_output_folder(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def parent_folder(text: str) -> Path:
    """A folder in which run folders can be created."""
    from formation_apps.records import check_output_folder

    try:
        check_output_folder(Path(text) / ".formation-env-probe")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).replace("/.formation-env-probe", "")) from None
    return Path(text)


def yaml_file(text: str) -> Path:
    """An existing, readable YAML file holding a mapping."""
    import yaml

    path = Path(text)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot read {text} ({exc.strerror or exc})") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise argparse.ArgumentTypeError(f"{text} is not valid YAML ({_first_line(exc)})") from None
    if not isinstance(data, dict):
        raise argparse.ArgumentTypeError(
            f"{text}: expected a YAML mapping of config entries, got {type(data).__name__}"
        )
    return path


def key_value(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` with the value parsed as YAML (its type is checked against the config later)."""
    import yaml

    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise argparse.ArgumentTypeError(
            f"{key.strip()}: the value {value!r} does not parse ({_first_line(exc)})"
        ) from None


def _first_line(exc: BaseException) -> str:
    """A YAML error as one short line: the problem and where (line and column, 1-based)."""
    problem, mark = getattr(exc, "problem", None), getattr(exc, "problem_mark", None)
    if problem and mark is not None:
        return f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    return " ".join(str(exc).split())[:200]


yaml_error = _first_line


def default_settle(duration: float, settle: float = SETTLE_TIME) -> float:
    """The time after which errors are summarised when ``--settle`` is not given: ``settle`` [s], or
    half of a shorter episode, so that a short run still summarises its second half."""
    return min(settle, duration / 2) if duration > 0 else 0.0
