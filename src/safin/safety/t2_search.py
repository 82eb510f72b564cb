"""The leader constraint and the largest safe t_2 of the evasion, in closed form.

t_2 ends the evasion's +A phase. The leader gap along the evasion is non-increasing in
t_2 and the follower gap non-decreasing, so the best evasion uses the largest t_2 that
keeps the leader gap at p_m + tol (:func:`t2_star`), found exactly from the quadratic
pieces of :func:`leader_min_gap` (the paper's C_1 and C_2 regimes and the regime the
paper's C_2 misses, where the ego stops while L still moves).
"""

from __future__ import annotations

import numpy as np

from safin.config import Physics
from safin.safety.verdict import ROUNDING_SLACK
from safin.safety.worst_case import ego_evasion_position, leader_worst_position
from safin.sim.state import TrafficState
from safin.types import BoolB, FloatB

__all__ = ["leader_min_gap", "t2_star"]

_INF = np.inf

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
