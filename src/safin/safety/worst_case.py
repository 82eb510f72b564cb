"""Worst-case motions of the safe-evasion analysis (paper section 3.3).

The lateral evasion times (the paper's Eq. 'lateral time'), the worst cases of L and F
(L brakes at D until it stops; F accelerates at a_{x,f,a} for ever when aggressive,
paper Eq. 4, or brakes at a_{x,f,d} until it stops when cautious), the ego's
accelerate-then-brake profile, and the one-step worst-case prediction the supervisor
checks candidates on. Pure numpy, vectorized over a batch (B,).
"""

from __future__ import annotations

import numpy as np

from safin.config import Physics
from safin.sim.dynamics import integrate, integrate_clipped
from safin.sim.state import TrafficState
from safin.types import BoolB, FloatB

__all__ = [
    "ego_evasion_position",
    "follower_worst_position",
    "lateral_end_time",
    "lateral_times",
    "leader_worst_position",
    "predict_worst",
]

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
    at 0 (SPEC 2.1). An own-lane leader P, where present, brakes at D like L.
    """
    s = state
    x, vx = integrate_clipped(s.x, s.vx, ax, dt)
    y, vy = integrate(s.y, s.vy, ay, dt)
    xl, vxl = integrate_clipped(s.xl, s.vxl, np.full(s.batch, -phys.a_x_d), dt)
    acc_f = np.where(aggressive, phys.a_x_f_a, -phys.a_x_f_d)
    xf, vxf = integrate_clipped(s.xf, s.vxf, acc_f, dt)
    if s.xp is None:
        return TrafficState(x, y, vx, vy, xl, vxl, xf, vxf)
    assert s.vxp is not None
    xp, vxp = integrate_clipped(s.xp, s.vxp, np.full(s.batch, -phys.a_x_d), dt)
    return TrafficState(x, y, vx, vy, xl, vxl, xf, vxf, xp, vxp, s.has_p)
