"""Criticality measures of a real-world run: TTC, time headway, required deceleration.

For E and every other vehicle o that overlaps E laterally (|y_o − y_E| <
(w_o + w_E)/2, the lane-based pairing of the measures' usual definitions) at a step
t_k while the run is alive, with the bumper gap g = |x_o − x_E| − (l_o + l_E)/2 > 0:

- time-to-collision at constant speeds (Hayward 1972): TTC = g / Δv for the rear
  vehicle closing in at Δv = v_rear − v_front > 0 (E behind o, or o behind E);
- time headway (THW) of the rear vehicle: g / v_rear;
- deceleration rate to avoid a crash of a vehicle behind E (DRAC, Almqvist et al.
  1991): Δv² / (2·g) for Δv = v_o − v_E > 0; its largest value is "the largest
  deceleration another vehicle needed" because of E.

``min_ttc``, ``min_thw`` and ``max_drac`` are the extrema over the steps and the
vehicles (+inf, +inf, 0 when never defined). ``min_ttc_ego`` and ``min_thw_ego`` are
E's own as the rear vehicle, the cases commonroad-crime's TTC and THW cover (it
checks them on exported runs; see :mod:`safin.experiments.realworld.checker`).
"""

from __future__ import annotations

import math

import numpy as np

from safin.experiments.realworld.sim import RunTrace, World

__all__ = ["MEASURES", "criticality", "criticality_reference"]

MEASURES = ("min_ttc", "min_thw", "max_drac", "min_ttc_ego", "min_thw_ego")


def criticality(w: World, tr: RunTrace) -> dict[str, np.ndarray]:
    """(B,) arrays of the measures of the module docstring for every run."""
    le, we = w.ego_size
    ex = tr.ego["x"][:, :, None]  # (T+1, B, 1)
    ey = tr.ego["y"][:, :, None]
    ev = tr.ego["vx"][:, :, None]
    x, v = tr.x, tr.vx  # (T+1, B, V)
    y = tr.y[:, None, :]
    length = w.traffic.length[None, None, :]
    width = w.traffic.width[None, None, :]
    ok = (
        tr.alive[:, :, None]
        & tr.present[:, None, :]
        & np.isfinite(x)
        & (np.abs(y - ey) < 0.5 * (width + we))
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        dxc = x - ex
        gap = np.abs(dxc) - 0.5 * (length + le)
        ahead = ok & (dxc > 0) & (gap > 0)
        behind = ok & (dxc < 0) & (gap > 0)
        close_a = ev - v  # E behind o
        close_b = v - ev  # o behind E
        ttc_a = np.where(ahead & (close_a > 0), gap / close_a, np.inf)
        ttc_b = np.where(behind & (close_b > 0), gap / close_b, np.inf)
        thw_a = np.where(ahead & (ev > 0), gap / ev, np.inf)
        thw_b = np.where(behind & (v > 0), gap / v, np.inf)
        drac = np.where(behind & (close_b > 0), close_b**2 / (2.0 * gap), 0.0)
    flat = (0, 2)
    return {
        "min_ttc": np.minimum(ttc_a.min(axis=flat), ttc_b.min(axis=flat)),
        "min_thw": np.minimum(thw_a.min(axis=flat), thw_b.min(axis=flat)),
        "max_drac": drac.max(axis=flat),
        "min_ttc_ego": ttc_a.min(axis=flat),
        "min_thw_ego": thw_a.min(axis=flat),
    }


def criticality_reference(w: World, tr: RunTrace, b: int) -> dict[str, float]:
    """Scalar loop reference of :func:`criticality` for run ``b``."""
    le, we = w.ego_size
    out = {"min_ttc": math.inf, "min_thw": math.inf, "max_drac": 0.0}
    out |= {"min_ttc_ego": math.inf, "min_thw_ego": math.inf}
    for k in range(tr.t.shape[0]):
        if not tr.alive[k, b]:
            continue
        xe, ye, ve = (float(tr.ego[f][k, b]) for f in ("x", "y", "vx"))
        for i in range(w.traffic.n):
            xo, vo = float(tr.x[k, b, i]), float(tr.vx[k, b, i])
            if not (tr.present[k, i] and math.isfinite(xo)):
                continue
            yo = float(tr.y[k, i])
            if abs(yo - ye) >= 0.5 * (float(w.traffic.width[i]) + we):
                continue
            g = abs(xo - xe) - 0.5 * (float(w.traffic.length[i]) + le)
            if g <= 0:
                continue
            if xo > xe:  # E is the rear vehicle
                if ve > vo:
                    out["min_ttc"] = min(out["min_ttc"], g / (ve - vo))
                    out["min_ttc_ego"] = min(out["min_ttc_ego"], g / (ve - vo))
                if ve > 0:
                    out["min_thw"] = min(out["min_thw"], g / ve)
                    out["min_thw_ego"] = min(out["min_thw_ego"], g / ve)
            elif xo < xe:
                if vo > ve:
                    out["min_ttc"] = min(out["min_ttc"], g / (vo - ve))
                    out["max_drac"] = max(out["max_drac"], (vo - ve) ** 2 / (2 * g))
                if vo > 0:
                    out["min_thw"] = min(out["min_thw"], g / vo)
    return out
