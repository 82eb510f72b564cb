"""The price of robustness: ``safin`` at several latencies and perception-error bounds.

For each τ in ``latencies`` and each bound e in ``errors`` (err_x = e [m], err_v = e
[m/s]) the world has that latency and those errors (drawn by ``noise``, uniform by
default), and ``safin`` is told them. Every cell is a Table 1 run
(:func:`~safin.experiments.table1.run_table1`) in its own directory
``OUT/parts/tau<τ>_err<e>/``: a stopped run resumes chunk by chunk, and a later run
with a larger ``--n`` into the same directory reuses the chunks already simulated (a
cell's scenarios and errors are functions of (seed, class, start)). Writes
``robustness.csv``, ``robustness.md``, ``robustness.png`` (success against τ and against e, per class), and ``run.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safin.experiments.table1 import Table1Config, run_table1, wilson
from safin.io import atomic_write_text, run_metadata, write_json

__all__ = ["RobustnessConfig", "run_robustness", "write_outputs"]


@dataclass(frozen=True, slots=True)
class RobustnessConfig:
    """Settings of ``safin reproduce robustness``.

    Attributes:
        n: Simulations per class and cell.
        seed: Scenario seed (the same scenarios in every cell).
        classes: Table 1 classes.
        latencies: τ values [s] (multiples of 0.1 s).
        errors: Error bounds e: err_x = e [m], err_v = e [m/s].
        method: The Table 1 method id (default ``safin``).
        noise: Perception-error mode of the world.
        jobs: Worker processes (0: one per core).
    """

    n: int = 200_000
    seed: int = 0
    classes: tuple[int, ...] = (1, 2, 3, 4)
    latencies: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3)
    errors: tuple[float, ...] = (0.0, 0.25, 0.5, 1.0)
    method: str = "safin"
    noise: str = "uniform"
    jobs: int = 0

    def __post_init__(self) -> None:
        for tau in self.latencies:
            if not (math.isfinite(tau) and tau >= 0):
                raise ValueError(f"--latencies: must be >= 0, got {tau}")
        for e in self.errors:
            if not (math.isfinite(e) and e >= 0):
                raise ValueError(f"--errors: must be >= 0, got {e}")

    def cells(self) -> list[tuple[float, float]]:
        """(τ, e) pairs, τ-major."""
        return [(t, e) for t in self.latencies for e in self.errors]


def _cell_dir(out: Path, tau: float, err: float) -> Path:
    return out / "parts" / f"tau{tau:g}_err{err:g}"


def run_robustness(
    cfg: RobustnessConfig, out: Path, *, progress: bool = True
) -> list[dict[str, Any]]:
    """Run (or resume) every cell; write the table and the plot after each cell."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(
        out / "run.json", run_metadata("reproduce robustness", dataclasses.asdict(cfg))
    )
    rows: list[dict[str, Any]] = []
    for tau, err in cfg.cells():
        params: tuple[tuple[str, float], ...] = ()
        if tau or err:
            params = (("latency", tau), ("err_x", err), ("err_v", err))
        tcfg = Table1Config(
            n=cfg.n,
            seed=cfg.seed,
            classes=cfg.classes,
            methods=(cfg.method,),
            jobs=cfg.jobs,
            params=params,
            noise=cfg.noise,
        )
        cell = _cell_dir(out, tau, err)
        cell.mkdir(parents=True, exist_ok=True)
        write_json(cell / "cell.json", {"latency": tau, "err": err})
        run_table1(tcfg, cell, progress=progress)
        rows = _all_rows(out)
        write_outputs(rows, out, cfg.noise)
    return rows


def _all_rows(out: Path) -> list[dict[str, Any]]:
    """Every finished (cell, class) row under ``out`` (earlier invocations too)."""
    rows = []
    for cell_file in sorted((out / "parts").glob("*/cell.json")):
        cell = json.loads(cell_file.read_text())
        for p in sorted(cell_file.parent.glob("parts/*/class*/row.json")):
            r = {
                k: (math.nan if v is None else v)
                for k, v in json.loads(p.read_text()).items()
            }
            rows.append({"latency": cell["latency"], "err": cell["err"], **r})
    return rows


_COLS = (
    "class", "latency", "err", "n", "success_rate", "success_ci_low",
    "success_ci_high", "collision_rate", "collision_leader_rate",
    "collision_follower_rate", "occupancy_violation_rate", "final_y",
    "lane_change_time", "abort_frac", "wall_s",
)  # fmt: skip


def _cell(v: Any) -> str:
    if v is None:
        return ""
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def write_outputs(
    rows: list[dict[str, Any]], out: Path, noise: str = "uniform"
) -> None:
    """``robustness.csv``, ``robustness.md`` and ``robustness.png`` from the rows."""
    rows = sorted(rows, key=lambda r: (r["class"], r["latency"], r["err"]))
    lines = [",".join(_COLS)]
    for r in rows:
        lines.append(",".join(_cell(r.get(c)) for c in _COLS))
    atomic_write_text(out / "robustness.csv", "\n".join(lines) + "\n")
    md = [
        (
            "# The price of robustness: `safin` (learned assessment) told the "
            "world's latency and error bounds"
        ),
        "",
        (
            f"Perception errors ({noise}) within ±e m (positions) and ±e m/s "
            "(speeds) of L and F; τ the reaction latency. Success rate in %, with "
            "its 95 % Wilson interval; collisions and occupancy violations counted."
        ),
        "",
        (
            "| class | τ [s] | e | n | success [%] | collisions | occupancy "
            "violations | final y [m] | abort share of steps |"
        ),
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        k = round(r["collision_rate"] * r["n"])
        lo, hi = wilson(round(r["success_rate"] * r["n"]), r["n"])
        md.append(
            f"| {r['class']} | {r['latency']:g} | {r['err']:g} | {r['n']} "
            f"| {100 * r['success_rate']:.2f} [{100 * lo:.2f}, {100 * hi:.2f}] "
            f"| {k} | {round(r['occupancy_violation_rate'] * r['n'])} "
            f"| {r['final_y']:.2f} | {100 * r.get('abort_frac', math.nan):.1f} % |"
        )
    atomic_write_text(out / "robustness.md", "\n".join(md) + "\n")
    _plot(rows, out / "robustness.png")
    write_json(out / "rows.json", json.loads(json.dumps(rows, default=float)))


def _plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    classes = sorted({r["class"] for r in rows})
    taus = sorted({r["latency"] for r in rows})
    errs = sorted({r["err"] for r in rows})
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for c in classes:
        by = {
            (r["latency"], r["err"]): 100 * r["success_rate"]
            for r in rows
            if r["class"] == c
        }
        e0 = errs[0]
        xs = [t for t in taus if (t, e0) in by]
        line = ax1.plot(xs, [by[(t, e0)] for t in xs], "o-", label=f"class {c}")[0]
        t0 = taus[0]
        ys = [e for e in errs if (t0, e) in by]
        ax2.plot(
            ys,
            [by[(t0, e)] for e in ys],
            "o-",
            color=line.get_color(),
            label=f"class {c}",
        )
        if len(taus) > 1 and len(errs) > 1:
            t_hi = max(t for t in taus if any((t, e) in by for e in errs))
            ys2 = [e for e in errs if (t_hi, e) in by]
            ax2.plot(ys2, [by[(t_hi, e)] for e in ys2], "s--", color=line.get_color(),
                     alpha=0.6, label=f"class {c}, τ = {t_hi:g} s")  # fmt: skip
    ax1.set_xlabel("reaction latency τ [s]")
    ax1.set_ylabel("success rate [%]")
    ax1.set_title(f"error bound e = {errs[0]:g}")
    ax2.set_xlabel("perception error bound e (err_x [m] = err_v [m/s])")
    ax2.set_title(f"latency τ = {taus[0]:g} s (dashed: largest τ)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    ax2.legend(fontsize=7)
    n = min(r["n"] for r in rows)
    coll = sum(round(r["collision_rate"] * r["n"]) for r in rows)
    fig.suptitle(
        f"safin told the world's latency and error bounds: {n:,} simulations per "
        f"class and cell, {coll} collisions in all"
    )
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
