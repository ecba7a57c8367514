"""MkDocs hook: replaces ``<!-- cli-help: COMMAND -->`` in a page by ``formation-env COMMAND --help``'s output.

The command reference is thus rendered from the command line itself, as the env's page is from its docstring.
It goes through ``formation_apps.cli.main`` (which prints the help and returns 0), so it needs only the
command's name.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
from unittest import mock

MARKER = re.compile(r"<!-- cli-help: ([a-z-]+) -->")


def _help(command: str) -> str:
    from formation_apps.cli import main

    out = io.StringIO()
    # argparse wraps to the terminal's width: a fixed one, so that the page is the same wherever it is built
    with mock.patch.dict(os.environ, {"COLUMNS": "100"}), contextlib.redirect_stdout(out):
        with contextlib.redirect_stderr(io.StringIO()) as err:
            code = main([command, "--help"])
    if code != 0:
        raise ValueError(f"formation-env {command} --help exited with {code}: {err.getvalue().strip()}")
    return out.getvalue().rstrip()


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 (MkDocs' hook signature)
    return MARKER.sub(lambda m: f"```text\n{_help(m.group(1))}\n```", markdown)
