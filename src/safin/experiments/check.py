"""`safin check`: safe-evasion verdicts for logged states (SPEC 11.2)."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import Physics, physics_from_overrides
from safin.io import atomic_write_text
from safin.sim.state import STATE_FIELDS

__all__ = ["check_file", "parse_params", "read_own_leader_columns", "read_states_csv"]


def parse_params(text: str | None) -> Physics:
    """Physics from a ``--params`` JSON object (names as in SPEC 1)."""
    if text is None:
        return Physics()
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"--params: not valid JSON ({e.msg})") from None
    if not isinstance(obj, dict):
        raise ValueError("--params: expected a JSON object of constants")
    for k, v in obj.items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"params.{k}: expected a number, got {json.dumps(v)}")
    return physics_from_overrides(obj)


def read_states_csv(path: Path) -> tuple[list[str], list[list[str]], np.ndarray]:
    """Read a STATES.csv: header, raw rows and the (B, 8) state matrix.

    Raises:
        ValueError: Missing columns, or a bad value; the message names the line.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read ({e.__class__.__name__}: {e})") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ValueError(
            f"{path}: empty file (expected a header {','.join(STATE_FIELDS)})"
        ) from None
    missing = [c for c in STATE_FIELDS if c not in header]
    if missing:
        raise ValueError(
            f"{path}:1: missing column(s) {', '.join(missing)} (need {','.join(STATE_FIELDS)})"
        )
    idx = [header.index(c) for c in STATE_FIELDS]
    rows: list[list[str]] = []
    vals: list[list[float]] = []
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise ValueError(
                f"{path}:{line_no}: expected {len(header)} values, got {len(row)}"
            )
        v = []
        for c, i in zip(STATE_FIELDS, idx, strict=True):
            try:
                f = float(row[i])
            except ValueError:
                raise ValueError(
                    f"{path}:{line_no}: column {c}: not a number: {row[i]!r}"
                ) from None
            if not math.isfinite(f):
                raise ValueError(
                    f"{path}:{line_no}: column {c}: must be finite, got {row[i]}"
                )
            if c in ("vx", "vxl", "vxf") and f < 0:
                raise ValueError(
                    f"{path}:{line_no}: column {c}: speeds must be >= 0, got {f:g}"
                )
            v.append(f)
        rows.append(row)
        vals.append(v)
    if not rows:
        raise ValueError(f"{path}: no states")
    return header, rows, np.asarray(vals, dtype=np.float64)


def read_own_leader_columns(
    path: Path, header: list[str], rows: list[list[str]]
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The optional columns ``xp``, ``vxp`` of the own-lane leader P (both or none).

    A row whose two cells are empty has no P. Returns (xp, vxp, has_p), or None
    when the columns are absent.

    Raises:
        ValueError: One column without the other, or a bad value (names the line).
    """
    have = [c for c in ("xp", "vxp") if c in header]
    if not have:
        return None
    if len(have) == 1:
        raise ValueError(f"{path}:1: columns xp and vxp go together (got {have[0]})")
    ix, iv = header.index("xp"), header.index("vxp")
    xp, vxp, hp = np.zeros(len(rows)), np.zeros(len(rows)), np.zeros(len(rows), bool)
    for k, row in enumerate(rows):
        a, b = row[ix].strip(), row[iv].strip()
        if not a and not b:
            continue
        for c, cell in (("xp", a), ("vxp", b)):
            try:
                f = float(cell)
            except ValueError:
                raise ValueError(
                    f"{path}:{k + 2}: column {c}: not a number: {cell!r}"
                ) from None
            if not math.isfinite(f) or (c == "vxp" and f < 0):
                raise ValueError(
                    f"{path}:{k + 2}: column {c}: must be finite"
                    + (" and >= 0" if c == "vxp" else "")
                    + f", got {cell}"
                )
        xp[k], vxp[k], hp[k] = float(a), float(b), True
    return xp, vxp, hp


def check_file(
    states: Path, mode: str, out: Path, params: str | None = None
) -> dict[str, Any]:
    """Judge every state of ``states`` and write them with safe, t_yf, t2, margin.

    Optional columns ``xp``, ``vxp`` add an own-lane leader P (rows with both cells
    empty have none).
    """
    from safin.safety.verify import check_states

    if mode not in ("aggressive", "cautious"):
        raise ValueError(f"--mode: expected aggressive or cautious, got {mode!r}")
    phys = parse_params(params)
    header, rows, m = read_states_csv(states)
    own = read_own_leader_columns(states, header, rows)
    res = check_states(m, mode, phys, own_leader=own)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*header, "safe", "t_yf", "t2", "margin"])

    def num(v: float) -> str:
        return "" if math.isnan(v) else ("inf" if math.isinf(v) else repr(float(v)))

    for i, row in enumerate(rows):
        w.writerow(
            [
                *row,
                int(bool(res["safe"][i])),
                num(res["t_yf"][i]),
                num(res["t2"][i]),
                num(res["margin"][i]),
            ]
        )
    atomic_write_text(out, buf.getvalue())
    return {"states": len(rows), "safe": int(np.sum(res["safe"]))}
