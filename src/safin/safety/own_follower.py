"""The original lane's follower B in the evasion: the return must not meet it (§6.9).

B is the nearest vehicle behind (or level with) E in E's *original* lane. The evasion
returns E to that lane, and on the way E straddles the lane border: it overlaps the
original lane (p_y < y_P) and still the target lane (p_y > y_s). A vehicle of the
original lane that reaches E in that window hits it from the side while E is in two
lanes, which is E's doing (nuPlan's at-fault rule). Once E is back in its lane
(p_y <= y_s), a B behind it is B's driver's business, as F behind E in the target
lane is. So the evasion must keep the centre gap p_E − p_B >= p_m + tol on the
window [t_P, t_yf]:

* t_P, the start of the ego's overlap with the original lane along the evasion
  (:func:`~safin.safety.own_leader.own_lane_entry_time`; 0 where it overlaps now);
* t_yf, the end of the overlap with the target lane (the evasion reaches y_s).

B's worst case is an aggressive F's (docs/method.md §5.2, paper Eq. 4): it accelerates
at a_{x,f,a} for ever and does not yield. The ego follows its evasion, +A until t_2,
then −D. So the gap is :func:`~safin.safety.evasion.follower_min_gap` with B in F's
place on [t_P, t_yf], non-decreasing in t_2: the evasion's own t_2 (the largest safe
one, best for F) is also the best for B, and B adds a condition without changing the
evasion.

A guard outside the proof of docs/method.md §5 (like the lateral floor of §6.8): it
is checked on the state predicted one step ahead, as the supervisor checks L and F,
but not inside the step. It is given only where the world names B (the real-world
replay); the paper's world has none.
"""

from __future__ import annotations

import numpy as np

from safin.config import Physics
from safin.safety.evasion import follower_min_gap, predict_worst, safe_evasion
from safin.safety.own_leader import own_lane_entry_time
from safin.safety.worst_case import ego_evasion_position
from safin.sim.dynamics import integrate_clipped
from safin.sim.state import TrafficState
from safin.types import BoolB, FloatB

__all__ = [
    "own_follower_min_gap",
    "own_follower_min_gap_reference",
    "own_follower_ok",
]


def _as_follower(state: TrafficState, xb: FloatB, vxb: FloatB) -> TrafficState:
    """The state with B in F's place (xf := xb, vxf := vxb), without P fields."""
    return TrafficState(
        state.x, state.y, state.vx, state.vy, state.xl, state.vxl, xb, vxb
    )


def own_follower_min_gap(
    state: TrafficState,
    xb: FloatB,
    vxb: FloatB,
    t_yf: FloatB,
    t2: FloatB,
    phys: Physics,
) -> FloatB:
    """(B,) smallest centre gap p_E − p_B over [t_P, t_yf] along the evasion [m].

    B accelerates at a_{x,f,a} for ever; the ego follows +A until ``t2``, then −D
    (module docstring). +inf where the window is empty (t_yf <= t_P).

    Args:
        state: (B,) states (E's lateral position and speed set t_P).
        xb: (B,) B's position [m].
        vxb: (B,) B's speed, >= 0 [m/s].
        t_yf: (B,) end of the evasion's overlap with the target lane [s].
        t2: (B,) end of the evasion's +A phase [s].
        phys: Constants.
    """
    t_p = own_lane_entry_time(state.y, state.vy, phys)
    g = follower_min_gap(_as_follower(state, xb, vxb), t_p, t_yf, t2, True, phys)
    return np.asarray(np.where(t_yf > t_p, g, np.inf), dtype=np.float64)


def own_follower_min_gap_reference(
    x: float,
    vx: float,
    xb: float,
    vxb: float,
    t_p: float,
    t_yf: float,
    t2: float,
    phys: Physics,
    samples: int = 20001,
) -> float:
    """Brute-force :func:`own_follower_min_gap`: the gap sampled densely on the window.

    Shares no algebra with the closed form: E's position from
    :func:`~safin.safety.worst_case.ego_evasion_position` (the profile's definition),
    B's as p_b + v_b t + a_{x,f,a} t²/2, their difference taken at ``samples``
    instants of [t_P, t_yf] (the end points included).
    """
    if t_yf <= t_p:
        return float("inf")
    t = np.linspace(t_p, t_yf, samples)
    pe = ego_evasion_position(
        np.full(samples, x), np.full(samples, vx), t, np.full(samples, t2), phys
    )
    pb = xb + vxb * t + 0.5 * phys.a_x_f_a * t * t
    return float(np.min(pe - pb))


def own_follower_ok(
    state: TrafficState,
    xb: FloatB,
    vxb: FloatB,
    ax: FloatB,
    ay: FloatB,
    aggressive: BoolB,
    dt: float,
    phys: Physics,
) -> BoolB:
    """(B,) whether the evasion after holding (a_x, a_y) for dt keeps p_m + tol from B.

    The state after dt (E at (a_x, a_y), L braking at D, F at its mode's worst case,
    as :func:`~safin.safety.evasion.predict_worst`, and B accelerating at
    a_{x,f,a}); its evasion (:func:`~safin.safety.evasion.safe_evasion`, with its
    t_2) must keep p_E − p_B >= p_m + tol on [t_P, t_yf]. True on rows without B
    (``xb`` NaN) and where the evasion is unsafe anyway (the caller rejects those).

    Args:
        state: (B,) current states.
        xb: (B,) B's position, NaN on rows without B [m].
        vxb: (B,) B's speed [m/s].
        ax: (B,) candidate longitudinal acceleration [m/s^2].
        ay: (B,) candidate lateral acceleration [m/s^2].
        aggressive: (B,) F treated as aggressive.
        dt: Step [s].
        phys: Constants.
    """
    have = np.isfinite(xb)
    ok = np.ones(state.batch, dtype=bool)
    if not have.any():
        return ok
    i = np.flatnonzero(have)
    sub = state.take(i)
    nxt = predict_worst(sub, ax[i], ay[i], aggressive[i], dt, phys)
    res = safe_evasion(nxt, aggressive[i], phys)
    xb1, vb1 = integrate_clipped(
        xb[i], np.maximum(vxb[i], 0.0), np.full(i.size, phys.a_x_f_a), dt
    )
    safe = np.asarray(res.safe, dtype=bool)
    t2 = np.where(safe, np.nan_to_num(res.t2), 0.0)
    g = own_follower_min_gap(nxt, xb1, vb1, np.asarray(res.t_yf), t2, phys)
    ok[i] = ~safe | (g >= phys.p_m + phys.tol)
    return ok
