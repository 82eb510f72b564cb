"""The safe-evasion analysis of docs/method.md §5 (paper section 3.3), exact and vectorized.

A state is *safe* when the ego has an evasion manoeuvre back to the original lane that
keeps both centre gaps at least p_m + tol while it overlaps the target lane, against
the worst case of L and F (docs/method.md §5.2):

* lateral: a_y = −a on [0, t_1], +a on [t_1, t_yf], reaching p_y = y_s with v_y = 0
  (docs/method.md §5.1; a = ``phys.a_y_evasion``);
* longitudinal: a_x = +A on [0, t_2], then −D until the ego stops (A = ``a_x_a``,
  D = ``a_x_d``), for the best t_2 ∈ [0, t_yf];
* L brakes at D from t = 0 until it stops;
* F accelerates at ``a_x_f_a`` for ever (aggressive) or brakes at ``a_x_f_d`` until it
  stops (cautious).

The gaps are checked on the window [t_in, t_yf] in which the ego overlaps the target
lane: t_in = 0 for an ego already in it, t_in > 0 for an ego entering it (the exact
variant of docs/method.md §5.1, which the brute force of docs/method.md §9 agrees with).

Tolerance (docs/method.md §5.2): the search for the largest t_2 aims the leader gap at exactly
p_m + tol, and a state is accepted when every gap is >= p_m + tol − ε with the
rounding guard ε = tol/1000 (:data:`ROUNDING_SLACK`). The guard matters for the
supervisor's induction: one step into a verified evasion whose acceleration phase
ends inside the step, the continuation sits exactly on p_m + tol, and without ε
~1e-15 m of rounding could reject it (docs/method.md §9: "a state sat on the boundary at
−2.8e-14"). Every accepted evasion keeps its gaps >= p_m + 0.999 tol > p_m.

The pieces live in one module each and are re-exported here: the worst-case motions
(:mod:`safin.safety.worst_case`), the leader constraint and the t_2 search
(:mod:`safin.safety.t2_search`), the verdict type and acceptance level
(:mod:`safin.safety.verdict`), the scalar path (:mod:`safin.safety.evasion_scalar`),
and executing the evasion plus the supervisor's in-step gap check
(:mod:`safin.safety.execution`). This module holds the follower constraint, the test
itself and a robustness measure (:func:`robust_margin`).

Everything here is numpy only, vectorized over a batch (B,), pure, and computed in
E's frame (:mod:`safin.safety.frame`: the verdict depends on the gaps only). Batches of
at most :data:`SCALAR_BATCH_MAX` rows take a scalar path
(:func:`safe_evasion_fast_scalar`, the same closed form on Python floats in the same
operation order, so both return the same bits), which is much faster than numpy on
tiny arrays.
"""

import dataclasses

import numpy as np

from safin.config import Physics
from safin.safety.evasion_scalar import _safe_evasion_small, safe_evasion_fast_scalar
from safin.safety.execution import (
    LATERAL_MARGIN,
    evasion_command,
    evasion_state,
    executed_t1,
    step_check_needed,
    step_min_gap,
)
from safin.safety.frame import ego_frame
from safin.safety.own_leader import (
    own_lane_entry_time,
    own_leader_min_gap,
    own_leader_t2,
)
from safin.safety.own_leader_scalar import safe_evasion_own_leader_small
from safin.safety.t2_search import leader_min_gap, t2_star
from safin.safety.verdict import (
    ROUNDING_SLACK,
    EvasionResult,
    Violation,
    accept_level,
    aggressive_mask,
)
from safin.safety.worst_case import (
    ego_evasion_position,
    follower_worst_position,
    lateral_end_time,
    lateral_times,
    leader_worst_position,
    predict_worst,
)
from safin.sim.state import TrafficState
from safin.types import BoolB, FloatB

__all__ = [
    "LATERAL_MARGIN",
    "ROUNDING_SLACK",
    "SCALAR_BATCH_MAX",
    "EvasionResult",
    "Violation",
    "accept_level",
    "aggressive_mask",
    "ego_evasion_position",
    "evasion_command",
    "evasion_gaps",
    "evasion_state",
    "executed_t1",
    "follower_min_gap",
    "follower_worst_position",
    "lateral_end_time",
    "lateral_times",
    "leader_min_gap",
    "leader_worst_position",
    "predict_worst",
    "robust_margin",
    "safe_evasion",
    "safe_evasion_fast_scalar",
    "safe_evasion_own_leader",
    "safe_evasion_vectorized",
    "step_check_needed",
    "step_min_gap",
    "t2_star",
]

SCALAR_BATCH_MAX = 4
"""Batches up to this size are analysed by the scalar path (latency, not throughput)."""


_INF = np.inf


# ------------------------------------------------ follower constraint (docs/method.md §5.5, 5.6)


def follower_min_gap(
    state: TrafficState,
    t_lo: FloatB,
    t_yf: FloatB,
    t2: FloatB,
    aggressive: bool,
    phys: Physics,
) -> FloatB:
    """Smallest F gap p_E − p_F over [t_lo, t_yf] along the evasion (docs/method.md §5.5, 5.6).

    Aggressive F (paper Eq. 4, docs/method.md §5.5): with a_{x,f,a} >= A the gap is concave
    (g_F' = v_E − v_F constant on [0, t_2], then decreasing), so its minimum is at
    t_lo or t_yf; with a_{x,f,a} < A the vertex (v_f − v)/(A − a_{x,f,a}) on
    [0, t_2] is added.

    Cautious F (docs/method.md §5.6, exact): with a_{x,f,d} = D the relative speed
    w = v_E − v_F increases on [0, t_2] and keeps its sign afterwards, so g_F is
    unimodal with its minimum at t = 0 if v >= v_f, at t* = (v_f − v)/(A + D) if
    t* <= t_2, and at F's stop t_Fs = v_f/D otherwise; that time is clipped to the
    window. For a_{x,f,d} != D every breakpoint and vertex of the piecewise-quadratic
    gap is evaluated (the generic form of docs/method.md §5.6).

    Args:
        state: (B,) states.
        t_lo: (B,) start of the window [s].
        t_yf: (B,) end of the window [s].
        t2: (B,) end of the +A phase [s].
        aggressive: F's worst case.
        phys: Constants.

    Returns:
        (B,) smallest centre gap p_E − p_F over the window [m].
    """
    s = state
    a, d = phys.a_x_a, phys.a_x_d

    def gap(t: FloatB) -> FloatB:
        return ego_evasion_position(s.x, s.vx, t, t2, phys) - follower_worst_position(
            s.xf, s.vxf, t, aggressive, phys
        )

    def in_window(t: FloatB) -> FloatB:
        return np.asarray(np.minimum(np.maximum(t, t_lo), t_yf), dtype=np.float64)

    if aggressive:
        af = phys.a_x_f_a
        g = np.minimum(gap(t_lo), gap(t_yf))
        if af < a:
            t_v = np.minimum(np.maximum((s.vxf - s.vx) / (a - af), 0.0), t2)
            g = np.minimum(g, gap(in_window(t_v)))
        return np.asarray(g, dtype=np.float64)
    df = phys.a_x_f_d
    t_fs = s.vxf / df
    t_star = (s.vxf - s.vx) / (a + df)
    if df == d:
        t_min = np.where(s.vx >= s.vxf, 0.0, np.where(t_star <= t2, t_star, t_fs))
        return gap(in_window(t_min))
    t_es = t2 + (s.vx + a * t2) / d
    cands = [t_lo, t_yf, t2, t_es, t_fs, t_star]
    with np.errstate(all="ignore"):
        cands.append((s.vxf - s.vx - (a + d) * t2) / (df - d))
    g = np.full(s.x.shape, _INF)
    for t in cands:
        tt = in_window(np.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0))
        g = np.minimum(g, gap(tt))
    return np.asarray(g, dtype=np.float64)


# ----------------------------------------------------------------- the test (docs/method.md §5.7)


def evasion_gaps(
    state: TrafficState,
    t_lo: FloatB,
    t_yf: FloatB,
    t2: FloatB,
    aggressive: BoolB,
    phys: Physics,
) -> tuple[FloatB, FloatB]:
    """(:func:`leader_min_gap`, :func:`follower_min_gap`) in one pass (docs/method.md §5.3-5.6).

    The same reductions, sharing the ego positions between the two constraints and
    handling a batch of mixed F modes without gathering rows; the general-limit
    cases (a_{x,f,a} < A or a_{x,f,d} != D) fall back to :func:`follower_min_gap`.

    Args:
        state: (B,) states.
        t_lo: (B,) start of the window [s].
        t_yf: (B,) end of the window [s].
        t2: (B,) end of the +A phase [s].
        aggressive: (B,) F modes.
        phys: Constants.

    Returns:
        (g_l, g_f): smallest L and F centre gaps over the window, each (B,) [m].
    """
    s = state
    a, d = phys.a_x_a, phys.a_x_d
    any_aggr = bool(aggressive.any())
    all_aggr = bool(aggressive.all())
    if (any_aggr and phys.a_x_f_a < a) or (not all_aggr and phys.a_x_f_d != d):
        g_l = leader_min_gap(s, t_lo, t_yf, t2, phys)
        g_f = np.empty_like(g_l)
        for mode in (True, False):
            rows = aggressive if mode else ~aggressive
            if rows.all():
                g_f = follower_min_gap(s, t_lo, t_yf, t2, mode, phys)
            elif rows.any():
                j = np.flatnonzero(rows)
                g_f[j] = follower_min_gap(
                    s.take(j), t_lo[j], t_yf[j], t2[j], mode, phys
                )
        return g_l, g_f

    def p_e(t: FloatB) -> FloatB:
        return ego_evasion_position(s.x, s.vx, t, t2, phys)

    entering = bool(np.any(t_lo > 0.0))
    pe_lo = p_e(t_lo) if entering else s.x
    pl_lo = leader_worst_position(s.xl, s.vxl, t_lo, phys) if entering else s.xl
    t_es = t2 + (s.vx + a * t2) / d
    t_c = np.clip(t_es, t_lo, t_yf)
    pe_c = p_e(t_c)
    g_l = np.minimum(
        pl_lo - pe_lo, leader_worst_position(s.xl, s.vxl, t_c, phys) - pe_c
    )
    g_a: FloatB | None = None
    if any_aggr:
        # Aggressive (a_{x,f,a} >= A): concave gap, minimum at t_lo or t_yf.
        pe_yf = pe_c if bool(np.all(t_es >= t_yf)) else p_e(t_yf)
        g_a = np.minimum(
            pe_lo - follower_worst_position(s.xf, s.vxf, t_lo, True, phys),
            pe_yf - follower_worst_position(s.xf, s.vxf, t_yf, True, phys),
        )
        if all_aggr:
            return g_l, g_a
    # Cautious (a_{x,f,d} = D): unimodal gap, minimum at the clipped t_min.
    df = phys.a_x_f_d
    t_star = (s.vxf - s.vx) / (a + df)
    t_min = np.where(s.vx >= s.vxf, 0.0, np.where(t_star <= t2, t_star, s.vxf / df))
    t_m = np.minimum(np.maximum(t_min, t_lo), t_yf)
    g_c = p_e(t_m) - follower_worst_position(s.xf, s.vxf, t_m, False, phys)
    if g_a is None:
        return g_l, g_c
    return g_l, np.where(aggressive, g_a, g_c)


def safe_evasion(
    state: TrafficState, aggressive: BoolB | bool, phys: Physics
) -> EvasionResult:
    """Whether a safe evasion exists from each state (docs/method.md §5.7, paper section 3.3).

    The algorithm of docs/method.md §5.7 with the exact pieces: lateral times (docs/method.md §5.1), the
    largest L-safe t_2 in closed form (docs/method.md §5.3, 5.4), then F's constraint at that
    t_2 (paper Eq. 4 / docs/method.md §5.5 aggressive, docs/method.md §5.6 cautious), over the window
    [t_in, t_yf] in which the ego overlaps the target lane. Gaps must be >= p_m + tol
    (less the rounding guard of :data:`ROUNDING_SLACK`).

    Batches of at most :data:`SCALAR_BATCH_MAX` rows use
    :func:`safe_evasion_fast_scalar` (the same closed form on Python floats), which
    is faster there (with an own-lane leader:
    :func:`~safin.safety.own_leader_scalar.safe_evasion_own_leader_scalar`).

    Args:
        state: (B,) states.
        aggressive: (B,) or scalar: treat F as aggressive (else cautious).
        phys: Constants (a = a_y_evasion, A = a_x_a, D = a_x_d, a_x_f_a, a_x_f_d,
            p_m, tol).

    Returns:
        The per-row :class:`EvasionResult`.
    """
    if state.xp is not None:
        if state.batch <= SCALAR_BATCH_MAX and state.p_mask().any():
            return safe_evasion_own_leader_small(state, aggressive, phys)
        return safe_evasion_own_leader(state, aggressive, phys, small_path=True)
    if state.batch <= SCALAR_BATCH_MAX:
        return _safe_evasion_small(state, aggressive, phys)
    return safe_evasion_vectorized(state, aggressive, phys)


def safe_evasion_vectorized(
    state: TrafficState, aggressive: BoolB | bool, phys: Physics
) -> EvasionResult:
    """:func:`safe_evasion` without the small-batch scalar path (always numpy).

    Only the rows with t_yf > 0 matter (they are gathered when they are few enough
    for that to pay off); the gaps come from :func:`evasion_gaps`. States with an
    own-lane leader go to :func:`safe_evasion_own_leader`. The state is analysed in
    E's frame (:func:`~safin.safety.frame.ego_frame`), so the verdict depends on the
    gaps only, not on where the vehicles are.
    """
    if state.xp is not None:
        return safe_evasion_own_leader(state, aggressive, phys)
    s = ego_frame(state)
    b = s.batch
    aggr = aggressive_mask(aggressive, b)
    t1, t_yf, t_in = lateral_times(s.y, s.vy, phys)
    active = t_yf > 0.0  # (B,) the ego overlaps the target lane during the evasion
    n_act = int(np.count_nonzero(active))
    safe = np.ones(b, dtype=bool)
    t2b = np.zeros(b)
    margin_l = np.full(b, _INF)
    margin_f = np.full(b, _INF)
    reason = np.zeros(b, dtype=np.uint8)
    if n_act:
        if 2 * n_act < b:
            sel: np.ndarray | slice = np.flatnonzero(active)
            sub = s.take(sel)
        else:
            sel, sub = slice(None), s
        lo, hi, ag = t_in[sel], t_yf[sel], aggr[sel]
        t2s, feasible = t2_star(sub, lo, hi, phys)
        t2_sub = np.where(feasible, t2s, 0.0)
        g_l, g_f = evasion_gaps(sub, lo, hi, t2_sub, ag, phys)
        f_ok = g_f >= accept_level(phys)
        code = (~feasible).astype(np.uint8) * np.uint8(Violation.LEADER)
        code |= (~f_ok).astype(np.uint8) * np.uint8(Violation.FOLLOWER)
        if isinstance(sel, slice) and n_act < b:  # inactive rows inside: mask them
            safe = (feasible & f_ok) | ~active
            t2b = np.where(active, t2_sub, 0.0)
            margin_l = np.where(active, g_l - phys.p_m, _INF)
            margin_f = np.where(active, g_f - phys.p_m, _INF)
            reason = np.where(active, code, np.uint8(0)).astype(np.uint8)
        else:
            safe[sel] = feasible & f_ok
            t2b[sel] = t2_sub
            margin_l[sel] = g_l - phys.p_m
            margin_f[sel] = g_f - phys.p_m
            reason[sel] = code
    return EvasionResult(
        safe=safe,
        t1=t1,
        t_yf=t_yf,
        t_in=t_in,
        t2=np.where(safe, t2b, np.nan),
        t2_best=t2b,
        margin=np.minimum(margin_l, margin_f),
        reason=reason,
        margin_leader=margin_l,
        margin_follower=margin_f,
    )


def safe_evasion_own_leader(
    state: TrafficState,
    aggressive: BoolB | bool,
    phys: Physics,
    *,
    small_path: bool = False,
) -> EvasionResult:
    """:func:`safe_evasion` of states with an own-lane leader P (docs: own_leader).

    The evasion must also keep p_P − p_E >= p_m + tol, with P braking at D, over
    [t_P, ∞) (:func:`~safin.safety.own_leader.own_lane_entry_time`): the ego ends
    the evasion in P's lane and stays there. The L and P gaps are non-increasing and
    the F gap non-decreasing in t_2, so a safe evasion exists iff braking at once
    keeps the L and P gaps and the F gap holds at t_2* = min(t_2 from L, t_2 from P)
    (each exact: :func:`~safin.safety.t2_search.t2_star` and
    :func:`~safin.safety.own_leader.own_leader_t2`). Rows with t_yf = 0 are safe iff
    braking at once keeps the P gap for ever (always, where the row has no P).
    ``t2_best`` is t_2* where L and P allow one, else 0 (brake at once); ``reason``
    gains :attr:`Violation.OWN_LEADER` and ``margin_own_leader`` the P part of
    ``margin``. Rows without P (``has_p`` false) get the result of the P-free
    analysis bit for bit (:func:`safe_evasion` when ``small_path``, else
    :func:`safe_evasion_vectorized`). Computed in E's frame, as the P-free analysis.
    """
    s = ego_frame(state)
    b = s.batch
    hp = s.p_mask()
    aggr = aggressive_mask(aggressive, b)
    plain = s.without_own_leader()
    base = (
        safe_evasion(plain, aggr, phys)
        if small_path
        else safe_evasion_vectorized(plain, aggr, phys)
    )
    if not hp.any():
        return dataclasses.replace(base, margin_own_leader=np.full(b, _INF))
    rows = np.flatnonzero(hp)
    sub = s.take(rows)
    t_yf, t_in = base.t_yf[rows], base.t_in[rows]
    active = t_yf > 0.0
    t_p = own_lane_entry_time(sub.y, sub.vy, phys)
    t2_l, feas_l = t2_star(sub.without_own_leader(), t_in, t_yf, phys)
    t2_l = np.where(active, t2_l, 0.0)
    feas_l |= ~active
    t2_p, feas_p = own_leader_t2(sub, t_p, t_yf, phys)
    feasible = feas_l & feas_p
    t2 = np.where(feasible, np.minimum(t2_l, t2_p), 0.0)
    g_l, g_f = evasion_gaps(sub.without_own_leader(), t_in, t_yf, t2, aggr[rows], phys)
    g_p = own_leader_min_gap(sub, t_p, t2, phys)
    f_ok = (g_f >= accept_level(phys)) | ~active
    safe_p = feasible & f_ok
    code = (~feas_l).astype(np.uint8) * np.uint8(Violation.LEADER)
    code |= (~f_ok).astype(np.uint8) * np.uint8(Violation.FOLLOWER)
    code |= (~feas_p).astype(np.uint8) * np.uint8(Violation.OWN_LEADER)
    ml = np.where(active, g_l - phys.p_m, _INF)
    mf = np.where(active, g_f - phys.p_m, _INF)
    mp = g_p - phys.p_m

    def put(full: np.ndarray, part: np.ndarray) -> np.ndarray:
        out = full.copy()
        out[rows] = part
        return out

    safe = put(base.safe, safe_p)
    t2_best = put(base.t2_best, t2)
    margin_l = put(base.margin_leader, ml)
    margin_f = put(base.margin_follower, mf)
    margin_p = put(np.full(b, _INF), mp)
    return EvasionResult(
        safe=safe,
        t1=base.t1,
        t_yf=base.t_yf,
        t_in=base.t_in,
        t2=np.where(safe, t2_best, np.nan),
        t2_best=t2_best,
        margin=np.minimum(np.minimum(margin_l, margin_f), margin_p),
        reason=put(base.reason, code).astype(np.uint8),
        margin_leader=margin_l,
        margin_follower=margin_f,
        margin_own_leader=margin_p,
    )


def robust_margin(
    state: TrafficState,
    aggressive: BoolB | bool,
    phys: Physics,
    iters: int = 60,
) -> FloatB:
    """Max over t_2 ∈ [0, t_yf] of (the smaller gap − p_m) along the evasion [m].

    A robustness measure (the brute force of docs/method.md §9 reports the same quantity): by how much
    the best-balanced evasion clears p_m. The L gap is non-increasing and the F gap
    non-decreasing in t_2 (docs/method.md §5.4), so the maximum of their minimum is at t_2 = 0,
    at t_2 = t_yf, or where they cross, found by bisection; each gap is the exact
    reduction of :func:`evasion_gaps`. Not used by the supervisor (it is ~20x the
    cost of :func:`safe_evasion`).

    Args:
        state: (B,) states.
        aggressive: (B,) or scalar F mode.
        phys: Constants.
        iters: Bisection steps on t_2.

    Returns:
        (B,) margin [m]; +inf where t_yf == 0 (with an own-lane leader P there: the
        P margin of braking at once). A state is safe iff it is >= tol (up to the
        rounding guard). P's gap joins L's (both non-increasing in t_2).
    """
    s = ego_frame(state)
    aggr = aggressive_mask(aggressive, s.batch)
    _, t_yf, t_in = lateral_times(s.y, s.vy, phys)
    hp = s.p_mask()
    s0 = s.without_own_leader()
    t_p = own_lane_entry_time(s.y, s.vy, phys) if hp.any() else t_in

    def gaps(t2: FloatB) -> tuple[FloatB, FloatB]:
        g_l, g_f = evasion_gaps(s0, t_in, t_yf, t2, aggr, phys)
        if hp.any():
            # P's gap, like L's, is non-increasing in t_2 (own_leader).
            g_l = np.where(
                hp, np.minimum(g_l, own_leader_min_gap(s, t_p, t2, phys)), g_l
            )
        return g_l, g_f

    lo = np.zeros(s.batch)
    hi = t_yf.copy()
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        g_l, g_f = gaps(mid)
        l_more = g_l >= g_f  # the crossing is at or after mid
        lo = np.where(l_more, mid, lo)
        hi = np.where(l_more, hi, mid)
    best = np.full(s.batch, -_INF)
    for t2 in (np.zeros(s.batch), t_yf, lo, hi):
        g_l, g_f = gaps(t2)
        best = np.maximum(best, np.minimum(g_l, g_f))
    out = np.where(t_yf > 0.0, best - phys.p_m, _INF)
    if hp.any():  # rows out of the target lane: braking at once against P
        free_p = hp & (t_yf <= 0.0)
        g_p0 = own_leader_min_gap(s, t_p, np.zeros(s.batch), phys) - phys.p_m
        out = np.where(free_p, g_p0, out)
    return np.asarray(out, dtype=np.float64)
