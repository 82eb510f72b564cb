"""The ``safin`` command line: one entry point, thin handlers over library functions.

Exit status: 0 on success, 2 on bad input with a one-line message naming what is wrong
(docs/formats.md §2), 1 on an unexpected internal error.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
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

OPTIONAL_DEPENDENCIES = {
    "onnx": ("onnx", "onnx"),
    "onnxruntime": ("onnxruntime", "onnx"),
    "ray": ("Ray", "ray"),
    "torch": ("PyTorch", "train"),
    "gymnasium": ("gymnasium", "envs"),
    "highway_env": ("highway-env", "highway"),
    "stable_baselines3": ("stable-baselines3", "sb3"),
    "libsumo": ("libsumo (Eclipse SUMO)", "sumo"),
    "traci": ("traci (Eclipse SUMO)", "sumo"),
    "sumo": ("Eclipse SUMO", "sumo"),
    "sumolib": ("sumolib (Eclipse SUMO)", "sumo"),
}
"""Top-level module -> (what it is, the safin extra that installs it)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C: completed work is kept."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated


def missing_dependency_message(exc: ImportError) -> str | None:
    """One line for a missing optional dependency, or None if it is not one."""
    name = (exc.name or "").split(".")[0]
    if name not in OPTIONAL_DEPENDENCIES:
        return None
    what, extra = OPTIONAL_DEPENDENCIES[name]
    return f"needs {what}, which is not installed (pip install 'safin[{extra}]')"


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
    previous = None
    args: argparse.Namespace | None = None
    with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        args = parser.parse_args(list(argv) if argv is not None else None)
        handler: Handler | None = getattr(args, "handler", None)
        if handler is None:
            parser.print_help()
            return 2
        from safin.io import git_commit

        git_commit()  # the commit this run starts from, before any long work
        weights = getattr(args, "weights", None)
        if weights:
            from safin.planners.neural import use_weights

            use_weights(tuple(weights))
        return handler(args)
    except (
        UsageError,
        ValueError,
        FileNotFoundError,
        IsADirectoryError,
        PermissionError,
        FileExistsError,
        ConnectionError,
    ) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else e.__class__.__name__
        print(f"safin: error: {msg}", file=sys.stderr)
        return 2
    except ImportError as e:
        missing = missing_dependency_message(e)
        if missing is None:
            raise
        cmd = getattr(args, "command", None)
        print(f"safin: error: {cmd + ': ' if cmd else ''}{missing}", file=sys.stderr)
        return 2
    except Terminated:
        print(
            "safin: terminated (completed work is kept; rerun to resume)",
            file=sys.stderr,
        )
        return 143
    except KeyboardInterrupt:
        print(
            "safin: interrupted (completed work is kept; rerun to resume)",
            file=sys.stderr,
        )
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
