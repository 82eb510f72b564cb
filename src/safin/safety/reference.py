"""Plain-Python scalar references of the safe-evasion analysis (SPEC 5, 9).

Two analyses, one state at a time, with the ``math`` module and loops only:

* :func:`safe_evasion_scalar`: the *exact* analysis of SPEC 5 computed in a way that
  shares no algebra with :mod:`safin.safety.evasion`. The smallest gap over a window
  is found generically (the gap's derivative is the piecewise-linear relative speed;
  its minima lie at the window ends or where the relative speed turns from − to +),
  and the largest L-safe t_2 by bisection on that minimum, which is monotone in t_2
  (SPEC 5.4 "Fallback"). It is slow (~1 ms a state) and used by the tests for the
  batched == scalar equivalence.
* :func:`paper_safe_evasion_scalar`: the *paper-faithful* variant of SPEC 9: C_1/C_2
  (paper Eqs. 'leading vehicle brakes'), t_2 from them (SPEC 5.4 paper formulas),
  then Eq. 4 for an aggressive F and its naive analogue for a cautious F (the
  constraint evaluated at t_yf only). It is known to be unsound for a cautious F.

Both use the same tolerance as the exact analysis: t_2 aims the L gap at p_m + tol and
gaps are accepted from :func:`~safin.safety.evasion.accept_level` (p_m + tol less the
rounding guard).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from safin.config import Physics
from safin.safety.evasion import EvasionResult, Violation, accept_level, aggressive_mask
from safin.safety.own_leader import P_LATERAL_GUARD, own_lane_level
from safin.sim.state import STATE_FIELDS, TrafficState
from safin.types import BoolB

__all__ = [
    "ScalarEvasion",
    "lateral_times_scalar",
    "leader_min_gap_scalar",
    "own_lane_entry_scalar",
    "own_leader_min_gap_scalar",
    "paper_safe_evasion",
    "paper_safe_evasion_scalar",
    "safe_evasion_reference",
    "safe_evasion_scalar",
]

_Motion = Callable[[float], tuple[float, float]]
"""t -> (position [m], speed [m/s])."""


@dataclass(frozen=True, slots=True)
class ScalarEvasion:
    """One row of :class:`~safin.safety.evasion.EvasionResult` (same meanings)."""

    safe: bool
    t1: float
    t_yf: float
    t_in: float
    t2: float
    t2_best: float
    margin: float
    reason: int
    margin_leader: float
    margin_follower: float
    margin_own_leader: float = math.inf


# ----------------------------------------------------------------------- kinematics


def lateral_times_scalar(
    y: float, vy: float, phys: Physics
) -> tuple[float, float, float]:
    """(t_1, t_yf, t_in) of SPEC 5.1 for one state, by cases [s]."""
    a = phys.a_y_evasion
    d = y - phys.y_s
    if d <= 0.0 and vy <= 0.0:  # case 1: out of the target lane, moving away
        return 0.0, 0.0, 0.0
    r = 0.5 * vy * vy + a * d
    if r < 0.0:  # case 2: lateral braking stops short of y_s
        return vy / a, 0.0, 0.0
    t1 = (vy + math.sqrt(r)) / a
    if t1 < 0.0:  # case 3: +a only, cross y_s moving down
        return 0.0, (-vy - math.sqrt(max(vy * vy - 2.0 * a * d, 0.0))) / a, 0.0
    t_yf = (vy + 2.0 * math.sqrt(r)) / a
    t_in = 0.0
    if d < 0.0:  # entering: first upward crossing of y_s during the −a phase
        t_in = (vy - math.sqrt(max(vy * vy + 2.0 * a * d, 0.0))) / a
    return t1, t_yf, t_in


def _ego(p: float, v: float, t2: float, phys: Physics) -> _Motion:
    """+A on [0, t_2], then −D until stopped (SPEC 5.2)."""
    aa, d = phys.a_x_a, phys.a_x_d
    v2 = v + aa * t2
    p2 = p + v * t2 + 0.5 * aa * t2 * t2
    t_es = t2 + v2 / d

    def motion(t: float) -> tuple[float, float]:
        if t <= t2:
            return p + v * t + 0.5 * aa * t * t, v + aa * t
        if t < t_es:
            h = t - t2
            return p2 + v2 * h - 0.5 * d * h * h, v2 - d * h
        return p2 + v2 * v2 / (2.0 * d), 0.0

    return motion


def _braking(p: float, v: float, decel: float) -> _Motion:
    """Braking at ``decel`` from t = 0 until stopped."""
    t_s = v / decel

    def motion(t: float) -> tuple[float, float]:
        if t < t_s:
            return p + v * t - 0.5 * decel * t * t, v - decel * t
        return p + v * v / (2.0 * decel), 0.0

    return motion


def _accelerating(p: float, v: float, acc: float) -> _Motion:
    def motion(t: float) -> tuple[float, float]:
        return p + v * t + 0.5 * acc * t * t, v + acc * t

    return motion


def _min_gap(
    front: _Motion, back: _Motion, t_lo: float, t_hi: float, kinks: Sequence[float]
) -> float:
    """Minimum over [t_lo, t_hi] of front − back, exactly, for piecewise-quadratic motion.

    The gap's derivative w = v_front − v_back is continuous and linear between the
    ``kinks`` (the times at which either acceleration changes); the gap's minima lie
    at the window ends or where w turns from negative to positive.
    """
    pts = sorted({t_lo, t_hi, *(k for k in kinks if t_lo < k < t_hi)})
    cands = list(pts)
    for b0, b1 in itertools.pairwise(pts):
        w0 = front(b0)[1] - back(b0)[1]
        w1 = front(b1)[1] - back(b1)[1]
        if w0 < 0.0 < w1:
            cands.append(b0 + (b1 - b0) * (-w0) / (w1 - w0))
    return min(front(t)[0] - back(t)[0] for t in cands)


def leader_min_gap_scalar(
    p: float,
    v: float,
    pl: float,
    vl: float,
    t_lo: float,
    t_hi: float,
    t2: float,
    phys: Physics,
) -> float:
    """Smallest p_L − p_E over [t_lo, t_hi] along the evasion with t_2 (generic) [m]."""
    d = phys.a_x_d
    t_es = t2 + (v + phys.a_x_a * t2) / d
    return _min_gap(
        _braking(pl, vl, d), _ego(p, v, t2, phys), t_lo, t_hi, (t2, t_es, vl / d)
    )


def _follower_min_gap_scalar(
    p: float,
    v: float,
    pf: float,
    vf: float,
    t_lo: float,
    t_hi: float,
    t2: float,
    aggressive: bool,
    phys: Physics,
) -> float:
    t_es = t2 + (v + phys.a_x_a * t2) / phys.a_x_d
    kinks: tuple[float, ...]
    if aggressive:
        back, kinks = _accelerating(pf, vf, phys.a_x_f_a), (t2, t_es)
    else:
        back = _braking(pf, vf, phys.a_x_f_d)
        kinks = (t2, t_es, vf / phys.a_x_f_d)
    return _min_gap(_ego(p, v, t2, phys), back, t_lo, t_hi, kinks)


# ------------------------------------------------------------ exact, by brute algebra


def own_lane_entry_scalar(y: float, vy: float, phys: Physics) -> float:
    """Start t_P of the window in which the evasion overlaps the original lane [s].

    Generic: the lateral return (−a until t_1, then +a until v_y = 0, then at rest)
    is evaluated piece by piece and its descending crossing of y_P + guard (the
    level of :mod:`safin.safety.own_leader`) is found by bisection; 0 where the ego
    starts at or below it (the hull of the overlap).
    """
    h = own_lane_level(phys) + P_LATERAL_GUARD
    if y <= h:
        return 0.0
    a = phys.a_y_evasion
    t1, _, _ = lateral_times_scalar(y, vy, phys)
    y1, v1 = y + vy * t1 - 0.5 * a * t1 * t1, vy - a * t1
    t_e = t1 + max(-v1, 0.0) / a

    def height(t: float) -> float:
        if t <= t1:
            return y + vy * t - 0.5 * a * t * t
        u = min(t, t_e) - t1
        return y1 + v1 * u + 0.5 * a * u * u

    lo, hi = min(max(vy, 0.0) / a, t1), t_e  # apex (above h), end (at y_s < h)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if height(mid) > h:
            lo = mid
        else:
            hi = mid
    return lo


def own_leader_min_gap_scalar(
    p: float, v: float, pp: float, vp: float, t_lo: float, t2: float, phys: Physics
) -> float:
    """Smallest p_P − p_E over [t_lo, ∞) along the evasion with t_2 (generic) [m].

    P brakes at D until it stops; after both have stopped the gap is constant, so
    the window is cut there.
    """
    d = phys.a_x_d
    t_es = t2 + (v + phys.a_x_a * t2) / d
    t_end = max(t_es, vp / d, t_lo) + 1.0
    return _min_gap(
        _braking(pp, vp, d), _ego(p, v, t2, phys), t_lo, t_end, (t2, t_es, vp / d)
    )


def safe_evasion_scalar(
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
    own_leader: tuple[float, float] | None = None,
) -> ScalarEvasion:
    """The exact analysis of SPEC 5 for one state, by bisection over t_2 (SPEC 5.4).

    ``own_leader`` = (p_P, v_P) adds the own-lane leader P: the evasion must also
    keep p_P − p_E >= p_m + tol over [t_P, ∞) (:func:`own_lane_entry_scalar`) with
    P braking at D; the bisection runs on min(L gap, P gap), non-increasing in t_2,
    and a state out of the target lane (t_yf = 0) is safe iff braking at once keeps
    the P gap.

    Args:
        x: Ego position [m].
        y: Ego lateral position [m].
        vx: Ego speed [m/s].
        vy: Ego lateral speed [m/s].
        xl: L position [m].
        vxl: L speed [m/s].
        xf: F position [m].
        vxf: F speed [m/s].
        aggressive: Treat F as aggressive (else cautious).
        phys: Constants.
        own_leader: (p_P [m], v_P [m/s]) of the own-lane leader P, or None.
    """
    t1, t_yf, t_in = lateral_times_scalar(y, vy, phys)
    m = phys.p_m + phys.tol
    m_acc = accept_level(phys)
    t_p = own_lane_entry_scalar(y, vy, phys) if own_leader is not None else 0.0

    def u_p(t2: float) -> float:
        if own_leader is None:
            return math.inf
        return own_leader_min_gap_scalar(x, vx, *own_leader, t_p, t2, phys)

    if t_yf <= 0.0:
        g_p = u_p(0.0)
        ok = g_p >= m_acc
        return ScalarEvasion(
            ok, t1, 0.0, 0.0, 0.0 if ok else math.nan, 0.0, g_p - phys.p_m,
            0 if ok else int(Violation.OWN_LEADER), math.inf, math.inf,
            g_p - phys.p_m,
        )  # fmt: skip

    def u_l(t2: float) -> float:
        return leader_min_gap_scalar(x, vx, xl, vxl, t_in, t_yf, t2, phys)

    def u(t2: float) -> float:
        return min(u_l(t2), u_p(t2))

    u0 = u(0.0)
    feasible = u0 >= m_acc
    feas_l, feas_p = u_l(0.0) >= m_acc, u_p(0.0) >= m_acc
    if not feasible or u0 < m:
        t2 = 0.0
    elif u(t_yf) >= m:
        t2 = t_yf
    else:
        lo, hi = 0.0, t_yf  # u(lo) >= m > u(hi); u is non-increasing in t_2
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            if u(mid) >= m:
                lo = mid
            else:
                hi = mid
        t2 = lo
    g_l = u_l(t2)
    g_p = u_p(t2)
    g_f = _follower_min_gap_scalar(x, vx, xf, vxf, t_in, t_yf, t2, aggressive, phys)
    f_ok = g_f >= m_acc
    reason = (
        (0 if feas_l else int(Violation.LEADER))
        | (0 if f_ok else int(Violation.FOLLOWER))
        | (0 if feas_p else int(Violation.OWN_LEADER))
    )
    safe = feasible and f_ok
    return ScalarEvasion(
        safe,
        t1,
        t_yf,
        t_in,
        t2 if safe else math.nan,
        t2,
        min(g_l, g_f, g_p) - phys.p_m,
        reason,
        g_l - phys.p_m,
        g_f - phys.p_m,
        g_p - phys.p_m,
    )


# ------------------------------------------------------------------- paper-faithful


def paper_safe_evasion_scalar(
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
) -> ScalarEvasion:
    """The paper-faithful analysis of SPEC 9 for one state (known unsound if cautious).

    Window [0, t_yf] (the paper has no t_in). L (paper Eqs. 'leading vehicle
    brakes'): if v_l >= v, braking alone is safe iff p_l − p >= p_m; otherwise C_1
    (t_xf = v/D >= t_yf) or C_2 (t_xf < t_yf) must be < 0. In both cases t_2 comes
    from the same regime: t_2 = t_yf − √(t_yf² + 2C_1/(A+D)) (t_yf if the radicand is
    negative) or t_2 = (−v + √(v² − 2AD C_2/(A+D)))/A, clipped to [0, t_yf]
    (SPEC 5.4 paper formulas; for v_l >= v the paper gives no t_2, and this use of
    them is the optimistic reading that SPEC 9 measured). F: paper Eq. 4 at t_yf with +a_{x,f,a} t_yf²/2 (aggressive), or the
    naive analogue with −a_{x,f,d} t_yf²/2 and no stop of F (cautious). The current
    gaps are also required where the ego is in the target lane. p_m is replaced by
    p_m + tol throughout, as in the exact analysis.
    """
    t1, t_yf, _ = lateral_times_scalar(y, vy, phys)
    if t_yf <= 0.0:
        return ScalarEvasion(
            True, t1, 0.0, 0.0, 0.0, 0.0, math.inf, 0, math.inf, math.inf
        )
    aa, d = phys.a_x_a, phys.a_x_d
    pm, m = phys.p_m, phys.p_m + phys.tol
    p, v, pl, vl, pf, vf = x, vx, xl, vxl, xf, vxf
    T = t_yf
    ml: list[float] = []  # L gaps − p_m [m]
    mf: list[float] = []  # F gaps − p_m [m]
    in_target = y > phys.y_s
    if in_target:
        ml.append(pl - p - pm)
    if v / d >= T:
        if vl / d < T:
            c1 = p - pl + v * T - 0.5 * d * T * T - vl * vl / (2.0 * d) + m
        else:
            c1 = p - pl + (v - vl) * T + m
        rad = T * T + 2.0 * c1 / (aa + d)
        t2 = T - math.sqrt(rad) if rad >= 0.0 else T
        c = c1
    else:
        c2 = p - pl + v * v / (2.0 * d) - vl * vl / (2.0 * d) + m
        rad = v * v - 2.0 * aa * d * c2 / (aa + d)
        t2 = (-v + math.sqrt(max(rad, 0.0))) / aa
        c = c2
    if vl >= v:  # "the ego can prevent collisions ... if it decelerates"
        l_ok = pl - p >= m
        ml.append(pl - p - pm)
    else:
        l_ok = c < 0.0
        ml.append(-c + m - pm)
    if in_target and pl - p < m:
        l_ok = False
    if not l_ok:
        t2 = 0.0
    t2 = min(max(t2, 0.0), T)
    v2 = v + aa * t2
    p2 = p + v * t2 + 0.5 * aa * t2 * t2
    if t2 + v2 / d < T:
        p_e = p2 + v2 * v2 / (2.0 * d)
    else:
        p_e = p2 + v2 * (T - t2) - 0.5 * d * (T - t2) ** 2
    if aggressive:
        p_f = pf + vf * T + 0.5 * phys.a_x_f_a * T * T
    else:
        p_f = pf + vf * T - 0.5 * phys.a_x_f_d * T * T
    g_f = p_e - p_f
    f_ok = g_f >= m
    mf.append(g_f - pm)
    if in_target:
        f_ok = f_ok and p - pf >= m
        mf.append(p - pf - pm)
    reason = (0 if l_ok else int(Violation.LEADER)) | (
        0 if f_ok else int(Violation.FOLLOWER)
    )
    safe = l_ok and f_ok
    return ScalarEvasion(
        safe,
        t1,
        T,
        0.0,
        t2 if safe else math.nan,
        t2,
        min(ml + mf),
        reason,
        min(ml),
        min(mf),
    )


# ----------------------------------------------------------------- batch wrappers


def _pack(rows: list[ScalarEvasion], with_p: bool = False) -> EvasionResult:
    def col(name: str) -> np.ndarray:
        return np.array([getattr(r, name) for r in rows], dtype=np.float64)

    return EvasionResult(
        safe=np.array([r.safe for r in rows], dtype=bool),
        t1=col("t1"),
        t_yf=col("t_yf"),
        t_in=col("t_in"),
        t2=col("t2"),
        t2_best=col("t2_best"),
        margin=col("margin"),
        reason=np.array([r.reason for r in rows], dtype=np.uint8),
        margin_leader=col("margin_leader"),
        margin_follower=col("margin_follower"),
        margin_own_leader=col("margin_own_leader") if with_p else None,
    )


def _loop(
    fn: Callable[..., ScalarEvasion],
    state: TrafficState,
    aggressive: BoolB | bool,
    phys: Physics,
) -> EvasionResult:
    aggr = aggressive_mask(aggressive, state.batch).tolist()
    cols = [getattr(state, f).tolist() for f in STATE_FIELDS]
    if state.xp is None:
        rows = [fn(*row, ag, phys) for *row, ag in zip(*cols, aggr, strict=True)]
        return _pack(rows)
    assert state.vxp is not None
    p_rows = [
        (xp, vp) if hp else None
        for xp, vp, hp in zip(
            state.xp.tolist(), state.vxp.tolist(), state.p_mask().tolist(), strict=True
        )
    ]
    rows = [
        fn(*row, ag, phys, own_leader=pr)
        for *row, ag, pr in zip(*cols, aggr, p_rows, strict=True)
    ]
    return _pack(rows, with_p=True)


def safe_evasion_reference(
    state: TrafficState, aggressive: BoolB | bool, phys: Physics
) -> EvasionResult:
    """:func:`safe_evasion_scalar` over a batch (slow; for tests)."""
    return _loop(safe_evasion_scalar, state, aggressive, phys)


def paper_safe_evasion(
    state: TrafficState, aggressive: BoolB | bool, phys: Physics
) -> EvasionResult:
    """:func:`paper_safe_evasion_scalar` over a batch."""
    return _loop(paper_safe_evasion_scalar, state, aggressive, phys)
