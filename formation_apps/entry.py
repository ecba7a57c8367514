"""The ``formation-env`` script's entry point: Ctrl-C exits with 130 from the first instant.

The command line (:mod:`formation_apps.cli`) imports numpy, numba, gymnasium and PettingZoo to build its
parser (about half a second); a Ctrl-C then would end in a traceback and a death by signal, so the
import happens here, where it is caught.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    """:func:`formation_apps.cli.main`, imported here; 130 if interrupted while it is imported."""
    try:
        from formation_apps.cli import main as run
    except KeyboardInterrupt:
        print("formation-env: interrupted", file=sys.stderr)
        return 130
    return run(argv)


if __name__ == "__main__":
    sys.exit(main())
