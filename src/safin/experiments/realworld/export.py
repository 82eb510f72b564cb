"""Each real-world run as a CommonRoad scenario file (format 2020a), the ego included.

The file is in the event's paper frame: four straight lanelets (E's original lane at
y = 0, the target lane at y = w_l, and one lane beside each) and every vehicle of the
run as a dynamic obstacle with its simulated trajectory (position, orientation,
velocity, acceleration at every 0.1 s step while it is on the road). The ego is a
dynamic obstacle too (id :data:`EGO_ID`), so any CommonRoad tool (the drivability
checker, commonroad-crime, the visualiser) can open the run. A run that collided
keeps E frozen at its collision pose from then on, as the simulation does.

A ``manifest.json`` beside the files maps each file to its event, mode, variant,
method, and obstacle ids to roles.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from safin.experiments.realworld.recording import FloatN
from safin.experiments.realworld.sim import RunTrace, World
from safin.io import atomic_write_text

__all__ = ["EGO_ID", "run_to_commonroad_xml", "write_run"]

EGO_ID = 1
"""Obstacle id of the ego in exported files (recorded ids are larger)."""

_OFFSET = 10_000
"""Other vehicles get ``_OFFSET + recorded id`` so that no id clashes with a lanelet."""


def obstacle_id(recorded_id: int) -> int:
    """Obstacle id of a recorded vehicle in exported files."""
    return _OFFSET + int(recorded_id)


def _pts(xs: FloatN, y: float) -> str:
    return "".join(f"<point><x>{x:.3f}</x><y>{y:.3f}</y></point>" for x in xs)


def _state(tag: str, k: int, x: float, y: float, h: float, v: float, a: float) -> str:
    return (
        f"<{tag}><position><point><x>{x:.4f}</x><y>{y:.4f}</y></point></position>"
        f"<orientation><exact>{h:.5f}</exact></orientation>"
        f"<time><exact>{k}</exact></time>"
        f"<velocity><exact>{v:.4f}</exact></velocity>"
        f"<acceleration><exact>{a:.4f}</exact></acceleration></{tag}>"
    )


def _obstacle(
    oid: int,
    length: float,
    width: float,
    k: np.ndarray,
    x: FloatN,
    y: FloatN,
    h: FloatN,
    v: FloatN,
    dt: float,
) -> str:
    a = np.zeros_like(v)
    if v.shape[0] > 1:
        a[:-1] = np.diff(v) / dt
        a[-1] = a[-2]
    rows = [
        (int(k[i]), float(x[i]), float(y[i]), float(h[i]), float(v[i]), float(a[i]))
        for i in range(k.shape[0])
    ]
    out = [
        f'<dynamicObstacle id="{oid}"><type>car</type>',
        (
            f"<shape><rectangle><length>{length:.4f}</length>"
            f"<width>{width:.4f}</width></rectangle></shape>"
        ),
        _state("initialState", *rows[0]),
    ]
    if len(rows) > 1:
        out.append("<trajectory>")
        out += [_state("state", *r) for r in rows[1:]]
        out.append("</trajectory>")
    out.append("</dynamicObstacle>")
    return "".join(out)


def _first_run(mask: np.ndarray) -> np.ndarray:
    """Steps of the first contiguous run of True in ``mask``."""
    idx = np.flatnonzero(mask)
    if idx.shape[0] == 0:
        return idx
    breaks = np.flatnonzero(np.diff(idx) > 1)
    return idx[: breaks[0] + 1] if breaks.shape[0] else idx


def run_to_commonroad_xml(w: World, trace: RunTrace, b: int, name: str) -> str:
    """The CommonRoad 2020a XML text of run ``b`` of ``w`` (module docstring)."""
    dt = w.dt
    w_l = w.phys.w_l
    tr = w.traffic
    xs_all = np.concatenate([trace.ego["x"][:, b], trace.x[:, b, :].ravel()])
    xs_all = xs_all[np.isfinite(xs_all)]
    x_lo = math.floor(float(xs_all.min()) - 60.0)
    x_hi = math.ceil(float(xs_all.max()) + 60.0)
    line = np.linspace(x_lo, x_hi, 5)
    parts = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        (
            f'<commonRoad timeStepSize="{dt}" commonRoadVersion="2020a" '
            f'author="safin" affiliation="safin" source="safin reproduce realworld" '
            f'benchmarkID="{name}" date="2026-01-01">'
        ),
        (
            "<location><geoNameId>5404794</geoNameId><gpsLatitude>34.13817</gpsLatitude>"
            "<gpsLongitude>-118.36365</gpsLongitude></location>"
        ),
        (
            "<scenarioTags><highway/><multi_lane/><no_oncoming_traffic/>"
            "<parallel_lanes/><lane_change/></scenarioTags>"
        ),
    ]
    lanes = (-1, 0, 1, 2)
    for j in lanes:
        lid = 100 + j + 1
        parts.append(f'<lanelet id="{lid}">')
        parts.append(f"<leftBound>{_pts(line, (j + 0.5) * w_l)}</leftBound>")
        parts.append(f"<rightBound>{_pts(line, (j - 0.5) * w_l)}</rightBound>")
        if j + 1 in lanes:
            parts.append(f'<adjacentLeft ref="{lid + 1}" drivingDir="same"/>')
        if j - 1 in lanes:
            parts.append(f'<adjacentRight ref="{lid - 1}" drivingDir="same"/>')
        parts.append("<laneletType>highway</laneletType></lanelet>")
    e = trace.ego
    k_all = np.arange(trace.t.shape[0])
    speed_e = np.hypot(e["vx"][:, b], e["vy"][:, b])
    parts.append(
        _obstacle(
            EGO_ID,
            w.ego_size[0],
            w.ego_size[1],
            k_all,
            e["x"][:, b],
            e["y"][:, b],
            e["heading"][:, b],
            speed_e,
            dt,
        )
    )
    for i in range(tr.n):
        ks = _first_run(trace.present[:, i] & np.isfinite(trace.x[:, b, i]))
        if ks.shape[0] == 0:
            continue
        vy = np.nan_to_num(tr.vy[i, ks])
        parts.append(
            _obstacle(
                obstacle_id(int(tr.ids[i])),
                float(tr.length[i]),
                float(tr.width[i]),
                ks,
                trace.x[ks, b, i],
                trace.y[ks, i],
                np.nan_to_num(trace.heading[ks, i]),
                np.hypot(trace.vx[ks, b, i], vy),
                dt,
            )
        )
    parts.append("</commonRoad>")
    return "\n".join(parts) + "\n"


def write_run(
    out_dir: Path, w: World, trace: RunTrace, b: int, name: str
) -> dict[str, Any]:
    """Write run ``b`` as ``out_dir/name.xml``; returns its manifest entry."""
    path = out_dir / f"{name}.xml"
    atomic_write_text(path, run_to_commonroad_xml(w, trace, b, name))
    tr = w.traffic
    return {
        "file": path.name,
        "ego_id": EGO_ID,
        "roles": {
            str(obstacle_id(int(i))): r for i, r in zip(tr.ids, tr.roles, strict=True)
        },
    }
