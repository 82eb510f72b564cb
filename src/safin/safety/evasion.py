"""The safe-evasion analysis of SPEC 5 (paper section 3.3), exact and vectorized.

A state is *safe* when the ego has an evasion manoeuvre back to the original lane that
keeps both centre gaps at least p_m + tol while it overlaps the target lane, against
the worst case of L and F (SPEC 5.2):

* lateral: a_y = −a on [0, t_1], +a on [t_1, t_yf], reaching p_y = y_s with v_y = 0
  (SPEC 5.1; a = ``phys.a_y_evasion``);
* longitudinal: a_x = +A on [0, t_2], then −D until the ego stops (A = ``a_x_a``,
  D = ``a_x_d``), for the best t_2 ∈ [0, t_yf];
* L brakes at D from t = 0 until it stops;
* F accelerates at ``a_x_f_a`` for ever (aggressive) or brakes at ``a_x_f_d`` until it
  stops (cautious).

The gaps are checked on the window [t_in, t_yf] in which the ego overlaps the target
lane: t_in = 0 for an ego already in it, t_in > 0 for an ego entering it (the exact
variant of SPEC 5.1, which the brute force of SPEC 9 agrees with).

Tolerance (SPEC 5.2): the search for the largest t_2 aims the leader gap at exactly
p_m + tol, and a state is accepted when every gap is >= p_m + tol − ε with the
rounding guard ε = tol/1000 (:data:`ROUNDING_SLACK`). The guard matters for the
supervisor's induction: one step into a verified evasion whose acceleration phase
ends inside the step, the continuation sits exactly on p_m + tol, and without ε
~1e-15 m of rounding could reject it (SPEC 9: "a state sat on the boundary at
−2.8e-14"). Every accepted evasion keeps its gaps >= p_m + 0.999 tol > p_m.

Also here: executing the evasion exactly (:func:`evasion_state`,
:func:`evasion_command`; the executed lateral profile ends :data:`LATERAL_MARGIN`
below y_s), the worst-case one-step prediction and the in-step gap check used by the
supervisor (:func:`predict_worst`, :func:`step_min_gap`, :func:`step_check_needed`),
and a robustness measure (:func:`robust_margin`).

Everything here is numpy only, vectorized over a batch (B,), pure. Batches of at most
:data:`SCALAR_BATCH_MAX` rows take a scalar path (:func:`safe_evasion_fast_scalar`, the
same closed form on Python floats), which is much faster than numpy on tiny arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag

import numpy as np

from safin.config import Physics
from safin.sim.dynamics import integrate, integrate_clipped
from safin.sim.state import TrafficState
from safin.types import BoolB, EgoCommand, FloatB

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
    "safe_evasion_vectorized",
    "step_check_needed",
    "step_min_gap",
    "t2_star",
]

SCALAR_BATCH_MAX = 4
"""Batches up to this size are analysed by the scalar path (latency, not throughput)."""

ROUNDING_SLACK = 1e-3
"""ε / tol: accepted gaps are >= p_m + tol − ε with ε = ROUNDING_SLACK · tol."""

LATERAL_MARGIN = 1e-9  # [m]
"""How far below y_s the *executed* evasion ends (see :func:`evasion_state`) [m]."""


def accept_level(phys: Physics) -> float:
    """Smallest accepted gap p_m + tol − ε (see the module docstring) [m]."""
    return phys.p_m + phys.tol * (1.0 - ROUNDING_SLACK)


_INF = np.inf


class Violation(IntFlag):
    """Why a state is unsafe (bit flags of :attr:`EvasionResult.reason`)."""

    NONE = 0
    LEADER = 1
    """No t_2 ∈ [0, t_yf] keeps the gap to L: even braking at once violates it."""
    FOLLOWER = 2
    """The gap to F is violated along the best evasion (the largest L-safe t_2)."""


@dataclass(frozen=True, slots=True)
class EvasionResult:
    """Verdict of :func:`safe_evasion`; every field is ``(B,)``.

    Attributes:
        safe: A safe evasion exists (always true where ``t_yf == 0``).
        t1: End of the −a lateral phase [s]. Where ``t_yf == 0`` it is the end of
            the lateral braking phase: v_y/a if v_y > 0, else 0 (then +a brakes a
            negative v_y to rest).
        t_yf: Time at which the evasion leaves the target lane, p_y = y_s [s]; 0
            where the ego never (again) overlaps it (SPEC 5.1 special cases 1, 2).
        t_in: Time at which the evasion enters the target lane [s]: 0 unless the
            ego is entering it (p_y < y_s, v_y > 0).
        t2: The largest safe t_2 (end of the +A phase) [s] where safe, nan where
            unsafe, 0 where ``t_yf == 0``.
        t2_best: The t_2 an abort should use [s]: the largest t_2 that keeps the L
            gap (the best one for the F gap too) where one exists, else 0 (brake at
            once); 0 where ``t_yf == 0``.
        margin: Smallest gap minus p_m along the evasion with ``t2_best`` over
            [t_in, t_yf], in m: >= 0.999 tol where safe (the L gap of an L-limited
            evasion is tol, as t_2 aims it at p_m + tol), smaller where unsafe
            (negative unless the state misses only by the tolerance); +inf where
            ``t_yf == 0``. It is min(margin_leader, margin_follower). For how far
            a state is from unsafe, use :func:`robust_margin`.
        reason: :class:`Violation` bit flags (uint8); 0 where safe.
        margin_leader: The L part of ``margin`` [m] (tol where t_2 is limited by
            L, as t_2 aims the L gap at p_m + tol).
        margin_follower: The F part of ``margin`` [m].
    """

    safe: BoolB
    t1: FloatB
    t_yf: FloatB
    t_in: FloatB
    t2: FloatB
    t2_best: FloatB
    margin: FloatB
    reason: np.ndarray
    margin_leader: FloatB
    margin_follower: FloatB

    @property
    def batch(self) -> int:
        """Batch size B."""
        return int(self.safe.shape[0])

    def take(self, idx: np.ndarray | slice) -> EvasionResult:
        """The sub-batch at ``idx``."""
        return EvasionResult(
            self.safe[idx],
            self.t1[idx],
            self.t_yf[idx],
            self.t_in[idx],
            self.t2[idx],
            self.t2_best[idx],
            self.margin[idx],
            self.reason[idx],
            self.margin_leader[idx],
            self.margin_follower[idx],
        )


# ----------------------------------------------------------------- lateral (SPEC 5.1)


def lateral_times(
    y: FloatB, vy: FloatB, phys: Physics
) -> tuple[FloatB, FloatB, FloatB]:
    """Lateral evasion times t_1, t_yf and the entry time t_in (SPEC 5.1).

    Solves the paper's Eq. 'lateral time' (−a on [0, t_1], +a on [t_1, t_yf], ending
    at p_y = y_s with v_y = 0):

        R = v_y²/2 + a (p_y − y_s),  t_1 = (v_y + √R)/a,  t_yf = (v_y + 2√R)/a,

    with the special cases of SPEC 5.1: (1) p_y <= y_s and v_y <= 0, and (2) R < 0,
    give t_yf = 0 (never in the target lane again; t_1 is then the lateral braking
    time max(v_y, 0)/a); (3) t_1 < 0 gives t_1 = 0 and +a only, t_yf the crossing of
    y_s: t_yf = 2 (p_y − y_s)/(−v_y + √(v_y² − 2a(p_y − y_s))). For an entering ego
    (p_y < y_s, v_y > 0, R >= 0) the entry time is
    t_in = (v_y − √(v_y² − 2a(y_s − p_y)))/a, else 0.

    Args:
        y: (B,) lateral position p_y [m].
        vy: (B,) lateral speed v_y [m/s].
        phys: Constants (a = a_y_evasion, y_s).

    Returns:
        (t1, t_yf, t_in), each (B,) [s].
    """
    a = phys.a_y_evasion
    d = y - phys.y_s  # (B,) height above y_s [m]
    r = 0.5 * vy * vy + a * d  # (B,) R of SPEC 5.1 [m^2/s^2]
    out = ((d <= 0.0) & (vy <= 0.0)) | (r < 0.0)  # (B,) cases 1 and 2
    sq = np.sqrt(np.maximum(r, 0.0))  # (B,)
    t1 = (vy + sq) / a
    t_yf = t1 + sq / a
    case3 = t1 < 0.0
    case3 &= ~out
    if np.any(case3):
        i = np.flatnonzero(case3)
        di, vi = d[i], vy[i]
        # Stable smaller root of a t²/2 + v_y t + d = 0 (v_y < 0 < d here).
        t_yf[i] = 2.0 * di / (np.sqrt(np.maximum(vi * vi - 2.0 * a * di, 0.0)) - vi)
        t1[i] = 0.0
    t_in = np.zeros_like(y)
    entering = d < 0.0
    entering &= ~out
    if np.any(entering):
        i = np.flatnonzero(entering)
        t_in[i] = -2.0 * d[i] / (vy[i] + np.sqrt(2.0 * r[i]))
    if np.any(out):
        i = np.flatnonzero(out)
        t1[i] = np.maximum(vy[i], 0.0) / a
        t_yf[i] = 0.0
    return t1, t_yf, t_in


def lateral_end_time(vy: FloatB, t1: FloatB, phys: Physics) -> FloatB:
    """End of the +a lateral phase, when v_y is back to 0 (SPEC 5.1, 6.4) [s].

    t_e = t_1 + max(0, a t_1 − v_y)/a: equal to t_yf in the regular case, −v_y/a in
    case 3 and for a negative v_y with t_yf = 0, and t_1 for lateral braking of a
    positive v_y.

    Args:
        vy: (B,) lateral speed at the start [m/s].
        t1: (B,) end of the −a phase [s].
        phys: Constants (a = a_y_evasion).
    """
    a = phys.a_y_evasion
    return np.asarray(t1 + np.maximum(a * t1 - vy, 0.0) / a, dtype=np.float64)


# ------------------------------------------------------------ worst cases (SPEC 5.2)


def leader_worst_position(
    xl: FloatB, vxl: FloatB, t: FloatB | float, phys: Physics
) -> FloatB:
    """L braking at D from t = 0 until it stops (SPEC 5.2).

    p_L(t) = p_l + v_l τ − D τ²/2 with τ = min(t, v_l/D).

    Args:
        xl: (B,) L position [m].
        vxl: (B,) L speed, >= 0 [m/s].
        t: Time since the start of the evasion, scalar or (B,) [s].
        phys: Constants (D = a_x_d).
    """
    d = phys.a_x_d
    tau = np.minimum(t, vxl / d)
    return np.asarray(xl + tau * (vxl - 0.5 * d * tau), dtype=np.float64)


def follower_worst_position(
    xf: FloatB, vxf: FloatB, t: FloatB | float, aggressive: bool, phys: Physics
) -> FloatB:
    """F's worst case (SPEC 5.2): +a_{x,f,a} for ever, or −a_{x,f,d} until it stops.

    Aggressive: p_F(t) = p_f + v_f t + a_{x,f,a} t²/2 (paper Eq. 4). Cautious:
    p_F(t) = p_f + v_f τ − a_{x,f,d} τ²/2 with τ = min(t, v_f/a_{x,f,d}).

    Args:
        xf: (B,) F position [m].
        vxf: (B,) F speed, >= 0 [m/s].
        t: Time since the start of the evasion, scalar or (B,) [s].
        aggressive: Which worst case.
        phys: Constants (a_x_f_a, a_x_f_d).
    """
    if aggressive:
        return np.asarray(xf + t * (vxf + 0.5 * phys.a_x_f_a * t), dtype=np.float64)
    df = phys.a_x_f_d
    tau = np.minimum(t, vxf / df)
    return np.asarray(xf + tau * (vxf - 0.5 * df * tau), dtype=np.float64)


def ego_evasion_position(
    x: FloatB, vx: FloatB, t: FloatB | float, t2: FloatB, phys: Physics
) -> FloatB:
    """Ego position along the accelerate-then-brake profile (SPEC 5.2).

    p_E(t) = p + v τ_a + A τ_a²/2 + v_2 τ_b − D τ_b²/2 with τ_a = min(t, t_2),
    v_2 = v + A t_2 and τ_b = clip(t − t_2, 0, v_2/D) (the ego stays stopped).

    Args:
        x: (B,) ego position [m].
        vx: (B,) ego speed, >= 0 [m/s].
        t: Time since the start of the evasion, scalar or (B,) [s].
        t2: (B,) end of the +A phase [s].
        phys: Constants (A = a_x_a, D = a_x_d).
    """
    a, d = phys.a_x_a, phys.a_x_d
    ta = np.minimum(t, t2)
    v2 = vx + a * t2
    tb = np.clip(t - t2, 0.0, v2 / d)
    return np.asarray(
        x + ta * (vx + 0.5 * a * ta) + tb * (v2 - 0.5 * d * tb), dtype=np.float64
    )


# --------------------------------------------------- leader constraint (SPEC 5.3, 5.4)


def leader_min_gap(
    state: TrafficState, t_lo: FloatB, t_yf: FloatB, t2: FloatB, phys: Physics
) -> FloatB:
    """Smallest L gap over [t_lo, t_yf] along the evasion with t_2 (SPEC 5.3).

    The exact reduction of SPEC 5.3: g_L = p_L − p_E is concave until the first stop,
    then non-increasing until the ego stops (L stopped first), then non-decreasing.
    Hence min g_L = min(g_L(t_lo), g_L(t_c)) with t_c = clip(t_Es, t_lo, t_yf) and
    t_Es = t_2 + (v + A t_2)/D, L evaluated at t_c moving or stopped.

    Args:
        state: (B,) states.
        t_lo: (B,) start of the window (t_in) [s].
        t_yf: (B,) end of the window [s].
        t2: (B,) end of the +A phase [s].
        phys: Constants.

    Returns:
        (B,) smallest centre gap p_L − p_E over the window [m].
    """
    s = state
    t_es = t2 + (s.vx + phys.a_x_a * t2) / phys.a_x_d
    t_c = np.clip(t_es, t_lo, t_yf)
    g_lo = leader_worst_position(s.xl, s.vxl, t_lo, phys) - ego_evasion_position(
        s.x, s.vx, t_lo, t2, phys
    )
    g_c = leader_worst_position(s.xl, s.vxl, t_c, phys) - ego_evasion_position(
        s.x, s.vx, t_c, t2, phys
    )
    return np.asarray(np.minimum(g_lo, g_c), dtype=np.float64)


def _exit_root(c0: FloatB, c1: FloatB, c2: float, c1_nonpositive: bool) -> FloatB:
    """The root (−c1 − √Δ)/(2 c2) of c0 + c1 s + c2 s², in a cancellation-free form.

    For a concave piece (c2 < 0) it is the larger root, for a convex one the smaller:
    in both cases the one where a function that starts >= 0 first drops below 0.
    ``c1_nonpositive`` promises c1 <= 0 everywhere (then only 2c0/(√Δ − c1) is used).
    """
    sq = np.sqrt(np.maximum(c1 * c1 - 4.0 * c2 * c0, 0.0))
    if c1_nonpositive:
        # √Δ − c1 = 0 only where c1 = 0 and c0 c2 >= 0; the guard keeps it finite.
        return np.asarray(2.0 * c0 / np.maximum(sq - c1, 1e-300), dtype=np.float64)
    with np.errstate(all="ignore"):
        r = np.where(c1 < 0.0, 2.0 * c0 / (sq - c1), (-c1 - sq) / (2.0 * c2))
    return np.asarray(r, dtype=np.float64)


def t2_star(
    state: TrafficState, t_lo: FloatB, t_yf: FloatB, phys: Physics
) -> tuple[FloatB, BoolB]:
    """The largest t_2 ∈ [0, t_yf] keeping the L gap >= p_m + tol (SPEC 5.4), exact.

    U(t_2) = min over [t_lo, t_yf] of g_L is non-increasing in t_2 (accelerating
    longer puts the ego further ahead at every time), so the safe t_2 form [0, t_2*]
    with t_2* = inf{t_2 : U(t_2) < p_m + tol}. With the reduction of SPEC 5.3,
    U = min(g_L(t_lo), g_L(t_c)) and {U < m} is the union of the exits of the
    quadratic pieces in t_2 (k = 1 + A/D, τ(t) = (t − v/D)/k the t_2 at which the
    ego stops at time t, m = p_m + tol):

    * the current gap p_l − p − m where t_lo = 0;
    * S0, ego stopped before t_lo (t_2 <= τ(t_lo)): p_L(t_lo) − p_stop(t_2);
    * Mlo, ego moving at t_lo > 0 (τ(t_lo) <= t_2 <= t_lo):
      p_L(t_lo) − p_brake(t_lo) − (A+D) t_2 (t_lo − t_2/2);
    * (ii) ego stops in the window after L stopped: p_l + v_l²/(2D) − p_stop(t_2)
      (the paper's −C_2 regime);
    * (i) ego still moving at t_yf (t_2 >= τ(t_yf)):
      p_L(t_yf) − p_brake(t_yf) − (A+D) t_2 (t_yf − t_2/2) (the C_1 regime),

    where p_stop(t_2) = p + v²/(2D) + k (v t_2 + A t_2²/2) and p_brake(t) =
    p + v t − D t²/2. On its t_2-interval each piece is concave or convex decreasing,
    so its first drop below m is one root of a quadratic (SPEC 5.4's closed forms,
    generalised to t_lo > 0). No bisection is needed.

    SPEC 5.4's regime (iii), the ego stopping in the window while L still moves
    (G0 + k (v_l − 2v) t_2 − (k/2)(D + 2A) t_2² = 0), never binds and is not
    evaluated: there g_L' = v_L − v_E is non-increasing up to the ego's stop and
    still v_L > 0 at it, so g_L increases on [t_lo, t_Es] and g_L(t_Es) > g_L(t_lo),
    the piece above that always drops first. (What makes the paper's C_2 optimistic
    there is the gap at the *start* of the window, which this keeps.)

    Args:
        state: (B,) states.
        t_lo: (B,) start of the window (t_in) [s].
        t_yf: (B,) end of the window, > 0 where it matters [s].
        phys: Constants.

    Returns:
        (t2, feasible): t2 (B,) the largest L-safe t_2 [s] (meaningless where not
        feasible); feasible (B,) whether braking at once (t_2 = 0) keeps the L gap
        >= :func:`accept_level` (t2 = 0 where it does so only within the guard ε).
    """
    s = state
    a, d = phys.a_x_a, phys.a_x_d
    m = phys.p_m + phys.tol
    slack = phys.tol * ROUNDING_SLACK
    k = 1.0 + a / d
    ad = a + d
    b = s.batch

    # r: first t_2 at which U < m; fail0: U(0) < m − ε. Start with the current gap,
    # the whole of g_L(t_lo) where t_lo = 0 (piece Mlo degenerates to it).
    q0 = s.xl - s.x - m  # (B,)
    below0 = (q0 < 0.0) & (t_lo <= 0.0)
    r = np.where(below0, 0.0, _INF)  # (B,)
    fail0 = below0 & (q0 < -slack)  # (B,)

    def piece(
        rows: np.ndarray | slice,
        lo: FloatB,
        hi: FloatB,
        c0: FloatB,
        c1: FloatB,
        c2: float,
        c1_nonpositive: bool,
    ) -> None:
        # One quadratic piece c0 + c1 t_2 + c2 t_2² (gap − m) on [lo, hi] of the given
        # rows: record its first drop below 0 (lo if it starts below, else the exit
        # root). Concave, or convex and decreasing, on [lo, hi]: one exit at most.
        q_lo = c0 + lo * (c1 + lo * c2)
        q_hi = c0 + hi * (c1 + hi * c2)
        below_lo = q_lo < 0.0
        drops = (below_lo | (q_hi < 0.0)) & (lo <= hi)
        if not np.any(drops):
            return
        root = _exit_root(c0, c1, c2, c1_nonpositive)
        first = np.where(below_lo, lo, np.clip(root, lo, hi))
        r[rows] = np.minimum(r[rows], np.where(drops, first, _INF))
        fail0[rows] |= drops & below_lo & (lo <= 0.0) & (q_lo < -slack)

    def rows_where(mask: BoolB) -> np.ndarray | slice | None:
        n = int(np.count_nonzero(mask))
        if n == 0:
            return None
        return slice(None) if n == b else np.flatnonzero(mask)

    p, v, pl, vl = s.x, s.vx, s.xl, s.vxl
    # (i): the ego is still moving at t_yf (all rows).
    t_es0 = v / d  # (B,) stop time when braking at once [s]
    tau_yf = (t_yf - t_es0) / k  # (B,) t_2 at which the ego stops exactly at t_yf
    piece(
        slice(None),
        np.maximum(tau_yf, 0.0),
        t_yf,
        leader_worst_position(pl, vl, t_yf, phys)
        - (p + t_yf * (v - 0.5 * d * t_yf))
        - m,
        -ad * t_yf,
        0.5 * ad,
        True,
    )
    # Mlo: the ego is still moving at t_lo > 0 (entering rows).
    ent = rows_where(t_lo > 0.0)
    if ent is not None:
        pe, ve, tl = p[ent], v[ent], t_lo[ent]
        piece(
            ent,
            np.maximum((tl - ve / d) / k, 0.0),
            tl,
            leader_worst_position(pl[ent], vl[ent], tl, phys)
            - (pe + tl * (ve - 0.5 * d * tl))
            - m,
            -ad * tl,
            0.5 * ad,
            True,
        )
    # S0, (ii): the ego can stop inside the window (v/D <= t_yf).
    stp = rows_where(t_es0 <= t_yf)
    if stp is not None:
        ps, vs, pls, vls = p[stp], v[stp], pl[stp], vl[stp]
        tl, ty, te0 = t_lo[stp], t_yf[stp], t_es0[stp]
        tls = vls / d  # L's stop time [s]
        tau_lo = (tl - te0) / k
        shift = ps + vs * vs / (2.0 * d)  # ego stop position when braking at once
        # S0: the ego stops before t_lo.
        piece(
            stp,
            np.zeros_like(ps),
            np.minimum(tau_lo, ty),
            leader_worst_position(pls, vls, tl, phys) - shift - m,
            -k * vs,
            -0.5 * k * a,
            True,
        )
        # (ii): the ego stops in the window after L has stopped.
        piece(
            stp,
            np.maximum((np.maximum(tl, tls) - te0) / k, 0.0),
            np.minimum((ty - te0) / k, ty),
            pls + vls * vls / (2.0 * d) - shift - m,
            -k * vs,
            -0.5 * k * a,
            True,
        )
    return np.minimum(r, t_yf), ~fail0


# ------------------------------------------------ follower constraint (SPEC 5.5, 5.6)


def follower_min_gap(
    state: TrafficState,
    t_lo: FloatB,
    t_yf: FloatB,
    t2: FloatB,
    aggressive: bool,
    phys: Physics,
) -> FloatB:
    """Smallest F gap p_E − p_F over [t_lo, t_yf] along the evasion (SPEC 5.5, 5.6).

    Aggressive F (paper Eq. 4, SPEC 5.5): with a_{x,f,a} >= A the gap is concave
    (g_F' = v_E − v_F constant on [0, t_2], then decreasing), so its minimum is at
    t_lo or t_yf; with a_{x,f,a} < A the vertex (v_f − v)/(A − a_{x,f,a}) on
    [0, t_2] is added.

    Cautious F (SPEC 5.6, exact): with a_{x,f,d} = D the relative speed
    w = v_E − v_F increases on [0, t_2] and keeps its sign afterwards, so g_F is
    unimodal with its minimum at t = 0 if v >= v_f, at t* = (v_f − v)/(A + D) if
    t* <= t_2, and at F's stop t_Fs = v_f/D otherwise; that time is clipped to the
    window. For a_{x,f,d} != D every breakpoint and vertex of the piecewise-quadratic
    gap is evaluated (the generic form of SPEC 5.6).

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


# ----------------------------------------------------------------- the test (SPEC 5.7)


def evasion_gaps(
    state: TrafficState,
    t_lo: FloatB,
    t_yf: FloatB,
    t2: FloatB,
    aggressive: BoolB,
    phys: Physics,
) -> tuple[FloatB, FloatB]:
    """(:func:`leader_min_gap`, :func:`follower_min_gap`) in one pass (SPEC 5.3-5.6).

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


def aggressive_mask(aggressive: BoolB | bool | np.ndarray, batch: int) -> BoolB:
    """``aggressive`` as a (B,) bool array (a scalar is broadcast)."""
    arr = np.asarray(aggressive)
    if arr.ndim == 0:
        return np.full(batch, bool(arr))
    if arr.shape != (batch,):
        raise ValueError(f"aggressive: expected shape ({batch},), got {arr.shape}")
    return arr.astype(bool, copy=False)


def safe_evasion(
    state: TrafficState, aggressive: BoolB | bool, phys: Physics
) -> EvasionResult:
    """Whether a safe evasion exists from each state (SPEC 5.7, paper section 3.3).

    The algorithm of SPEC 5.7 with the exact pieces: lateral times (SPEC 5.1), the
    largest L-safe t_2 in closed form (SPEC 5.3, 5.4), then F's constraint at that
    t_2 (paper Eq. 4 / SPEC 5.5 aggressive, SPEC 5.6 cautious), over the window
    [t_in, t_yf] in which the ego overlaps the target lane. Gaps must be >= p_m + tol
    (less the rounding guard of :data:`ROUNDING_SLACK`).

    Batches of at most :data:`SCALAR_BATCH_MAX` rows use
    :func:`safe_evasion_fast_scalar` (the same closed form on Python floats), which
    is faster there.

    Args:
        state: (B,) states.
        aggressive: (B,) or scalar: treat F as aggressive (else cautious).
        phys: Constants (a = a_y_evasion, A = a_x_a, D = a_x_d, a_x_f_a, a_x_f_d,
            p_m, tol).

    Returns:
        The per-row :class:`EvasionResult`.
    """
    if state.batch <= SCALAR_BATCH_MAX:
        return _safe_evasion_small(state, aggressive, phys)
    return safe_evasion_vectorized(state, aggressive, phys)


def safe_evasion_vectorized(
    state: TrafficState, aggressive: BoolB | bool, phys: Physics
) -> EvasionResult:
    """:func:`safe_evasion` without the small-batch scalar path (always numpy).

    Only the rows with t_yf > 0 matter (they are gathered when they are few enough
    for that to pay off); the gaps come from :func:`evasion_gaps`.
    """
    s = state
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


def robust_margin(
    state: TrafficState,
    aggressive: BoolB | bool,
    phys: Physics,
    iters: int = 60,
) -> FloatB:
    """Max over t_2 ∈ [0, t_yf] of (the smaller gap − p_m) along the evasion [m].

    A robustness measure (SPEC 9's brute force reports the same quantity): by how much
    the best-balanced evasion clears p_m. The L gap is non-increasing and the F gap
    non-decreasing in t_2 (SPEC 5.4), so the maximum of their minimum is at t_2 = 0,
    at t_2 = t_yf, or where they cross, found by bisection; each gap is the exact
    reduction of :func:`evasion_gaps`. Not used by the supervisor (it is ~20x the
    cost of :func:`safe_evasion`).

    Args:
        state: (B,) states.
        aggressive: (B,) or scalar F mode.
        phys: Constants.
        iters: Bisection steps on t_2.

    Returns:
        (B,) margin [m]; +inf where t_yf == 0. A state is safe iff it is >= tol
        (up to the rounding guard).
    """
    s = state
    aggr = aggressive_mask(aggressive, s.batch)
    _, t_yf, t_in = lateral_times(s.y, s.vy, phys)

    def gaps(t2: FloatB) -> tuple[FloatB, FloatB]:
        return evasion_gaps(s, t_in, t_yf, t2, aggr, phys)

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
    return np.asarray(np.where(t_yf > 0.0, best - phys.p_m, _INF), dtype=np.float64)


# ------------------------------------------------- the same closed form, one row at a time


def _exit_root_scalar(c0: float, c1: float, c2: float) -> float:
    sq = math.sqrt(max(c1 * c1 - 4.0 * c2 * c0, 0.0))
    if c1 < 0.0:
        return 2.0 * c0 / (sq - c1)
    return (-c1 - sq) / (2.0 * c2)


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
) -> tuple[bool, float, float, float, float, float, float, int, float, float]:
    """:func:`safe_evasion_vectorized` for one state on Python floats (same algebra).

    Returns:
        (safe, t1, t_yf, t_in, t2, t2_best, margin, reason, margin_leader,
        margin_follower), as in :class:`EvasionResult`.
    """
    a = phys.a_y_evasion
    # Lateral times (SPEC 5.1).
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
    t_yf = (vy + 2.0 * sq) / a
    t_lo = 0.0
    if t1 < 0.0:
        t_yf = 2.0 * d / (math.sqrt(max(vy * vy - 2.0 * a * d, 0.0)) - vy)
        t1 = 0.0
    elif d < 0.0:
        t_lo = -2.0 * d / (vy + math.sqrt(2.0 * r))
    # The largest L-safe t_2 (SPEC 5.4): the five pieces of t2_star.
    aa, dd = phys.a_x_a, phys.a_x_d
    m = phys.p_m + phys.tol
    slack = phys.tol * ROUNDING_SLACK
    k = 1.0 + aa / dd
    ad = aa + dd
    p, v, pl, vl = x, vx, xl, vxl
    t_es0, t_ls = v / dd, vl / dd

    def p_l(t: float) -> float:
        tau = min(t, t_ls)
        return pl + tau * (vl - 0.5 * dd * tau)

    def tau(t: float) -> float:
        return (t - t_es0) / k

    p_l_lo = p_l(t_lo)
    stop_shift = p + v * v / (2.0 * dd)
    tau_lo, tau_yf = tau(t_lo), tau(t_yf)
    lo_m = max(tau_lo, 0.0)
    pieces = (
        (0.0, min(tau_lo, t_yf), p_l_lo - stop_shift - m, -k * v, -0.5 * k * aa),
        (
            lo_m,
            t_lo,
            p_l_lo - (p + t_lo * (v - 0.5 * dd * t_lo)) - m,
            -ad * t_lo,
            0.5 * ad,
        ),
        (
            max(tau(max(t_lo, t_ls)), 0.0),
            min(tau_yf, t_yf),
            pl + vl * vl / (2.0 * dd) - stop_shift - m,
            -k * v,
            -0.5 * k * aa,
        ),
        (
            max(tau_yf, 0.0),
            t_yf,
            p_l(t_yf) - (p + t_yf * (v - 0.5 * dd * t_yf)) - m,
            -ad * t_yf,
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
    t2 = min(ex, t_yf) if feasible else 0.0
    # Gaps along the evasion with t2 (SPEC 5.3, 5.5, 5.6).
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
    f_ok = g_f >= m - slack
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


# ------------------------------------------------------ executing the evasion (SPEC 6.4)


def executed_t1(vy: FloatB, t1: FloatB, t_yf: FloatB, phys: Physics) -> FloatB:
    """End of the executed −a phase (see :func:`evasion_state`) [s].

    The lateral return "−a until t_1, then +a until v_y = 0" comes to rest at
    h(t_1) = p_y + v_y²/(2a) − a u² with u = t_1 − v_y/a >= 0. Lengthening the −a
    phase by δ = (ε/a)/(√(u² + ε/a) + u) lowers the rest height by exactly
    ε = :data:`LATERAL_MARGIN`, so the executed evasion stops at y_s − ε instead of
    on y_s. Rows with t_yf == 0 (lateral braking) are unchanged.

    Args:
        vy: (B,) lateral speed at the start [m/s].
        t1: (B,) analysed end of the −a phase [s].
        t_yf: (B,) lateral exit time [s].
        phys: Constants (a = a_y_evasion).
    """
    a, eps = phys.a_y_evasion, LATERAL_MARGIN
    u = np.maximum(t1 - vy / a, 0.0)
    delta = (eps / a) / (np.sqrt(u * u + eps / a) + u)
    return np.asarray(np.where(t_yf > 0.0, t1 + delta, t1), dtype=np.float64)


def evasion_state(
    state: TrafficState,
    t: FloatB | float,
    t1: FloatB,
    t_yf: FloatB,
    t2: FloatB,
    phys: Physics,
    ax_free: FloatB | float = 0.0,
) -> tuple[FloatB, FloatB, FloatB, FloatB]:
    """The exact ego state at time t along the executed evasion (SPEC 5.1, 5.2, 6.4).

    Laterally −a on [0, t_1'], +a on [t_1', t_e] (t_e of :func:`lateral_end_time`
    for t_1'), then 0. Where t_yf > 0 the −a phase is the analysed one lengthened by
    a tiny δ (:func:`executed_t1`, ~1e-9 s), so that the manoeuvre comes to rest
    :data:`LATERAL_MARGIN` below y_s instead of exactly on it (rounding could otherwise
    leave the ego 1e-16 m inside the target lane); this profile is never higher than
    the analysed one, so it leaves the target lane no later and the analysis covers
    it. Where t_yf == 0, t_1' = t_1 (lateral braking to v_y = 0). Longitudinally,
    where t_yf > 0, +A on [0, t_2] then −D with the speed held at 0 once stopped;
    where t_yf == 0 the constant ``ax_free`` (speed clipped at 0), as the abort of
    SPEC 6.4 keeps the planner's a_x.

    Args:
        state: (B,) states at the start of the evasion.
        t: Time since the start, scalar or (B,), >= 0 [s].
        t1: (B,) end of the −a lateral phase [s].
        t_yf: (B,) lateral exit time [s] (0 selects the ``ax_free`` rows).
        t2: (B,) end of the +A phase [s] (nan is read as 0).
        phys: Constants.
        ax_free: Longitudinal acceleration where t_yf == 0, scalar or (B,) [m/s^2].

    Returns:
        (x, vx, y, vy), each (B,).
    """
    s = state
    aa, d, ay = phys.a_x_a, phys.a_x_d, phys.a_y_evasion
    t = np.broadcast_to(np.asarray(t, dtype=np.float64), s.x.shape)
    t2 = np.nan_to_num(t2, nan=0.0)
    # Lateral, unclipped.
    t1 = executed_t1(s.vy, t1, t_yf, phys)
    t_e = lateral_end_time(s.vy, t1, phys)
    h1 = np.minimum(t, t1)
    h2 = np.clip(t - t1, 0.0, t_e - t1)
    h3 = np.maximum(t - t_e, 0.0)
    y1, vy1 = s.y + h1 * (s.vy - 0.5 * ay * h1), s.vy - ay * h1
    y2, vy2 = y1 + h2 * (vy1 + 0.5 * ay * h2), vy1 + ay * h2
    y, vy = y2 + vy2 * h3, vy2
    # Longitudinal: the accelerate-then-brake profile.
    x_ev = ego_evasion_position(s.x, s.vx, t, t2, phys)
    v2 = s.vx + aa * t2
    vx_ev = np.where(t <= t2, s.vx + aa * t, np.maximum(v2 - d * (t - t2), 0.0))
    # Longitudinal where t_yf == 0: constant ax_free, clipped at stop.
    af = np.broadcast_to(np.asarray(ax_free, dtype=np.float64), s.x.shape)
    with np.errstate(all="ignore"):
        t_stop = np.where(af < 0.0, s.vx / -af, _INF)
    h = np.minimum(t, t_stop)
    x_free = s.x + h * (s.vx + 0.5 * af * h)
    vx_free = np.maximum(s.vx + af * h, 0.0)
    free = t_yf <= 0.0
    return (
        np.where(free, x_free, x_ev),
        np.where(free, vx_free, vx_ev),
        np.asarray(y, dtype=np.float64),
        np.asarray(vy, dtype=np.float64),
    )


def evasion_command(
    state: TrafficState,
    res: EvasionResult,
    dt: float,
    phys: Physics,
    ax_free: FloatB | float = 0.0,
) -> EgoCommand:
    """One step of the evasion of ``res`` as an exact in-step command (SPEC 6.4).

    Longitudinal phases (+A until min(t2_best, dt), then −D; the integrator holds the
    speed at 0 once stopped), lateral phases (−a until min(t_1', dt), +a until
    min(t_e, dt), then 0; t_1' of :func:`executed_t1`). Where t_yf == 0 the longitudinal command is ``ax_free``
    held over the step and the lateral one brakes v_y to 0 at a (SPEC 6.4).
    Integrating it with :func:`safin.sim.dynamics.integrate_command` gives
    :func:`evasion_state` at dt exactly.

    Args:
        state: (B,) current states.
        res: :func:`safe_evasion` of ``state`` (its ``t2_best`` is used: t_2 = 0
            where no t_2 keeps the L gap).
        dt: Step [s].
        phys: Constants.
        ax_free: Longitudinal acceleration where t_yf == 0 [m/s^2].

    Returns:
        An :class:`EgoCommand` with 2 longitudinal and 3 lateral phases.
    """
    b = state.batch
    a = phys.a_y_evasion
    free = res.t_yf <= 0.0
    af = np.broadcast_to(np.asarray(ax_free, dtype=np.float64), (b,))
    t2 = np.nan_to_num(res.t2_best, nan=0.0)
    ax = np.empty((b, 2))
    ax[:, 0] = np.where(free, af, phys.a_x_a)
    ax[:, 1] = np.where(free, af, -phys.a_x_d)
    tx = np.empty((b, 2))
    tx[:, 0] = np.where(free, dt, np.minimum(t2, dt))
    tx[:, 1] = dt
    t1 = executed_t1(state.vy, res.t1, res.t_yf, phys)
    t_e = lateral_end_time(state.vy, t1, phys)
    ay = np.empty((b, 3))
    ay[:, 0], ay[:, 1], ay[:, 2] = -a, a, 0.0
    ty = np.empty((b, 3))
    ty[:, 0] = np.minimum(t1, dt)
    ty[:, 1] = np.minimum(t_e, dt)
    ty[:, 2] = dt
    return EgoCommand(ax=ax, tx=tx, ay=ay, ty=ty)


# ------------------------------------------------- inside one planner step (SPEC 6)


def _overlap_window(
    y: FloatB, vy: FloatB, ay: FloatB, dt: float, phys: Physics
) -> tuple[FloatB, FloatB]:
    """Hull [s_a, s_b] of the closure of {s ∈ [0, dt] : p_y(s) > y_s}.

    For p_y(s) = y + v_y s + a_y s²/2. Empty where s_a > s_b. Taking the closure (an
    end on y_s counts) is conservative.
    """
    c = y - phys.y_s
    q_dt = c + dt * (vy + 0.5 * ay * dt)
    in0, in1 = c >= 0.0, q_dt >= 0.0
    # Roots of a_y/2 s² + v_y s + c, in the cancellation-free form q/A and c/q with
    # q = −(v_y + sign(v_y) √disc)/2 (also right for a_y == 0: q/A = ±inf).
    disc = vy * vy - 2.0 * ay * c
    real = disc >= 0.0
    q = -0.5 * (vy + np.copysign(np.sqrt(np.maximum(disc, 0.0)), vy))
    with np.errstate(all="ignore"):
        r1 = q / (0.5 * ay)
        r2 = c / q
    ok1 = real & (r1 >= 0.0) & (r1 <= dt)
    ok2 = real & (r2 >= 0.0) & (r2 <= dt)
    first = np.minimum(np.where(ok1, r1, _INF), np.where(ok2, r2, _INF))
    last = np.maximum(np.where(ok1, r1, -_INF), np.where(ok2, r2, -_INF))
    s_a = np.where(in0, 0.0, first)
    s_b = np.where(in1, dt, last)
    return np.asarray(s_a, dtype=np.float64), np.asarray(s_b, dtype=np.float64)


def step_min_gap(
    state: TrafficState,
    ax: FloatB,
    ay: FloatB,
    aggressive: BoolB | bool,
    dt: float,
    phys: Physics,
) -> FloatB:
    """Smallest worst-case gap minus p_m inside one step of held (a_x, a_y) [m].

    The continuous-time complement of SPEC 6's check on the predicted next state:
    over the part of [0, dt] in which the ego overlaps the target lane (the hull of
    {p_y(s) > y_s}), with the ego holding (a_x, a_y) (speed clipped at 0), L braking
    at D and F at its mode's worst case (SPEC 5.2). Each gap is piecewise quadratic
    with a continuous derivative (the relative speed, piecewise linear), so its
    minimum lies at the window ends, at a stop, or where the relative speed crosses
    0; all are evaluated.

    Args:
        state: (B,) states at the start of the step.
        ax: (B,) held ego longitudinal acceleration [m/s^2].
        ay: (B,) held ego lateral acceleration [m/s^2].
        aggressive: (B,) or scalar F mode.
        dt: Step [s].
        phys: Constants.

    Returns:
        (B,) smallest gap − p_m over the overlap [m]; +inf where the ego stays out of
        the target lane during the step.
    """
    s = state
    aggr = aggressive_mask(aggressive, s.batch)
    d = phys.a_x_d
    s_a, s_b = _overlap_window(s.y, s.vy, ay, dt, phys)
    empty = s_a > s_b
    s_a = np.where(empty, 0.0, s_a)
    s_b = np.where(empty, 0.0, s_b)
    acc_f = np.where(aggr, phys.a_x_f_a, -phys.a_x_f_d)  # (B,) F's worst case

    def pos(p: FloatB, v: FloatB, a: FloatB | float, t: FloatB) -> FloatB:
        # Constant a, the speed held at 0 once it reaches it.
        with np.errstate(all="ignore"):
            t_s = np.where(np.asarray(a) < 0.0, v / -np.asarray(a), _INF)
        h = np.minimum(t, t_s)
        return np.asarray(p + h * (v + 0.5 * a * h), dtype=np.float64)

    def clip(t: FloatB) -> FloatB:
        t = np.nan_to_num(t, nan=0.0, posinf=0.0, neginf=0.0)
        return np.asarray(np.minimum(np.maximum(t, s_a), s_b), dtype=np.float64)

    with np.errstate(all="ignore"):
        t_es = np.where(ax < 0.0, s.vx / -ax, _INF)  # ego stop
        t_ls = s.vxl / d  # L stop
        t_fs = np.where(acc_f < 0.0, s.vxf / -acc_f, _INF)  # F stop
        w_l = (s.vxl - s.vx) / (ax + d)  # v_L = v_E while both move
        w_f = (s.vxf - s.vx) / (ax - acc_f)  # v_E = v_F while both move
    cands = [s_a, s_b, clip(t_es), clip(t_ls), clip(t_fs), clip(w_l), clip(w_f)]
    g = np.full(s.batch, _INF)
    for t in cands:
        p_e = pos(s.x, s.vx, ax, t)
        p_l = pos(s.xl, s.vxl, -d, t)
        p_f = pos(s.xf, s.vxf, acc_f, t)
        g = np.minimum(g, np.minimum(p_l - p_e, p_e - p_f))
    return np.asarray(np.where(empty, _INF, g - phys.p_m), dtype=np.float64)


def step_check_needed(
    state: TrafficState,
    nxt: TrafficState,
    ay: FloatB,
    aggressive: BoolB,
    dt: float,
    phys: Physics,
) -> BoolB:
    """Rows whose in-step minimum gap may lie below the two verified ends (SPEC 6).

    At s = 0 (if overlapping) the gaps are those of the current, already verified
    state; at s = dt (if overlapping) :func:`safe_evasion` of the predicted state
    checks them. A gap can be smaller in between only if its derivative (the
    relative speed, continuous and piecewise linear; see :func:`step_min_gap`) turns
    from negative to non-negative inside the step, or if the overlap begins or ends
    inside the step. Only these rows need :func:`step_min_gap`.

    Args:
        state: (B,) states at the start of the step.
        nxt: (B,) worst-case predicted states at its end (L braking at D, F at its
            mode's worst case, the ego with the candidate).
        ay: (B,) held lateral acceleration [m/s^2].
        aggressive: (B,) F mode (unused: ``nxt`` already holds F's worst case).
        dt: Step [s].
        phys: Constants.
    """
    del aggressive
    ys = phys.y_s
    in0, in1 = state.y > ys, nxt.y > ys
    with np.errstate(all="ignore"):
        s_top = np.where(ay < 0.0, -state.vy / ay, -1.0)  # time of the highest p_y
        y_top = state.y - state.vy * state.vy / (2.0 * np.where(ay < 0.0, ay, -1.0))
    bump = (s_top > 0.0) & (s_top < dt) & (y_top > ys)
    boundary = (in0 != in1) | (~in0 & ~in1 & bump)
    turn_l = (state.vxl - state.vx < 0.0) & (nxt.vxl - nxt.vx >= 0.0)
    turn_f = (state.vx - state.vxf < 0.0) & (nxt.vx - nxt.vxf >= 0.0)
    return np.asarray(boundary | ((in0 | in1) & (turn_l | turn_f)), dtype=bool)


def predict_worst(
    state: TrafficState,
    ax: FloatB,
    ay: FloatB,
    aggressive: BoolB,
    dt: float,
    phys: Physics,
) -> TrafficState:
    """The state after dt with the ego holding (a_x, a_y) and L, F at their worst (SPEC 6).

    L brakes at D (clipped at stop); F accelerates at a_{x,f,a} (aggressive) or brakes
    at a_{x,f,d} (cautious, clipped at stop). The ego's longitudinal speed is clipped
    at 0 (SPEC 2.1).
    """
    s = state
    x, vx = integrate_clipped(s.x, s.vx, ax, dt)
    y, vy = integrate(s.y, s.vy, ay, dt)
    xl, vxl = integrate_clipped(s.xl, s.vxl, np.full(s.batch, -phys.a_x_d), dt)
    acc_f = np.where(aggressive, phys.a_x_f_a, -phys.a_x_f_d)
    xf, vxf = integrate_clipped(s.xf, s.vxf, acc_f, dt)
    return TrafficState(x, y, vx, vy, xl, vxl, xf, vxf)
