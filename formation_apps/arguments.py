"""Command arguments: one frozen dataclass per command, its fields carrying their help and checks, and the
argparse parser made from the dataclasses.

A command's dataclass (a :class:`CommandArgs`) declares each option once, with :func:`arg`: its
default, help text (units in brackets), a :class:`Check` of each value and its choices. The same
check runs on the command line's text (an argparse error naming the option: usage, one line,
exit code 2) and on a value given in Python (:class:`FieldError` naming the field, from
``__post_init__``). Checks across fields sit in the class's ``__post_init__``, defaults that
depend on other fields in ``resolved()``, checks against the file system (output folders, model
folders, config files) in ``check()``; the command line runs all three before any work.

Why not tyro (it installs from PyPI): its errors are panels of its own rather than argparse's usage
line and ``error:`` line that the tests and users rely on, and our cross-field checks and
file-system checks would still need the mapping from fields back to options written here. Reading
``dataclasses.fields`` and the type hints is a few dozen lines and adds no dependency.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

from formation_env.rollout import SETTLE_TIME

SETTLE_HELP = f"[s] errors are summarised after this time (default: {SETTLE_TIME:g}, or half a shorter episode)"
WORKERS_HELP = "worker processes (0: one per core, 1: in this process)"
OUT_HELP = "output folder (replaced whole)"
RAY_HELP = "run on this Ray cluster ('local' starts one here)"


class FieldError(ValueError):
    """A bad value of the field ``field``; ``str()`` is ``"<where>: <message>"``, ``where`` the field's name unless
    given (``--set n_envs``: the override of one config entry)."""

    def __init__(self, field: str, message: str, where: str | None = None):
        self.field, self.message, self.where = field, message, where
        super().__init__(f"{where or field}: {message}")


@dataclasses.dataclass(frozen=True)
class Check:
    """A test of one value and what it expects, for the message ``expected <expects>, got <value>``."""

    test: Callable[[Any], bool]
    expects: str


POSITIVE = Check(lambda v: v > 0, "a positive number")
NONNEG = Check(lambda v: v >= 0, "a number >= 0")
POSITIVE_INT = Check(lambda v: v >= 1, "a positive integer")
NONNEG_INT = Check(lambda v: v >= 0, "an integer >= 0")


def arg(
    default: Any = dataclasses.MISSING,
    help: str = "",
    *,
    check: Check | None = None,
    choices: typing.Iterable[str] | None = None,
    flag: str | None = None,
    metavar: str | None = None,
    positional: bool = False,
    cli: bool = True,
) -> Any:
    """A field of a command's dataclass; a list default is copied for every instance.

    Args:
        default: The value when the option is not given (none: a required option).
        help: What the value means, units in brackets.
        check: A test of each value (of each item of a list).
        choices: The values allowed.
        flag: The option's name, if not ``--<name>`` (a bool that defaults to True: ``--no-<name>``).
        metavar: The value's name in the usage line.
        positional: An argument without a flag (``formation-env curves RUN...``).
        cli: False for fields the command line does not set.
    """
    meta = {"help": help, "check": check, "choices": tuple(choices) if choices else None, "flag": flag}
    meta |= {"metavar": metavar, "positional": positional, "cli": cli}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class _Spec(typing.NamedTuple):
    """A field and its type hint taken apart: ``list[int] | None`` is kind int, container list, optional."""

    field: dataclasses.Field
    kind: Any
    container: Any  # list, dict or None
    optional: bool


@functools.cache
def _specs(cls: type) -> list[_Spec]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        hint, args = hints[f.name], typing.get_args(hints[f.name])
        optional = isinstance(hint, types.UnionType) and type(None) in args
        if optional:
            (hint,) = [a for a in args if a is not type(None)]
        container = typing.get_origin(hint)
        kind = typing.get_args(hint)[-1] if container in (list, dict) else hint
        out.append(_Spec(f, kind, container if container in (list, dict) else None, optional))
    return out


def _type_error(kind: Any, value: Any) -> str | None:
    """What is wrong with ``value`` as a ``kind``, or None."""
    if kind is int and not (isinstance(value, numbers.Integral) and not isinstance(value, bool)):
        return "an integer"
    if kind is float and not (
        isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(float(value))
    ):
        return "a finite number"
    if kind is str and not isinstance(value, str):
        return "a string"
    if kind is Path and not isinstance(value, (str, Path)):
        return "a path"
    return None


def check_fields(obj: Any) -> None:
    """Check every field of a command's dataclass by its type, choices and :class:`Check`; paths given as text
    become ``Path``. Raises FieldError naming the first bad field."""
    for f, kind, container, optional in _specs(type(obj)):
        value, meta = getattr(obj, f.name), f.metadata
        if (value is None and optional) or container is dict:  # overrides: checked against the config
            continue
        if kind is Path and isinstance(value, str):
            object.__setattr__(obj, f.name, value := Path(value))
        items = value if container is list else [value]
        may_be_empty = f.default_factory is not dataclasses.MISSING and f.default_factory() == []  # [] = the default
        if container is list and (not isinstance(value, (list, tuple)) or not (value or may_be_empty)):
            raise FieldError(f.name, f"expected a list of one or more values, got {value!r}")
        for v in items:
            wrong = _type_error(kind, v)
            check, choices = meta.get("check"), meta.get("choices")
            if wrong is not None and kind is int and check is not None:
                wrong = check.expects  # "a positive integer" says the type too
            if wrong is None and check is not None and not check.test(v):
                wrong = check.expects
            if wrong is None and choices and v not in choices:
                wrong = f"one of {choices}"
            if wrong is not None:
                raise FieldError(f.name, f"expected {wrong}, got {v!r}")


class CommandArgs:
    """The base of a command's frozen dataclass: its fields checked when it is made (``__post_init__``)."""

    def __post_init__(self) -> None:
        check_fields(self)

    def resolved(self) -> Any:
        """These arguments with the defaults that depend on other fields filled in (here: itself)."""
        return self

    def check(self) -> None:
        """Checks against the file system (output folders, model folders, configs): FieldError naming the field."""


class EpisodeArgs(CommandArgs):
    """A command of episodes ``duration`` seconds long, summarised after ``settle`` seconds (None: the default) and
    written to the output folder ``out``."""

    settle: float | None  # annotations only (the subclass's dataclass fields): what the checks read
    duration: float | None
    out: Path

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.settle is not None and self.duration is not None and not self.settle < self.duration:
            raise FieldError("settle", f"expected less than the episode's {self.duration:g} s, got {self.settle:g}")

    def resolved(self) -> Any:
        """``settle`` by default: ``SETTLE_TIME``, or half of a shorter episode."""
        return self if self.settle is not None else dataclasses.replace(self, settle=default_settle(self.duration))

    def check(self) -> None:
        """The output folder can be written."""
        check_output(self.out)


def _parser(kind: Any, check: Check | None) -> Callable[[str], Any]:
    """An argparse ``type=``: the text as a ``kind``, then the field's check; messages name what was expected."""

    def parse(text: str) -> Any:
        try:
            value = kind(text) if kind in (int, float, Path) else text
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if check is not None and not check.test(value):
            raise argparse.ArgumentTypeError(f"expected {check.expects}, got {text!r}")
        return value

    return parse


def option(cls: type, name: str) -> str:
    """How the command line spells field ``name`` of ``cls``: ``--rho-max``, ``--set``, ``runs`` (a positional)."""
    for spec in _specs(cls):
        f = spec.field
        if f.name == name:
            if f.metadata.get("positional"):
                return name
            negated = spec.kind is bool and f.default is True
            return f.metadata.get("flag") or ("--no-" if negated else "--") + name.replace("_", "-")
    return name


def add_arguments(parser: argparse.ArgumentParser, cls: type) -> None:
    """One argparse argument per field of ``cls`` (a command's dataclass), from its type, default and :func:`arg`."""
    for f, kind, container, _ in _specs(cls):
        meta = f.metadata
        if not meta.get("cli", True):
            continue
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        kw: dict[str, Any] = {"help": meta.get("help", "")}
        shown = not (
            default is None or default is dataclasses.MISSING or isinstance(default, bool) or default in ([], {})
        )
        if shown and "default" not in kw["help"]:
            kw["help"] += f" (default: {' '.join(map(str, default)) if container is list else default})"
        if kind is bool:
            kw["action"] = "store_false" if default is True else "store_true"
        elif container is dict:  # KEY=VALUE, repeated
            kw |= {"action": "append", "type": key_value, "default": [], "metavar": meta.get("metavar") or "KEY=VALUE"}
        else:
            kw |= {"type": _parser(kind, meta.get("check")), "choices": meta.get("choices")}
            kw |= {"metavar": meta.get("metavar"), "nargs": "+" if container is list else None}
            if default is dataclasses.MISSING:
                kw["required"] = True
            else:
                kw["default"] = default
        name = option(cls, f.name)
        if name.startswith("--"):
            parser.add_argument(name, dest=f.name, **kw)
        else:
            kw.pop("required", None)
            parser.add_argument(name, **kw)


def from_namespace(cls: type, namespace: argparse.Namespace) -> Any:
    """The dataclass ``cls`` from parsed arguments (``KEY=VALUE`` pairs as a dict); FieldError if a check fails."""
    values = {}
    for spec in _specs(cls):
        if spec.field.metadata.get("cli", True):
            value = getattr(namespace, spec.field.name)
            values[spec.field.name] = dict(value) if spec.container is dict else value
    return cls(**values)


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
            f"{key.strip()}: the value {value!r} does not parse ({yaml_error(exc)})"
        ) from None


def yaml_error(exc: BaseException) -> str:
    """A YAML error as one short line: the problem and where (line and column, 1-based)."""
    problem, mark = getattr(exc, "problem", None), getattr(exc, "problem_mark", None)
    if problem and mark is not None:
        return f"{problem} at line {mark.line + 1}, column {mark.column + 1}"
    return " ".join(str(exc).split())[:200]


def default_settle(duration: float, settle: float = SETTLE_TIME) -> float:
    """The time after which errors are summarised when ``--settle`` is not given: ``settle`` [s], or
    half of a shorter episode, so that a short run still summarises its second half."""
    return min(settle, duration / 2) if duration > 0 else 0.0


def check_output(path: Path, field: str = "out") -> None:
    """FieldError naming ``field`` unless ``path`` can be written as a whole output folder."""
    from formation_apps.records import check_output_folder

    try:
        check_output_folder(path)
    except ValueError as exc:
        raise FieldError(field, str(exc)) from None
