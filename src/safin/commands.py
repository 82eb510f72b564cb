"""Sub-commands of the ``safin`` CLI: argument parsing and calls into the library.

Each ``_add_*`` function declares one sub-command; its handler only converts arguments
and calls a library function, so everything is testable in-process via
``safin.cli.main([...])``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from safin.cli import UsageError

__all__ = ["register"]


def _planner_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--planner",
        default="safin",
        help="mpc, nn, safin, lane-keep, feedback, or onnx:PATH (default: safin)",
    )
    p.add_argument(
        "--assess",
        default="learned",
        choices=("learned", "aggressive", "oracle"),
        help="how SafIn assesses F (default: learned; aggressive = unconditional guarantee)",
    )


def _out_path(value: str) -> Path:
    p = Path(value)
    if p.exists() and p.is_dir():
        raise UsageError(f"{value}: is a directory, expected a file path")
    return p


# ----------------------------------------------------------------------- simulate


def _cmd_simulate(a: argparse.Namespace) -> int:
    from safin.experiments.simulate import simulate_files

    if a.batch is None and a.scenario is None:
        raise UsageError("simulate: give SCENARIO.json or --batch SCENARIOS.jsonl")
    if a.batch is not None and a.scenario is not None:
        raise UsageError("simulate: give either SCENARIO.json or --batch, not both")
    out = _out_path(a.out) if a.out else None
    plot = _out_path(a.plot) if a.plot else None
    summary = simulate_files(
        scenario=Path(a.scenario) if a.scenario else None,
        batch=Path(a.batch) if a.batch else None,
        planner=a.planner,
        assess=a.assess,
        out=out,
        plot=plot,
    )
    print(summary)
    return 0


def _add_simulate(sub: Any) -> None:
    p = sub.add_parser("simulate", help="run one scenario file (or a JSON-lines batch)")
    p.add_argument("scenario", nargs="?", help="scenario JSON file (SPEC 11.1)")
    p.add_argument(
        "--batch", metavar="SCENARIOS.jsonl", help="one scenario object a line"
    )
    _planner_arg(p)
    p.add_argument(
        "--out",
        metavar="RESULT.json",
        help="write the result (JSON; JSON lines with --batch)",
    )
    p.add_argument(
        "--plot", metavar="FIG.png", help="draw the run (first scenario with --batch)"
    )
    p.set_defaults(handler=_cmd_simulate)


def register(sub: Any) -> None:
    """Add every sub-command to the ``safin`` parser."""
    _add_simulate(sub)
