"""Read raw NGSIM vehicle-trajectory files (US-101, I-80, Lankershim, Peachtree).

Two layouts are accepted, detected from the first non-blank line:

- the original text files (``trajectories-0750am-0805am.txt``): whitespace-separated,
  no header, the first 18 columns in the order of :data:`NGSIM_COLUMNS`;
- the later CSV export (one file for all sites): comma-separated with a header that
  names at least the columns of :data:`NGSIM_COLUMNS` (extra columns such as
  ``Location`` are ignored, except that ``location=`` selects rows by it).

Units are converted to SI: feet to metres (0.3048), ft/s to m/s, ft/s² to m/s²,
frame ids (0.1 s) to seconds. The result uses the same :class:`Track` structure as the
CommonRoad reader, in a right-handed road frame:

- x: longitudinal position of the vehicle's **centre** along the direction of travel
  [m]. NGSIM's Local_Y is the front bumper, so x = Local_Y − v_Length / 2;
- y: lateral position [m], positive to the **left**: y = −Local_X (NGSIM's Local_X
  grows to the right, from the left edge of the section);
- heading: direction of the centre's motion, atan2(dy/dt, dx/dt) [rad] (NGSIM has no
  heading column);
- v, a: v_Vel and v_Acc [m/s, m/s²]; lane: Lane_ID (1 = leftmost).

A vehicle whose frames have gaps is split into one track per continuous run; pieces
after the first get fresh ids above the file's largest Vehicle_ID (NGSIM reuses a few
ids). Preceding, Following and the headways are read but not kept: the lane-change
extraction finds neighbours from positions.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from safin.integrations.commonroad import Track

__all__ = ["FT", "NGSIM_COLUMNS", "read_ngsim", "read_ngsim_table"]

FT = 0.3048
"""Metres per foot."""

NGSIM_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)
"""The 18 columns of an NGSIM trajectory file, in file order."""

_KIND = {1: "motorcycle", 2: "car", 3: "truck"}
FRAME_DT = 0.1  # [s] NGSIM frame period


def _first_line(path: Path) -> str:
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.strip():
                return line
    return ""


def read_ngsim_table(
    path: str | Path, *, location: str | None = None
) -> npt.NDArray[np.float64]:
    """The 18 NGSIM columns of a file as a float array, in file units.

    Args:
        path: A ``.txt`` (whitespace, no header) or ``.csv`` (header) NGSIM file.
        location: CSV only: keep rows whose ``Location`` equals this (e.g.
            ``"us-101"``), case-insensitively.

    Returns:
        (R, 18) array with the columns of :data:`NGSIM_COLUMNS`.

    Raises:
        ValueError: Missing file, missing columns or unparsable numbers.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"path: no such file {p}")
    first = _first_line(p)
    if not first:
        raise ValueError(f"{p}: empty file")
    if "," in first:
        return _read_csv(p, location)
    if location is not None:
        raise ValueError("location: only CSV files have a Location column")
    try:
        table = np.loadtxt(
            p, dtype=np.float64, usecols=range(len(NGSIM_COLUMNS)), ndmin=2
        )
    except ValueError as e:
        raise ValueError(
            f"{p}: not an NGSIM text file ({str(e).splitlines()[0]})"
        ) from None
    return np.asarray(table, dtype=np.float64)


def _read_csv(p: Path, location: str | None) -> npt.NDArray[np.float64]:
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pcsv

    try:
        table = pcsv.read_csv(p)
    except pa.ArrowInvalid as e:
        raise ValueError(
            f"{p}: not a readable CSV file ({str(e).splitlines()[0]})"
        ) from None
    names = {n.strip().lower(): n for n in table.column_names}
    missing = [c for c in NGSIM_COLUMNS if c.lower() not in names]
    if missing:
        raise ValueError(f"{p}: missing NGSIM column(s) {', '.join(missing)}")
    if location is not None:
        if "location" not in names:
            raise ValueError(f"{p}: location given but the file has no Location column")
        col = pc.utf8_lower(pc.cast(table[names["location"]], pa.string()))
        table = table.filter(pc.equal(col, location.lower()))
    cols = []
    for c in NGSIM_COLUMNS:
        try:
            cols.append(
                table[names[c.lower()]]
                .to_numpy(zero_copy_only=False)
                .astype(np.float64)
            )
        except (ValueError, pa.ArrowInvalid):
            raise ValueError(f"{p}: column {c} is not numeric") from None
    return (
        np.stack(cols, axis=1)
        if cols[0].shape[0]
        else np.zeros((0, len(NGSIM_COLUMNS)))
    )


def _heading(
    x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    if x.shape[0] < 2:
        return np.zeros_like(x)
    return np.asarray(np.arctan2(np.gradient(y), np.gradient(x)))


def read_ngsim(
    path: str | Path,
    *,
    location: str | None = None,
    vehicle_ids: Sequence[int] | None = None,
) -> list[Track]:
    """Read an NGSIM trajectory file into SI tracks (see the module docstring).

    Args:
        path: The NGSIM ``.txt`` or ``.csv`` file.
        location: CSV only: keep the rows of one site (``"us-101"``, ``"i-80"``, ...).
        vehicle_ids: Keep only these Vehicle_IDs.

    Returns:
        Tracks sorted by first time, then id; one per continuous run of frames.

    Raises:
        ValueError: As :func:`read_ngsim_table`, or non-positive vehicle sizes.
    """
    tab = read_ngsim_table(path, location=location)
    col = {c: i for i, c in enumerate(NGSIM_COLUMNS)}
    if vehicle_ids is not None:
        tab = tab[np.isin(tab[:, col["Vehicle_ID"]], np.asarray(vehicle_ids))]
    if tab.shape[0] == 0:
        return []
    vid = tab[:, col["Vehicle_ID"]].astype(np.int64)
    frame = tab[:, col["Frame_ID"]].astype(np.int64)
    order = np.lexsort((frame, vid))
    tab, vid, frame = tab[order], vid[order], frame[order]
    # Drop repeated (vehicle, frame) rows, keeping the first.
    dup = np.zeros(vid.shape[0], dtype=bool)
    dup[1:] = (vid[1:] == vid[:-1]) & (frame[1:] == frame[:-1])
    tab, vid, frame = tab[~dup], vid[~dup], frame[~dup]
    # A new run starts at a new vehicle or at a gap in its frames.
    new = np.ones(vid.shape[0], dtype=bool)
    new[1:] = (vid[1:] != vid[:-1]) | (frame[1:] != frame[:-1] + 1)
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], vid.shape[0])
    next_id = int(vid.max()) + 1
    seen: set[int] = set()
    tracks = []
    for a, b in zip(starts, ends, strict=True):
        rows = tab[a:b]
        v_id = int(vid[a])
        if v_id in seen:
            track_id, next_id = next_id, next_id + 1
        else:
            track_id = v_id
            seen.add(v_id)
        length = float(np.median(rows[:, col["v_Length"]])) * FT
        width = float(np.median(rows[:, col["v_Width"]])) * FT
        if not (length > 0 and width > 0):
            raise ValueError(f"vehicle {v_id}: v_Length and v_Width must be > 0")
        x = rows[:, col["Local_Y"]] * FT - 0.5 * length
        y = -rows[:, col["Local_X"]] * FT
        cls = int(np.median(rows[:, col["v_Class"]]))
        tracks.append(
            Track(
                id=track_id,
                length=length,
                width=width,
                t=np.round(frame[a:b] * FRAME_DT, 10),
                x=x,
                y=y,
                heading=_heading(x, y),
                v=rows[:, col["v_Vel"]] * FT,
                a=rows[:, col["v_Acc"]] * FT,
                lane=rows[:, col["Lane_ID"]].astype(np.int64),
                kind=_KIND.get(cls, f"class-{cls}"),
            )
        )
    tracks.sort(key=lambda tr: (float(tr.t[0]), tr.id))
    return tracks
