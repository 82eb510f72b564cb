"""The safe-evasion closed form for one state on Python floats (small batches).

The same algebra as :func:`safin.safety.evasion.safe_evasion_vectorized`, row by row,
in the same operation order (the same formula for t_yf, the same acceptance level
:func:`~safin.safety.verdict.accept_level`), so that both paths return the same bits
for every field, boundary states included (tests/safety/test_scalar_path.py); much
faster than numpy on batches of a few rows (the supervisor's latency path).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from safin.config import Physics
from safin.safety.verdict import (
    ROUNDING_SLACK,
    EvasionResult,
    Violation,
    accept_level,
    aggressive_mask,
)
from safin.sim.state import TrafficState
from safin.types import BoolB

__all__ = ["evasion_result_of_rows", "safe_evasion_fast_scalar"]

# ------------------------------------------------- the same closed form, one row at a time


def _exit_root_scalar(c0: float, c1: float, c2: float) -> float:
    sq = math.sqrt(max(c1 * c1 - 4.0 * c2 * c0, 0.0))
    if c1 < 0.0:
        return 2.0 * c0 / (sq - c1)
    return (-c1 - sq) / (2.0 * c2)


def _leader_like_t2(
    p: float, v: float, pl: float, vl: float, t_lo: float, t_hi: float, phys: Physics
) -> tuple[float, bool]:
    """t2_star of one state for a leader at (pl, vl) on [t_lo, t_hi] (same pieces)."""
    aa, dd = phys.a_x_a, phys.a_x_d
    m = phys.p_m + phys.tol
    slack = phys.tol * ROUNDING_SLACK
    k = 1.0 + aa / dd
    ad = aa + dd
    t_es0, t_ls = v / dd, vl / dd

    def p_l(t: float) -> float:
        tau = min(t, t_ls)
        return pl + tau * (vl - 0.5 * dd * tau)

    def tau(t: float) -> float:
        return (t - t_es0) / k

    p_l_lo = p_l(t_lo)
    stop_shift = p + v * v / (2.0 * dd)
    tau_lo, tau_hi = tau(t_lo), tau(t_hi)
    pieces = (
        (0.0, min(tau_lo, t_hi), p_l_lo - stop_shift - m, -k * v, -0.5 * k * aa),
        (
            max(tau_lo, 0.0),
            t_lo,
            p_l_lo - (p + t_lo * (v - 0.5 * dd * t_lo)) - m,
            -ad * t_lo,
            0.5 * ad,
        ),
        (
            max(tau(max(t_lo, t_ls)), 0.0),
            min(tau_hi, t_hi),
            pl + vl * vl / (2.0 * dd) - stop_shift - m,
            -k * v,
            -0.5 * k * aa,
        ),
        (
            max(tau_hi, 0.0),
            t_hi,
            p_l(t_hi) - (p + t_hi * (v - 0.5 * dd * t_hi)) - m,
            -ad * t_hi,
            0.5 * ad,
        ),
    )
    ex = math.inf
    feasible = True
    for lo, hi, c0, c1, c2 in pieces:
        if lo > hi:
            continue
        q_lo = c0 + lo * (c1 + lo * c2)
        if q_lo < 0.0:
            ex = min(ex, lo)
            if lo <= 0.0 and q_lo < -slack:
                feasible = False
        elif c0 + hi * (c1 + hi * c2) < 0.0:
            ex = min(ex, min(max(_exit_root_scalar(c0, c1, c2), lo), hi))
    return min(ex, t_hi), feasible


def safe_evasion_fast_scalar(
    x: float,
    y: float,
    vx: float,
    vy: float,
    xl: float,
    vxl: float,
    xf: float,
    vxf: float,
    aggressive: bool,
    phys: Physics,
    t2_cap: float = math.inf,
) -> tuple[bool, float, float, float, float, float, float, int, float, float]:
    """:func:`safe_evasion_vectorized` for one state on Python floats (same algebra).

    The positions are taken in E's frame first (p_x = 0, p_{x,l} − p_x,
    p_{x,f} − p_x), as :func:`~safin.safety.frame.ego_frame` does for the batch.
    ``t2_cap`` caps t_2 further (the own-lane leader's limit,
    :mod:`safin.safety.own_leader_scalar`); infinite: the L-only analysis.

    Returns:
        (safe, t1, t_yf, t_in, t2, t2_best, margin, reason, margin_leader,
        margin_follower), as in :class:`EvasionResult`.
    """
    xl, xf, x = xl - x, xf - x, 0.0
    a = phys.a_y_evasion
    # Lateral times (docs/method.md §5.1).
    d = y - phys.y_s
    r = 0.5 * vy * vy + a * d
    if (d <= 0.0 and vy <= 0.0) or r < 0.0:
        return (
            True,
            max(vy, 0.0) / a,
            0.0,
            0.0,
            0.0,
            0.0,
            math.inf,
            0,
            math.inf,
            math.inf,
        )
    sq = math.sqrt(r)
    t1 = (vy + sq) / a
    t_yf = t1 + sq / a
    t_lo = 0.0
    if t1 < 0.0:
        t_yf = 2.0 * d / (math.sqrt(max(vy * vy - 2.0 * a * d, 0.0)) - vy)
        t1 = 0.0
    elif d < 0.0:
        t_lo = -2.0 * d / (vy + math.sqrt(2.0 * r))
    # The largest L-safe t_2 (docs/method.md §5.4): the five pieces of t2_star.
    aa, dd = phys.a_x_a, phys.a_x_d
    p, v, pl, vl = x, vx, xl, vxl
    t_ls = vl / dd

    def p_l(t: float) -> float:
        tau = min(t, t_ls)
        return pl + tau * (vl - 0.5 * dd * tau)

    t2_l, feasible = _leader_like_t2(p, v, pl, vl, t_lo, t_yf, phys)
    t2 = min(t2_l, t2_cap) if feasible else 0.0
    # Gaps along the evasion with t2 (docs/method.md §5.3, 5.5, 5.6).
    v2 = v + aa * t2

    def p_e(t: float) -> float:
        ta = min(t, t2)
        tb = min(max(t - t2, 0.0), v2 / dd)
        return p + ta * (v + 0.5 * aa * ta) + tb * (v2 - 0.5 * dd * tb)

    t_c = min(max(t2 + v2 / dd, t_lo), t_yf)
    g_l = min(p_l(t_lo) - p_e(t_lo), p_l(t_c) - p_e(t_c))
    pf, vf = xf, vxf
    if aggressive:
        af = phys.a_x_f_a

        def p_f(t: float) -> float:
            return pf + t * (vf + 0.5 * af * t)

        cands = [t_lo, t_yf]
        if af < aa:
            cands.append(min(max((vf - v) / (aa - af), 0.0), t2))
    else:
        df = phys.a_x_f_d
        t_fs = vf / df

        def p_f(t: float) -> float:
            tau = min(t, t_fs)
            return pf + tau * (vf - 0.5 * df * tau)

        t_star = (vf - v) / (aa + df)
        if df == dd:
            cands = [0.0 if v >= vf else (t_star if t_star <= t2 else t_fs)]
        else:
            cands = [
                t_lo,
                t_yf,
                t2,
                t2 + v2 / dd,
                t_fs,
                t_star,
                (vf - v - (aa + dd) * t2) / (df - dd),
            ]
    g_f = min(p_e(tt) - p_f(tt) for tt in (min(max(c, t_lo), t_yf) for c in cands))
    f_ok = g_f >= accept_level(phys)
    safe = feasible and f_ok
    reason = (0 if feasible else int(Violation.LEADER)) | (
        0 if f_ok else int(Violation.FOLLOWER)
    )
    return (
        safe,
        t1,
        t_yf,
        t_lo,
        t2 if safe else math.nan,
        t2,
        min(g_l, g_f) - phys.p_m,
        reason,
        g_l - phys.p_m,
        g_f - phys.p_m,
    )


def _safe_evasion_small(
    state: TrafficState, aggressive: BoolB | bool, phys: Physics
) -> EvasionResult:
    aggr = aggressive_mask(aggressive, state.batch).tolist()
    s = state
    cols_in = zip(
        s.x.tolist(),
        s.y.tolist(),
        s.vx.tolist(),
        s.vy.tolist(),
        s.xl.tolist(),
        s.vxl.tolist(),
        s.xf.tolist(),
        s.vxf.tolist(),
        aggr,
        strict=True,
    )
    rows = [
        safe_evasion_fast_scalar(x, y, vx, vy, xl, vxl, xf, vxf, bool(ag), phys)
        for x, y, vx, vy, xl, vxl, xf, vxf, ag in cols_in
    ]
    return evasion_result_of_rows(rows)


def evasion_result_of_rows(rows: Sequence[tuple[object, ...]]) -> EvasionResult:
    """The :class:`EvasionResult` of :func:`safe_evasion_fast_scalar` rows (one per state)."""
    cols: list[tuple[object, ...]] = (
        list(zip(*rows, strict=True)) if rows else [() for _ in range(10)]
    )
    return EvasionResult(
        safe=np.array(cols[0], dtype=bool),
        t1=np.array(cols[1], dtype=np.float64),
        t_yf=np.array(cols[2], dtype=np.float64),
        t_in=np.array(cols[3], dtype=np.float64),
        t2=np.array(cols[4], dtype=np.float64),
        t2_best=np.array(cols[5], dtype=np.float64),
        margin=np.array(cols[6], dtype=np.float64),
        reason=np.array(cols[7], dtype=np.uint8),
        margin_leader=np.array(cols[8], dtype=np.float64),
        margin_follower=np.array(cols[9], dtype=np.float64),
    )
