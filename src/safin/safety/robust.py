"""The safe-evasion guarantee under reaction latency and bounded perception error.

The analysis of :mod:`safin.safety.evasion` assumes that the ego's command acts at once
and that L's and F's states are known exactly. This module lifts it to a world with a
reaction latency τ = ``phys.latency`` (a command decided at t acts from t + τ; the n =
τ/δt commands already sent hold until then) and measured states of L and F whose truth
lies within ±``err_x`` (positions) and ±``err_v`` (speeds) of the measurement. The
ego's own state (its odometry) is assumed exact.

**Worst corner (proof by monotonicity).** Let the true state of L be (p_l, v_l) in the
box [p̂_l ± e_x] × [v̂_l ± e_v] (speeds >= 0) and that of F (p_f, v_f) in its box. The
worst-case motions of the analysis are

    p_L(t) = p_l + v_l τ_L − D τ_L²/2,  τ_L = min(t, v_l/D)            (L brakes at D)
    p_F(t) = p_f + v_f t + a_{x,f,a} t²/2                             (F aggressive)
    p_F(t) = p_f + v_f τ_F − a_{x,f,d} τ_F²/2,  τ_F = min(t, v_f/a_{x,f,d})  (cautious)

Each is non-decreasing in the start position (∂/∂p = 1) and in the start speed
(∂p_L/∂v_l = τ_L >= 0 on both branches: t where still moving, v_l/D after the stop;
likewise for F; the aggressive one has ∂/∂v_f = t >= 0), pointwise in t. The ego's
motion (through the committed commands, then the evasion with any t_2) does not
depend on L or F, and neither does the lateral window [t_in, t_yf] in which the gaps
count. Hence, pointwise in t and in t_2, the L gap p_L(t) − p_E(t; t_2) is smallest at
the box's *lower* corner of L (p̂_l − e_x, max(v̂_l − e_v, 0)) and the F gap
p_E(t; t_2) − p_F(t) smallest at the *upper* corner of F (p̂_f + e_x, v̂_f + e_v). So
the set of t_2 whose evasion keeps both gaps >= p_m + tol at the corner is a subset
of that set for every true state in the box (the feasible t_2 set shrinks
monotonically towards the corner), and a state judged safe at the corner is safe for
every state in the box, with the same t_2 (:func:`worst_corner`).

**Latency.** With the commands C_1..C_n committed over [t, t + τ), the ego's state at
t + τ is known exactly (integrate C_1..C_n), and L and F at their worst case over
[t, t + τ] from the corner give componentwise bounds (L: lower, F: upper) on their true
states at t + τ: a vehicle whose acceleration is >= −D is at every later time at or
ahead of, and at least as fast as, the one braking at D from a state at or behind it
(and symmetrically for F with a_{x,f,a}). By the same monotonicity, the evasion found
from the predicted state P(t) = (ego at t + τ, L and F at their worst at t + τ) is
safe for the true state at t + τ (:func:`predict_through`). The supervisor therefore
runs the unchanged analysis on P(t): a candidate for [t + τ, t + τ + δt] is accepted
when, held for δt from P(t), it keeps a safe evasion and the in-step gaps; else it
aborts with the evasion of P(t), which starts executing exactly at t + τ.

**Induction.** The invariant at t is "P(t) has a safe evasion" (the gaps over
[t, t + τ] along C_1..C_n were checked when those commands were accepted). At t + δt
the committed commands are C_2..C_n, u (u the decision at t), and the supervisor's
corner is at least as favourable as the one-step worst-case prediction from the
corner at t, because it intersects the new measurement box with that prediction
(:class:`IntervalObserver`: the lower bound of L is max(measured − e, previous lower
bound braked at D for δt), the upper bound of F min(measured + e, previous upper
bound accelerated at a_{x,f,a})). The worst case is a semigroup (braking for τ after
braking for δt is braking for τ + δt), so P(t + δt) is componentwise at least as
favourable as the state one step of u after P(t), which has a safe evasion (u was
accepted, or u is the first step of P(t)'s evasion, whose continuation is safe). By
monotonicity P(t + δt) has a safe evasion: the abort decided at any t executes
exactly from t + τ. Without the observer a fresh measurement could place the corner
up to 2 e_x behind the prediction and break the induction.

The base case is the initial state with its initial queue (τ/δt holds of a_x = a_y =
0 in the simulator): it must have the property, as the initial state must for τ = 0;
an ego that starts in its own lane at rest laterally does.

**The own-lane leader P** (docs/method.md §5.9), where present, is measured like L:
its truth (p_P, v_P) lies in [p̂_P ± e_x] × [v̂_P ± e_v] (speeds >= 0). Its worst case
brakes at D like L's,

    p_P(t) = p_P + v_P τ_P − D τ_P²/2,  τ_P = min(t, v_P/D)             (P brakes at D)

non-decreasing in p_P and v_P pointwise in t by the argument above (∂/∂p = 1,
∂/∂v_P = τ_P >= 0); the ego's motion and the original-lane window [t_P, ∞) of
:mod:`safin.safety.own_leader` do not depend on P. So, pointwise in t and t_2, the
P gap p_P(t) − p_E(t; t_2) is smallest at P's *lower* corner (p̂_P − e_x,
max(v̂_P − e_v, 0)), exactly as L's, and the set of safe t_2 at the corner of the
whole box (L lower, F upper, P lower) is a subset of that set for every true state
in it (:func:`worst_corner`). Over [t, t + τ] P brakes at D from its corner
alongside L (:func:`predict_through`: a lower bound of the true P at t + τ, by the
semigroup argument below), and its gap is checked over every committed step in
which the ego reaches the original lane (:func:`committed_own_leader_ok`,
conservatively over the whole step). The observer carries P's lower bound like
L's (max(measured − e, previous lower bound braked at D for δt)), so the induction
below covers P unchanged: P(t + δt) is at least as favourable in P's components
too.

The assumptions are those of the analysis (L brakes at most at D, F accelerates at
most at a_{x,f,a}, or the cautious bound when the assessment is relied on) plus the
error bounds. The assessment is made robust too (:class:`RobustAssessment`). With
τ = 0 and no errors every function here reduces to the plain analysis.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safin.config import Physics
from safin.safety.assessment import AlwaysAggressive, Learned, classify
from safin.safety.evasion import SCALAR_BATCH_MAX, safe_evasion, step_min_gap
from safin.safety.evasion_scalar import evasion_result_of_rows, safe_evasion_fast_scalar
from safin.safety.own_leader import (
    P_LATERAL_GUARD,
    own_lane_level,
    own_leader_step_min_gap,
)
from safin.safety.supervisor import Supervisor
from safin.safety.verdict import EvasionResult, aggressive_mask
from safin.sim.dynamics import hold_command, integrate_clipped, integrate_command
from safin.sim.state import STATE_FIELDS, Observation, TrafficState
from safin.types import BoolB, EgoCommand, FloatB, PlanStep

__all__ = [
    "IntervalObserver",
    "RobustAssessment",
    "RobustSupervisor",
    "RobustVerdict",
    "box_corners",
    "committed_own_leader_ok",
    "hold_commands",
    "own_lane_step_overlap",
    "predict_through",
    "robust_safe_evasion",
    "worst_corner",
]


def worst_corner(state: TrafficState, phys: Physics) -> TrafficState:
    """The corner of the perception box the analysis must assume (docs/method.md §5.9).

    L at its lower corner (p̂_l − e_x, max(v̂_l − e_v, 0)), F at its upper corner
    (p̂_f + e_x, v̂_f + e_v), the own-lane leader P, where the state has one, at
    its lower corner (p̂_P − e_x, max(v̂_P − e_v, 0)) like L (module docstring: the
    gaps to L and P are smallest there, F's at its upper corner); the ego unchanged
    (its state is exact). ``has_p`` is kept.

    Args:
        state: (B,) measured states.
        phys: Constants (err_x, err_v).
    """
    ex, ev = phys.err_x, phys.err_v
    if ex == 0 and ev == 0:
        return state
    out = state.replace(
        xl=state.xl - ex,
        vxl=np.maximum(state.vxl - ev, 0.0),
        xf=state.xf + ex,
        vxf=state.vxf + ev,
    )
    if state.xp is not None and state.vxp is not None:
        out = out.replace(xp=state.xp - ex, vxp=np.maximum(state.vxp - ev, 0.0))
    return out


def own_lane_step_overlap(
    y: FloatB, vy: FloatB, ay: FloatB, dt: float, phys: Physics
) -> BoolB:
    """Rows whose ego reaches the original lane inside one step of held a_y.

    docs/method.md §5.9: p_y(s) = p_y + v_y s + a_y s²/2 on [0, dt] is at or below
    y_P + :data:`~safin.safety.own_leader.P_LATERAL_GUARD` (y_P = w_l − y_s, the
    level of :func:`~safin.safety.own_leader.own_lane_level`) at s = 0, at s = dt,
    or at its lowest point s = −v_y/a_y where a_y > 0 and that lies inside the step.

    Args:
        y: (B,) lateral position at the start of the step [m].
        vy: (B,) lateral speed [m/s].
        ay: (B,) held lateral acceleration [m/s^2].
        dt: Step [s].
        phys: Constants (w_l, w_v).
    """
    h = own_lane_level(phys) + P_LATERAL_GUARD
    y1 = y + vy * dt + 0.5 * ay * dt * dt
    with np.errstate(all="ignore"):
        s_bot = np.where(ay > 0.0, -vy / ay, -1.0)
        y_bot = y - vy * vy / (2.0 * np.where(ay > 0.0, ay, 1.0))
    dip = (s_bot > 0.0) & (s_bot < dt) & (y_bot <= h)
    return np.asarray((y <= h) | (y1 <= h) | dip, dtype=bool)


def committed_own_leader_ok(
    state: TrafficState, ax: FloatB, ay: FloatB, dt: float, phys: Physics
) -> BoolB:
    """The P gap over one committed step of held (a_x, a_y), from the worst corner.

    docs/method.md §5.9: where the row has a P and the ego reaches the original lane
    during the step (:func:`own_lane_step_overlap`), the smallest gap p_P − p_E
    over the *whole* step, P braking at D from its lower corner and the ego holding
    a_x (:func:`~safin.safety.own_leader.own_leader_step_min_gap`), must be
    >= p_m + tol (less the rounding guard). Conservative: the whole step instead of
    its overlap with the original lane. True where the row has no P. The scalar
    path of :func:`robust_safe_evasion` (``_robust_small``) is its reference: it
    compares the gap at the step's ends and calls the in-step minimum only where it
    can lie inside (the criterion of
    :func:`~safin.safety.own_leader.own_leader_step_check_needed`).

    Args:
        state: (B,) states at the start of the step (with P fields).
        ax: (B,) held ego longitudinal acceleration [m/s^2].
        ay: (B,) held ego lateral acceleration [m/s^2].
        dt: Step [s].
        phys: Constants.
    """
    near = state.p_mask() & own_lane_step_overlap(state.y, state.vy, ay, dt, phys)
    if not near.any():
        return np.ones(state.batch, dtype=bool)
    m = own_leader_step_min_gap(state, ax, dt, phys)
    return np.asarray(~near | (m >= phys.tol * (1.0 - 1e-3)), dtype=bool)


def hold_commands(ax: FloatB, ay: FloatB, dt: float) -> list[EgoCommand]:
    """Committed commands that each hold one (a_x, a_y) for a step.

    Args:
        ax: (B, n) longitudinal accelerations of the n committed steps [m/s^2].
        ay: (B, n) lateral accelerations [m/s^2].
        dt: Step [s].
    """
    ax = np.asarray(ax, dtype=np.float64)
    ay = np.asarray(ay, dtype=np.float64)
    return [
        hold_command(np.ascontiguousarray(ax[:, j]), np.ascontiguousarray(ay[:, j]), dt)
        for j in range(ax.shape[1])
    ]


def predict_through(
    state: TrafficState,
    committed: Sequence[EgoCommand],
    aggressive: BoolB | bool,
    dt: float,
    phys: Physics,
) -> TrafficState:
    """The state after the committed commands: P(t) of the module docstring.

    The ego integrated exactly through each committed step
    (:func:`~safin.sim.dynamics.integrate_command`); L braking at D and F at its
    mode's worst case (a_{x,f,a}, or −a_{x,f,d}; speeds clipped at 0) over the same
    steps. Pass :func:`worst_corner` of the measurement as ``state``.

    Args:
        state: (B,) states at t.
        committed: The n commands acting over [t, t + n δt), oldest first.
        aggressive: (B,) or scalar F mode over those steps.
        dt: Step [s].
        phys: Constants.
    """
    s = state
    if not committed:
        return s
    aggr = aggressive_mask(aggressive, s.batch)
    acc_l = np.full(s.batch, -phys.a_x_d)
    acc_f = np.where(aggr, phys.a_x_f_a, -phys.a_x_f_d)
    x, vx, y, vy = s.x, s.vx, s.y, s.vy
    xl, vxl, xf, vxf = s.xl, s.vxl, s.xf, s.vxf
    xp, vxp = s.xp, s.vxp
    for cmd in committed:
        x, vx, y, vy = integrate_command(x, vx, y, vy, cmd)
        xl, vxl = integrate_clipped(xl, vxl, acc_l, dt)
        xf, vxf = integrate_clipped(xf, vxf, acc_f, dt)
        if xp is not None and vxp is not None:  # the own-lane leader P brakes at D
            xp, vxp = integrate_clipped(xp, vxp, acc_l, dt)
    out = TrafficState(x, y, vx, vy, xl, vxl, xf, vxf)
    if xp is not None and vxp is not None:
        out = dataclasses.replace(out, xp=xp, vxp=vxp, has_p=s.has_p)
    return out


@dataclass(frozen=True, slots=True)
class RobustVerdict:
    """:func:`robust_safe_evasion`'s verdict; every array is ``(B,)``.

    Attributes:
        safe: A safe evasion exists from t + τ for every true state in the box, and
            the gaps hold over [t, t + τ] along the committed commands.
        committed_ok: The gaps hold over [t, t + τ] (true where τ = 0).
        evasion: The analysis of the predicted state P(t) (times from t + τ).
        predicted: P(t).
    """

    safe: BoolB
    committed_ok: BoolB
    evasion: EvasionResult
    predicted: TrafficState


def robust_safe_evasion(
    state: TrafficState,
    aggressive: BoolB | bool,
    phys: Physics,
    *,
    committed_ax: FloatB | None = None,
    committed_ay: FloatB | None = None,
    dt: float = 0.1,
) -> RobustVerdict:
    """Safe evasion for every true state in the perception box, after the latency.

    The stateless verdict (``safin check``, ``safin verify``; docs/method.md §5.9):
    the worst corner of the box (:func:`worst_corner`), the committed commands, each
    held for a step (their in-step gaps checked with
    :func:`~safin.safety.evasion.step_min_gap` from the worst-case state at the
    step's start, and the own-lane leader P's, where present, with
    :func:`committed_own_leader_ok`), then
    :func:`~safin.safety.evasion.safe_evasion` of the predicted state at t + τ
    (with P, the analysis of :mod:`safin.safety.own_leader`).

    Args:
        state: (B,) measured states.
        aggressive: (B,) or scalar F mode.
        phys: Constants (latency, err_x, err_v and the analysis' ones).
        committed_ax: (B, n) committed a_x of the n = τ/δt steps [m/s^2]; zeros
            (the world's initial queue) when None.
        committed_ay: (B, n) committed a_y [m/s^2]; zeros when None.
        dt: Step [s].

    Raises:
        ValueError: The committed arrays do not have n = τ/δt columns.
    """
    n = phys.latency_steps(dt)
    b = state.batch
    aggr = aggressive_mask(aggressive, b)
    cax = np.zeros((b, n)) if committed_ax is None else np.asarray(committed_ax)
    cay = np.zeros((b, n)) if committed_ay is None else np.asarray(committed_ay)
    for name, arr in (("ax", cax), ("ay", cay)):
        if arr.shape != (b, n):
            raise ValueError(
                f"committed {name}: expected {n} committed steps per state "
                f"(latency {phys.latency:g} s / dt {dt:g} s), got shape {arr.shape}"
            )
    if b <= SCALAR_BATCH_MAX:
        return _robust_small(state, aggr, phys, cax, cay, dt)
    s = worst_corner(state, phys)
    ok = np.ones(b, dtype=bool)
    with_p = s.xp is not None and bool(s.p_mask().any())
    for j in range(n):
        m = step_min_gap(s, cax[:, j], cay[:, j], aggr, dt, phys)
        ok &= m >= phys.tol * (1.0 - 1e-3)
        if with_p:
            ok &= committed_own_leader_ok(s, cax[:, j], cay[:, j], dt, phys)
        s = predict_through(s, hold_commands(cax[:, j : j + 1], cay[:, j : j + 1], dt),
                            aggr, dt, phys)  # fmt: skip
    res = safe_evasion(s, aggr, phys)
    return RobustVerdict(res.safe & ok, ok, res, s)


def _step(p: float, v: float, a: float, dt: float) -> tuple[float, float]:
    """Scalar :func:`~safin.sim.dynamics.integrate_clipped` (same arithmetic)."""
    v_new = v + a * dt
    if v_new < 0.0:
        return p + v * v / (-2.0 * a), 0.0
    return p + v * dt + 0.5 * a * dt * dt, v_new


def _robust_small(
    state: TrafficState,
    aggr: BoolB,
    phys: Physics,
    cax: np.ndarray,
    cay: np.ndarray,
    dt: float,
) -> RobustVerdict:
    """:func:`robust_safe_evasion` for a few rows on Python floats (latency path).

    The same verdict: the gaps at each committed step's ends are compared directly,
    and :func:`~safin.safety.evasion.step_min_gap` runs only where its minimum can
    lie inside the step (the criterion of
    :func:`~safin.safety.evasion.step_check_needed`); likewise the own-lane leader
    P's gap (the scalar reference of :func:`committed_own_leader_ok`: its ends where
    the ego is at or below y_P + guard there,
    :func:`~safin.safety.own_leader.own_leader_step_min_gap` where the overlap with
    the original lane begins or ends inside the step or the relative speed
    v_P − v_E turns non-negative, as in
    :func:`~safin.safety.own_leader.own_leader_step_check_needed`).
    """
    s = state
    # the worst corner (worst_corner's arithmetic, on floats): L and P low, F high
    ex, ev = phys.err_x, phys.err_v
    ys, pm, d = phys.y_s, phys.p_m, phys.a_x_d
    h_p = own_lane_level(phys) + P_LATERAL_GUARD
    accept = phys.tol * (1.0 - 1e-3)
    out = []
    out_p = []
    ok = np.ones(s.batch, dtype=bool)
    with_p = s.xp is not None and s.vxp is not None
    hp_all = s.p_mask()
    for i, ag in enumerate(aggr.tolist()):
        x, y, vx, vy = float(s.x[i]), float(s.y[i]), float(s.vx[i]), float(s.vy[i])
        xl, vxl = float(s.xl[i]), float(s.vxl[i])
        xf, vxf = float(s.xf[i]), float(s.vxf[i])
        hp = bool(hp_all[i])
        xp = float(s.xp[i]) if s.xp is not None else 0.0
        vxp = float(s.vxp[i]) if s.vxp is not None else 0.0
        if ex != 0 or ev != 0:
            xl, vxl = xl - ex, max(vxl - ev, 0.0)
            xf, vxf = xf + ex, vxf + ev
            xp, vxp = xp - ex, max(vxp - ev, 0.0)
        a_f = phys.a_x_f_a if ag else -phys.a_x_f_d
        good = not (y >= ys and min(xl - x, x - xf) - pm < accept)
        if good and hp and y <= h_p and xp - x - pm < accept:
            good = False
        for j in range(cax.shape[1]):
            a_x, a_y = float(cax[i, j]), float(cay[i, j])
            x1, vx1 = _step(x, vx, a_x, dt)
            y1, vy1 = y + vy * dt + 0.5 * a_y * dt * dt, vy + a_y * dt
            xl1, vxl1 = _step(xl, vxl, -d, dt)
            xf1, vxf1 = _step(xf, vxf, a_f, dt)
            xp1, vxp1 = _step(xp, vxp, -d, dt)
            if good and y1 >= ys and min(xl1 - x1, x1 - xf1) - pm < accept:
                good = False
            if good and hp:  # the own-lane leader P (committed_own_leader_ok)
                p0, p1 = y <= h_p, y1 <= h_p
                dip = (
                    a_y > 0.0
                    and 0.0 < -vy / a_y < dt
                    and y - vy * vy / (2.0 * a_y) <= h_p
                )
                if p1 and xp1 - x1 - pm < accept:
                    good = False
                elif (
                    p0 != p1
                    or (not p0 and dip)
                    or (p0 and vxp - vx < 0.0 <= vxp1 - vx1)
                ):
                    row_p = TrafficState.from_arrays(
                        x=x, y=y, vx=vx, vy=vy, xl=xl, vxl=vxl, xf=xf, vxf=vxf,
                        xp=xp, vxp=vxp,
                    )  # fmt: skip
                    m_p = own_leader_step_min_gap(row_p, np.array([a_x]), dt, phys)
                    good = bool(m_p[0] >= accept)
            in0, in1 = y > ys, y1 > ys
            bump = a_y < 0.0 and 0.0 < -vy / a_y < dt and y - vy * vy / (2 * a_y) > ys
            turn = (vxl - vx < 0.0 <= vxl1 - vx1) or (vx - vxf < 0.0 <= vx1 - vxf1)
            if good and (in0 != in1 or (not in0 and bump) or ((in0 or in1) and turn)):
                row = TrafficState.from_arrays(
                    x=x, y=y, vx=vx, vy=vy, xl=xl, vxl=vxl, xf=xf, vxf=vxf
                )
                m = step_min_gap(
                    row, np.array([a_x]), np.array([a_y]), bool(ag), dt, phys
                )
                good = bool(m[0] >= accept)
            x, vx, y, vy, xl, vxl, xf, vxf = x1, vx1, y1, vy1, xl1, vxl1, xf1, vxf1
            xp, vxp = xp1, vxp1
        ok[i] = good
        out.append((x, y, vx, vy, xl, vxl, xf, vxf))
        out_p.append((xp, vxp))
    arr = np.array(out, dtype=np.float64).reshape(len(out), 8)
    pred = TrafficState.from_matrix(arr)
    if with_p:
        arr_p = np.array(out_p, dtype=np.float64).reshape(len(out_p), 2)
        pred = pred.with_own_leader(arr_p[:, 0], arr_p[:, 1], hp_all.copy())
        res = safe_evasion(pred, aggr, phys)
    else:  # safe_evasion's scalar path, on the floats at hand
        res = evasion_result_of_rows(
            [
                safe_evasion_fast_scalar(*row, bool(ag), phys)
                for row, ag in zip(out, aggr.tolist(), strict=True)
            ]
        )
    return RobustVerdict(res.safe & ok, ok, res, pred)


# ------------------------------------------------------------------ the observer


class IntervalObserver:
    """Bounds on L's, F's and P's true states that are carried from step to step.

    Keeps the lower bound (p_l, v_l) of L, the upper bound (p_f, v_f) of F and,
    where the state has an own-lane leader, the lower bound (p_P, v_P) of P
    (docs/method.md §5.9): at each step the new measurement's box end (measured ∓ e,
    :func:`worst_corner`) is intersected with the previous bound propagated over δt
    at the extreme accelerations (L and P braking at D, F accelerating at
    a_{x,f,a}; speeds clipped at 0). Both are valid bounds of the truth, so is their
    componentwise max (min for F). This makes the supervisor's corner at t + δt at
    least as favourable as its one-step prediction from t, which the induction of
    the module docstring needs. P's bound is carried only in rows that had a P at
    the previous call too. Given the slots' identities (``ids``, as
    :attr:`~safin.sim.state.Observation.ids`), a row carries a vehicle's bound only
    while the same vehicle holds its slot (a cut-in, an overtaking F, an L that
    leaves: the new vehicle must not be bounded by its predecessor's propagated
    bounds); without them every vehicle is taken to stay the same.

    Args:
        phys: Constants (err_x, err_v, a_x_d, a_x_f_a).
        dt: Step between calls [s].
    """

    def __init__(self, phys: Physics, dt: float) -> None:
        self.phys = phys
        self.dt = float(dt)
        self._bounds: tuple[FloatB, FloatB, FloatB, FloatB] | None = None
        self._p_bounds: tuple[FloatB, FloatB, BoolB] | None = None
        self._ids: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the bounds (a new batch)."""
        self._bounds = None
        self._p_bounds = None
        self._ids = None

    def __call__(
        self, measured: TrafficState, ids: np.ndarray | None = None
    ) -> TrafficState:
        """Update with one step's measurement; returns the worst-corner state.

        ``ids``: (B, 3) identities of L, F and P (None: unchanged vehicles).
        """
        c = worst_corner(measured, self.phys)
        b = c.batch
        same = np.ones((b, 3), dtype=bool)
        if ids is not None:
            ids = np.asarray(ids).reshape(b, 3)
            prev = self._ids
            same = (
                prev == ids
                if prev is not None and prev.shape == ids.shape
                else np.zeros((b, 3), dtype=bool)
            )
        if self._bounds is not None and self._bounds[0].shape == c.xl.shape:
            xl, vxl, xf, vxf = self._bounds
            xl, vxl = integrate_clipped(xl, vxl, np.full(b, -self.phys.a_x_d), self.dt)
            xf, vxf = integrate_clipped(xf, vxf, np.full(b, self.phys.a_x_f_a), self.dt)
            sl, sf = same[:, 0], same[:, 1]
            c = c.replace(
                xl=np.where(sl, np.maximum(c.xl, xl), c.xl),
                vxl=np.where(sl, np.maximum(c.vxl, vxl), c.vxl),
                xf=np.where(sf, np.minimum(c.xf, xf), c.xf),
                vxf=np.where(sf, np.minimum(c.vxf, vxf), c.vxf),
            )
            if (
                c.xp is not None
                and c.vxp is not None
                and self._p_bounds is not None
                and self._p_bounds[0].shape == c.xp.shape
            ):
                xp, vxp, had_p = self._p_bounds
                xp, vxp = integrate_clipped(
                    xp, vxp, np.full(b, -self.phys.a_x_d), self.dt
                )
                carry = had_p & c.p_mask() & same[:, 2]
                c = c.replace(
                    xp=np.where(carry, np.maximum(c.xp, xp), c.xp),
                    vxp=np.where(carry, np.maximum(c.vxp, vxp), c.vxp),
                )
        self._bounds = (c.xl, c.vxl, c.xf, c.vxf)
        self._ids = None if ids is None else ids.copy()
        self._p_bounds = (
            None if c.xp is None or c.vxp is None else (c.xp, c.vxp, c.p_mask().copy())
        )
        return c


# ------------------------------------------------------------------ the assessment


def box_corners(state: TrafficState, phys: Physics) -> list[TrafficState]:
    """The 16 corners of the perception box of (p_l, v_l, p_f, v_f) (speeds >= 0)."""
    ex, ev = phys.err_x, phys.err_v
    out = []
    for sl in (-1.0, 1.0):
        for svl in (-1.0, 1.0):
            for sf in (-1.0, 1.0):
                for svf in (-1.0, 1.0):
                    out.append(
                        state.replace(
                            xl=state.xl + sl * ex,
                            vxl=np.maximum(state.vxl + svl * ev, 0.0),
                            xf=state.xf + sf * ex,
                            vxf=np.maximum(state.vxf + svf * ev, 0.0),
                        )
                    )
    return out


class RobustAssessment:
    """An assessment that says cautious only where every state in the box is cautious.

    For the paper's threshold rule (:class:`~safin.safety.assessment.Learned`): F is
    cautious only if the rule says cautious for both ends of the measured
    acceleration's interval a*_{x,f} ± e_a and at each of the 16 corners of the state
    box (the predicted a_1, a_0 evaluated there); else aggressive. In a*_{x,f} the
    rule is exact: |a* − a_0| − |a* − a_1| is monotone in a* (a difference of two
    shifted absolute values), so its minimum over the interval is at an end. In the
    state it is exact for predictors monotone in each input, as IDM's a_1, a_0 are
    (increasing in the gap and the leader's speed, decreasing in F's own); for the
    learned approximation of IDM it is checked at the corners. Other assessments
    (always aggressive, the simulator's oracle) do not read measured quantities and
    are returned unchanged by :meth:`wrap`.

    Args:
        inner: The :class:`Learned` assessment.
        phys: Constants (err_x, err_v, err_a).
    """

    def __init__(self, inner: Learned, phys: Physics) -> None:
        self.inner = inner
        self.phys = phys

    @staticmethod
    def wrap(assess: Any, phys: Physics) -> Any:
        """``assess`` made robust where it reads measured states (:class:`Learned`)."""
        if isinstance(assess, Learned) and (
            phys.err_x > 0 or phys.err_v > 0 or phys.err_a > 0
        ):
            return RobustAssessment(assess, phys)
        return assess

    def __call__(self, obs: Observation) -> BoolB:
        """True (aggressive) unless cautious over the whole box."""
        cautious = ~np.asarray(self.inner(obs), dtype=bool)
        rows = np.flatnonzero(cautious)
        if rows.size == 0:
            return ~cautious
        sub = Observation(
            state=obs.state.take(rows),
            t=obs.t,
            af=np.asarray(obs.af)[rows],
            al=np.asarray(obs.al)[rows],
            f_mode=np.asarray(obs.f_mode)[rows],
        )
        corners = box_corners(sub.state, self.phys)
        ok = np.ones(rows.size, dtype=bool)  # cautious at every corner checked so far
        # A conjunction over the corners, so the order changes only the cost: the
        # corners that most often refute "cautious" go first, on every row, and the
        # rest only on the rows that survive them (exactly the same verdicts).
        for stage in (_FIRST_CORNERS, _LATER_CORNERS):
            live = np.flatnonzero(ok)
            if live.size == 0:
                break
            ok[live] = self._cautious_at(
                [corners[i].take(live) for i in stage], sub, live, obs.t
            )
        out = np.ones(obs.state.batch, dtype=bool)
        out[rows] = ~ok
        return out

    def _cautious_at(
        self, corners: list[TrafficState], sub: Observation, live: np.ndarray, t: Any
    ) -> BoolB:
        """Whether the rule says cautious at every given corner, for rows ``live``."""
        inner, ea = self.inner, self.phys.err_a
        k, m = len(corners), live.size
        big = TrafficState.from_arrays(
            **{
                f: np.concatenate([getattr(c, f) for c in corners])
                for f in STATE_FIELDS
            }
        )
        af0 = np.asarray(sub.af)[live]
        a1, a0 = inner.predict(
            Observation(
                state=big,
                t=t,
                af=np.tile(af0, k),
                al=np.tile(np.asarray(sub.al)[live], k),
                f_mode=np.tile(np.asarray(sub.f_mode)[live], k),
            )
        )
        ok = np.ones(m, dtype=bool)
        for sign in (-1.0, 1.0):
            codes = classify(np.tile(af0 + sign * ea, k), a1, a0, inner.a_th)
            ok &= np.all(codes.reshape(k, m) == 0, axis=0)
        return ok

    def reset(self, batch: int) -> None:
        """Forward ``reset`` to the wrapped assessment if it has one."""
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            reset(batch)


# Corner order of RobustAssessment (indices into box_corners). Measured on class 4
# at τ = 0.2 s, err_x = err_v = 0.5 with the shipped assessor (2,000 scenarios,
# 36,941 refuted rows): corners 3, 0 and 12 refute 99.4 % of the rows that some
# corner refutes, so they go first; the other 13 run on the survivors only.
_FIRST_CORNERS = (3, 0, 12)
_LATER_CORNERS = tuple(i for i in range(16) if i not in _FIRST_CORNERS)


# ------------------------------------------------------------------ the supervisor


class _Given:
    """An assessment that returns the verdict computed beforehand (internal)."""

    def __init__(self, inner: Callable[[Observation], BoolB]) -> None:
        self.inner = inner
        self.value: BoolB | None = None

    def __call__(self, obs: Observation) -> BoolB:
        assert self.value is not None
        return self.value

    def reset(self, batch: int) -> None:
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            reset(batch)


class RobustSupervisor(Supervisor):
    """The supervisor for a world with reaction latency and perception errors.

    :class:`~safin.safety.supervisor.Supervisor` lifted as the module docstring
    proves.

    At every step: the worst corner of the perception box, intersected with the
    previous step's bounds (:class:`IntervalObserver`); the assessment on the
    measured observation, made robust (:class:`RobustAssessment`); the predicted
    state P(t) at t + τ through the supervisor's own committed commands (it knows
    its motion: the n last decisions, n = τ/δt, oldest first; at reset n holds of
    a_x = a_y = 0, the world's initial queue) with F at its aggressive worst (sound
    for both modes by monotonicity); then the unchanged proceed / hesitate / abort
    rule on P(t). The returned step is the command for [t + τ, t + τ + δt]; the world
    delays it by τ. With τ = 0 and no errors it equals :class:`Supervisor`.

    Args:
        planner: As for :class:`Supervisor`.
        phys: Constants, including the world's latency and error bounds.
        assess: As for :class:`Supervisor` (a :class:`Learned` one is made robust).
        dt: Step [s]; τ must be a multiple of it.
        **kwargs: Further :class:`Supervisor` options.
    """

    def __init__(
        self,
        planner: Callable[[Observation], Any],
        phys: Physics,
        assess: Any = None,
        dt: float = 0.1,
        **kwargs: Any,
    ) -> None:
        self.n_latency = phys.latency_steps(dt)
        inner = AlwaysAggressive() if assess is None else assess
        self._given = _Given(RobustAssessment.wrap(inner, phys))
        super().__init__(planner, phys, self._given, dt, **kwargs)
        self.observer = IntervalObserver(phys, dt)
        self._queue: deque[EgoCommand] = deque()

    def reset(self, batch: int) -> None:
        """Reset the planner, the assessment, the observer and the committed queue."""
        super().reset(batch)
        self.observer.reset()
        zero = np.zeros(batch)
        self._queue = deque(
            hold_command(zero, zero, self.dt) for _ in range(self.n_latency)
        )

    def _own_follower_through(self, own_f: np.ndarray | None) -> np.ndarray | None:
        """B's worst corner at t + τ: measured x + err_x, v + err_v, then +a_{x,f,a}.

        Closer and faster is worse for a vehicle behind E (safin.safety.own_follower);
        it accelerates at an aggressive F's bound through the latency, as F does.
        """
        if own_f is None:
            return None
        a = np.asarray(own_f, dtype=np.float64)
        xb = a[:, 0] + self.phys.err_x
        vb = np.maximum(a[:, 1] + self.phys.err_v, 0.0)
        for _ in range(self.n_latency):
            xb, vb = integrate_clipped(
                xb, vb, np.full(xb.shape, self.phys.a_x_f_a), self.dt
            )
        return np.stack([xb, vb], axis=1)

    def filter(
        self,
        obs: Observation,
        ax_nn: FloatB,
        ay_nn: FloatB,
        info: dict[str, np.ndarray] | None = None,
    ) -> PlanStep:
        """One robust step: analyse P(t) and return the command for t + τ."""
        b = obs.state.batch
        if len(self._queue) != self.n_latency or (
            self._queue and self._queue[0].ax.shape[0] != b
        ):
            self.reset(b)
        self._given.value = aggressive_mask(self._given.inner(obs), b)
        corner = self.observer(obs.state, obs.ids)
        pred = predict_through(corner, list(self._queue), True, self.dt, self.phys)
        obs_p = Observation(
            state=pred,
            t=obs.t + self.n_latency * self.dt,
            af=obs.af,
            al=obs.al,
            f_mode=obs.f_mode,
            side_ymax=obs.side_ymax,
            side_ymin=obs.side_ymin,
            ids=obs.ids,
            own_follower=self._own_follower_through(obs.own_follower),
            ego_length=obs.ego_length,
        )
        step = super().filter(obs_p, ax_nn, ay_nn, info)
        if self.n_latency:
            cmd = step.command
            if cmd is None:
                cmd = hold_command(
                    np.asarray(step.ax, dtype=np.float64),
                    np.asarray(step.ay, dtype=np.float64),
                    self.dt,
                )
            self._queue.popleft()
            self._queue.append(cmd)
        return step
