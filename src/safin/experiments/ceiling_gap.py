"""Where a method loses against the clairvoyant ceiling, and which gap each one uses.

``python -m safin.experiments.ceiling_gap --n 5000 --out results/ceiling`` runs, on the
ceiling's subsample (the first n scenarios of each class), SafIn and the comparison
methods, and writes ``gap.md`` / ``gap.json``: SafIn's failure rate by L's
acceleration and by the initial speed difference v_l − v, and, for every method and
for the ceiling's trajectories, the slot each successful lane change ends in (ahead of
L, between L and F, behind F).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safin.experiments.ceiling import (
    CeilingConfig,
    ReplayPlanner,
    ax_profiles,
    lateral_profile,
    search,
)
from safin.io import atomic_write_text, run_metadata, write_json
from safin.planners.registry import make_planner
from safin.sim.rollout import RolloutResult, rollout
from safin.sim.scenario import ScenarioBatch, sample_class

__all__ = ["gap_analysis", "main"]

SLOTS = ("ahead of L", "between L and F", "behind F")
AL_BINS = (-6.0, -4.0, -2.0, 0.0, 2.0, 4.0)
DV_BINS = (-10.0, -5.0, 0.0, 5.0, 10.0)


def _slots(res: RolloutResult, ok: np.ndarray) -> list[float]:
    tr = res.traj
    assert tr is not None
    x, xl, xf = tr.states["x"][-1], tr.states["xl"][-1], tr.states["xf"][-1]
    n = max(int(ok.sum()), 1)
    return [
        float(np.sum(ok & (x > xl)) / n),
        float(np.sum(ok & (x <= xl) & (x >= xf)) / n),
        float(np.sum(ok & (x < xf)) / n),
    ]


def _ceiling_run(
    sc: ScenarioBatch, c: CeilingConfig
) -> tuple[np.ndarray, RolloutResult]:
    solved, _, bp, bw = search(sc, c)
    cfg, phys = sc.cfg, sc.cfg.physics
    a = c.a_y if c.a_y is not None else phys.a_y_plan
    prof = ax_profiles(phys, cfg.n_steps, cfg.dt, c)
    lat = {
        int(w): lateral_profile(int(w), cfg.n_steps, phys, a, cfg.dt) for w in set(bw)
    }
    ax = np.where(solved[:, None], prof[np.maximum(bp, 0)], 0.0)
    ay = np.stack([lat[int(w)] if w >= 0 else np.zeros(cfg.n_steps) for w in bw])
    return solved, rollout(ReplayPlanner(ax, ay, cfg.dt), sc, record=True)


def _bin_rates(
    values: np.ndarray, fail: np.ndarray, bins: Sequence[float]
) -> list[Any]:
    out = []
    for lo, hi in itertools.pairwise(bins):
        m = (values >= lo) & (values < hi)
        if m.any():
            out.append([lo, hi, int(m.sum()), float(fail[m].mean())])
    return out


def gap_analysis(
    n: int,
    out: Path,
    methods: Sequence[str] = ("safin", "rss", "cbf", "mobil"),
    classes: Sequence[int] = (1, 2, 3, 4),
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Run the analysis (module docstring) and write ``gap.json`` and ``gap.md``."""
    out.mkdir(parents=True, exist_ok=True)
    c = CeilingConfig(n=n, seed=seed, classes=tuple(classes))
    rows = []
    for cls in classes:
        sc = sample_class(cls, n, seed)
        res = {
            m: rollout(make_planner(m, sc.cfg.physics), sc, record=True)
            for m in methods
        }
        solved, cres = _ceiling_run(sc, c)
        if not np.array_equal(cres.outcome.success, solved):
            raise RuntimeError(f"class {cls}: ceiling replay disagrees with the search")
        s0 = sc.state0
        al = sc.leader.schedule_accel(0.0)
        fail = ~res["safin"].outcome.success if "safin" in res else np.zeros(n, bool)
        row: dict[str, Any] = {
            "class": cls,
            "n": n,
            "success": {m: float(r.outcome.success.mean()) for m, r in res.items()},
            "ceiling": float(solved.mean()),
            "slots": {m: _slots(r, r.outcome.success) for m, r in res.items()},
            "ceiling_slots": _slots(cres, solved),
            "safin_fail_by_a_l": _bin_rates(al, fail, AL_BINS),
            "safin_fail_by_dv": _bin_rates(s0.vxl - s0.vx, fail, DV_BINS),
            "safin_fails_solved_by": {
                m: float(r.outcome.success[fail].mean()) if fail.any() else 0.0
                for m, r in res.items()
                if m != "safin"
            },
            "safin_fails_slots": {
                m: _slots(r, r.outcome.success & fail)
                for m, r in res.items()
                if m != "safin"
            },
            "safin_fail_final_y": float(res["safin"].outcome.final_y[fail].mean())
            if "safin" in res and fail.any()
            else float("nan"),
        }
        rows.append(row)
        write_json(
            out / "gap.json",
            {
                "rows": rows,
                **run_metadata(
                    "ceiling_gap",
                    {
                        "n": n,
                        "seed": seed,
                        "methods": list(methods),
                        "ceiling": dataclasses.asdict(c),
                    },
                ),
            },
        )
        _write_md(rows, methods, out)
    return rows


def _write_md(rows: list[dict[str, Any]], methods: Sequence[str], out: Path) -> None:
    md = [
        "# Where the methods lose against the clairvoyant ceiling",
        "",
        f"First {rows[0]['n']} scenarios per class (Table 1's, seed 0).",
        "",
        "## Which slot each successful lane change ends in (share of its successes)",
        "",
        "| class | method | success [%] | ahead of L | between L and F | behind F |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        for m in methods:
            s = r["slots"][m]
            md.append(
                f"| {r['class']} | {m} | {100 * r['success'][m]:.2f} | {100 * s[0]:.1f} % "
                f"| {100 * s[1]:.1f} % | {100 * s[2]:.1f} % |"
            )
        s = r["ceiling_slots"]
        md.append(
            f"| {r['class']} | clairvoyant (earliest entry) | {100 * r['ceiling']:.2f} "
            f"| {100 * s[0]:.1f} % | {100 * s[1]:.1f} % | {100 * s[2]:.1f} % |"
        )
    md += [
        "",
        "## SafIn's failure rate by L's acceleration a_l and by v_l − v at t = 0",
        "",
        (
            "| class | a_l [m/s^2]: failure rate (n) | v_l − v [m/s]: failure rate (n) "
            "| SafIn's failures that others complete (ahead of L / between / behind F) "
            "| SafIn's final p_y in them [m] |"
        ),
        "|---|---|---|---|---|",
    ]
    for r in rows:
        a = ", ".join(
            f"[{lo:g}, {hi:g}): {100 * f:.1f} % ({k})"
            for lo, hi, k, f in r["safin_fail_by_a_l"]
        )
        d = ", ".join(
            f"[{lo:g}, {hi:g}): {100 * f:.1f} % ({k})"
            for lo, hi, k, f in r["safin_fail_by_dv"]
        )
        o = ", ".join(
            f"{m} {100 * v:.1f} % ("
            + " / ".join(f"{100 * x:.0f}" for x in r["safin_fails_slots"][m])
            + ")"
            for m, v in r["safin_fails_solved_by"].items()
        )
        fy = r["safin_fail_final_y"]
        md.append(f"| {r['class']} | {a} | {d} | {o} | {fy:.2f} |")
    atomic_write_text(out / "gap.md", "\n".join(md) + "\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``--n``, ``--out``, ``--classes``."""
    p = argparse.ArgumentParser(prog="python -m safin.experiments.ceiling_gap")
    p.add_argument("--n", type=int, default=5000)
    p.add_argument("--out", default="results/ceiling")
    p.add_argument("--classes", default="1,2,3,4")
    a = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        classes = tuple(int(x) for x in a.classes.split(","))
    except ValueError:
        print(f"--classes: expected e.g. 1,3, got {a.classes!r}", file=sys.stderr)
        return 2
    if a.n <= 0 or any(cl not in (1, 2, 3, 4) for cl in classes):
        print("--n/--classes: n must be positive, classes in 1-4", file=sys.stderr)
        return 2
    gap_analysis(a.n, Path(a.out), classes=classes)
    print(f"wrote {Path(a.out) / 'gap.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
