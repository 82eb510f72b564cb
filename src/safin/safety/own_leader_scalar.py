"""The own-lane leader's closed form on Python floats (the small-batch latency path).

The same algebra as :func:`safin.safety.evasion.safe_evasion_own_leader` (see
:mod:`safin.safety.own_leader`) for one state: the window start t_P, the largest
P-safe t_2 from the quadratic pieces of :func:`~safin.safety.t2_search.t2_star` on
[t_P, W], and :func:`~safin.safety.evasion_scalar.safe_evasion_fast_scalar` with t_2
capped there. Much faster than numpy on batches of a few rows.
"""

from __future__ import annotations

import math

import numpy as np

from safin.config import Physics
from safin.safety.evasion_scalar import (
    _leader_like_t2,
    safe_evasion_fast_scalar,
)
from safin.safety.frame import ego_frame
from safin.safety.own_leader import P_LATERAL_GUARD, own_lane_level
from safin.safety.verdict import (
    EvasionResult,
    Violation,
    aggressive_mask,
)
from safin.sim.state import TrafficState
from safin.types import BoolB

__all__ = ["own_lane_entry_time_scalar", "safe_evasion_own_leader_scalar"]


def own_lane_entry_time_scalar(y: float, vy: float, phys: Physics) -> float:
    """:func:`~safin.safety.own_leader.own_lane_entry_time` for one state [s]."""
    a = phys.a_y_evasion
    h = own_lane_level(phys) + P_LATERAL_GUARD
    if y <= h:
        return 0.0
    ys = phys.y_s
    c = y - h
    r = 0.5 * vy * vy + a * (y - ys)
    sq = math.sqrt(r)
    if vy + sq < 0.0:  # case 3: +a only
        return 2.0 * c / (math.sqrt(max(vy * vy - 2.0 * a * c, 0.0)) - vy)
    if ys + r / (2.0 * a) <= h:  # the crossing is in the −a phase
        d1 = math.sqrt(vy * vy + 2.0 * a * c)
        return (vy + d1) / a if vy >= 0.0 else 2.0 * c / (d1 - vy)
    return (vy + 2.0 * sq) / a - math.sqrt(2.0 * (h - ys) / a)


def _p_min_gap(
    p: float, v: float, pp: float, vp: float, t_lo: float, t2: float, phys: Physics
) -> float:
    """min(g(t_P), g(max(t_E,s, t_P))) of :func:`own_leader_min_gap`, one state [m]."""
    aa, dd = phys.a_x_a, phys.a_x_d
    v2 = v + aa * t2

    def g(t: float) -> float:
        tau = min(t, vp / dd)
        ta = min(t, t2)
        tb = min(max(t - t2, 0.0), v2 / dd)
        pe = p + ta * (v + 0.5 * aa * ta) + tb * (v2 - 0.5 * dd * tb)
        return pp + tau * (vp - 0.5 * dd * tau) - pe

    return min(g(t_lo), g(max(t2 + v2 / dd, t_lo)))


def safe_evasion_own_leader_scalar(
    x: float,
    y: float,
    vx: float,
    vy: float,
    xl: float,
    vxl: float,
    xf: float,
    vxf: float,
    xp: float,
    vxp: float,
    aggressive: bool,
    phys: Physics,
) -> tuple[bool, float, float, float, float, float, float, int, float, float, float]:
    """:func:`~safin.safety.evasion.safe_evasion_own_leader` for one state with P.

    Returns:
        The fields of :class:`EvasionResult` in order, ``margin_own_leader`` last.
    """
    a = phys.a_y_evasion
    d = y - phys.y_s
    r = 0.5 * vy * vy + a * d
    t_p = own_lane_entry_time_scalar(y, vy, phys)
    if (d <= 0.0 and vy <= 0.0) or r < 0.0:  # t_yf = 0: brake at once behind P
        t_yf = 0.0
    else:
        sq = math.sqrt(r)
        t_yf = (vy + sq) / a + sq / a  # as lateral_times: t_1 + √R/a
        if vy + sq < 0.0:
            t_yf = 2.0 * d / (math.sqrt(max(vy * vy - 2.0 * a * d, 0.0)) - vy)
    w = t_yf + (vx + phys.a_x_a * t_yf) / phys.a_x_d
    t2_p, feas_p = _leader_like_t2(x, vx, xp, vxp, t_p, w, phys)
    t2_p = min(t2_p, t_yf)
    out = safe_evasion_fast_scalar(
        x, y, vx, vy, xl, vxl, xf, vxf, aggressive, phys,
        t2_cap=t2_p if feas_p else 0.0,
    )  # fmt: skip
    safe, t1, t_yf_, t_in, _, t2b, margin, reason, ml, mf = out
    if t_yf_ <= 0.0:
        t2b = 0.0
    g_p = _p_min_gap(x, vx, xp, vxp, t_p, t2b, phys) - phys.p_m
    safe = safe and feas_p
    if not feas_p:
        reason |= int(Violation.OWN_LEADER)
    return (
        safe, t1, t_yf_, t_in, t2b if safe else math.nan, t2b, min(margin, g_p),
        reason, ml, mf, g_p,
    )  # fmt: skip


def safe_evasion_own_leader_small(
    state: TrafficState, aggressive: BoolB | bool, phys: Physics
) -> EvasionResult:
    """:func:`safe_evasion_own_leader_scalar` over a few rows.

    Rows without P take the P-free scalar path.
    """
    s = ego_frame(state)  # the verdict depends on the gaps only
    assert s.xp is not None
    assert s.vxp is not None
    aggr = aggressive_mask(aggressive, s.batch).tolist()
    rows = []
    for i, (x, y, vx, vy, xl, vxl, xf, vxf, xp, vxp, hp) in enumerate(
        zip(
            s.x.tolist(),
            s.y.tolist(),
            s.vx.tolist(),
            s.vy.tolist(),
            s.xl.tolist(),
            s.vxl.tolist(),
            s.xf.tolist(),
            s.vxf.tolist(),
            s.xp.tolist(),
            s.vxp.tolist(),
            s.p_mask().tolist(),
            strict=True,
        )
    ):
        ag = bool(aggr[i])
        if hp:
            rows.append(
                safe_evasion_own_leader_scalar(
                    x, y, vx, vy, xl, vxl, xf, vxf, xp, vxp, ag, phys
                )
            )
        else:
            plain = safe_evasion_fast_scalar(x, y, vx, vy, xl, vxl, xf, vxf, ag, phys)
            rows.append((*plain, math.inf))
    cols = list(zip(*rows, strict=True)) if rows else [() for _ in range(11)]
    f = np.float64
    return EvasionResult(
        safe=np.array(cols[0], dtype=bool),
        t1=np.array(cols[1], dtype=f),
        t_yf=np.array(cols[2], dtype=f),
        t_in=np.array(cols[3], dtype=f),
        t2=np.array(cols[4], dtype=f),
        t2_best=np.array(cols[5], dtype=f),
        margin=np.array(cols[6], dtype=f),
        reason=np.array(cols[7], dtype=np.uint8),
        margin_leader=np.array(cols[8], dtype=f),
        margin_follower=np.array(cols[9], dtype=f),
        margin_own_leader=np.array(cols[10], dtype=f),
    )
