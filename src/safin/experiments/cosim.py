"""SUMO co-simulation experiment: safin planners driving one car through SUMO traffic.

Every planner runs the same episodes (episode i has seed ``seed + i``: the same traffic
layout, the same SUMO driver types and the same SUMO random stream), on the road and
traffic of :mod:`safin.integrations.sumo`. The table reports SUMO's own collision
count, success (no collision and the ego's centre in the target lane at the end,
p_y >= w_l / 2; docs/method.md §7) and the lane-changing time (last upward crossing of
p_y = w_l / 2, successful runs; docs/method.md §7).

Command line (wired by :mod:`safin.commands`)::

    safin cosim sumo --planner nn,safin,feedback --n 100 --seed 0 [--out DIR]
    safin cosim sumo --net my.net.xml [--edge E] [--gui]    # the user's own network
    safin cosim sumo --sumocfg my.sumocfg                   # ... or SUMO configuration

Library::

    episodes = run_cosim("safin", n=100, seed=0)
    print(format_table([summarize(episodes, "safin")]))
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safin.experiments.table1 import format_bound, wilson
from safin.integrations.sumo import SumoCosim, SumoCosimConfig, sumo_version
from safin.planners.registry import ASSESS_CHOICES, make_planner

__all__ = [
    "RECORD_FIELDS",
    "SUMMARY_COLUMNS",
    "add_cosim_arguments",
    "compare",
    "cosim_main",
    "format_table",
    "run_cosim",
    "summarize",
    "write_jsonl",
]

RECORD_FIELDS: dict[str, str] = {
    "planner": "planner name",
    "seed": "episode seed (layout and SUMO --seed)",
    "collided": "SUMO reported a collision involving the ego",
    "warmup_collision": "the ego collided during the SUMO-only warm-up (not the planner's)",
    "collision_time": "s after the planner took over; null if none",
    "collision_type": "SUMO's type: collision (longitudinal), side, frontal, ...",
    "collision_partner": "SUMO id of the other vehicle",
    "collision_partner_role": "L or F of the step into the collision, else other",
    "collision_partner_lane": "its lane index after the step (0 original, 1 target)",
    "ego_was_collider": "SUMO's collider/victim attribution",
    "success": "no collision and final_y >= w_l / 2",
    "lane_change_time": "last upward crossing of w_l / 2 [s]; null unless success",
    "final_y": "ego lateral position at the end (at the collision if any) [m]",
    "steps": "planner steps run",
    "overlap_lf": "docs/method.md §7 rectangle overlap with the extracted L or F (safin geometry)",
    "occupancy_violation": "docs/method.md §7 stricter criterion: p_y > y_s and |dp| < p_m",
    "min_gap_leader": "min p_xl - p_x while p_y > w_l - w_v [m]",
    "min_gap_follower": "min p_x - p_xf while p_y > w_l - w_v [m]",
    "min_af_in_target": "min acceleration of F while p_y > w_l - w_v [m/s^2]",
    "leaders": "successive L ids",
    "followers": "successive F ids",
    "virtual_leader_steps": "steps with no L within range (virtual L used)",
    "virtual_follower_steps": "steps with no F within range (virtual F used)",
    "traffic_collisions": "collisions between other vehicles (pairs)",
    "max_track_x": "max |SUMO ego x - safin's predicted x| [m]",
    "max_track_y": "max |SUMO ego y - safin's predicted y| [m]",
    "ego_v0": "ego initial speed [m/s]",
    "n_vehicles": "other vehicles placed",
    "info_counts": "counts of integer planner diagnostics (e.g. decision 0/1/2)",
    "wall_s": "wall time of the episode [s]",
}
"""Keys of an episode record, with their meaning."""

SUMMARY_COLUMNS: tuple[tuple[str, str], ...] = (
    ("planner", "planner"),
    ("n", "n"),
    ("collision_pct", "collision % (SUMO)"),
    ("collision_ci", "95 % CI"),
    ("collisions_lf", "with L / F / other"),
    ("success_pct", "success %"),
    ("lane_change_time", "lane-change time [s]"),
    ("final_y", "final y [m]"),
    ("overlap_pct", "overlap % (docs/method.md §7)"),
    ("occupancy_pct", "occupancy %"),
    ("decisions", "proceed / hesitate / abort %"),
    ("wall_per_episode", "wall s / episode"),
)
"""(key, header) of the columns of :func:`format_table`."""


def _check_n(n: int) -> None:
    if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
        raise ValueError(f"--n: expected a positive integer, got {n!r}")


def run_cosim(
    planner: str,
    n: int,
    seed: int,
    assess: str = "learned",
    *,
    config: SumoCosimConfig | None = None,
    record: bool = False,
    progress: Callable[[int], None] | None = None,
    sim: SumoCosim | None = None,
) -> list[dict[str, Any]]:
    """Run ``n`` SUMO co-simulation episodes of one planner.

    Args:
        planner: A name of :data:`safin.planners.registry.PLANNER_CHOICES` (``nn``,
            ``safin``, ``mpc``, ``feedback``, ``lane-keep``) or ``onnx:PATH``.
        n: Number of episodes.
        seed: Episode i uses seed ``seed + i`` (the same episodes for every planner).
        assess: How SafIn assesses F (``learned``, ``aggressive``, ``oracle``; SUMO's
            drivers are not IDM drivers, so ``oracle`` sees mode -1 and should not be
            used here).
        config: Co-simulation settings (default :class:`SumoCosimConfig`).
        record: Keep each episode's time series under ``series``.
        progress: Called with 1 after each episode.
        sim: An open :class:`SumoCosim` to reuse (its config wins); a new one is
            opened and closed otherwise.

    Returns:
        One record per episode (keys :data:`RECORD_FIELDS`), in seed order.

    Raises:
        ValueError: Bad planner name, assessment or n.
        SumoError: SUMO is missing or failed.
    """
    _check_n(n)
    cfg = sim.config if sim is not None else (config or SumoCosimConfig())
    if assess not in ASSESS_CHOICES:
        raise ValueError(
            f"--assess: expected one of {', '.join(ASSESS_CHOICES)}, got {assess!r}"
        )
    agent = make_planner(planner, cfg.physics, assess=assess, dt=cfg.dt)
    out: list[dict[str, Any]] = []

    def run(s: SumoCosim) -> None:
        for i in range(n):
            rec = s.run_episode(agent, seed + i, record=record)
            out.append({"planner": planner, **rec})
            if progress is not None:
                progress(1)

    if sim is not None:
        run(sim)
    else:
        with SumoCosim(cfg) as s:
            run(s)
    return out


def summarize(
    episodes: Sequence[Mapping[str, Any]], planner: str = ""
) -> dict[str, Any]:
    """Aggregate episode records into one table row.

    Rates are over all episodes (warm-up collisions, which are not the planner's, are
    counted separately in ``warmup_collisions`` and excluded from the denominator).

    Returns:
        A dict with the keys of :data:`SUMMARY_COLUMNS` plus raw counts.
    """
    eps = [e for e in episodes if not e.get("warmup_collision")]
    n = len(eps)
    n_col = sum(bool(e["collided"]) for e in eps)
    roles = {r: 0 for r in ("L", "F", "other")}
    for e in eps:
        if e["collided"]:
            roles[str(e.get("collision_partner_role") or "other")] += 1
    succ = [e for e in eps if e["success"]]
    lct = [
        float(e["lane_change_time"]) for e in succ if e["lane_change_time"] is not None
    ]
    safe_y = [float(e["final_y"]) for e in eps if not e["collided"]]
    lo, hi = wilson(n_col, n)
    dec = np.zeros(3)
    for e in eps:
        counts = e.get("info_counts", {}).get("decision", {})
        for code, k in counts.items():
            if 0 <= int(code) < 3:
                dec[int(code)] += k
    wall = [float(e["wall_s"]) for e in eps]

    def pct(k: int) -> float:
        return 100.0 * k / n if n else math.nan

    name = planner or (str(eps[0].get("planner", "")) if eps else "")
    return {
        "planner": name,
        "n": n,
        "collisions": n_col,
        "collision_pct": pct(n_col),
        "collision_ci": (100.0 * lo, 100.0 * hi),
        "collisions_lf": (roles["L"], roles["F"], roles["other"]),
        "successes": len(succ),
        "success_pct": pct(len(succ)),
        "lane_change_time": float(np.mean(lct)) if lct else math.nan,
        "final_y": float(np.mean(safe_y)) if safe_y else math.nan,
        "overlap_pct": pct(sum(bool(e["overlap_lf"]) for e in eps)),
        "occupancy_pct": pct(sum(bool(e["occupancy_violation"]) for e in eps)),
        "decisions": tuple(100.0 * dec / dec.sum()) if dec.sum() else None,
        "traffic_collisions": sum(int(e["traffic_collisions"]) for e in eps),
        "warmup_collisions": len(episodes) - n,
        "max_track_x": max((float(e["max_track_x"]) for e in eps), default=0.0),
        "max_track_y": max((float(e["max_track_y"]) for e in eps), default=0.0),
        "wall_per_episode": float(np.mean(wall)) if wall else math.nan,
        "wall_total": float(np.sum(wall)),
    }


def _fmt(key: str, v: Any) -> str:
    if v is None:
        return "-"
    if key == "collision_ci":
        return f"[{format_bound(v[0], 1)}, {format_bound(v[1], 1)}]"
    if key == "collisions_lf":
        return " / ".join(str(x) for x in v)
    if key == "decisions":
        return " / ".join(f"{x:.0f}" for x in v)
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.3f}" if key == "wall_per_episode" else f"{v:.2f}"
    return str(v)


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """A Markdown table of :func:`summarize` rows (columns :data:`SUMMARY_COLUMNS`)."""
    heads = [h for _, h in SUMMARY_COLUMNS]
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for r in rows:
        lines.append(
            "| " + " | ".join(_fmt(k, r.get(k)) for k, _ in SUMMARY_COLUMNS) + " |"
        )
    return "\n".join(lines)


def compare(
    planners: Sequence[str],
    n: int,
    seed: int,
    assess: str = "learned",
    *,
    config: SumoCosimConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[dict[str, list[dict[str, Any]]], str]:
    """Run several planners on the same episodes in one SUMO process.

    Returns:
        The episodes of each planner, and the Markdown table of their summaries.
    """
    if not planners:
        raise ValueError("--planner: give at least one planner")
    _check_n(n)
    results: dict[str, list[dict[str, Any]]] = {}
    with SumoCosim(config or SumoCosimConfig()) as sim:
        for name in planners:
            results[name] = run_cosim(name, n, seed, assess, sim=sim, progress=progress)
    table = format_table([summarize(eps, name) for name, eps in results.items()])
    return results, table


def write_jsonl(episodes: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Write episode records, one JSON object a line."""
    with path.open("w", encoding="utf-8") as f:
        for e in episodes:
            f.write(json.dumps(e, allow_nan=False, sort_keys=True) + "\n")


# ----------------------------------------------------------------------------- CLI


def add_cosim_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``safin cosim sumo`` (handler :func:`cosim_main`)."""
    p.add_argument(
        "--planner",
        default="nn,safin",
        help="comma-separated planners: nn, safin, mpc, feedback, lane-keep, onnx:PATH "
        "(default: nn,safin)",
    )
    p.add_argument(
        "--assess",
        default="learned",
        choices=("learned", "aggressive"),
        help="how SafIn assesses F (default: learned)",
    )
    p.add_argument("--n", type=int, default=100, help="episodes per planner")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument(
        "--backend",
        default="traci",
        choices=("traci", "libsumo"),
        help="SUMO as a subprocess (traci, default) or in-process (libsumo)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="write episodes_<planner>.jsonl, summary.json and cosim.md here",
    )
    road = p.add_mutually_exclusive_group()
    road.add_argument(
        "--net",
        metavar="NET.xml",
        help="drive on this SUMO network instead of safin's straight road "
        "(an edge with two equally wide lanes: lane 0 original, lane 1 target)",
    )
    road.add_argument(
        "--sumocfg",
        metavar="CFG",
        help="run SUMO with this configuration (its network, routes and options); "
        "safin adds the ego and the traffic around it",
    )
    p.add_argument(
        "--edge",
        metavar="ID",
        help="the edge of --net / --sumocfg to drive on (default: its longest edge "
        "with two lanes or more)",
    )
    p.add_argument(
        "--gui",
        action="store_true",
        help="show the run in sumo-gui (installed with eclipse-sumo; needs a display)",
    )


def cosim_main(args: argparse.Namespace) -> int:
    """Run ``safin cosim sumo``: compare planners on the same SUMO episodes.

    Expects the attributes of :func:`add_cosim_arguments` (``planner`` a comma-separated
    string or a sequence of names, ``n``, ``seed``, ``assess``, ``backend``, ``out``).
    Prints the Markdown table; returns the exit status 0.

    Raises:
        ValueError: Bad arguments (the CLI maps it to exit status 2).
    """
    raw = args.planner
    names = (
        [s.strip() for s in raw.split(",") if s.strip()]
        if isinstance(raw, str)
        else list(raw)
    )
    out = Path(args.out) if getattr(args, "out", None) else None
    if out is not None and out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} exists and is not a directory")
    cfg = config_from_args(args)
    t0 = time.perf_counter()
    with _progress(len(names) * args.n) as bar:
        results, table = compare(
            names, args.n, args.seed, args.assess, config=cfg, progress=bar.update
        )
    wall = time.perf_counter() - t0
    where = ""
    if cfg.net or cfg.sumocfg:
        where = f", {cfg.net or cfg.sumocfg}"
    world = ""
    params = getattr(args, "params", None)
    if params:
        world = f", params {params}, noise={cfg.noise}"
    header = (
        f"SUMO co-simulation ({sumo_version()}{where}), {args.n} episodes per "
        f"planner, seeds {args.seed}..{args.seed + args.n - 1}, "
        f"assess={args.assess}{world}, {wall:.1f} s"
    )
    print(header)
    print(table)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for name, eps in results.items():
            safe = name.replace(":", "_").replace("/", "_")
            write_jsonl(eps, out / f"episodes_{safe}.jsonl")
        summary = [summarize(eps, name) for name, eps in results.items()]
        (out / "summary.json").write_text(
            json.dumps(_clean(summary), indent=2, allow_nan=False) + "\n",
            encoding="utf-8",
        )
        (out / "cosim.md").write_text(header + "\n\n" + table + "\n", encoding="utf-8")
        from safin.io import run_metadata, write_json

        write_json(
            out / "run.json",
            run_metadata(
                "cosim sumo",
                {
                    "planners": names,
                    "n": args.n,
                    "seed": args.seed,
                    "assess": args.assess,
                    "noise": cfg.noise,
                    "physics": cfg.physics.to_dict(),
                    "net": cfg.net,
                    "sumocfg": cfg.sumocfg,
                    "edge": cfg.edge,
                    "wall_s": round(wall, 1),
                },
            ),
        )
    return 0


def config_from_args(args: argparse.Namespace) -> SumoCosimConfig:
    """The co-simulation config of ``safin cosim sumo``'s arguments.

    With ``--net`` / ``--sumocfg`` the lane width w_l and the road length are the
    chosen edge's (:func:`safin.integrations.sumo.config_for_network`). ``--params``
    sets the world's constants (latency, perception error bounds, ...; the planners
    are told them), ``--noise`` how the errors are drawn.

    Raises:
        ValueError: A missing or unusable network, configuration, edge or binary.
    """
    from safin.config import physics_from_overrides
    from safin.experiments.check import parse_params_dict
    from safin.integrations.sumo import SumoError, sumo_binary

    gui = bool(getattr(args, "gui", False))
    backend = getattr(args, "backend", "traci")
    if gui:
        if backend != "traci":
            raise ValueError("--gui: sumo-gui runs with --backend traci only")
        try:
            sumo_binary("sumo-gui")
        except SumoError:
            raise ValueError(
                "--gui: sumo-gui is not installed (pip install eclipse-sumo)"
            ) from None
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ValueError("--gui: sumo-gui needs a display (DISPLAY is not set)")
    if backend == "libsumo":
        # Fail on a missing libsumo now, before any progress bar is drawn.
        from safin.integrations.sumo_connection import _import_libsumo

        _import_libsumo()
    net, sumocfg = getattr(args, "net", None), getattr(args, "sumocfg", None)
    edge = getattr(args, "edge", None)
    if edge is not None and net is None and sumocfg is None:
        raise ValueError("--edge: needs --net or --sumocfg")
    params = parse_params_dict(getattr(args, "params", None))
    if "w_l" in params and (net is not None or sumocfg is not None):
        raise ValueError(
            "--params: w_l is the network's lane width with --net/--sumocfg"
        )
    base = SumoCosimConfig(
        backend=backend, gui=gui, noise=getattr(args, "noise", "uniform")
    )
    if net is None and sumocfg is None:
        cfg = base
    else:
        cfg = _network_config(base, net, sumocfg, edge)
    if params:
        cfg = dataclasses.replace(
            cfg, physics=physics_from_overrides(params, cfg.physics)
        )
    cfg.physics.latency_steps(cfg.dt)  # a latency that is not a multiple of dt
    return cfg


def _network_config(
    base: SumoCosimConfig, net: str | None, sumocfg: str | None, edge: str | None
) -> SumoCosimConfig:
    """``base`` on the edge of a user's ``--net`` or ``--sumocfg``."""
    from safin.integrations.sumo import config_for_network
    from safin.integrations.sumo_network import network_edge, read_sumocfg

    if sumocfg is not None:
        if not Path(sumocfg).is_file():
            raise ValueError(f"--sumocfg: {sumocfg} does not exist")
        net_path, _ = read_sumocfg(Path(sumocfg))
    else:
        net_path = Path(str(net))
    road = network_edge(net_path, edge)
    try:
        return config_for_network(
            road, base, net=None if sumocfg else str(net_path), sumocfg=sumocfg,
            edge=road.edge,
        )  # fmt: skip
    except ValueError as e:
        raise ValueError(
            f"--edge: edge {road.edge!r} ({road.length:.0f} m) is too short for "
            f"the traffic placement ({e})"
        ) from None


def _progress(total: int) -> Any:
    """A tqdm bar over the episodes; in a non-terminal, one line every 10 s at most."""
    import sys

    from tqdm import tqdm

    tty = sys.stderr.isatty()
    return tqdm(
        total=total, desc="cosim sumo", unit="episode", file=sys.stderr,
        mininterval=0.5 if tty else 10.0, ascii=not tty,
    )  # fmt: skip


def _clean(v: Any) -> Any:
    """NaN -> None and tuples -> lists, recursively (strict JSON)."""
    if isinstance(v, float):
        return None if math.isnan(v) else v
    if isinstance(v, Mapping):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v
