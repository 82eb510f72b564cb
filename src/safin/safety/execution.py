"""Executing the evasion exactly, and the supervisor's in-step gap check.

:func:`evasion_state` and :func:`evasion_command` execute the verified evasion (the
abort) exactly within a step; :func:`step_min_gap` and :func:`step_check_needed` check
the continuous-time gaps inside one step of a held candidate command.
"""

from __future__ import annotations

import numpy as np

from safin.config import Physics
from safin.safety.verdict import EvasionResult, aggressive_mask
from safin.safety.worst_case import ego_evasion_position, lateral_end_time
from safin.sim.state import TrafficState
from safin.types import BoolB, EgoCommand, FloatB

__all__ = [
    "LATERAL_MARGIN",
    "evasion_command",
    "evasion_state",
    "executed_t1",
    "step_check_needed",
    "step_min_gap",
]

LATERAL_MARGIN = 1e-9  # [m]
"""How far below y_s the *executed* evasion ends (see :func:`evasion_state`) [m]."""


_INF = np.inf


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
