"""The own-lane leader P in the safe-evasion analysis: window, t_2 limit, in-step gap.

P is an optional vehicle ahead of E in E's *original* lane (its centre at y = 0). The
evasion ends in that lane and stays there, so it must keep the centre gap
p_P − p_E >= p_m + tol against P's worst case, braking at D from t = 0 until it stops
(the same worst case as L, paper section 3.3), at every time the ego overlaps the
original lane, *for the whole future*, not only on the target-lane window.

**Lateral window.** The ego overlaps the original lane when its near edge is below the
lane border: p_y − w_v/2 < w_l/2, i.e. p_y < y_P := w_l − y_s = (w_l + w_v)/2 (the
mirror image of y_s; the same lane-occupancy convention the analysis uses for L and
F, conservative against the rectangle overlap p_y < w_v). Along the evasion's lateral
profile (−a on [0, t_1], +a on [t_1, t_yf], then at rest on y_s < y_P) p_y rises to
its apex and then falls monotonically to y_s, so the closure of {t : p_y(t) <= y_P}
has the hull [t_P, ∞) with

* t_P = 0 where p_y(0) <= y_P (conservative: the hull, also if the ego first rises
  above y_P and comes back);
* else t_P = the descending crossing of y_P: in the −a phase
  t = (v_y + √(v_y² + 2a (p_y − y_P)))/a if the height at t_1, y_s + R/(2a), is
  <= y_P (R of Eq. 'lateral time'), else in the +a phase t = t_yf − √(2 (y_P − y_s)/a)
  (the +a phase ends at rest on y_s: p_y = y_s + a (t_yf − t)²/2); in case 3 (+a
  only, v_y < 0) the smaller root of p_y + v_y t + a t²/2 = y_P.

The level is raised by :data:`P_LATERAL_GUARD` (1e-6 m): the executed evasion ends
1e-9 m *below* the analysed one (:func:`~safin.safety.execution.executed_t1`), so it
enters the original lane a little earlier; the guard keeps its entry inside the window.

**The t_2 limit, an exact reduction.** With t_E,s(t_2) = t_2 + (v + A t_2)/D the
ego's stop, the P gap over [t_P, ∞) is that of a leader over the window
[t_P, W] with W = t_yf + (v + A t_yf)/D >= t_E,s(t_2) for every t_2 in [0, t_yf]
(after the ego stops the gap is constant or grows: g' = v_P >= 0). So the smallest
P gap is :func:`~safin.safety.t2_search.leader_min_gap` with P in L's place on
[t_P, W], non-increasing in t_2 like L's, and the largest P-safe t_2 is
min(:func:`~safin.safety.t2_search.t2_star` on [t_P, W], t_yf): exact, closed form.
(In t2_star's pieces, piece (i) "ego still moving at W" starts at t_2 = t_yf, so it
never limits below t_yf.) Both L and P gaps are non-increasing and F's non-decreasing
in t_2, so the best evasion uses t_2* = min(t_2 from L, t_2 from P) and the monotone
structure of the test is kept.

Rows where the ego never overlaps the target lane (t_yf = 0) are in the original lane
(p_y <= y_s < y_P): their evasion is lateral braking with t_2 = 0 (brake at D at once),
and they are safe iff that keeps the P gap for ever.
"""

from __future__ import annotations

import numpy as np

from safin.config import Physics
from safin.safety.t2_search import leader_min_gap, t2_star
from safin.sim.state import TrafficState
from safin.types import BoolB, FloatB

__all__ = [
    "P_LATERAL_GUARD",
    "own_lane_entry_time",
    "own_lane_level",
    "own_leader_as_leader",
    "own_leader_min_gap",
    "own_leader_step_check_needed",
    "own_leader_step_min_gap",
    "own_leader_t2",
    "own_leader_window_end",
    "p_safe_gap",
    "p_safe_gap_reference",
]

P_LATERAL_GUARD = 1e-6  # [m]
"""How far above y_P the analysis starts the P window (see the module docstring) [m]."""

_INF = np.inf


def own_lane_level(phys: Physics) -> float:
    """y_P = w_l − y_s = (w_l + w_v)/2: below it the ego overlaps the original lane [m]."""
    return phys.w_l - phys.y_s


def own_lane_entry_time(y: FloatB, vy: FloatB, phys: Physics) -> FloatB:
    """t_P, the start of the hull of the evasion's overlap with the original lane [s].

    See the module docstring for the cases (the descending crossing of
    y_P + :data:`P_LATERAL_GUARD` along the lateral profile of Eq. 'lateral time';
    0 where the ego starts at or below it).

    Args:
        y: (B,) lateral position [m].
        vy: (B,) lateral speed [m/s].
        phys: Constants (a = a_y_evasion, y_s, w_l, w_v).
    """
    a = phys.a_y_evasion
    h = own_lane_level(phys) + P_LATERAL_GUARD
    ys = phys.y_s
    above = y > h
    t = np.zeros_like(y)
    if not np.any(above):
        return t
    i = np.flatnonzero(above)
    yi, vi = y[i], vy[i]
    c = yi - h  # > 0 [m]
    r = 0.5 * vi * vi + a * (yi - ys)  # R of Eq. 'lateral time', > 0 here
    sq = np.sqrt(r)
    regular = vi + sq >= 0.0  # t_1 >= 0 (case 3 otherwise)
    y1 = ys + r / (2.0 * a)  # height at t_1 (regular case)
    disc1 = np.sqrt(vi * vi + 2.0 * a * c)
    # −a phase, larger root of y + v t − a t²/2 = h, cancellation-free for v < 0.
    with np.errstate(all="ignore"):
        phase1 = np.where(vi >= 0.0, (vi + disc1) / a, 2.0 * c / (disc1 - vi))
        t_yf = (vi + 2.0 * sq) / a
        phase2 = t_yf - np.sqrt(2.0 * (h - ys) / a)
        # case 3: +a only from v_y < 0, smaller root of y + v t + a t²/2 = h.
        case3 = 2.0 * c / (np.sqrt(np.maximum(vi * vi - 2.0 * a * c, 0.0)) - vi)
    t[i] = np.where(regular, np.where(y1 <= h, phase1, phase2), case3)
    return t


def own_leader_as_leader(state: TrafficState) -> TrafficState:
    """The state with P in L's place (xl := xp, vxl := vxp), without P fields."""
    assert state.xp is not None
    assert state.vxp is not None
    return TrafficState(
        state.x, state.y, state.vx, state.vy,
        state.xp, state.vxp, state.xf, state.vxf,
    )  # fmt: skip


def own_leader_window_end(state: TrafficState, t_yf: FloatB, phys: Physics) -> FloatB:
    """W = t_yf + (v + A t_yf)/D: the ego has stopped by W for every t_2 <= t_yf [s]."""
    return np.asarray(t_yf + (state.vx + phys.a_x_a * t_yf) / phys.a_x_d)


def own_leader_t2(
    state: TrafficState, t_p: FloatB, t_yf: FloatB, phys: Physics
) -> tuple[FloatB, BoolB]:
    """The largest t_2 ∈ [0, t_yf] keeping the P gap >= p_m + tol for ever, exact.

    The reduction of the module docstring: :func:`~safin.safety.t2_search.t2_star`
    with P in L's place on the window [t_P, W], capped at t_yf.

    Args:
        state: (B,) states with P fields (rows without P give meaningless values).
        t_p: (B,) start of the P window [s] (:func:`own_lane_entry_time`).
        t_yf: (B,) the evasion's lateral exit time, the largest t_2 [s].
        phys: Constants.

    Returns:
        (t2, feasible): the largest P-safe t_2 [s] and whether braking at once
        (t_2 = 0) keeps the P gap >= the accepted level.
    """
    sp = own_leader_as_leader(state)
    w = own_leader_window_end(state, t_yf, phys)
    t2, feasible = t2_star(sp, t_p, w, phys)
    return np.asarray(np.minimum(t2, t_yf), dtype=np.float64), feasible


def own_leader_min_gap(
    state: TrafficState, t_p: FloatB, t2: FloatB, phys: Physics
) -> FloatB:
    """Smallest P gap p_P − p_E over [t_P, ∞) along the evasion with t_2 [m].

    :func:`~safin.safety.t2_search.leader_min_gap` with P in L's place and the window
    end at infinity: min(g(t_P), g(max(t_E,s, t_P))).
    """
    sp = own_leader_as_leader(state)
    return leader_min_gap(sp, t_p, np.full(state.batch, _INF), t2, phys)


# ------------------------------------------------------- inside one planner step


def own_leader_step_check_needed(
    state: TrafficState, nxt: TrafficState, ay: FloatB, dt: float, phys: Physics
) -> BoolB:
    """Rows whose P gap inside a step of held (a_x, a_y) may dip below both ends.

    At s = 0 the P gap of an overlapping ego is the current, verified state's; at
    s = dt :func:`~safin.safety.evasion.safe_evasion` of the predicted state checks
    it. In between it can be smaller only if the relative speed v_P − v_E turns from
    negative to non-negative inside the step (with P braking at D and the ego at a
    constant a_x, both clipped at rest, a relative speed that turns negative while P
    still moves can turn back only after P stops, and then it stays <= 0: the
    argument of :func:`~safin.safety.execution.step_check_needed`), or if the
    overlap with the original lane (p_y <= y_P) begins or ends inside the step.

    Args:
        state: (B,) states at the start of the step (with P fields).
        nxt: (B,) predicted states at its end (P braking at D).
        ay: (B,) held lateral acceleration [m/s^2].
        dt: Step [s].
        phys: Constants.
    """
    assert state.vxp is not None
    assert nxt.vxp is not None
    h = own_lane_level(phys) + P_LATERAL_GUARD
    in0, in1 = state.y <= h, nxt.y <= h
    with np.errstate(all="ignore"):
        s_bot = np.where(ay > 0.0, -state.vy / ay, -1.0)  # time of the lowest p_y
        y_bot = state.y - state.vy * state.vy / (2.0 * np.where(ay > 0.0, ay, 1.0))
    dip = (s_bot > 0.0) & (s_bot < dt) & (y_bot <= h)
    boundary = (in0 != in1) | (~in0 & ~in1 & dip)
    turn = (state.vxp - state.vx < 0.0) & (nxt.vxp - nxt.vx >= 0.0)
    return np.asarray(state.p_mask() & (boundary | (in0 & in1 & turn)), dtype=bool)


def own_leader_step_min_gap(
    state: TrafficState, ax: FloatB, dt: float, phys: Physics
) -> FloatB:
    """Smallest P gap minus p_m over the whole step [0, dt] of a held a_x [m].

    Conservative: the whole step instead of its overlap with the original lane. The
    ego holds a_x (speed clipped at 0), P brakes at D; the gap is piecewise quadratic
    with a continuous derivative, so its minimum lies at 0, dt, a stop, or where
    v_P = v_E while both move; all are evaluated.

    Args:
        state: (B,) states at the start of the step (with P fields).
        ax: (B,) held ego longitudinal acceleration [m/s^2].
        dt: Step [s].
        phys: Constants.
    """
    s = state
    xp, vxp = s.xp, s.vxp
    assert xp is not None
    assert vxp is not None
    d = phys.a_x_d

    def pos(p: FloatB, v: FloatB, a: FloatB | float, t: FloatB) -> FloatB:
        with np.errstate(all="ignore"):
            t_s = np.where(np.asarray(a) < 0.0, v / -np.asarray(a), _INF)
        hh = np.minimum(t, t_s)
        return np.asarray(p + hh * (v + 0.5 * a * hh), dtype=np.float64)

    def clip(t: FloatB) -> FloatB:
        t = np.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0)
        return np.asarray(np.clip(t, 0.0, dt), dtype=np.float64)

    zero = np.zeros(s.batch)
    with np.errstate(all="ignore"):
        t_es = np.where(ax < 0.0, s.vx / -ax, _INF)
        w = (vxp - s.vx) / (ax + d)
    cands = [zero, zero + dt, clip(t_es), clip(np.asarray(vxp / d)), clip(w)]
    g = np.full(s.batch, _INF)
    for t in cands:
        g = np.minimum(g, pos(xp, vxp, -d, t) - pos(s.x, s.vx, ax, t))
    return np.asarray(np.where(s.p_mask(), g - phys.p_m, _INF), dtype=np.float64)


def p_safe_gap(v: FloatB, vp: FloatB, phys: Physics) -> FloatB:
    """The smallest initial centre gap x_P − x to P from which braking keeps p_m [m].

    E starts in its lane at speed v with the world's latency τ: the commands already
    committed at t = 0 are zero (the simulator's start), so E holds a_x = 0 for τ and
    then brakes at a_{x,d} = D; P brakes at D from t = 0 (its worst case). With both
    at D the relative speed is non-decreasing until P stops and then falls, so the
    gap is smallest at the start or when E stops, which gives

        g_0 = p_m + max(0, v τ + v²/(2D) − v_P²/(2D)),

    class 5's formula (README, "Class 5") at τ = 0 and no errors. With perception-error
    bounds the truth must be P-safe over the whole box the robust supervisor
    considers, which lies within ±2 err of the truth: v_P is lowered by 2 err_v
    (clipped at 0) and 2 err_x is added. Used to start falsifier and class-5 runs
    P-safe in any world (:func:`p_safe_gap_reference` is its scalar reference).

    Args:
        v: (B,) E's speed [m/s].
        vp: (B,) P's speed [m/s].
        phys: Constants (p_m, a_x_d, latency, err_x, err_v).
    """
    d = phys.a_x_d
    vpl = np.maximum(np.asarray(vp) - 2.0 * phys.err_v, 0.0)
    need = np.asarray(v) * phys.latency + (np.asarray(v) ** 2 - vpl * vpl) / (2.0 * d)
    return np.asarray(phys.p_m + np.maximum(need, 0.0) + 2.0 * phys.err_x)


def p_safe_gap_reference(v: float, vp: float, phys: Physics) -> float:
    """Scalar :func:`p_safe_gap`, written out case by case."""
    d = phys.a_x_d
    vpl = max(vp - 2.0 * phys.err_v, 0.0)
    e_travel = v * phys.latency + v * v / (2.0 * d)  # E: coast τ, then brake to 0
    p_travel = vpl * vpl / (2.0 * d)  # P: brake to 0 from t = 0
    return phys.p_m + 2.0 * phys.err_x + max(e_travel - p_travel, 0.0)
