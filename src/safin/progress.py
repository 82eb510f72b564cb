r"""Progress bars for long work: tqdm in a terminal, sparse log lines elsewhere.

In a terminal the bar redraws in place as tqdm's does. When stderr is not a terminal
(a CI log, a file, a pipe) a redrawn bar would be a stream of ``\\r`` updates, so the
bar instead writes one complete line at most every :data:`LOG_INTERVAL_S` seconds
(and a last one when it closes).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import IO, Any

__all__ = ["LOG_INTERVAL_S", "progress_bar"]

LOG_INTERVAL_S = 5.0
"""Seconds between two lines of a bar outside a terminal (``SAFIN_PROGRESS_INTERVAL``
overrides it)."""


class _LineWriter:
    """A stream for tqdm that turns each redraw into one line of text."""

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream

    def write(self, s: str) -> int:
        text = s.replace("\r", "").replace("\x1b[A", "").strip()
        if text:
            self._stream.write(text + "\n")
            self._stream.flush()
        return len(s)

    def flush(self) -> None:
        self._stream.flush()


def _interval() -> float:
    raw = os.environ.get("SAFIN_PROGRESS_INTERVAL")
    try:
        return float(raw) if raw else LOG_INTERVAL_S
    except ValueError:
        return LOG_INTERVAL_S


def progress_bar(
    iterable: Iterable[Any] | None = None,
    *,
    total: float | None = None,
    desc: str = "",
    unit: str = "it",
    disable: bool = False,
    leave: bool = True,
    initial: float = 0,
    file: IO[str] | None = None,
) -> Any:
    """A tqdm bar on stderr; outside a terminal, one line every few seconds.

    Args:
        iterable: What to iterate over (or None and ``update`` by hand).
        total: Expected number of steps.
        desc: Label in front of the bar.
        unit: Unit of a step.
        disable: No bar at all (``--quiet``).
        leave: Keep the bar's last state on screen when it closes.
        initial: Steps already done (a resumed run).
        file: Stream to write to (default ``sys.stderr``).

    Returns:
        A ``tqdm.tqdm`` instance.
    """
    from tqdm import tqdm

    stream = file if file is not None else sys.stderr
    isatty = bool(getattr(stream, "isatty", lambda: False)())
    kwargs: dict[str, Any] = {
        "total": total,
        "desc": desc,
        "unit": unit,
        "disable": disable,
        "leave": leave,
        "initial": initial,
    }
    if isatty:
        return tqdm(iterable, file=stream, dynamic_ncols=True, **kwargs)
    return tqdm(
        iterable,
        file=_LineWriter(stream),
        mininterval=_interval(),
        maxinterval=max(_interval(), 10.0),
        miniters=1,
        ncols=100,
        ascii=True,
        **kwargs,
    )
