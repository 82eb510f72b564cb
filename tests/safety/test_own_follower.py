"""The original lane's follower B in the evasion (safin.safety.own_follower)."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics
from safin.safety.evasion import predict_worst, safe_evasion
from safin.safety.own_follower import (
    own_follower_min_gap,
    own_follower_min_gap_reference,
    own_follower_ok,
)
from safin.safety.own_leader import own_lane_entry_time, own_lane_level
from safin.safety.supervisor import Decision, Supervisor
from safin.sim.dynamics import integrate_clipped
from safin.sim.state import Observation, TrafficState
from tests.helpers import uniform_states

PHYS = Physics()
DT = 0.1


def test_min_gap_equals_the_dense_brute_force(rng: np.random.Generator) -> None:
    s = uniform_states(rng, 400, y=(-0.5, 3.6), v=(0.0, 35.0), vy=(-1.5, 1.5))
    xb = s.x - rng.uniform(0.0, 60.0, s.batch)
    vb = rng.uniform(0.0, 40.0, s.batch)
    res = safe_evasion(s, True, PHYS)
    t_yf = np.asarray(res.t_yf)
    t2 = rng.uniform(0.0, 1.0, s.batch) * t_yf
    g = own_follower_min_gap(s, xb, vb, t_yf, t2, PHYS)
    t_p = own_lane_entry_time(s.y, s.vy, PHYS)
    checked = 0
    for i in range(s.batch):
        ref = own_follower_min_gap_reference(
            s.x[i], s.vx[i], xb[i], vb[i], t_p[i], t_yf[i], t2[i], PHYS
        )
        if np.isinf(ref):
            assert np.isinf(g[i])
            continue
        checked += 1
        # the closed form is the minimum: never above a sample, and at most the
        # sampling resolution below the densest one
        assert g[i] <= ref + 1e-9
        assert g[i] >= ref - 1e-3
    assert checked > 100


def test_min_gap_is_non_decreasing_in_t2(rng: np.random.Generator) -> None:
    s = uniform_states(rng, 300, y=(0.7, 3.6), v=(0.0, 35.0), vy=(-1.5, 1.5))
    xb = s.x - rng.uniform(0.0, 60.0, s.batch)
    vb = rng.uniform(0.0, 40.0, s.batch)
    t_yf = np.asarray(safe_evasion(s, True, PHYS).t_yf)
    prev = None
    for f in np.linspace(0.0, 1.0, 11):
        g = own_follower_min_gap(s, xb, vb, t_yf, f * t_yf, PHYS)
        if prev is not None:
            assert np.all(g >= prev - 1e-9)
        prev = g


def test_window_is_empty_in_the_original_lane() -> None:
    # E at rest laterally in its lane (p_y <= y_s): B right behind it does not count
    s = TrafficState.from_arrays(
        x=[0.0], y=[0.0], vx=[20.0], vy=[0.0], xl=[40.0], vxl=[20.0], xf=[-40.0],
        vxf=[20.0],
    )  # fmt: skip
    t_yf = np.asarray(safe_evasion(s, True, PHYS).t_yf)
    g = own_follower_min_gap(s, np.array([-5.5]), np.array([30.0]), t_yf, t_yf, PHYS)
    assert np.isinf(g[0])


def _straddling() -> TrafficState:
    """E across the border, moving up; L and F far: only B can limit it."""
    return TrafficState.from_arrays(
        x=[0.0], y=[1.6], vx=[10.0], vy=[0.3], xl=[200.0], vxl=[30.0], xf=[-200.0],
        vxf=[0.0],
    )  # fmt: skip


def test_ok_rejects_a_return_into_a_fast_b_and_passes_a_slow_one() -> None:
    s = _straddling()
    ax, ay, aggr = np.array([0.0]), np.array([0.0]), np.array([True])
    fast = own_follower_ok(
        s, np.array([-20.0]), np.array([20.0]), ax, ay, aggr, DT, PHYS
    )
    slow = own_follower_ok(
        s, np.array([-20.0]), np.array([5.0]), ax, ay, aggr, DT, PHYS
    )
    none = own_follower_ok(
        s, np.array([np.nan]), np.array([np.nan]), ax, ay, aggr, DT, PHYS
    )
    assert not fast[0] and slow[0] and none[0]


def test_ok_equals_the_brute_force_on_the_predicted_state(
    rng: np.random.Generator,
) -> None:
    s = uniform_states(rng, 300, y=(0.3, 3.0), v=(5.0, 30.0), vy=(-1.0, 1.0))
    xb = s.x - rng.uniform(0.0, 40.0, s.batch)
    vb = rng.uniform(0.0, 40.0, s.batch)
    ax = rng.uniform(-6.0, 4.0, s.batch)
    ay = rng.uniform(-1.0, 1.0, s.batch)
    aggr = np.ones(s.batch, dtype=bool)
    ok = own_follower_ok(s, xb, vb, ax, ay, aggr, DT, PHYS)
    nxt = predict_worst(s, ax, ay, aggr, DT, PHYS)
    res = safe_evasion(nxt, aggr, PHYS)
    xb1, vb1 = integrate_clipped(xb, vb, np.full(s.batch, PHYS.a_x_f_a), DT)
    t_p = own_lane_entry_time(nxt.y, nxt.vy, PHYS)
    for i in np.flatnonzero(np.asarray(res.safe)):
        ref = own_follower_min_gap_reference(
            nxt.x[i], nxt.vx[i], xb1[i], vb1[i], t_p[i], res.t_yf[i], res.t2[i], PHYS
        )
        want = ref >= PHYS.p_m + PHYS.tol
        if abs(ref - PHYS.p_m - PHYS.tol) > 1e-3:  # away from the sampling resolution
            assert ok[i] == want


def test_supervisor_aborts_rather_than_straddle_in_front_of_a_fast_b() -> None:
    s = _straddling()
    sup = Supervisor(lambda o: (np.zeros(1), np.full(1, 1.0)), PHYS, dt=DT)
    base = dict(t=0.0, af=np.zeros(1), al=np.zeros(1), f_mode=np.ones(1, dtype=np.int8))
    free = sup(Observation(state=s, **base))
    assert free.info["decision"][0] == Decision.PROCEED
    b = np.array([[-20.0, 20.0]])
    step = sup(Observation(state=s, own_follower=b, **base))
    assert step.info["decision"][0] == Decision.ABORT
    # a B beside but clear laterally is not given (it sets the floor): no change
    step = sup(Observation(state=s, own_follower=np.full((1, 2), np.nan), **base))
    assert step.info["decision"][0] == Decision.PROCEED


def test_supervisor_rejects_a_malformed_own_follower() -> None:
    s = _straddling()
    sup = Supervisor(lambda o: (np.zeros(1), np.zeros(1)), PHYS, dt=DT)
    obs = Observation(
        state=s, t=0.0, af=np.zeros(1), al=np.zeros(1), f_mode=np.ones(1, dtype=np.int8),
        own_follower=np.zeros((1, 3)),
    )  # fmt: skip
    with pytest.raises(ValueError, match="own_follower"):
        sup(obs)


def test_level_is_the_border_plus_half_a_width() -> None:
    assert own_lane_level(PHYS) == pytest.approx(0.5 * (PHYS.w_l + PHYS.w_v))


def test_robust_supervisor_moves_b_to_its_worst_corner() -> None:
    """The robust supervisor hands B on at t + τ: measured x + err_x, v + err_v, then
    accelerating at a_x_f_a through the latency (exact world: unchanged)."""
    import dataclasses

    from safin.safety.robust import RobustSupervisor

    b = np.array([[-20.0, 12.0], [np.nan, np.nan]])
    exact = RobustSupervisor(lambda o: (np.zeros(2), np.zeros(2)), PHYS, dt=DT)
    np.testing.assert_array_equal(exact._own_follower_through(b), b)
    world = dataclasses.replace(PHYS, latency=0.2, err_x=0.5, err_v=0.5)
    sup = RobustSupervisor(lambda o: (np.zeros(2), np.zeros(2)), world, dt=DT)
    got = sup._own_follower_through(b)
    v0, a, t = 12.5, PHYS.a_x_f_a, 0.2
    assert got[0, 0] == pytest.approx(-19.5 + v0 * t + 0.5 * a * t * t)
    assert got[0, 1] == pytest.approx(v0 + a * t)
    assert np.isnan(got[1]).all()
    assert sup._own_follower_through(None) is None
