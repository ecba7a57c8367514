"""Every ``formation-env`` command the README, CONTRIBUTING.md and the docs show parses with the real command line.

The commands are taken from the pages' shell blocks (a line starting with ``formation-env``, with its ``\\``
continuations) and their inline code (a span starting with ``formation-env``), and parsed, not run, by the
parser that ``formation_apps.cli`` builds. Synopses are expanded: ``{a,b}`` gives one command per choice,
``[X | Y]`` one per alternative, an optional ``[...]`` is included, ``...`` dropped, and the metavariables of
``PLACEHOLDERS`` stand for a value. A command named alone (``formation-env train``, in prose) must exist.
"""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

from formation_apps import cli

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").glob("*.md"))]

# the metavariables the pages' synopses use, and a value each stands for
PLACEHOLDERS = {
    "FILE": str(ROOT / "formation_apps" / "configs" / "ppo.yaml"),
    "KEY=VALUE": "total_timesteps=1000",
    "[ALGO:]KEY=VALUE": "ppo:total_timesteps=1000",
    "ADDRESS": "local",
    "NAME": "paper-triangle",
    "<model>": "models/ppo-suite",
    "<command>": "experiment",
    "<tmp>": "runs/tmp",
}

FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)
INLINE = re.compile(r"(?<!`)`([^`\n]*(?:\n[^`\n]*)?)`(?!`)")


def shown_commands(page: Path) -> list[tuple[str, str]]:
    """``(where, command)`` for every ``formation-env`` command on ``page``, comments removed."""
    text = page.read_text()
    found = []
    for block in FENCE.finditer(text):
        if block.group(1) not in ("bash", "sh", "console", "shell"):
            continue
        first = text.count("\n", 0, block.start(2)) + 1
        lines = block.group(2).splitlines()
        i = 0
        while i < len(lines):
            line, where = lines[i], f"{page.name}:{first + i}"
            while line.rstrip().endswith("\\") and i + 1 < len(lines):
                i += 1
                line = line.rstrip()[:-1] + " " + lines[i]
            line = re.sub(r"\s#.*$", "", line).strip().removeprefix("$ ")
            if line.startswith("formation-env "):
                found.append((where, line))
            i += 1
    prose = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)  # the same line numbers, no blocks
    for span in INLINE.finditer(prose):
        command = " ".join(span.group(1).split())
        if command == "formation-env" or command.startswith("formation-env "):
            found.append((f"{page.name}:{prose.count(chr(10), 0, span.start()) + 1}", command))
    return found


def _stream(command: str) -> list[object]:
    """The synopsis's tokens: words, ``[``, ``]``, ``|``, and a tuple of choices for ``{a,b}``."""
    out: list[object] = []
    for token in command.split()[1:]:  # without "formation-env"
        if token in PLACEHOLDERS:
            out.append(PLACEHOLDERS[token])
            continue
        core = token.lstrip("[")
        out += ["["] * (len(token) - len(core))
        closing = len(core) - len(core.rstrip("]"))
        core = core.rstrip("]")
        if core in PLACEHOLDERS:
            out.append(PLACEHOLDERS[core])
        elif re.fullmatch(r"\{[^{}]+\}", core):
            out.append(tuple(core[1:-1].split(",")))
        elif core and core != "...":
            out.append(core)
        out += ["]"] * closing
    return out


def _variants(stream: list[object], i: int = 0) -> tuple[list[list[str]], int]:
    """The argument lists a synopsis stands for, from ``stream[i]`` to the ``]`` that closes it."""
    alternatives: list[list[list[str]]] = []
    variants: list[list[str]] = [[]]
    while i < len(stream) and stream[i] != "]":
        item = stream[i]
        if item == "[":
            inner, i = _variants(stream, i + 1)
            assert i < len(stream), "an unclosed ["
            variants = [v + w for v in variants for w in inner]
        elif item == "|":
            alternatives.append(variants)
            variants = [[]]
        elif isinstance(item, tuple):
            variants = [v + [choice] for v in variants for choice in item]
        else:
            variants = [v + [str(item)] for v in variants]
        i += 1
    alternatives.append(variants)
    return [v for alt in alternatives for v in alt], i


def expand(command: str) -> list[list[str]]:
    """The argument lists (without ``formation-env``) that ``command`` shows."""
    variants, end = _variants(_stream(command))
    assert end == len(_stream(command)), f"an unmatched ] in {command!r}"
    return variants


def _parse(argv: list[str]) -> tuple[int, str]:
    """Parse ``argv`` with the command line's parser: (0, "") or (argparse's exit code, its message)."""
    parser = cli.build_parser()
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            parser.parse_args(argv)
        except SystemExit as exc:
            return int(exc.code or 0), err.getvalue().strip()
    return 0, ""


SHOWN = [item for page in PAGES if page.exists() for item in shown_commands(page)]


def test_the_pages_show_commands():
    wheres = {where.split(":")[0] for where, _ in SHOWN}
    assert {"README.md", "commands.md", "training.md", "CONTRIBUTING.md"} <= wheres
    assert len(SHOWN) > 40


def test_the_synopsis_notation_expands():
    assert expand("formation-env train --algo {ppo,sac} [--scenario NAME | --suite train] [--set KEY=VALUE ...]") == [
        ["train", "--algo", "ppo", "--scenario", "paper-triangle", "--set", "total_timesteps=1000"],
        ["train", "--algo", "ppo", "--suite", "train", "--set", "total_timesteps=1000"],
        ["train", "--algo", "sac", "--scenario", "paper-triangle", "--set", "total_timesteps=1000"],
        ["train", "--algo", "sac", "--suite", "train", "--set", "total_timesteps=1000"],
    ]


def test_a_wrong_option_fails_to_parse():  # the check below can fail
    assert _parse(["bench", "--no-such-option"])[0] == 2
    assert _parse(["train"])[0] == 2  # --algo is required
    assert _parse(["no-such-command", "--help"])[0] == 2


@pytest.mark.parametrize(("where", "command"), SHOWN, ids=[f"{w} {c}" for w, c in SHOWN])
def test_every_command_shown_parses(where, command, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # output folders are checked (and nothing left) where they resolve: here
    for argv in expand(command):
        if not argv:
            continue  # the bare program name
        if len(argv) == 1:  # a command named in prose: it must exist
            code, message = _parse([*argv, "--help"])
        else:
            code, message = _parse(argv)
        assert code == 0, f"{where}: `formation-env {' '.join(argv)}` does not parse: {message.splitlines()[-1:]}"
