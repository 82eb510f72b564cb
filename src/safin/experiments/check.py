"""`safin check`: safe-evasion verdicts for logged states (docs/formats.md §2)."""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import Physics, physics_from_overrides
from safin.io import atomic_write_bytes, atomic_write_text, dumps_line
from safin.sim.state import STATE_FIELDS

__all__ = [
    "check_file",
    "committed_columns",
    "output_format",
    "parse_number",
    "parse_params",
    "parse_params_dict",
    "read_own_leader_columns",
    "read_states",
    "read_states_csv",
    "read_states_parquet",
    "write_verdicts",
]

PARQUET_SUFFIXES = (".parquet", ".pq")
VERDICT_NUMBERS = ("t_yf", "t2", "margin")
"""The numeric verdict columns: t_yf [s], t2 [s], margin [m]."""

_NUMBER = re.compile(
    r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:inf|infinity|nan)",
    re.IGNORECASE,
)
"""A decimal number as CSV writers produce it (no digit separators, no hex)."""


def parse_number(text: str) -> float:
    """A float from a CSV cell: decimal notation only, surrounding blanks allowed.

    Python's ``float`` also reads digit separators (``1_0`` is 10); a logged state
    must not change meaning that way, so anything but
    ``[+-]digits[.digits][e[+-]digits]`` (or inf/nan, rejected later as non-finite)
    raises ValueError.
    """
    t = text.strip()
    if not _NUMBER.fullmatch(t):
        raise ValueError(text)
    return float(t)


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


def _state_value(where: str, c: str, raw: Any) -> float:
    """One state entry, checked: a finite number, speeds >= 0."""
    if isinstance(raw, bool):
        raise ValueError(f"{where}: column {c}: not a number: {raw!r}")
    try:
        # Strings (CSV cells) in decimal notation only: float() would read 1_0 as 10.
        f = parse_number(raw) if isinstance(raw, str) else float(raw)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: column {c}: not a number: {raw!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{where}: column {c}: must be finite, got {raw}")
    if c in ("vx", "vxl", "vxf") and f < 0:
        raise ValueError(f"{where}: column {c}: speeds must be >= 0, got {f:g}")
    return f


def read_states_csv(path: Path) -> tuple[list[str], list[list[str]], np.ndarray]:
    """Read a STATES.csv: header, raw rows and the (B, 8) state matrix.

    UTF-8, with or without a byte-order mark; every column name once; numbers in
    decimal notation (:func:`parse_number`).

    Raises:
        ValueError: Missing or duplicate columns, or a bad value; the message names
            the line.
    """
    try:
        text = path.read_text(encoding="utf-8-sig")  # a leading BOM is not data
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read ({e.__class__.__name__}: {e})") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise ValueError(
            f"{path}: empty file (expected a header {','.join(STATE_FIELDS)})"
        ) from None
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise ValueError(
            f"{path}:1: duplicate column {', '.join(dup)} (each column name once)"
        )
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
        v = [
            _state_value(f"{path}:{line_no}", c, row[i])
            for c, i in zip(STATE_FIELDS, idx, strict=True)
        ]
        rows.append(row)
        vals.append(v)
    if not rows:
        raise ValueError(f"{path}: no states")
    return header, rows, np.asarray(vals, dtype=np.float64)


def read_states_parquet(path: Path) -> tuple[dict[str, list[Any]], np.ndarray]:
    """Read a Parquet file of states: its columns (in order) and the (B, 8) matrix.

    Raises:
        ValueError: Unreadable file, missing columns, or a bad value; the message
            names the row (1-based, as ``row N``) and the column.
    """
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as e:  # noqa: BLE001  (pyarrow has its own error types)
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise ValueError(
            f"{path}: cannot read Parquet ({e.__class__.__name__}: {first})"
        ) from None
    missing = [c for c in STATE_FIELDS if c not in table.column_names]
    if missing:
        raise ValueError(
            f"{path}: missing column(s) {', '.join(missing)} (need {','.join(STATE_FIELDS)})"
        )
    columns = {c: table.column(c).to_pylist() for c in table.column_names}
    n = table.num_rows
    if n == 0:
        raise ValueError(f"{path}: no states")
    vals = np.empty((n, len(STATE_FIELDS)))
    for j, c in enumerate(STATE_FIELDS):
        for i, raw in enumerate(columns[c]):
            vals[i, j] = _state_value(f"{path}: row {i + 1}", c, raw)
    return columns, vals


def read_states(path: Path) -> tuple[dict[str, list[Any]], np.ndarray]:
    """States from CSV or, by the extension ``.parquet``/``.pq``, Parquet.

    Returns:
        The file's columns in order (CSV values as their text) and the (B, 8)
        matrix of x, y, vx, vy, xl, vxl, xf, vxf.
    """
    if path.suffix.lower() in PARQUET_SUFFIXES:
        return read_states_parquet(path)
    header, rows, m = read_states_csv(path)
    return {h: [r[k] for r in rows] for k, h in enumerate(header)}, m


def output_format(path: Path) -> str:
    """``csv``, ``parquet`` or ``jsonl``, from the extension of ``path``.

    ``.parquet``/``.pq`` is Parquet, ``.jsonl``/``.ndjson`` JSON lines, anything
    else CSV, except ``.json``, which is refused (one JSON document is not a
    format of ``check``: use ``.jsonl``).

    Raises:
        ValueError: ``path`` ends in ``.json``.
    """
    suffix = path.suffix.lower()
    if suffix == ".json":
        raise ValueError(
            f"--out: {path}: .json is not an output format of check "
            "(use .csv, .parquet or .jsonl for JSON lines)"
        )
    if suffix in PARQUET_SUFFIXES:
        return "parquet"
    if suffix in (".jsonl", ".ndjson"):
        return "jsonl"
    return "csv"


def write_verdicts(
    out: Path, columns: Mapping[str, Sequence[Any]], res: Mapping[str, np.ndarray]
) -> None:
    """The input columns and ``safe``, ``t_yf``, ``t2``, ``margin``, atomically.

    CSV: ``safe`` is 1/0, an undefined number (``t2`` of an unsafe state) is empty
    and an infinite one ``inf``. Parquet: ``safe`` is boolean, the numbers float64
    with NaN and inf as they are. JSON lines: ``safe`` is true/false, NaN and inf
    are null.
    """
    fmt = output_format(out)
    n = len(res["safe"])
    verdict: dict[str, Any] = {
        "safe": [bool(v) for v in res["safe"]],
        **{k: [float(v) for v in res[k]] for k in VERDICT_NUMBERS},
    }
    names = [c for c in columns if c not in verdict]
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        arrays = {c: pa.array(list(columns[c])) for c in names}
        arrays["safe"] = pa.array(verdict["safe"], type=pa.bool_())
        for k in VERDICT_NUMBERS:
            arrays[k] = pa.array(verdict[k], type=pa.float64())
        sink = pa.BufferOutputStream()
        pq.write_table(pa.table(arrays), sink)
        atomic_write_bytes(out, sink.getvalue().to_pybytes())
        return
    if fmt == "jsonl":
        lines = []
        for i in range(n):
            obj = {c: columns[c][i] for c in names}
            obj.update({k: verdict[k][i] for k in verdict})
            lines.append(dumps_line(obj))
        atomic_write_text(out, "\n".join(lines) + "\n")
        return
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*names, "safe", *VERDICT_NUMBERS])

    def num(v: float) -> str:
        return "" if math.isnan(v) else ("inf" if math.isinf(v) else repr(float(v)))

    for i in range(n):
        w.writerow(
            [
                *(columns[c][i] for c in names),
                int(verdict["safe"][i]),
                *(num(verdict[k][i]) for k in VERDICT_NUMBERS),
            ]
        )
    atomic_write_text(out, buf.getvalue())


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
                f = parse_number(cell)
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
        xp[k], vxp[k], hp[k] = parse_number(a), parse_number(b), True
    return xp, vxp, hp


def check_file(
    states: Path, mode: str, out: Path, params: str | None = None
) -> dict[str, Any]:
    """Judge every state of ``states`` and write them with safe, t_yf, t2, margin.

    ``states`` is CSV or Parquet, ``out`` is written in the format of its extension
    (:func:`output_format`).

    Optional columns ``xp``, ``vxp`` add an own-lane leader P (rows with both cells
    empty have none); with latency or perception errors in ``params`` P is measured
    with the same error bounds as L (docs/method.md §5.9).
    """
    from safin.safety.verify import check_states

    if mode not in ("aggressive", "cautious"):
        raise ValueError(f"--mode: expected aggressive or cautious, got {mode!r}")
    phys = parse_params(params)
    output_format(out)  # a bad extension is reported before any work
    columns, m = read_states(states)
    own = None
    if "xp" in columns or "vxp" in columns:
        header = list(columns)
        rows = [
            ["" if columns[c][i] is None else str(columns[c][i]) for c in header]
            for i in range(m.shape[0])
        ]
        own = read_own_leader_columns(states, header, rows)
    if phys.exact_world:
        res = check_states(m, mode, phys, own_leader=own)
    else:
        header = list(columns)
        rows = [
            ["" if columns[c][i] is None else str(columns[c][i]) for c in header]
            for i in range(m.shape[0])
        ]
        res = _check_robust(states, header, rows, m, mode, phys, own_leader=own)
    if output_format(out) != "csv":  # typed formats: the state columns as numbers
        for j, c in enumerate(STATE_FIELDS):
            columns[c] = [float(v) for v in m[:, j]]
        for c in ("xp", "vxp"):
            if c in columns:
                columns[c] = [
                    None if v is None or str(v).strip() == "" else float(v)
                    for v in columns[c]
                ]
    write_verdicts(out, columns, res)
    return {"states": int(m.shape[0]), "safe": int(np.sum(res["safe"]))}


def _check_robust(
    path: Path,
    header: list[str],
    rows: list[list[str]],
    m: np.ndarray,
    mode: str,
    phys: Physics,
    dt: float = 0.1,
    *,
    own_leader: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """The robust verdict (latency, perception box) of logged measured states.

    The committed commands are read from the columns of :func:`committed_columns`
    where present (all of them), else taken as zeros (the world's initial queue).
    ``own_leader`` is (xp, vxp, has_p) of the optional P columns
    (:func:`read_own_leader_columns`): P in the box like L (docs/method.md §5.9).
    """
    from safin.safety.frame import POSITION_FIELDS, check_positions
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
    if own_leader is not None:
        state = state.with_own_leader(*own_leader)
    state.validate()
    for f in POSITION_FIELDS:
        check_positions(getattr(state, f), phys, f"column {f}")
    if state.xp is not None:
        check_positions(state.xp[state.p_mask()], phys, "column xp")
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
