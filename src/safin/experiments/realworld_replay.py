"""Real-world evaluation: recorded NGSIM US-101 lane changes replayed under every planner.

Each extracted event (:mod:`safin.experiments.realworld`) becomes a scenario: E starts
at the recorded lane changer's state at the window start (in its lane centre, v_y = 0,
as in the paper), L and F replay their recordings (``trajectory`` behaviour, not
reactive), and each planner drives E. This stands in for the paper's 48 proprietary
Pony.ai scenarios (section 4.2, Fig. 5).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safin.experiments.realworld import (
    LaneChangeEvent,
    event_to_scenario_dict,
    extract_events,
)
from safin.io import atomic_write_text, run_metadata, write_json
from safin.planners.registry import make_planner
from safin.sim.rollout import RolloutResult, rollout
from safin.sim.scenario import ScenarioBatch, parse_scenario

__all__ = ["REALWORLD_METHODS", "replay_events", "reproduce_realworld"]

REALWORLD_METHODS: dict[str, tuple[str, str, str]] = {
    # id: (label, planner, assessment)
    "mpc": ("MPC", "mpc", "learned"),
    "nn": ("only NN", "nn", "learned"),
    "nn-paper": ("only NN, the paper's 7 inputs", "nn-paper", "learned"),
    "safin": ("SafIn NN", "safin", "learned"),
    "safin-paper": ("SafIn NN, paper's rule", "safin-paper", "learned"),
    "safin-aggressive": ("SafIn NN (F always aggressive)", "safin", "aggressive"),
}

CSV_COLUMNS = (
    "event", "method", "collided", "collision_time", "collided_with", "success",
    "lane_change_time", "final_y", "min_gap_leader", "min_gap_follower",
    "occupancy_violation", "horizon", "v_ego0", "lane_width",
)  # fmt: skip


def replay_events(
    events: Sequence[LaneChangeEvent],
    methods: Sequence[str] = tuple(REALWORLD_METHODS),
    *,
    horizon: float | None = None,
) -> tuple[
    list[dict[str, Any]], dict[tuple[int, str], tuple[RolloutResult, ScenarioBatch]]
]:
    """Run every method on every event; returns CSV rows and the recorded rollouts."""
    rows: list[dict[str, Any]] = []
    runs: dict[tuple[int, str], tuple[RolloutResult, ScenarioBatch]] = {}
    for i, ev in enumerate(events):
        sc = parse_scenario(event_to_scenario_dict(ev, horizon=horizon))
        for m in methods:
            if m not in REALWORLD_METHODS:
                raise ValueError(
                    f"--methods: unknown method {m!r} (known: {', '.join(REALWORLD_METHODS)})"
                )
            _, planner, assess = REALWORLD_METHODS[m]
            pl = make_planner(planner, sc.cfg.physics, assess=assess, dt=sc.cfg.dt)
            res = rollout(pl, sc, record=True)
            o = res.outcome
            rows.append(
                {
                    "event": ev.name,
                    "method": m,
                    "collided": bool(o.collided[0]),
                    "collision_time": float(o.collision_time[0]),
                    "collided_with": {
                        0: "",
                        1: "leader",
                        2: "follower",
                        3: "own_leader",
                    }[int(o.collided_with[0])],
                    "success": bool(o.success[0]),
                    "lane_change_time": float(o.lane_change_time[0]),
                    "final_y": float(o.final_y[0]),
                    "min_gap_leader": float(o.min_gap_leader[0]),
                    "min_gap_follower": float(o.min_gap_follower[0]),
                    "occupancy_violation": bool(o.occupancy_violation[0]),
                    "horizon": sc.cfg.horizon,
                    "v_ego0": float(sc.state0.vx[0]),
                    "lane_width": sc.cfg.physics.w_l,
                }
            )
            runs[(i, m)] = (res, sc)
    return rows, runs


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def summarize(
    rows: Sequence[dict[str, Any]], methods: Sequence[str]
) -> list[dict[str, Any]]:
    """Per-method counts: events, collisions, successes, mean lane-change time."""
    out = []
    for m in methods:
        r = [x for x in rows if x["method"] == m]
        lct = [x["lane_change_time"] for x in r if x["success"]]
        out.append(
            {
                "method": m,
                "label": REALWORLD_METHODS[m][0],
                "events": len(r),
                "collisions": sum(x["collided"] for x in r),
                "occupancy_violations": sum(x["occupancy_violation"] for x in r),
                "successes": sum(x["success"] for x in r),
                "mean_lane_change_time": float(np.mean(lct)) if lct else math.nan,
                "mean_final_y": float(
                    np.mean([x["final_y"] for x in r if not x["collided"]])
                )
                if any(not x["collided"] for x in r)
                else math.nan,
            }
        )
    return out


def plot_event(
    ev: LaneChangeEvent,
    runs: dict[str, tuple[RolloutResult, ScenarioBatch]],
    path: Path,
) -> None:
    """The paper's Fig. 5 for one event: x(t) and y(t) of E (per planner), L and F."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_x, ax_y) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    colors = {
        "mpc": "tab:purple",
        "nn": "tab:blue",
        "nn-paper": "tab:cyan",
        "safin": "tab:red",
        "safin-aggressive": "tab:orange",
    }
    first = next(iter(runs.values()))
    tr0 = first[0].traj
    assert tr0 is not None
    ax_x.plot(tr0.t, tr0.states["xl"][:, 0], color="0.1", lw=2, label="L (recorded)")
    ax_x.plot(tr0.t, tr0.states["xf"][:, 0], color="0.5", lw=2, label="F (recorded)")
    n = min(len(ev.t), len(tr0.t))
    ax_x.plot(
        ev.t[:n],
        ev.ego_x[:n] - ev.ego_x[0],
        color="k",
        ls=":",
        label="E (human, recorded)",
    )
    ax_y.plot(ev.t[:n], ev.ego_y[:n], color="k", ls=":", label="E (human, recorded)")
    for m, (res, sc) in runs.items():
        tr = res.traj
        assert tr is not None
        k = len(tr.t)
        if res.outcome.collided[0]:
            k = round(float(res.outcome.collision_time[0]) / sc.cfg.dt) + 1
        label = REALWORLD_METHODS[m][0] + (
            " (collides)" if res.outcome.collided[0] else ""
        )
        ax_x.plot(
            tr.t[:k],
            tr.states["x"][:k, 0],
            color=colors.get(m, "tab:gray"),
            label=label,
        )
        ax_y.plot(
            tr.t[:k],
            tr.states["y"][:k, 0],
            color=colors.get(m, "tab:gray"),
            label=label,
        )
        if res.outcome.collided[0]:
            ax_y.plot(tr.t[k - 1], tr.states["y"][k - 1, 0], "kx", ms=9)
    w_l = first[1].cfg.physics.w_l
    ax_y.axhline(w_l / 2, color="0.4", ls="--", lw=1)
    ax_y.axhline(w_l, color="0.6", ls="-.", lw=1)
    ax_x.set(xlabel="t [s]", ylabel="longitudinal position [m]")
    ax_y.set(xlabel="t [s]", ylabel="ego lateral position [m]")
    ax_x.legend(fontsize=7)
    ax_y.legend(fontsize=7)
    fig.suptitle(f"{ev.name} (NGSIM US-101; E's recorded speed {ev.ego_vx[0]:.1f} m/s)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def reproduce_realworld(
    data: Path,
    out: Path,
    *,
    methods: Sequence[str] = tuple(REALWORLD_METHODS),
    horizon: float | None = None,
    figures: bool = True,
) -> dict[str, Any]:
    """Extract the events in ``data``, replay them, write CSV, summary and figures."""
    if not data.is_dir():
        raise ValueError(f"--data: {data} is not a directory")
    events = extract_events(data)
    if not events:
        raise ValueError(f"--data: no lane-change events found in {data}")
    rows, runs = replay_events(events, methods, horizon=horizon)
    summary = summarize(rows, methods)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in rows:
        w.writerow([_fmt(r[c]) for c in CSV_COLUMNS])
    atomic_write_text(out / "realworld.csv", buf.getvalue())
    md = [
        f"# Real-world evaluation: {len(events)} NGSIM US-101 lane changes",
        "",
        "| method | events | collisions | occupancy violations | successes | mean lane-changing time [s] | mean final y [m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lct = (
            "-"
            if math.isnan(s["mean_lane_change_time"])
            else f"{s['mean_lane_change_time']:.2f}"
        )
        fy = "-" if math.isnan(s["mean_final_y"]) else f"{s['mean_final_y']:.2f}"
        md.append(
            f"| {s['label']} | {s['events']} | {s['collisions']} | {s['occupancy_violations']} "
            f"| {s['successes']} | {lct} | {fy} |"
        )
    md += [
        "",
        "| event | source | E speed at start [m/s] | window [s] | lane width [m] |",
        "|---|---|---|---|---|",
    ]
    for ev in events:
        md.append(
            f"| {ev.name} | {Path(ev.source).name} | {ev.ego_vx[0]:.1f} | {ev.duration:.1f} | {ev.lane_width:.2f} |"
        )
    atomic_write_text(out / "realworld.md", "\n".join(md) + "\n")
    if figures:
        fig_dir = out / "realworld_figures"
        fig_dir.mkdir(exist_ok=True)
        for i, ev in enumerate(events):
            plot_event(
                ev, {m: runs[(i, m)] for m in methods}, fig_dir / f"{ev.name}.png"
            )
    meta = {"events": len(events), "summary": summary}
    write_json(
        out / "realworld.json",
        {
            **meta,
            "run": run_metadata(
                "reproduce realworld",
                {"data": str(data), "methods": list(methods), "horizon": horizon},
            ),
        },
    )
    return meta
