"""The ``safin`` command line: one entry point, thin handlers over library functions.

Exit status: 0 on success, 2 on bad input with a one-line message naming what is wrong
(SPEC 11.2), 1 on an unexpected internal error.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

__all__ = ["UsageError", "main"]


class UsageError(ValueError):
    """Bad input from the user: reported in one line with exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        sub = self.prog.removeprefix("safin").strip()
        raise UsageError(f"{sub}: {message}" if sub else message)


Handler = Callable[[argparse.Namespace], int]


# ----------------------------------------------------------------------- main


def _build_parser() -> argparse.ArgumentParser:
    from safin import __version__

    parser = _Parser(
        prog="safin",
        description="Safety-driven interactive lane changing with neural-network planners.",
    )
    parser.add_argument("--version", action="version", version=f"safin {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    from safin import commands

    commands.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    parser = _build_parser()
    try:
        args = parser.parse_args(list(argv) if argv is not None else None)
        handler: Handler | None = getattr(args, "handler", None)
        if handler is None:
            parser.print_help()
            return 2
        return handler(args)
    except (
        UsageError,
        ValueError,
        FileNotFoundError,
        IsADirectoryError,
        PermissionError,
    ) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else e.__class__.__name__
        print(f"safin: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "safin: interrupted (completed work is kept; rerun to resume)",
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
