"""Table 1 of the paper at full scale: four classes x methods on the same scenarios.

Class 5 (beyond the paper) is class 4's traffic plus an own-lane leader P that brakes
(:data:`~safin.sim.scenario.OWN_LEADER_CLASSES`); its rows add the collisions with P
and the smallest P gap of the runs without a collision.

The scenarios of a class are drawn in blocks of :data:`~safin.sim.scenario.SAMPLE_BLOCK`
from ``(seed, class, block)`` (docs/method.md §8.1), so every method sees the same scenarios and a
chunk is the unit of work, of parallelism and of resumption: each finished chunk is
written to ``OUT/parts/<method>/class<c>/chunk<j>.npz`` (atomically), a stopped run
skips the chunks it finds, and the table is a pure function of the chunk files, so a
resumed run gives exactly the numbers of an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import SimConfig
from safin.experiments.backends import make_executor
from safin.io import atomic_write_bytes, atomic_write_text, run_metadata, write_json
from safin.sim.scenario import SAMPLE_BLOCK, sample_class

__all__ = [
    "METHODS",
    "PAPER_TABLE1",
    "MethodSpec",
    "Table1Config",
    "aggregate",
    "format_bound",
    "merge_tables",
    "method_weights",
    "read_table_csv",
    "run_table1",
    "wilson",
]


@dataclass(frozen=True, slots=True)
class MethodSpec:
    """A row family of Table 1.

    Attributes:
        label: Name in the paper's table.
        planner: Planner name for :func:`safin.planners.registry.make_planner`.
        assess: F assessment of the supervisor (``safin`` only).
    """

    label: str
    planner: str
    assess: str = "learned"


METHODS: dict[str, MethodSpec] = {
    "mpc": MethodSpec("MPC", "mpc"),
    "nn": MethodSpec("only NN (7 inputs + a_xl)", "nn"),
    "nn-paper": MethodSpec("only NN, the paper's 7 inputs", "nn-paper"),
    "safin": MethodSpec("SafIn NN", "safin", "learned"),
    "safin-paper": MethodSpec(
        "SafIn NN, paper's rule (a_x of the NN kept)", "safin-paper", "learned"
    ),
    "safin-aggressive": MethodSpec(
        "SafIn NN (F always aggressive)", "safin", "aggressive"
    ),
    "safin-oracle": MethodSpec("SafIn NN (oracle assessment)", "safin", "oracle"),
    "safin-nominal": MethodSpec(
        "SafIn NN assuming τ = 0 and exact perception", "safin-nominal", "learned"
    ),
    "safin-nn-paper": MethodSpec(
        "SafIn over only NN with the paper's 7 inputs", "safin:nn-paper", "learned"
    ),
    "rss": MethodSpec("only NN under RSS (ad-rss formulas)", "rss"),
    "mobil": MethodSpec("IDM + MOBIL (highway-env defaults)", "mobil"),
    "cbf": MethodSpec("only NN under a CBF safety filter", "cbf"),
    "safin-paper-nn-paper": MethodSpec(
        "SafIn as in the paper (7-input NN, paper's rule)",
        "safin-paper:nn-paper",
        "learned",
    ),
    "feedback": MethodSpec("feedback lane change (no supervisor)", "feedback"),
    "lane-keep": MethodSpec("lane keeping", "lane-keep"),
}
"""Method ids of ``safin reproduce table1 --methods``."""

DEFAULT_METHODS = (
    "mpc",
    "nn",
    "nn-paper",
    "safin",
    "safin-paper",
    "safin-aggressive",
    "safin-oracle",
)

PAPER_TABLE1: dict[tuple[int, str], tuple[float, float, float, float]] = {
    # (class, method): (lane-changing time [s], final y [m], success [%], collision [%])
    (1, "mpc"): (1.90, 3.44, 92.61, 7.39),
    (1, "nn"): (1.70, 3.25, 89.59, 10.41),
    (1, "nn-paper"): (1.70, 3.25, 89.59, 10.41),
    (1, "safin"): (1.90, 2.73, 80.31, 0.0),
    (1, "safin-paper"): (1.90, 2.73, 80.31, 0.0),
    (1, "safin-nn-paper"): (1.90, 2.73, 80.31, 0.0),
    (1, "safin-paper-nn-paper"): (1.90, 2.73, 80.31, 0.0),
    (2, "mpc"): (1.90, 3.46, 87.46, 12.54),
    (2, "nn"): (1.68, 3.30, 82.37, 17.63),
    (2, "nn-paper"): (1.68, 3.30, 82.37, 17.63),
    (2, "safin"): (2.08, 2.44, 67.89, 0.0),
    (2, "safin-paper"): (2.08, 2.44, 67.89, 0.0),
    (2, "safin-nn-paper"): (2.08, 2.44, 67.89, 0.0),
    (2, "safin-paper-nn-paper"): (2.08, 2.44, 67.89, 0.0),
    (3, "mpc"): (1.90, 3.44, 83.06, 16.94),
    (3, "nn"): (1.73, 3.24, 84.53, 15.47),
    (3, "nn-paper"): (1.73, 3.24, 84.53, 15.47),
    (3, "safin"): (1.97, 2.23, 61.51, 0.0),
    (3, "safin-paper"): (1.97, 2.23, 61.51, 0.0),
    (3, "safin-nn-paper"): (1.97, 2.23, 61.51, 0.0),
    (3, "safin-paper-nn-paper"): (1.97, 2.23, 61.51, 0.0),
    (4, "mpc"): (1.90, 3.46, 71.82, 28.18),
    (4, "nn"): (1.71, 3.29, 74.32, 25.68),
    (4, "nn-paper"): (1.71, 3.29, 74.32, 25.68),
    (4, "safin"): (2.34, 1.66, 38.76, 0.0),
    (4, "safin-paper"): (2.34, 1.66, 38.76, 0.0),
    (4, "safin-nn-paper"): (2.34, 1.66, 38.76, 0.0),
    (4, "safin-paper-nn-paper"): (2.34, 1.66, 38.76, 0.0),
}
"""The paper's Table 1."""

CLASS_LABELS = {
    1: "-6 <= a_xl <= 4, 7 <= dp <= 37",
    2: "-6 <= a_xl <= 0, 7 <= dp <= 37",
    3: "-6 <= a_xl <= 4, 7 <= dp <= 17",
    4: "-6 <= a_xl <= 0, 7 <= dp <= 17",
    5: "class 4 + an own-lane leader P that brakes (README, 'Class 5')",
}

TABLE_CLASSES = (1, 2, 3, 4, 5)
"""Classes of ``--classes``: the paper's four and class 5 (class 4 + a braking P)."""


@dataclass(frozen=True, slots=True)
class Table1Config:
    """Settings of a Table 1 run.

    Attributes:
        n: Simulations per class (the paper: 200,000).
        seed: Seed of the scenario streams.
        classes: Classes to run.
        methods: Method ids (:data:`METHODS`).
        a_y_evasion: Lateral limits of the evasion to run SafIn under (docs/method.md §10.1 reports
            both readings, 1 and 2 m/s^2); methods without a supervisor run once.
        chunk: Scenarios per unit of work (a multiple of the sampling block or less).
        jobs: Worker processes (0: one per CPU core).
        params: The world's constants by name (a scenario file's ``params``, e.g.
            latency and error bounds), as (name, value) pairs; the SafIn methods are
            told them (``safin-nominal`` assumes τ = 0 and exact perception).
        noise: How the world's perception errors are drawn
            (:data:`~safin.sim.perception.NOISE_MODES`).
    """

    n: int = 200_000
    seed: int = 0
    classes: tuple[int, ...] = (1, 2, 3, 4)
    methods: tuple[str, ...] = DEFAULT_METHODS
    a_y_evasion: tuple[float, ...] = (2.0,)
    chunk: int = SAMPLE_BLOCK
    jobs: int = 0
    params: tuple[tuple[str, float], ...] = ()
    noise: str = "uniform"

    def __post_init__(self) -> None:
        from safin.config import physics_from_overrides
        from safin.sim.perception import NOISE_MODES

        physics_from_overrides(dict(self.params)).latency_steps(SimConfig().dt)
        if self.noise not in NOISE_MODES:
            raise ValueError(
                f"--noise: expected one of {', '.join(NOISE_MODES)}, got {self.noise!r}"
            )
        if self.n <= 0:
            raise ValueError(f"--n: must be positive, got {self.n}")
        for c in self.classes:
            if c not in TABLE_CLASSES:
                raise ValueError(f"--classes: expected values in 1-5, got {c}")
        for m in self.methods:
            if m not in METHODS and not m.startswith("onnx:"):
                raise ValueError(
                    f"--methods: unknown method {m!r} (known: {', '.join(METHODS)})"
                )
        for a in self.a_y_evasion:
            if not (math.isfinite(a) and a > 0):
                raise ValueError(f"--a-y-evasion: must be positive, got {a}")
        if self.chunk <= 0 or (SAMPLE_BLOCK % self.chunk and self.chunk % SAMPLE_BLOCK):
            raise ValueError(
                f"--chunk-size: must divide or be a multiple of {SAMPLE_BLOCK}, got {self.chunk}"
            )
        if self.jobs < 0:
            raise ValueError(f"--jobs: must be >= 0, got {self.jobs}")

    def variants(self) -> list[tuple[str, float]]:
        """(method id, a_y_evasion) pairs to run, in table order."""
        out = []
        for m in self.methods:
            spec = METHODS.get(m)
            if spec is not None and spec.planner.startswith("safin"):
                out += [(m, a) for a in self.a_y_evasion]
            else:
                out.append((m, self.a_y_evasion[0]))
        return out


def row_id(method: str, a_y_evasion: float, cfg: Table1Config) -> str:
    """The method column of the table: the id, tagged when several evasion limits run."""
    spec = METHODS.get(method)
    if (
        spec is not None
        and spec.planner.startswith("safin")
        and len(cfg.a_y_evasion) > 1
    ):
        return f"{method}[a_y_evasion={a_y_evasion:g}]"
    return method


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95 % interval of a binomial proportion k/n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    # k = 0 and k = n give exactly 0 and 1 (not 1e-17 or 1 - 1e-16)
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


def format_bound(pct: float, decimals: int = 2) -> str:
    """A confidence bound in %, printed so that only a bound of 0 reads as 0.

    0 and 100 print as ``0`` and ``100``, bounds below 10^-decimals with two
    significant digits (``0.0019``, not ``0.00``), the rest with ``decimals``
    decimals.
    """
    if math.isnan(pct):
        return "-"
    if pct == 0.0:
        return "0"
    if pct == 100.0:
        return "100"
    if abs(pct) < 10.0**-decimals:
        return f"{pct:.2g}"
    return f"{pct:.{decimals}f}"


# ------------------------------------------------------------------ one chunk (worker)


def run_chunk(
    cls: int,
    method: str,
    a_y_evasion: float,
    seed: int,
    start: int,
    n: int,
    params: tuple[tuple[str, float], ...] = (),
    noise: str = "uniform",
) -> tuple[bytes, float]:
    """Simulate scenarios ``start .. start+n-1`` of a class under a method.

    ``params`` set the world's constants (after ``a_y_evasion``); the perception
    errors of ``noise`` are seeded by (seed, class, start).

    Returns:
        The chunk's per-scenario results as npz bytes, and the compute time [s].
    """
    from safin.config import physics_from_overrides
    from safin.planners.registry import make_planner
    from safin.sim.perception import make_perception
    from safin.sim.rollout import rollout

    t0 = time.perf_counter()
    cfg = SimConfig()
    phys = dataclasses.replace(cfg.physics, a_y_evasion=a_y_evasion)
    cfg = dataclasses.replace(cfg, physics=physics_from_overrides(dict(params), phys))
    sc = sample_class(cls, n, seed, cfg, start=start)
    spec = METHODS.get(method, MethodSpec(method, method))
    planner = make_planner(spec.planner, cfg.physics, assess=spec.assess, dt=cfg.dt)
    perception = make_perception(
        noise, cfg.physics, np.random.SeedSequence([seed, cls, start, 14])
    )
    res = rollout(planner, sc, record=False, perception=perception)
    o = res.outcome
    arrays: dict[str, np.ndarray] = {
        "collided": o.collided,
        "collided_with": o.collided_with,
        "success": o.success,
        "lane_change_time": o.lane_change_time.astype(np.float32),
        "final_y": o.final_y.astype(np.float32),
        "occupancy_violation": o.occupancy_violation,
        "f_aggressive": sc.follower.mode == 1,
    }
    if o.min_gap_own_leader is not None:  # classes with an own-lane leader P
        arrays["min_gap_own_leader"] = o.min_gap_own_leader.astype(np.float32)
    for key, counts in res.info_counts.items():
        arrays[f"count_{key}"] = counts.astype(np.int16)
    stats = getattr(planner, "stats", None)
    if callable(stats):
        stats = stats()
    if isinstance(stats, dict):
        for key, val in stats.items():
            arrays[f"stat_{key}"] = np.asarray(val)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue(), time.perf_counter() - t0


# ------------------------------------------------------------------ aggregation


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    import zipfile

    try:
        with path.open("rb") as f, np.load(f, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(
            f"{path}: unreadable chunk file ({e}); delete it to recompute"
        ) from None


def aggregate(parts: Sequence[dict[str, np.ndarray]]) -> dict[str, Any]:
    """Table 1 metrics (docs/method.md §7) from per-scenario chunk results."""
    cat: dict[str, np.ndarray] = {}
    for k in parts[0]:
        if k.startswith("stat_"):
            continue
        arrs = [p[k] for p in parts]
        if k.startswith("count_"):  # per-code counts: chunks may have seen fewer codes
            width = max(a.shape[1] for a in arrs)
            arrs = [np.pad(a, ((0, 0), (0, width - a.shape[1]))) for a in arrs]
        cat[k] = np.concatenate(arrs)
    n = int(cat["collided"].shape[0])
    coll = cat["collided"].astype(bool)
    succ = cat["success"].astype(bool)
    k_c, k_s = int(coll.sum()), int(succ.sum())
    lct = cat["lane_change_time"][succ].astype(np.float64)
    fy = cat["final_y"][~coll].astype(np.float64)
    row: dict[str, Any] = {
        "n": n,
        "lane_change_time": float(lct.mean()) if lct.size else math.nan,
        "final_y": float(fy.mean()) if fy.size else math.nan,
        "success_rate": k_s / n,
        "collision_rate": k_c / n,
    }
    row["success_ci_low"], row["success_ci_high"] = wilson(k_s, n)
    row["collision_ci_low"], row["collision_ci_high"] = wilson(k_c, n)
    row["collision_leader_rate"] = float(np.mean(cat["collided_with"] == 1))
    row["collision_follower_rate"] = float(np.mean(cat["collided_with"] == 2))
    row["occupancy_violation_rate"] = float(np.mean(cat["occupancy_violation"]))
    if "min_gap_own_leader" in cat:  # only classes with an own-lane leader P
        row["collision_own_leader_rate"] = float(np.mean(cat["collided_with"] == 3))
        gp = cat["min_gap_own_leader"].astype(np.float64)[~coll]
        row["min_gap_own_leader"] = float(gp.min()) if gp.size else math.nan
    agg = cat["f_aggressive"].astype(bool)
    row["collision_rate_f_aggressive"] = (
        float(coll[agg].mean()) if agg.any() else math.nan
    )
    row["collision_rate_f_cautious"] = (
        float(coll[~agg].mean()) if (~agg).any() else math.nan
    )
    if "count_decision" in cat:
        d = cat["count_decision"].astype(np.int64)
        d = np.pad(d, ((0, 0), (0, max(0, 3 - d.shape[1]))))
        tot = max(int(d.sum()), 1)
        row["proceed_frac"] = float(d[:, 0].sum() / tot)
        row["hesitate_frac"] = float(d[:, 1].sum() / tot)
        row["abort_frac"] = float(d[:, 2].sum() / tot)
        row["runs_with_abort"] = float(np.mean(d[:, 2] > 0))
        row["runs_with_hesitate"] = float(np.mean(d[:, 1] > 0))
    stat_keys = {k for p in parts for k in p if k.startswith("stat_")}
    for k in sorted(stat_keys):
        row[k[len("stat_") :]] = int(sum(int(np.sum(p[k])) for p in parts if k in p))
    return row


CSV_COLUMNS = [
    "class",
    "method",
    "n",
    "lane_change_time",
    "final_y",
    "success_rate",
    "collision_rate",
    "success_ci_low",
    "success_ci_high",
    "collision_ci_low",
    "collision_ci_high",
    "a_y_evasion",
    "collision_leader_rate",
    "collision_follower_rate",
    "occupancy_violation_rate",
    "collision_rate_f_aggressive",
    "collision_rate_f_cautious",
    "proceed_frac",
    "hesitate_frac",
    "abort_frac",
    "runs_with_abort",
    "runs_with_hesitate",
    "wall_s",
    "compute_s",
]


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def write_tables(rows: list[dict[str, Any]], out: Path) -> None:
    """Write ``table1.csv`` and ``table1.md`` (each number beside the paper's)."""
    extra = sorted({k for r in rows for k in r} - set(CSV_COLUMNS))
    cols = CSV_COLUMNS + extra
    lines = [",".join(cols)]
    for r in rows:
        lines.append(",".join(_fmt(r.get(c)) for c in cols))
    atomic_write_text(out / "table1.csv", "\n".join(lines) + "\n")

    md = [
        "# Table 1: safin against the paper",
        "",
        (
            "Each cell: safin's value, then the paper's in parentheses where it reports "
            "one. Rates in %, with the 95 % Wilson interval of safin's rate in brackets."
        ),
        "",
        (
            "| class | method | n | lane-changing time [s] | final lateral position [m] "
            "| success rate [%] | collision rate [%] |"
        ),
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        base = str(r["method"]).split("[")[0]
        paper = PAPER_TABLE1.get((int(r["class"]), base))
        spec = METHODS.get(base)
        label = spec.label if spec else base
        if "[" in str(r["method"]):
            label += " " + str(r["method"])[len(base) :]

        def cell(
            v: float, p: float | None, fmt: str, ci: tuple[float, float] | None = None
        ) -> str:
            s = "-" if math.isnan(v) else format(v, fmt)
            if ci is not None and not math.isnan(v):
                s += f" [{format_bound(ci[0])}, {format_bound(ci[1])}]"
            if p is not None:
                s += f" ({format(p, fmt)})"
            return s

        md.append(
            f"| {r['class']} | {label} | {r['n']} "
            f"| {cell(r['lane_change_time'], paper[0] if paper else None, '.2f')} "
            f"| {cell(r['final_y'], paper[1] if paper else None, '.2f')} "
            f"| {cell(100 * r['success_rate'], paper[2] if paper else None, '.2f', (100 * r['success_ci_low'], 100 * r['success_ci_high']))} "
            f"| {cell(100 * r['collision_rate'], paper[3] if paper else None, '.2f', (100 * r['collision_ci_low'], 100 * r['collision_ci_high']))} |"
        )
    sup = [r for r in rows if "proceed_frac" in r]
    if sup:
        md += [
            "",
            "## Supervisor decisions (share of simulated steps, and of runs)",
            "",
            (
                "| class | method | proceed | hesitate | abort | runs with an abort "
                "| runs with a hesitation | collisions, F aggressive "
                "| collisions, F cautious | occupancy violations |"
            ),
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in sup:
            md.append(
                f"| {r['class']} | {r['method']} | {100 * r['proceed_frac']:.1f} % "
                f"| {100 * r['hesitate_frac']:.1f} % | {100 * r['abort_frac']:.1f} % "
                f"| {100 * r['runs_with_abort']:.1f} % | {100 * r['runs_with_hesitate']:.1f} % "
                f"| {100 * r['collision_rate_f_aggressive']:.3f} % | {100 * r['collision_rate_f_cautious']:.3f} % "
                f"| {100 * r['occupancy_violation_rate']:.3f} % |"
            )
    md += [
        "",
        "## Wall time",
        "",
        "| class | method | n | wall time [s] | compute time, all workers [s] |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['class']} | {r['method']} | {r['n']} | {_fmt(r.get('wall_s'))} | {_fmt(r.get('compute_s'))} |"
        )
    atomic_write_text(out / "table1.md", "\n".join(md) + "\n")


# ------------------------------------------------------------------ the run


def method_weights(spec: MethodSpec) -> dict[str, str]:
    """What a method's results depend on beyond the code: weights and supervisor rule.

    The SHA-256 of every weight file the method's planner loads, by file name, and
    the supervisor's rule (key ``supervisor``) for the SafIn methods. Stored beside a method's chunk files, so that chunks made with other weights or
    another supervisor rule are never mixed into a resumed run.
    """
    from safin.planners.neural import (
        ASSESSOR_WIDE_FILE,
        PLANNER_AL_X_FILE,
        PLANNER_AL_Y_FILE,
        PLANNER_X_FILE,
        PLANNER_Y_FILE,
        shipped_path,
    )

    name = spec.planner
    inner = name.split(":", 1)[1] if name.startswith("safin") and ":" in name else name
    files: list[Path] = []
    if inner == "nn-paper":
        files += [shipped_path(PLANNER_X_FILE), shipped_path(PLANNER_Y_FILE)]
    elif inner in ("nn", "safin", "safin-paper", "safin-nominal"):
        files += [shipped_path(PLANNER_AL_X_FILE), shipped_path(PLANNER_AL_Y_FILE)]
    elif inner.startswith("onnx:"):
        files.append(Path(inner[len("onnx:") :]))
    if name.startswith("safin") and spec.assess == "learned":
        files.append(shipped_path(ASSESSOR_WIDE_FILE))
    out = {
        f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in files if f.is_file()
    }
    if name.startswith("safin"):
        from safin.config import Physics
        from safin.planners.registry import make_planner

        sup = make_planner(name, Physics(), assess="aggressive")
        rule = {
            "assessment_use": getattr(sup, "assessment_use", None),
            "ax_search": list(getattr(sup, "ax_search", ())),
            "within_step": getattr(sup, "within_step", None),
        }
        out["supervisor"] = json.dumps(rule, sort_keys=True)
    return out


def _check_weights(job_dir: Path, weights: dict[str, str]) -> None:
    """Record ``weights`` in ``job_dir/weights.json``, or fail if it holds others."""
    path = job_dir / "weights.json"
    if path.exists():
        old = json.loads(path.read_text())
        if old != weights:
            raise ValueError(
                f"{job_dir}: chunks were made with other network weights "
                f"({', '.join(sorted(set(old) ^ set(weights)) or old)}); remove that "
                "directory or use a new --out"
            )
    else:
        job_dir.mkdir(parents=True, exist_ok=True)
        write_json(path, weights)


def _dir_name(row: str) -> str:
    """The parts directory of a row id (no brackets, '=', ':' or '/')."""
    return (
        row.replace("[", "_")
        .replace("]", "")
        .replace("=", "")
        .replace(":", "_")
        .replace("/", "_")
    )


def _config_key(cfg: Table1Config) -> str:
    from safin import __version__

    key: dict[str, Any] = {"seed": cfg.seed, "chunk": cfg.chunk, "version": __version__}
    if cfg.params:  # the world (absent for the ideal world: old keys stay valid)
        key["params"] = sorted(cfg.params)
        key["noise"] = cfg.noise
    blob = json.dumps(key)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class _Job:
    cls: int
    method: str
    a_y: float
    row: str
    chunks: list[tuple[int, int, Path]] = field(default_factory=list)
    wall_s: float = 0.0
    compute_s: float = 0.0


def run_table1(
    cfg: Table1Config,
    out: Path,
    *,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> list[dict[str, Any]]:
    """Run (or resume) Table 1 into ``out``; returns the table rows.

    ``backend`` is ``local`` (processes on this machine) or ``ray`` (a Ray cluster at
    ``address``, a local one when None); the results do not depend on it.

    Writes ``out/table1.csv``, ``out/table1.md``, ``out/run.json`` (config, version,
    commit) and the chunk files under ``out/parts``; the tables are rewritten after every
    finished (class, method) so partial results are never lost. Rows of an existing
    ``out/table1.csv`` that ``out/parts`` does not hold (a table built by earlier
    invocations whose chunk files are gone, e.g. a fresh clone's committed table) are
    kept as they are; ``run.json`` keeps those invocations under ``earlier_runs``.
    """
    out.mkdir(parents=True, exist_ok=True)
    kept = read_table_csv(out / "table1.csv")
    key = _config_key(cfg)
    parts_dir = out / "parts"
    meta_path = parts_dir / "key.json"
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        if old.get("key") != key:
            raise ValueError(
                f"{out}: holds parts of a run with another seed/chunk/version; use a new --out"
            )
    else:
        parts_dir.mkdir(parents=True, exist_ok=True)
        write_json(meta_path, {"key": key, "seed": cfg.seed, "chunk": cfg.chunk})
    # run.json: this invocation, and the earlier ones whose rows the table still holds
    meta = run_metadata("reproduce table1", dataclasses.asdict(cfg))
    run_path = out / "run.json"
    if run_path.exists():
        try:
            old_run = json.loads(run_path.read_text())
        except json.JSONDecodeError:
            old_run = {}
        earlier = old_run.pop("earlier_runs", [])
        meta["earlier_runs"] = [*earlier, old_run] if old_run else earlier
    write_json(run_path, meta)

    # one weights check per method directory (the weights are hashed once per method)
    weights = {
        m: method_weights(METHODS.get(m, MethodSpec(m, m)))
        for m in dict.fromkeys(m for m, _ in cfg.variants())
    }
    for m, a in cfg.variants():
        _check_weights(parts_dir / _dir_name(row_id(m, a, cfg)), weights[m])

    jobs: list[_Job] = []
    for c in cfg.classes:
        for m, a in cfg.variants():
            r = row_id(m, a, cfg)
            d = parts_dir / _dir_name(r) / f"class{c}"
            job = _Job(c, m, a, r)
            for j, start in enumerate(range(0, cfg.n, cfg.chunk)):
                size = min(cfg.chunk, cfg.n - start)
                job.chunks.append((start, size, d / f"chunk{j:05d}-n{size}.npz"))
            jobs.append(job)

    rows_by_id: dict[tuple[int, str], dict[str, Any]] = {}

    def finish(job: _Job) -> None:
        parts = [_load_npz(p) for _, _, p in job.chunks]
        row = {
            "class": job.cls,
            "method": job.row,
            "a_y_evasion": job.a_y,
            **aggregate(parts),
        }
        timing_path = job.chunks[0][2].parent / "timing.json"
        timing = json.loads(timing_path.read_text()) if timing_path.exists() else {}
        row["wall_s"] = round(timing.get("wall_s", 0.0) + job.wall_s, 2)
        row["compute_s"] = round(timing.get("compute_s", 0.0) + job.compute_s, 2)
        write_json(
            timing_path, {"wall_s": row["wall_s"], "compute_s": row["compute_s"]}
        )
        rows_by_id[(job.cls, job.row)] = row
        write_json(job.chunks[0][2].parent / "row.json", row)
        write_tables(_all_rows(parts_dir, kept), out)
        if on_row is not None:
            on_row(row)

    n_jobs = cfg.jobs or os.cpu_count() or 1
    world = (cfg.params, cfg.noise)
    bar_factory = _bars(progress)
    pool = make_executor(backend, cfg.jobs, address)
    try:
        for job in jobs:
            todo = [(s, n, p) for s, n, p in job.chunks if not p.exists()]
            done_n = sum(n for _, n, p in job.chunks if p.exists())
            bar = bar_factory(f"class {job.cls} {job.row}", cfg.n, done_n)
            t0 = time.perf_counter()
            if pool is None:
                for s, n, p in todo:
                    data, dt = run_chunk(
                        job.cls, job.method, job.a_y, cfg.seed, s, n, *world
                    )
                    atomic_write_bytes(p, data)
                    job.compute_s += dt
                    bar(n)
            else:
                futs: dict[Future[tuple[bytes, float]], tuple[int, Path]] = {}
                queue = list(todo)
                while queue or futs:
                    while queue and len(futs) < 2 * max(n_jobs, 2):
                        s, n, p = queue.pop(0)
                        f = pool.submit(
                            run_chunk, job.cls, job.method, job.a_y, cfg.seed, s, n,
                            *world,
                        )  # fmt: skip
                        futs[f] = (n, p)
                    done, _ = wait(list(futs), return_when=FIRST_COMPLETED)
                    for f in done:
                        n, p = futs.pop(f)
                        data, dt = f.result()
                        atomic_write_bytes(p, data)
                        job.compute_s += dt
                        bar(n)
            job.wall_s = time.perf_counter() - t0 if todo else 0.0
            bar(None)
            finish(job)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return [rows_by_id[(j.cls, j.row)] for j in jobs]


def read_table_csv(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``table1.csv`` written by :func:`write_tables` ([] if none).

    Empty cells are left out of a row, but for the means that are NaN when no run
    changed lanes (``lane_change_time``, ``final_y``); numbers come back as int or
    float (floats
    with the six significant digits the CSV holds). The Wilson intervals are
    recomputed from the counts round(rate · n), which six digits give exactly for
    n up to 500,000, so a table rewritten from its CSV shows the same intervals.
    """
    if not path.is_file():
        return []
    import csv

    def value(v: str) -> Any:
        for conv in (int, float):
            try:
                return conv(v)
            except ValueError:
                pass
        return v

    with path.open(newline="") as f:
        rows = [
            {k: value(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)
        ]
    for r in rows:
        for k in ("lane_change_time", "final_y"):
            r.setdefault(k, math.nan)
        n = r.get("n")
        for what in ("success", "collision"):
            rate = r.get(f"{what}_rate")
            if (
                isinstance(n, int)
                and 0 < n <= 500_000
                and isinstance(rate, (int, float))
            ):
                lo, hi = wilson(round(rate * n), n)
                r[f"{what}_ci_low"], r[f"{what}_ci_high"] = lo, hi
    return rows


def _all_rows(
    parts_dir: Path, kept: Sequence[dict[str, Any]] = ()
) -> list[dict[str, Any]]:
    """Every finished (class, method) row of an output directory, in table order.

    Rows of earlier runs into the same directory (other methods, other evasion limits)
    are kept, so a table can be built up by several invocations; rows of ``kept``
    (an earlier ``table1.csv``) stay where ``parts_dir`` has no row of theirs.
    """
    order = {m: i for i, m in enumerate(METHODS)}
    rows = [
        {
            k: (math.nan if v is None else v)
            for k, v in json.loads(p.read_text()).items()
        }
        for p in parts_dir.glob("*/class*/row.json")
    ]
    have = {(int(r["class"]), str(r["method"])) for r in rows}
    rows += [r for r in kept if (int(r["class"]), str(r["method"])) not in have]

    def key(r: dict[str, Any]) -> tuple[int, int, float, str]:
        base = str(r["method"]).split("[")[0]
        return (
            int(r["class"]),
            order.get(base, len(order)),
            -float(r["a_y_evasion"]),
            str(r["method"]),
        )

    return sorted(rows, key=key)


def _bars(enabled: bool) -> Callable[[str, int, int], Callable[[int | None], None]]:
    def make(desc: str, total: int, initial: int) -> Callable[[int | None], None]:
        if not enabled:
            return lambda n: None
        from safin.progress import progress_bar

        bar = progress_bar(total=total, initial=initial, desc=desc, unit="sim")

        def update(n: int | None) -> None:
            if n is None:
                bar.close()
            else:
                bar.update(n)

        return update

    return make


# ------------------------------------------------------------------ merging tables


def merge_tables(out: Path, sources: Sequence[Path]) -> list[dict[str, Any]]:
    """Merge the rows of several ``table1.csv`` files into ``out``'s tables.

    Rows are keyed by (class, method); a later source replaces an earlier one's row.
    This is how rows run in separate output directories (whose chunk files are not
    at hand together) are shown side by side; each row keeps its own ``n``.
    """
    order = {m: i for i, m in enumerate(METHODS)}
    merged: dict[tuple[int, str], dict[str, Any]] = {}
    for src in sources:
        for r in read_table_csv(src):
            for c in CSV_COLUMNS[:12]:
                r.setdefault(c, math.nan)
            merged[(int(r["class"]), str(r["method"]))] = r

    def key(r: dict[str, Any]) -> tuple[int, int, float, str]:
        base = str(r["method"]).split("[")[0]
        a = float(r.get("a_y_evasion", math.nan))
        return (
            int(r["class"]),
            order.get(base, len(order)),
            -(0.0 if math.isnan(a) else a),
            str(r["method"]),
        )

    rows = sorted(merged.values(), key=key)
    out.mkdir(parents=True, exist_ok=True)
    write_tables(rows, out)
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m safin.experiments.table1 merge OUT SRC.csv [SRC.csv ...]``."""
    import sys

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) < 3 or args[0] != "merge":
        print(
            "usage: python -m safin.experiments.table1 merge OUT SRC.csv [SRC.csv ...]"
        )
        return 2
    out = Path(args[1])
    srcs = [Path(a) for a in args[2:]]
    for s in srcs:
        if not s.is_file():
            print(f"{s}: not a file")
            return 2
    rows = merge_tables(out, srcs)
    print(f"wrote {out / 'table1.csv'} and {out / 'table1.md'} ({len(rows)} rows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
