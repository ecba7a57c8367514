"""The Python code blocks of README.md and docs/*.md run as tests (Sybil): each page's blocks in order, in one
namespace, so a block may use what an earlier one made.

A block that needs what the main test environment lacks is preceded by
``<!-- skip: next if(not has("benchmarl"), reason="...") -->``; ``has(module)`` is in every page's namespace.
Sybil comes with the ``dev`` extra; where it is absent (an environment that runs chosen test files only) no
page is collected.
"""

from __future__ import annotations

import importlib
from typing import Any


def has(module: str) -> bool:
    """Whether ``module`` imports here (a package can be present while a dependency it needs is not)."""
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def _setup(namespace: dict[str, Any]) -> None:
    namespace["has"] = has


try:
    from sybil import Sybil
    from sybil.parsers.markdown import PythonCodeBlockParser, SkipParser
except ImportError:
    pass
else:
    pytest_collect_file = Sybil(
        parsers=[PythonCodeBlockParser(), SkipParser()],
        patterns=["README.md", "docs/*.md"],
        setup=_setup,
    ).pytest()
