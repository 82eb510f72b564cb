"""Plain-Python, one-scenario-at-a-time reference of the simulator (for tests and benchmarks).

It re-implements docs/method.md §2.1-2.3 and 7 with the ``math`` module and scalar loops, written
independently of the vectorized code, so that the batched simulator can be checked
against it on random inputs (STYLE 2.7 'equivalence' tests).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from safin.config import IDMConfig, SimConfig

__all__ = ["ScalarOutcome", "idm_scalar", "simulate_scalar"]


def idm_scalar(
    gap: float,
    v: float,
    v_lead: float,
    v_m: float,
    h_s: float,
    t_g: float,
    c: IDMConfig,
) -> float:
    """IDM acceleration for one vehicle (docs/method.md §2.3), scalar."""
    s = max(gap, c.min_gap)
    vm = max(v_m, c.min_v_m)
    dyn = v * t_g + v * (v - v_lead) / (2.0 * math.sqrt(c.a * c.b))
    s_star = h_s + max(0.0, dyn)
    inter = 0.0 if math.isinf(s) else (s_star / s) ** 2
    a = c.a * (1.0 - (v / vm) ** c.delta - inter)
    return float(min(max(a, c.a_min), c.a_max))


def _step_clipped(p: float, v: float, a: float, dt: float) -> tuple[float, float]:
    if v + a * dt >= 0.0:
        return p + v * dt + 0.5 * a * dt * dt, v + a * dt
    return p + v * v / (-2.0 * a), 0.0


@dataclass(frozen=True, slots=True)
class ScalarOutcome:
    """Metrics of one reference run (see :class:`safin.sim.rollout.Outcome`)."""

    collided: bool
    collision_time: float
    success: bool
    lane_change_time: float
    final_y: float
    final: tuple[float, ...]


def simulate_scalar(
    state: tuple[float, float, float, float, float, float, float, float],
    a_l: float,
    f_mode: int,
    h_s: float,
    t_g: float,
    policy: Callable[[tuple[float, ...]], tuple[float, float]],
    cfg: SimConfig,
) -> ScalarOutcome:
    """Simulate one scenario: constant-acceleration L, IDM F, ego driven by ``policy``.

    Args:
        state: (x, y, vx, vy, xl, vxl, xf, vxf) at t = 0.
        a_l: L's constant acceleration [m/s^2].
        f_mode: 1 aggressive (follows L), 0 cautious (follows E while E is ahead).
        h_s: F's IDM standstill gap [m].
        t_g: F's IDM time gap [s].
        policy: Maps the state tuple to (a_x, a_y).
        cfg: Simulation config.
    """
    x, y, vx, vy, xl, vxl, xf, vxf = state
    ph, dt = cfg.physics, cfg.dt
    border = ph.w_l / 2.0

    def overlap(x: float, y: float, xl: float, xf: float) -> bool:
        lat = abs(y - ph.w_l) < ph.w_v
        return lat and (abs(xl - x) < ph.l_v or abs(x - xf) < ph.l_v)

    if overlap(x, y, xl, xf):
        return ScalarOutcome(
            True, 0.0, False, math.nan, y, (x, y, vx, vy, xl, vxl, xf, vxf)
        )
    lct = math.nan
    for k in range(cfg.n_steps):
        if f_mode == 0 and x > xf:
            p_lead, v_lead = x, vx
        else:
            p_lead, v_lead = xl, vxl
        af = idm_scalar(
            p_lead - xf - ph.l_v, vxf, v_lead, v_lead, h_s, t_g, cfg.idm_follower
        )
        ax, ay = policy((x, y, vx, vy, xl, vxl, xf, vxf))
        y_prev = y
        x, vx = _step_clipped(x, vx, ax, dt)
        y, vy = y + vy * dt + 0.5 * ay * dt * dt, vy + ay * dt
        xl, vxl = _step_clipped(xl, vxl, a_l, dt)
        xf, vxf = _step_clipped(xf, vxf, af, dt)
        t = (k + 1) * dt
        if y_prev < border <= y:
            lct = t
        if overlap(x, y, xl, xf):
            return ScalarOutcome(
                True, t, False, math.nan, y, (x, y, vx, vy, xl, vxl, xf, vxf)
            )
    success = y >= border
    return ScalarOutcome(
        False,
        math.nan,
        success,
        lct if success else math.nan,
        y,
        (x, y, vx, vy, xl, vxl, xf, vxf),
    )
