"""mkdocs hook: the CLI reference from the argument parser, the API pages' modules.

Every page that contains the marker ``<!-- safin-cli-reference -->`` gets, in its
place, the ``--help`` text of ``safin`` and of every sub-command, taken from the
parser itself (``safin.cli._build_parser``). The reference can therefore not drift
from the code: ``mkdocs build --strict`` (run by ``scripts/test.sh``) regenerates it.
"""

from __future__ import annotations

import argparse
import os
import re
from pathlib import Path
from typing import Any

MARKER = "<!-- safin-cli-reference -->"


def _subparsers(parser: argparse.ArgumentParser) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for action in parser._actions:  # argparse keeps its sub-parsers here
        if isinstance(action, argparse._SubParsersAction):
            out.extend(action.choices.items())
    return out


def render(parser: argparse.ArgumentParser, level: int = 2) -> str:
    """Markdown of ``parser``'s help and, recursively, of its sub-commands."""
    os.environ["COLUMNS"] = "88"  # stable line width for the help text
    parts: list[str] = []
    for name, sub in _subparsers(parser):
        parts.append(f"{'#' * level} `{sub.prog}`\n")
        if sub.description:
            parts.append(sub.description + "\n")
        parts.append("```text\n" + sub.format_help().rstrip() + "\n```\n")
        nested = render(sub, level + 1)
        if nested:
            parts.append(nested)
        del name
    return "\n".join(parts)


def cli_reference() -> str:
    """The whole reference: ``safin --help``, then every command."""
    from safin.cli import _build_parser

    os.environ["COLUMNS"] = "88"
    parser = _build_parser()
    top = "```text\n" + parser.format_help().rstrip() + "\n```\n"
    return top + "\n" + render(parser)


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    """Mkdocs event: replace the markers with the generated text."""
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, cli_reference())
    return API_MARKER.sub(_api, markdown)


API_MARKER = re.compile(r"<!-- safin-api: ([\w.]+) -->")


def api_modules(package: str) -> list[str]:
    """Every module of ``package`` (its ``__init__`` first), sorted by name."""
    import importlib.util

    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return [package]
    root = Path(next(iter(spec.submodule_search_locations)))
    names = [package]
    for p in sorted(root.glob("*.py")):
        if p.stem not in ("__init__", "__main__"):
            names.append(f"{package}.{p.stem}")
    return names


def _api(match: re.Match[str]) -> str:
    return "\n\n".join(f"::: {m}" for m in api_modules(match.group(1))) + "\n"
