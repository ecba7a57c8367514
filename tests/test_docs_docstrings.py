"""The code blocks of the docstrings the docs render (``::: name`` in docs/*.md, mkdocstrings) run.

A block is an indented paragraph of a module's or a class's docstring that starts with an import. The pages'
own blocks run through Sybil (conftest.py); these are the ones the build takes from the code.
"""

from __future__ import annotations

import importlib
import inspect
import re
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RENDERED = sorted(
    {m.group(1) for page in (ROOT / "docs").glob("*.md") for m in re.finditer(r"^::: ([\w.]+)", page.read_text(), re.M)}
)
BLOCK = re.compile(r"\n\n((?:    .*\n|\n)+)")


def _object(name: str) -> object | None:
    """The module or class ``name`` (``package.module`` or ``package.module.Class``); None if a dependency of it
    is not installed here (``baselines.benchmarl_task`` outside the stacks environment)."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != name:
            return None
    module, _, attr = name.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def code_blocks(name: str) -> list[str]:
    obj = _object(name)
    doc = (inspect.getdoc(obj) if obj is not None else None) or ""
    blocks = (textwrap.dedent(m.group(1)) for m in BLOCK.finditer(doc + "\n"))
    return [b for b in blocks if re.match(r"(import|from) \w", b)]


def _needs(code: str) -> str | None:
    """The first module the block imports that does not import here (to skip it), or None."""
    for module in re.findall(r"^(?:from|import) ([\w.]+)", code, re.M):
        try:
            importlib.import_module(module)
        except ImportError:
            return module
    return None


BLOCKS = [(name, i, code) for name in RENDERED for i, code in enumerate(code_blocks(name))]


def test_the_rendered_docstrings_have_code():
    assert {"formation_env.omni_formation_v1", "formation_env.vector"} <= {name for name, _, _ in BLOCKS}


@pytest.mark.parametrize(("name", "index", "code"), BLOCKS, ids=[f"{n}[{i}]" for n, i, _ in BLOCKS])
def test_every_docstring_block_runs(name, index, code):
    missing = _needs(code)
    if missing:
        pytest.skip(f"{name}: needs {missing}")
    namespace: dict[str, object] = {}
    exec(compile(code, f"<docstring of {name}, block {index}>", "exec"), namespace)
    for value in namespace.values():  # envs made by the block
        close = getattr(value, "close", None)
        if callable(close) and hasattr(value, "reset") and not isinstance(value, type):
            close()
