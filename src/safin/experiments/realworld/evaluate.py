"""``safin reproduce realworld``: every planner in recorded traffic, in three modes.

For every extracted event (:mod:`safin.experiments.realworld.events`) and every mode
(:mod:`safin.experiments.realworld.modes`: ``replay``, ``reactive``,
``challenging``) each method drives E among all recorded vehicles
(:mod:`safin.experiments.realworld.sim`). Every run is

- scored: collision (with whom: L, F, P, the own-lane follower, other), success
  (no collision and p_y(T) ≥ w_l/2), lane-changing time, final y, the smallest
  centre distances to L and F while E is in the target lane (as the three-vehicle
  rollout's ``min_gap_*``), and the criticality measures of
  :mod:`safin.experiments.realworld.criticality`;
- exported as a CommonRoad scenario file with the ego as a dynamic obstacle
  (:mod:`safin.experiments.realworld.export`);
- checked independently by the CommonRoad drivability checker in its own venv
  (:mod:`safin.experiments.realworld.checker`); ``agree`` says whether its verdict,
  first collision step and obstacle match safin's.

Outputs: ``realworld.csv`` (one row per event × mode × variant × method),
``realworld.md`` (a table per mode), ``realworld.json`` (config, version, summary),
``realworld_figures/`` (one figure per event, every vehicle drawn) and
``commonroad/`` (the runs as CommonRoad files, ``manifest.json``, ``checker.json``).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safin.experiments.realworld.criticality import MEASURES, criticality
from safin.experiments.realworld.events import (
    LaneChangeEvent,
    event_to_scenario_dict,
    extract_events,
)
from safin.experiments.realworld.export import obstacle_id, write_run
from safin.experiments.realworld.modes import (
    MODES,
    EventSetup,
    challenging_world,
    event_setup,
    reactive_world,
    replay_world,
)
from safin.experiments.realworld.sim import RunTrace, World, at_fault, simulate
from safin.experiments.table1 import wilson
from safin.io import atomic_write_text, run_metadata, write_json
from safin.planners.registry import make_planner
from safin.sim.model_check import model_excess_fields
from safin.sim.scenario import parse_scenario

__all__ = [
    "CSV_COLUMNS",
    "REALWORLD_METHODS",
    "evaluate_events",
    "find_checker_python",
    "reproduce_realworld",
    "wilson",
]

REALWORLD_METHODS: dict[str, tuple[str, str, str]] = {
    # id: (label, planner, assessment)
    "mpc": ("MPC", "mpc", "learned"),
    "nn": ("only NN", "nn", "learned"),
    "nn-paper": ("only NN, the paper's 7 inputs", "nn-paper", "learned"),
    "safin": ("SafIn NN", "safin", "learned"),
    "safin-paper": ("SafIn NN, paper's rule", "safin-paper", "learned"),
    "safin-aggressive": ("SafIn NN (F always aggressive)", "safin", "aggressive"),
    "rss": ("only NN under RSS", "rss", "learned"),
    "mobil": ("IDM + MOBIL", "mobil", "learned"),
    "cbf": ("only NN under a CBF filter", "cbf", "learned"),
}

CSV_COLUMNS = (
    "event", "mode", "variant", "method", "collided", "collision_time",
    "collided_with", "collided_id", "at_fault", "success", "lane_change_time", "final_y",
    "min_gap_leader", "min_gap_follower", *MEASURES, "checker_collided",
    "checker_collided_with", "agree", "brake_time", "brake_decel", "brake_duration",
    "ego_shift", "horizon", "v_ego0", "lane_width", "own_leader",
    "model_excess_leader_m", "model_excess_follower_m",
)  # fmt: skip

SLOW_METHODS = ("mpc",)
"""Methods left out of the ``challenging`` mode unless asked for (``--slow-challenging``)."""


def _worlds(
    s: EventSetup, mode: str, variants: int, seed: int, i: int
) -> tuple[World, list[dict[str, float]]]:
    if mode == "replay":
        return replay_world(s), [{}]
    if mode == "reactive":
        return reactive_world(s), [{}]
    return challenging_world(s, variants, seed, i)


def _scores(s: EventSetup, w: World, tr: RunTrace) -> list[dict[str, Any]]:
    ph = w.phys
    dt = w.dt
    y = tr.ego["y"]
    border = ph.y_border
    crit = criticality(w, tr)
    in_t = tr.alive & (y > ph.w_l - ph.w_v)
    gl = np.where(in_t, tr.x[:, :, w.leader] - tr.ego["x"], np.inf).min(axis=0)
    gf = np.where(in_t, tr.ego["x"] - tr.x[:, :, w.follower], np.inf).min(axis=0)
    up = (y[:-1] < border) & (y[1:] >= border) & tr.alive[:-1]
    fault = at_fault(w, tr)
    out = []
    for b in range(w.batch):
        coll = bool(tr.collided[b])
        k = int(tr.collision_step[b])
        row = int(tr.collided_row[b])
        final_y = float(y[k, b] if coll else y[-1, b])
        success = (not coll) and final_y >= border
        ks = np.flatnonzero(up[:, b])
        out.append(
            {
                "collided": coll,
                "collision_time": k * dt if coll else math.nan,
                "collided_with": s.traffic.roles[row] if coll else "",
                "collided_id": int(s.traffic.ids[row]) if coll else "",
                "at_fault": bool(fault[b]),
                "success": success,
                "lane_change_time": float((ks[-1] + 1) * dt)
                if success and ks.shape[0]
                else math.nan,
                "final_y": final_y,
                "min_gap_leader": float(gl[b]),
                "min_gap_follower": float(gf[b]),
                **{m: float(crit[m][b]) for m in MEASURES},
                "_collision_step": k,
                "_collided_obstacle": obstacle_id(int(s.traffic.ids[row]))
                if coll
                else -1,
            }
        )
    return out


def evaluate_events(
    events: Sequence[LaneChangeEvent],
    *,
    modes: Sequence[str] = MODES,
    methods: Sequence[str] = tuple(REALWORLD_METHODS),
    variants: int = 6,
    seed: int = 0,
    slow_challenging: bool = False,
    export_dir: Path | None = None,
    progress: bool = True,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run every method in every mode on every event.

    Returns:
        The CSV rows (without the checker's columns) and, per event name, the
        traces ``{(mode, method): (World, RunTrace)}`` and the setup, for figures.
    """
    for m in methods:
        if m not in REALWORLD_METHODS:
            raise ValueError(
                f"--methods: unknown method {m!r} (known: {', '.join(REALWORLD_METHODS)})"
            )
    for mode in modes:
        if mode not in MODES:
            raise ValueError(
                f"--modes: unknown mode {mode!r} (known: {', '.join(MODES)})"
            )
    if variants < 1:
        raise ValueError(f"--variants: must be >= 1, got {variants}")

    def runs_of(mode: str) -> list[str]:
        if mode == "challenging" and not slow_challenging:
            return [m for m in methods if m not in SLOW_METHODS]
        return list(methods)

    total = len(events) * sum(len(runs_of(mode)) for mode in modes)
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="realworld", unit="run", dynamic_ncols=True)
    rows: list[dict[str, Any]] = []
    keep: dict[str, Any] = {}
    manifest: list[dict[str, Any]] = []
    try:
        for i, ev in enumerate(events):
            s = event_setup(ev)
            keep[ev.name] = {"setup": s, "runs": {}}
            # How far the recorded L and F leave the worst-case model of the analysis.
            excess = model_excess_fields(parse_scenario(event_to_scenario_dict(ev)))
            for mode in modes:
                w, params = _worlds(s, mode, variants, seed, i)
                for m in runs_of(mode):
                    _, planner, assess = REALWORLD_METHODS[m]
                    pl = make_planner(planner, s.phys, assess=assess, dt=s.dt)
                    tr = simulate(pl, w)
                    keep[ev.name]["runs"][(mode, m)] = (w, tr)
                    for b, sc in enumerate(_scores(s, w, tr)):
                        variant = w.labels[b] if mode == "challenging" else ""
                        name = f"{ev.name}-{mode}{'-' + variant if variant else ''}-{m}"
                        row = {
                            "event": ev.name,
                            "mode": mode,
                            "variant": variant,
                            "method": m,
                            **sc,
                            **{
                                k: params[b].get(k, math.nan)
                                for k in (
                                    "brake_time",
                                    "brake_decel",
                                    "brake_duration",
                                    "ego_shift",
                                )
                            },
                            "horizon": round(w.n_steps * w.dt, 10),
                            "v_ego0": float(w.ego_vx0[b]),
                            "lane_width": s.phys.w_l,
                            "own_leader": ev.own_leader_id or "",
                            **excess,
                            "_file": f"{name}.xml",
                        }
                        rows.append(row)
                        if export_dir is not None:
                            entry = write_run(export_dir, w, tr, b, name)
                            entry |= {
                                "event": ev.name,
                                "mode": mode,
                                "variant": variant,
                                "method": m,
                            }
                            manifest.append(entry)
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        if export_dir is not None:
            write_json(export_dir / "manifest.json", {"runs": manifest})
    return rows, keep


def find_checker_python(explicit: str | None = None) -> str | None:
    """The Python of the CommonRoad venv, or None when there is none.

    Tried in order: ``explicit`` (``"none"``: no check), ``$SAFIN_COMMONROAD_PYTHON``,
    and ``.venv-commonroad/bin/python`` in the working directory or the source tree.
    """
    if explicit == "none":
        return None
    cands = [explicit, os.environ.get("SAFIN_COMMONROAD_PYTHON")]
    rel = Path(".venv-commonroad") / "bin" / "python"
    cands += [str(Path.cwd() / rel), str(Path(__file__).resolve().parents[4] / rel)]
    for c in cands:
        if c and Path(c).is_file():
            return c
    return None


def run_checker(python: str, export_dir: Path) -> dict[str, Any]:
    """Run :mod:`safin.experiments.realworld.checker` in the CommonRoad venv."""
    src = str(Path(__file__).resolve().parents[3])
    env = dict(os.environ)
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    subprocess.run(
        [
            python,
            "-W",
            "ignore",
            "-m",
            "safin.experiments.realworld.checker",
            str(export_dir),
        ],
        check=True,
        env=env,
        stdout=subprocess.DEVNULL,
    )
    result: dict[str, Any] = json.loads((export_dir / "checker.json").read_text())
    return result


def merge_checker(rows: list[dict[str, Any]], checked: dict[str, Any] | None) -> None:
    """Fill ``checker_collided``, ``checker_collided_with`` and ``agree`` in ``rows``."""
    for r in rows:
        c = None if checked is None else checked["runs"].get(r["_file"])
        if c is None:
            r["checker_collided"] = ""
            r["checker_collided_with"] = ""
            r["agree"] = ""
            continue
        r["checker_collided"] = bool(c["collided"])
        r["checker_collided_with"] = " ".join(str(i) for i in c["collided_with"])
        same = bool(c["collided"]) == r["collided"]
        if same and r["collided"]:
            same = c["collision_step"] == r["_collision_step"] and (
                r["_collided_obstacle"] in c["collided_with"]
            )
        r["agree"] = same


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """``realworld.csv``: :data:`CSV_COLUMNS` of every row (atomic)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in rows:
        w.writerow([_fmt(r.get(c, "")) for c in CSV_COLUMNS])
    atomic_write_text(path, buf.getvalue())


def summarize(
    rows: Sequence[dict[str, Any]], modes: Sequence[str], methods: Sequence[str]
) -> list[dict[str, Any]]:
    """Per mode and method: runs, collisions and their Wilson 95 % interval.

    Also with whom, successes, lane-changing time, criticality and checker agreement.
    """
    out = []
    for mode in modes:
        for m in methods:
            r = [x for x in rows if x["mode"] == mode and x["method"] == m]
            if not r:
                continue
            n, k = len(r), sum(x["collided"] for x in r)
            lo, hi = wilson(k, n)
            lct = [x["lane_change_time"] for x in r if x["success"]]
            whom: dict[str, int] = {}
            for x in r:
                if x["collided"]:
                    whom[x["collided_with"]] = whom.get(x["collided_with"], 0) + 1
            checked = [x for x in r if x["agree"] != ""]
            out.append(
                {
                    "mode": mode,
                    "method": m,
                    "label": REALWORLD_METHODS[m][0],
                    "runs": n,
                    "collisions": k,
                    "at_fault": sum(x["at_fault"] for x in r),
                    "collision_ci95": [round(lo, 4), round(hi, 4)],
                    "collided_with": whom,
                    "successes": sum(x["success"] for x in r),
                    "mean_lane_change_time": float(np.mean(lct)) if lct else math.nan,
                    "min_ttc": float(min(x["min_ttc"] for x in r)),
                    "min_thw": float(min(x["min_thw"] for x in r)),
                    "max_drac": float(max(x["max_drac"] for x in r)),
                    "checked": len(checked),
                    "checker_collisions": sum(
                        bool(x["checker_collided"]) for x in checked
                    ),
                    "agree": sum(bool(x["agree"]) for x in checked),
                }
            )
    return out


def _f(v: float, nd: int = 2) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{nd}f}"


def write_md(
    path: Path,
    events: Sequence[LaneChangeEvent],
    summary: Sequence[dict[str, Any]],
    setups: dict[str, EventSetup],
    meta: dict[str, Any],
) -> None:
    """``realworld.md``: a table per mode, the events and F's IDM fits."""
    md = [
        f"# Real-world evaluation: {len(events)} NGSIM US-101 lane changes, every vehicle",
        "",
        (
            f"Modes: {', '.join(meta['modes'])}; challenging variants per event: "
            f"{meta['variants']} (seed {meta['seed']}); collision checker: "
            f"{meta['checker'] or 'not run (no CommonRoad venv found)'}; wall time "
            f"{meta['wall_s']:.0f} s."
        ),
        "",
        (
            "Collision shares with Wilson 95 % intervals. Collided with: L leader, F "
            "follower, P own-lane leader, B own-lane follower, O other. TTC, THW: "
            "smallest over all runs [s]; DRAC: largest deceleration a vehicle behind E "
            "needed [m/s²]. At fault (nuPlan's rule): E's front bumper hits the "
            "other vehicle, or E hits a stopped one, or a side collision while E "
            "straddles two lanes; not at fault: a vehicle hitting E from behind (its "
            "centre behind E's rear axle), a stopped E, and a side collision with E "
            "inside one lane. Checker: runs on which the CommonRoad drivability "
            "checker agrees with safin (verdict, first step and vehicle) / runs "
            "checked."
        ),
    ]
    short = {
        "leader": "L",
        "follower": "F",
        "own_leader": "P",
        "own_follower": "B",
        "other": "O",
    }
    for mode in meta["modes"]:
        rows = [s for s in summary if s["mode"] == mode]
        if not rows:
            continue
        md += [
            "",
            f"## {mode} ({rows[0]['runs']} runs per method)",
            "",
            (
                "| method | runs | collisions | share [95 % CI] | at fault | collided with | "
                "successes | mean lane-changing time [s] | min TTC [s] | min THW [s] | "
                "max DRAC [m/s²] | checker agrees |"
            ),
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for s in rows:
            lo, hi = s["collision_ci95"]
            whom = ", ".join(
                f"{short.get(k, k)} {v}" for k, v in sorted(s["collided_with"].items())
            )
            agree = f"{s['agree']}/{s['checked']}" if s["checked"] else "-"
            md.append(
                f"| {s['label']} | {s['runs']} | {s['collisions']} | "
                f"{s['collisions'] / s['runs']:.1%} [{lo:.1%}, {hi:.1%}] | {s['at_fault']} | "
                f"{whom or '-'} | "
                f"{s['successes']} | {_f(s['mean_lane_change_time'])} | "
                f"{_f(s['min_ttc'])} | {_f(s['min_thw'])} | {_f(s['max_drac'])} | {agree} |"
            )
    md += [
        "",
        "## Events",
        "",
        (
            "| event | vehicles | P (own-lane leader) | E speed [m/s] | window [s] | "
            "lane width [m] | F's IDM fit (s0 [m], T [s], a, b [m/s²]) | fit RMSE [m] (default) |"
        ),
        "|---|---|---|---|---|---|---|---|",
    ]
    for ev in events:
        su = setups[ev.name]
        f = su.fits[su.follower]
        p = f.params
        md.append(
            f"| {ev.name} | {su.traffic.n} | {ev.own_leader_id or '-'} | "
            f"{ev.ego_vx[0]:.1f} | {ev.duration:.1f} | {ev.lane_width:.2f} | "
            f"{p.s0:g}, {p.t_gap:g}, {p.a:g}, {p.b:g} | {_f(f.rmse)} ({_f(f.rmse_default)}) |"
        )
    atomic_write_text(path, "\n".join(md) + "\n")


def reproduce_realworld(
    data: Path,
    out: Path,
    *,
    methods: Sequence[str] = tuple(REALWORLD_METHODS),
    modes: Sequence[str] = MODES,
    variants: int = 6,
    seed: int = 0,
    figures: bool = True,
    export: bool = True,
    checker: str | None = None,
    progress: bool = True,
    slow_challenging: bool = False,
) -> dict[str, Any]:
    """Extract the events in ``data``, run them, check them, write every output."""
    if not data.is_dir():
        raise ValueError(f"--data: {data} is not a directory")
    t0 = time.perf_counter()
    events = extract_events(data)
    if not events:
        raise ValueError(f"--data: no lane-change events found in {data}")
    out.mkdir(parents=True, exist_ok=True)
    export_dir = out / "commonroad" if export else None
    if export_dir is not None:
        export_dir.mkdir(exist_ok=True)
        for old in export_dir.glob("*.xml"):
            old.unlink()
    rows, keep = evaluate_events(
        events,
        modes=modes,
        methods=methods,
        variants=variants,
        seed=seed,
        slow_challenging=slow_challenging,
        export_dir=export_dir,
        progress=progress,
    )
    py = find_checker_python(checker) if export_dir is not None else None
    checked = None
    if py is not None and export_dir is not None:
        if progress:
            print(
                f"collision check of {len(rows)} runs with the CommonRoad "
                "drivability checker ...",
                file=sys.stderr,
            )
        checked = run_checker(py, export_dir)
    merge_checker(rows, checked)
    write_csv(out / "realworld.csv", rows)
    summary = summarize(rows, modes, methods)
    wall = time.perf_counter() - t0
    meta = {
        "events": len(events),
        "modes": list(modes),
        "variants": variants,
        "seed": seed,
        "checker": None
        if checked is None
        else f"{checked['checker']} {checked['version']}",
        "wall_s": wall,
    }
    setups = {name: k["setup"] for name, k in keep.items()}
    write_md(out / "realworld.md", events, summary, setups, meta)
    if figures:
        from safin.experiments.realworld.figures import plot_event

        fig_dir = out / "realworld_figures"
        fig_dir.mkdir(exist_ok=True)
        for ev in events:
            plot_event(
                ev,
                keep[ev.name]["setup"],
                keep[ev.name]["runs"],
                fig_dir / f"{ev.name}.png",
            )
    disagreements = [
        {
            k: r[k]
            for k in (
                "event",
                "mode",
                "variant",
                "method",
                "collided",
                "checker_collided",
            )
        }
        for r in rows
        if r["agree"] is False
    ]
    result = {**meta, "summary": summary, "disagreements": disagreements}
    write_json(
        out / "realworld.json",
        {
            **result,
            "run": run_metadata(
                "reproduce realworld",
                {
                    "data": str(data),
                    "methods": list(methods),
                    "modes": list(modes),
                    "variants": variants,
                    "seed": seed,
                    "slow_challenging": slow_challenging,
                },
            ),
        },
    )
    return result
