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

__all__ = [
    "check_file",
    "committed_columns",
    "parse_params",
    "parse_params_dict",
    "read_states_csv",
]


def committed_columns(n: int) -> list[str]:
    """Names of the optional committed-command columns for n = latency/dt steps.

    ``ax_1, ay_1, ..., ax_n, ay_n`` [m/s^2]: the ego's commands already sent, held
    over [t + (j−1) dt, t + j dt) for j = 1..n (j = 1 acts first).
    """
    return [f"a{c}_{j}" for j in range(1, n + 1) for c in ("x", "y")]


def parse_params_dict(text: str | None) -> dict[str, float]:
    """The ``--params`` JSON object as a validated dict of constants.

    The keys are those of a scenario file's ``params`` (the :class:`Physics` fields,
    incl. ``latency``, ``err_x``, ``err_v``, ``err_a``).

    Raises:
        ValueError: Bad JSON, a non-number, an unknown name or an invalid value (a
            negative latency or error bound); the message names the field.
    """
    if text is None:
        return {}
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"--params: not valid JSON ({e.msg})") from None
    if not isinstance(obj, dict):
        raise ValueError("--params: expected a JSON object of constants")
    for k, v in obj.items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"params.{k}: expected a number, got {json.dumps(v)}")
    physics_from_overrides(obj)  # validates names and values
    return {k: float(v) for k, v in obj.items()}


def parse_params(text: str | None) -> Physics:
    """Physics from a ``--params`` JSON object (names as in a scenario's ``params``)."""
    return physics_from_overrides(parse_params_dict(text))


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


def check_file(
    states: Path, mode: str, out: Path, params: str | None = None
) -> dict[str, Any]:
    """Judge every state of ``states`` and write them with safe, t_yf, t2, margin."""
    from safin.safety.verify import check_states

    if mode not in ("aggressive", "cautious"):
        raise ValueError(f"--mode: expected aggressive or cautious, got {mode!r}")
    phys = parse_params(params)
    header, rows, m = read_states_csv(states)
    if phys.exact_world:
        res = check_states(m, mode, phys)
    else:
        res = _check_robust(states, header, rows, m, mode, phys)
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


def _check_robust(
    path: Path,
    header: list[str],
    rows: list[list[str]],
    m: np.ndarray,
    mode: str,
    phys: Physics,
    dt: float = 0.1,
) -> dict[str, np.ndarray]:
    """The robust verdict (latency, perception box) of logged measured states.

    The committed commands are read from the columns of :func:`committed_columns`
    where present (all of them), else taken as zeros (the world's initial queue).
    """
    from safin.safety.robust import robust_safe_evasion
    from safin.sim.state import TrafficState

    n = phys.latency_steps(dt)
    cols = committed_columns(n)
    present = [c for c in cols if c in header]
    if present and len(present) != len(cols):
        missing = [c for c in cols if c not in header]
        raise ValueError(
            f"{path}:1: missing committed-command column(s) {', '.join(missing)} "
            f"(latency {phys.latency:g} s needs {','.join(cols)})"
        )
    c = np.zeros((len(rows), 2 * n))
    if present:
        for k, name in enumerate(cols):
            i = header.index(name)
            for line, row in enumerate(rows, start=2):
                try:
                    v = float(row[i])
                except ValueError:
                    raise ValueError(
                        f"{path}:{line}: column {name}: not a number: {row[i]!r}"
                    ) from None
                if not math.isfinite(v):
                    raise ValueError(
                        f"{path}:{line}: column {name}: must be finite, got {row[i]}"
                    )
                c[line - 2, k] = v
    state = TrafficState.from_matrix(m)
    state.validate()
    verdict = robust_safe_evasion(
        state, mode == "aggressive", phys,
        committed_ax=c[:, 0::2], committed_ay=c[:, 1::2], dt=dt,
    )  # fmt: skip
    ev = verdict.evasion
    return {
        "safe": verdict.safe,
        "t_yf": ev.t_yf,
        "t2": np.where(verdict.safe, ev.t2_best, np.nan),
        "margin": np.where(verdict.committed_ok, ev.margin, -np.inf),
    }
