"""The Intelligent Driver Model of docs/method.md §2.3, vectorized (Treiber et al. 2000).

The paper drives the follower F by IDM with a = a_{x,a} = 4, b = a_{x,d} = 6,
h_s ~ U[5, 8] m, t_g ~ U[1, 2] s and v_m = ḣ + v_{x,f} = v_lead. F follows E when it
is cautious and L when it is aggressive (paper section 3.2).
"""

from __future__ import annotations

import math

import numpy as np

from safin.config import IDMConfig, Physics
from safin.types import BoolB, FloatB

__all__ = [
    "AGGRESSIVE",
    "CAUTIOUS",
    "H_S_RANGE",
    "NOT_IDM",
    "T_G_RANGE",
    "desired_gap",
    "follower_idm_accel",
    "follower_leader",
    "idm_accel",
    "min_standstill_gap",
]

H_S_RANGE: tuple[float, float] = (5.0, 8.0)
"""The paper's range of F's standstill gap h_s [m] (the classes, the assessor's data
and the aggressive envelope all read it from here)."""
T_G_RANGE: tuple[float, float] = (1.0, 2.0)
"""The paper's range of F's time gap t_g [s]."""

AGGRESSIVE = 1
"""Mode code of an aggressive F (follows L)."""
CAUTIOUS = 0
"""Mode code of a cautious F (follows E while E is ahead of it)."""
NOT_IDM = -1
"""Mode code of a vehicle that is not an IDM driver."""


def desired_gap(
    v: FloatB, v_lead: FloatB, h_s: FloatB | float, t_g: FloatB | float, cfg: IDMConfig
) -> FloatB:
    """IDM desired gap s* = h_s + max(0, v·t_g + v·Δv / (2·sqrt(a·b))) [m].

    Args:
        v: (B,) follower speed [m/s].
        v_lead: (B,) leader speed [m/s].
        h_s: (B,) or scalar standstill gap [m].
        t_g: (B,) or scalar time gap [s].
        cfg: IDM constants (a, b).
    """
    dv = v - v_lead  # (B,) closing speed [m/s]
    dyn = v * t_g + v * dv / (2.0 * np.sqrt(cfg.a * cfg.b))  # (B,)
    return np.asarray(h_s + np.maximum(dyn, 0.0), dtype=np.float64)


def idm_accel(
    gap: FloatB,
    v: FloatB,
    v_lead: FloatB,
    v_m: FloatB,
    h_s: FloatB | float,
    t_g: FloatB | float,
    cfg: IDMConfig,
) -> FloatB:
    """IDM acceleration (docs/method.md §2.3), clipped to [a_min, a_max].

    a_IDM = a·[1 − (v/v_m)^δ − (s*/s)^2] with s the bumper gap floored at
    ``cfg.min_gap`` and v_m floored at ``cfg.min_v_m``. An infinite gap gives the
    free-road acceleration.

    Args:
        gap: (B,) bumper-to-bumper gap s = p_lead − p − l_v [m]; +inf for a free road.
        v: (B,) own speed [m/s].
        v_lead: (B,) leader speed [m/s] (ignored where the gap is infinite).
        v_m: (B,) desired speed [m/s]; the paper's v_m = ḣ + v = v_lead.
        h_s: (B,) or scalar standstill gap [m].
        t_g: (B,) or scalar time gap [s].
        cfg: IDM constants.

    Returns:
        (B,) acceleration [m/s^2].
    """
    s = np.maximum(gap, cfg.min_gap)  # (B,) bumper gap [m]
    vm = np.maximum(v_m, cfg.min_v_m)  # (B,) desired speed [m/s]
    s_star = desired_gap(v, v_lead, h_s, t_g, cfg)  # (B,) [m]
    interaction = np.where(np.isinf(s), 0.0, (s_star / s) ** 2)  # (B,) [-]
    a = cfg.a * (1.0 - (v / vm) ** cfg.delta - interaction)  # (B,) [m/s^2]
    return np.clip(a, cfg.a_min, cfg.a_max)


def follower_leader(mode: np.ndarray, x: FloatB, xf: FloatB) -> BoolB:
    """Whether F's IDM leader is the ego E (else L), per docs/method.md §2.3.

    A cautious F (mode 0) follows E while E is ahead of it (x > x_f); otherwise, and
    always when aggressive (mode 1), it follows L. E's lateral position is ignored.

    Args:
        mode: (B,) F mode codes (:data:`CAUTIOUS`, :data:`AGGRESSIVE`).
        x: (B,) ego position [m].
        xf: (B,) follower position [m].

    Returns:
        (B,) True where F follows E.
    """
    return np.asarray((mode == CAUTIOUS) & (x > xf))


def follower_idm_accel(
    x: FloatB,
    vx: FloatB,
    xl: FloatB,
    vxl: FloatB,
    xf: FloatB,
    vxf: FloatB,
    mode: np.ndarray,
    h_s: FloatB | float,
    t_g: FloatB | float,
    l_v: float,
    cfg: IDMConfig,
) -> FloatB:
    """F's IDM acceleration with the paper's leader rule and v_m = v_lead (docs/method.md §2.3).

    Args:
        x: (B,) ego position [m].
        vx: (B,) ego speed [m/s].
        xl: (B,) leader position [m].
        vxl: (B,) leader speed [m/s].
        xf: (B,) follower position [m].
        vxf: (B,) follower speed [m/s].
        mode: (B,) F's mode (:data:`CAUTIOUS` or :data:`AGGRESSIVE`).
        h_s: F's IDM standstill gap, (B,) or scalar [m].
        t_g: F's IDM time gap, (B,) or scalar [s].
        l_v: Vehicle length [m].
        cfg: IDM constants.

    Returns:
        (B,) F's acceleration [m/s^2].
    """
    follows_e = follower_leader(mode, x, xf)  # (B,)
    p_lead = np.where(follows_e, x, xl)  # (B,) [m]
    v_lead = np.where(follows_e, vx, vxl)  # (B,) [m/s]
    gap = p_lead - xf - l_v  # (B,) bumper gap [m]
    return idm_accel(gap, vxf, v_lead, v_lead, h_s, t_g, cfg)


def min_standstill_gap(phys: Physics, cfg: IDMConfig) -> float:
    """Smallest h_s [m] of a cautious IDM F that the cautious worst case covers.

    The cautious analysis (paper section 3.3) assumes F brakes at least at a_{x,f,d};
    it lets E come as close as the centre gap p_m, i.e. the bumper gap
    s_b = max(p_m − l_v, min_gap) (IDM floors the gap at ``min_gap``). There F's IDM
    acceleration a·[1 − (v_f/v_m)^δ − (s*/s_b)²] with v_m = v_E and
    s* >= h_s (the dynamic term can be 0) is <= −a_{x,f,d} for every pair of speeds
    iff (h_s/s_b)² >= 1 + a_{x,f,d}/a (the worst case being v_f << v_E), that is

        h_s >= s_b · √(1 + a_{x,f,d}/a)  (0.158 m with the defaults).

    Below it a tailgating F brakes more weakly than assumed right at the boundary
    (with h_s = 0.05 m and t_g <= 0.2 s: collisions in 5 % of the paper's scenarios
    under the true assessment); at and above it no violation was found at any
    t_g >= 1e-6 s (tests/sim/test_idm_bounds.py). Inside the boundary the cautious
    model is an assumption about F, which the closed-loop tests cover but no
    derivation does.
    """
    s_b = max(phys.p_m - phys.l_v, cfg.min_gap)
    return float(s_b * math.sqrt(1.0 + phys.a_x_f_d / phys.a_x_a))
