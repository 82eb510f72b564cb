"""Files safin writes: atomic writes, result objects (SPEC 11.2) and run metadata."""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safin.sim.rollout import COLLIDED_WITH, RolloutResult

__all__ = [
    "DECISION_NAMES",
    "atomic_write_bytes",
    "atomic_write_text",
    "result_to_dict",
    "run_metadata",
    "write_json",
]

DECISION_NAMES = ("proceed", "hesitate", "abort")
"""Names of the supervisor's decision codes 0, 1, 2 (SPEC 6)."""
MODE_NAMES = {0: "cautious", 1: "aggressive"}


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and rename (never half-written)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write text atomically (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _clean(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, Mapping):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return [_clean(x) for x in v.tolist()]
    return v


def write_json(path: str | Path, obj: Any, *, indent: int | None = 2) -> None:
    """Write ``obj`` as JSON atomically; non-finite floats become null."""
    atomic_write_text(path, json.dumps(_clean(obj), indent=indent) + "\n")


def dumps_line(obj: Any) -> str:
    """One compact JSON line (non-finite floats become null)."""
    return json.dumps(_clean(obj), separators=(",", ":"))


def _fnum(v: float) -> float | None:
    f = float(v)
    return f if math.isfinite(f) else None


def result_to_dict(
    res: RolloutResult, i: int, planner: str, name: str, *, has_p: bool = False
) -> dict[str, Any]:
    """Scenario ``i`` of a recorded rollout as a SPEC 11.2 RESULT object.

    Time series are aligned with ``t`` (T+1 values). Actions (``ax``, ``ay``,
    ``decision``, ``mode``) apply from t_k to t_{k+1}, so their last value, and every
    value after a collision, is null. ``has_p``: the scenario has an own-lane leader
    P; its series (``own_leader``: ``x``, ``vx``) and ``min_gap_own_leader`` are
    added (``collided_with`` may then be ``"own_leader"``).
    """
    o = res.outcome
    tr = res.traj
    if tr is None:
        raise ValueError("result_to_dict needs a recorded rollout")
    n = tr.t.shape[0]

    def series(a: np.ndarray) -> list[float | None]:
        return [_fnum(v) for v in a[:, i]]

    def action(a: np.ndarray) -> list[float | None]:
        vals: list[float | None] = [
            _fnum(v) if alive else None
            for v, alive in zip(a[:, i], tr.alive[:-1, i], strict=True)
        ]
        return [*vals, None]

    st = tr.states
    out: dict[str, Any] = {
        "name": name,
        "planner": planner,
        "collided": bool(o.collided[i]),
        "collision_time": _fnum(o.collision_time[i]),
        "collided_with": COLLIDED_WITH[int(o.collided_with[i])],
        "success": bool(o.success[i]),
        "lane_change_time": _fnum(o.lane_change_time[i]),
        "final_y": float(o.final_y[i]),
        "min_gap_leader": _fnum(o.min_gap_leader[i]),
        "min_gap_follower": _fnum(o.min_gap_follower[i]),
        "occupancy_violation": bool(o.occupancy_violation[i]),
        "t": [round(float(v), 10) for v in tr.t],
        "ego": {
            "x": series(st["x"]),
            "y": series(st["y"]),
            "vx": series(st["vx"]),
            "vy": series(st["vy"]),
            "ax": action(tr.ax),
            "ay": action(tr.ay),
        },
        "leader": {"x": series(st["xl"]), "vx": series(st["vxl"])},
        "follower": {"x": series(st["xf"]), "vx": series(st["vxf"])},
    }
    if has_p and "xp" in st:
        out["own_leader"] = {"x": series(st["xp"]), "vx": series(st["vxp"])}
        if o.min_gap_own_leader is not None:
            out["min_gap_own_leader"] = _fnum(o.min_gap_own_leader[i])
    assert len(out["t"]) == n
    alive = tr.alive[:-1, i]
    if "decision" in tr.info:
        d = tr.info["decision"][:, i]
        out["decision"] = [
            DECISION_NAMES[int(v)] if a else None for v, a in zip(d, alive, strict=True)
        ] + [None]
    if "mode" in tr.info:
        m = tr.info["mode"][:, i]
        out["mode"] = [
            MODE_NAMES.get(int(v)) if a else None for v, a in zip(m, alive, strict=True)
        ] + [None]
    extra = [k for k in tr.info if k not in ("decision", "mode")]
    for k in extra:
        out.setdefault("info", {})[k] = [_clean(v) for v in tr.info[k][:, i]] + [None]
    return out


def git_commit() -> str | None:
    """The commit of the source tree safin runs from, if it is a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None if r.returncode == 0 else None


def run_metadata(command: str, config: Mapping[str, Any]) -> dict[str, Any]:
    """What to write beside every output: command, config, version, commit, platform."""
    from safin import __version__

    return {
        "command": command,
        "config": dict(config),
        "safin_version": __version__,
        "commit": git_commit(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
    }
