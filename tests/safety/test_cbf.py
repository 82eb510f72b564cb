"""The CBF safety filter: barrier values, the per-axis QP, and invariance by brute force."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics
from safin.safety.cbf import Barrier, CBFConfig, CBFFilter, barrier_rows
from safin.sim.dynamics import integrate, integrate_clipped
from safin.sim.state import Observation, TrafficState

PHYS = Physics()


def _obs(al: float = 0.0, af: float = 0.0, **kw: float) -> Observation:
    base = dict(x=0.0, y=0.0, vx=30.0, vy=0.0, xl=60.0, vxl=30.0, xf=-60.0, vxf=30.0)
    base.update(kw)
    s = TrafficState.from_arrays(**base)
    return Observation(s, 0.0, np.full(1, af), np.full(1, al), np.zeros(1, np.int8))


def _nominal(ax: float, ay: float):  # type: ignore[no-untyped-def]
    def f(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        b = obs.state.batch
        return np.full(b, ax), np.full(b, ay)

    return f


def test_far_traffic_keeps_the_nominal_action() -> None:
    out = CBFFilter(_nominal(1.0, 0.7), PHYS)(_obs())
    assert out.ax[0] == 1.0 and out.ay[0] == 0.7
    assert out.info["cbf_active"][0] == 0


def test_overlapping_pair_is_never_longitudinally_safe() -> None:
    # E beside L (|Δx| < l_v), L much faster: the speed term must not make it safe
    for dx in (-4.0, 0.0, 4.0):
        o = Barrier(np.array([dx]), np.array([40.0]), np.zeros(1), PHYS.w_l)
        *_, h = barrier_rows(
            np.zeros(1),
            np.array([PHYS.w_l]),
            np.array([20.0]),
            np.zeros(1),
            o,
            PHYS,
            6.0,
            2.0,
            2.0,
        )
        assert h[0] < 0


def test_lateral_barrier_bounds_a_y_next_to_a_close_leader() -> None:
    # L 6 m ahead and slower (h_lon < 0): the lateral component is active; towards the
    # target lane at 1 m/s from y = 1.0, a_y must satisfy ḣ_lat + γ h_lat >= 0
    c = CBFConfig()
    out = CBFFilter(_nominal(0.0, 1.0), PHYS, cfg=c)(
        _obs(y=1.0, vy=1.0, xl=6.0, vxl=25.0)
    )
    vy, b = 1.0, PHYS.a_y_evasion
    h = PHYS.w_l - 1.0 - PHYS.w_v - c.margin_lat - vy * vy / (2 * b)
    bound = (c.gamma * h - vy) * b / vy  # a_y <= bound
    assert out.ay[0] == pytest.approx(max(min(1.0, bound), -b))
    assert out.ay[0] < 1.0 and out.info["cbf_active"][0] == 1


def test_longitudinal_barrier_bounds_a_x_behind_a_braking_leader() -> None:
    c = CBFConfig()
    vx, vl, al, gap = 30.0, 25.0, -4.0, 30.0
    out = CBFFilter(_nominal(2.0, 0.0), PHYS, cfg=c)(
        _obs(al=al, y=PHYS.w_l, xl=gap, vxl=vl)
    )
    b = PHYS.a_x_d
    h = gap - PHYS.l_v - c.margin_lon + (vl * vl - vx * vx) / (2 * b)
    bound = (vl - vx + vl * al / b + c.gamma * h) * b / vx  # a_x <= bound
    assert h > 0
    assert out.ax[0] == pytest.approx(min(2.0, bound))
    assert out.ay[0] == 0.0


def test_barrier_is_invariant_by_brute_force(rng: np.random.Generator) -> None:
    """E in the target lane behind L (h_lon >= 0), L braking at constant rates: under
    the filter (nominal: full throttle) with a fine step the gap never closes."""
    n = 500
    vx = rng.uniform(10, 35, n)
    vl = rng.uniform(5, 35, n)
    al = rng.uniform(-6, 0, n)
    b = PHYS.a_x_d
    c = CBFConfig(margin_lat=0.0, margin_lon=0.0)
    need = PHYS.l_v + np.maximum(vx * vx - vl * vl, 0) / (2 * b)
    xl = need + rng.uniform(0.0, 10.0, n)
    s = TrafficState.from_arrays(
        x=0.0, y=PHYS.w_l, vx=vx, vy=0.0, xl=xl, vxl=vl, xf=-1e4, vxf=0.0
    )
    filt = CBFFilter(_nominal(PHYS.a_x_a, 0.0), PHYS, cfg=c)
    dt = 0.004
    worst = np.inf
    for _ in range(int(12.0 / dt)):
        a_l = np.where(s.vxl > 0, al, 0.0)
        obs = Observation(s, 0.0, np.zeros(n), a_l, np.zeros(n, np.int8))
        out = filt(obs)
        x, v = integrate_clipped(s.x, s.vx, out.ax, dt)
        y, vy = integrate(s.y, s.vy, out.ay, dt)
        xl_, vl_ = integrate_clipped(s.xl, s.vxl, a_l, dt)
        s = TrafficState(x, y, v, vy, xl_, vl_, s.xf, s.vxf)
        worst = min(worst, float(np.min(s.xl - s.x)))
    # continuous-time invariance, up to the O(dt) error of the hold
    assert worst >= PHYS.l_v - 0.05


def test_stopped_behind_a_stopped_leader_does_not_creep() -> None:
    # both at rest, gap inside the margin: the gap barrier has relative degree 2, its
    # exponential condition must forbid accelerating (a first-order one cannot see a_x)
    c = CBFConfig()
    out = CBFFilter(_nominal(4.0, 0.0), PHYS, cfg=c)(
        _obs(y=PHYS.w_l, vx=0.0, xl=5.3, vxl=0.0)
    )
    gap = 5.3 - PHYS.l_v - c.margin_lon
    assert gap < 0
    assert out.ax[0] == pytest.approx(max(c.gamma**2 * gap, -PHYS.a_x_d))
    assert out.ax[0] < 0


def test_own_lane_leader_is_one_more_barrier() -> None:
    # E in its own lane, P 15 m ahead and 2 m/s slower (h_lon just below 0, above
    # the lateral component -2.1 m): the P barrier bounds a_x
    s = TrafficState.from_arrays(
        x=0.0,
        y=0.0,
        vx=30.0,
        vy=0.0,
        xl=80.0,
        vxl=30.0,
        xf=-80.0,
        vxf=30.0,
        xp=15.0,
        vxp=28.0,
    )
    obs = Observation(
        s, 0.0, np.zeros(1), np.zeros(1), np.zeros(1, np.int8), np.zeros(1)
    )
    filt = CBFFilter(_nominal(2.0, 0.0), PHYS)
    assert len(filt.barriers(obs)) == 3
    out = filt(obs)
    assert out.ax[0] < 0
    # without P the nominal action passes
    s2 = TrafficState.from_arrays(
        x=0.0, y=0.0, vx=30.0, vy=0.0, xl=80.0, vxl=30.0, xf=-80.0, vxf=30.0
    )
    obs2 = Observation(s2, 0.0, np.zeros(1), np.zeros(1), np.zeros(1, np.int8))
    assert filt(obs2).ax[0] == 2.0
