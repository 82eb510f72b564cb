"""Files safin writes: atomic writes, result objects (docs/formats.md §2) and run metadata."""

from __future__ import annotations

import functools
import json
import math
import os
import platform
import subprocess
import tempfile
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safin.sim.rollout import COLLIDED_WITH, RolloutResult

__all__ = [
    "DECISION_NAMES",
    "atomic_write_bytes",
    "atomic_write_text",
    "current_umask",
    "refuse_overwrite",
    "result_to_dict",
    "run_metadata",
    "write_json",
]

DECISION_NAMES = ("proceed", "hesitate", "abort")
"""Names of the supervisor's decision codes 0, 1, 2 (docs/method.md §6)."""
MODE_NAMES = {0: "cautious", 1: "aggressive"}
_UMASK_LOCK = threading.Lock()


def current_umask() -> int:
    """The process's file-creation mask (read without changing it where possible)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _UMASK_LOCK:  # os.umask can only be read by setting it
        old = os.umask(0o022)
        os.umask(old)
    return old


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and rename (never half-written).

    The file gets the mode an ordinary ``open(path, "w")`` would give it (0666 less
    the umask), not the 0600 of the temporary file.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=f".{p.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~current_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def refuse_overwrite(path: str | Path, *, force: bool, what: str = "--out") -> None:
    """Refuse to overwrite an earlier result: an existing file or a non-empty directory.

    Commands that cannot resume call this before writing anything; ``force`` (the
    ``--force`` flag) lets them overwrite.

    Raises:
        ValueError: ``path`` exists (a file) or holds files (a directory), and not
            ``force``; the message names the path and the way out.
    """
    if force:
        return
    p = Path(path)
    if p.is_dir():
        if any(p.iterdir()):
            raise ValueError(
                f"{what}: {p} is not empty (an earlier result?); use --force to "
                "overwrite, or another path"
            )
    elif p.exists():
        raise ValueError(
            f"{what}: {p} exists (an earlier result?); use --force to overwrite, "
            "or another path"
        )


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
    """Scenario ``i`` of a recorded rollout as a docs/formats.md §2 RESULT object.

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


@functools.cache
def git_commit() -> str | None:
    """The commit of the source tree safin runs from, if it is a git checkout.

    Read once per process, at the first call (the CLI calls it at start-up), so a
    long run records the code it started with even if commits land meanwhile. A
    tree with uncommitted changes to tracked files under the package gets the
    suffix ``+dirty``.
    """
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        if r.returncode != 0 or not r.stdout.strip():
            return None
        d = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no",
             "--", "."],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    dirty = d.returncode == 0 and bool(d.stdout.strip())
    return r.stdout.strip() + ("+dirty" if dirty else "")


def run_metadata(command: str, config: Mapping[str, Any]) -> dict[str, Any]:
    """What to write beside every output: command, config, version, commit, platform."""
    from safin import __version__

    return {
        "command": command,
        "config": dict(config),
        "safin_version": __version__,
        "commit": git_commit(),
        "weights": os.environ.get("SAFIN_WEIGHTS") or None,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "platform": platform.platform(),
    }
