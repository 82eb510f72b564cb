"""Closed-loop and constraint tests of the MPC lane-change planner (docs/method.md §4)."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics, SimConfig
from safin.planners.mpc import (
    MPCConfig,
    MPCPlanner,
    accel_envelope,
    fuel_rate,
    horizon_matrices,
)
from safin.planners.qp import STATUS_FAILED, ADMMSettings, OSQPReference
from safin.sim.behavior import Behavior
from safin.sim.dynamics import integrate
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch, sample_class
from safin.sim.state import TrafficState

PHYS = Physics()


def constant_traffic(xl, vxl, al, xf, vxf, vx=30.0, n=None) -> ScenarioBatch:
    """E at x = 0, y = 0; L with constant acceleration, F at constant speed."""
    st = TrafficState.from_arrays(
        x=0.0, y=0.0, vx=vx, vy=0.0, xl=xl, vxl=vxl, xf=xf, vxf=vxf
    )
    b = st.batch
    return ScenarioBatch(
        state0=st,
        leader=Behavior.constant(np.broadcast_to(np.asarray(al, float), (b,)).copy()),
        follower=Behavior.constant(np.zeros(b)),
        cfg=SimConfig(),
        cls=np.zeros(b, np.int8),
    )


def test_horizon_matrices_reproduce_the_exact_zoh_integration() -> None:
    N, dt = 30, 0.1
    Gv, Gp, Dj = horizon_matrices(N, dt)
    rng = np.random.default_rng(0)
    a = rng.uniform(-3, 3, N)
    p, v = np.array([1.5]), np.array([20.0])
    for k in range(N):
        p, v = integrate(p, v, a[k : k + 1], dt)
        assert p[0] == pytest.approx(1.5 + (k + 1) * dt * 20.0 + Gp[k] @ a, abs=1e-9)
        assert v[0] == pytest.approx(20.0 + Gv[k] @ a, abs=1e-9)
    np.testing.assert_allclose(Dj @ a, np.diff(a, prepend=0.0))


def test_fuel_rate_is_kamal_with_max_a() -> None:
    v = np.array([30.0, 30.0])
    f = fuel_rate(v, np.array([-2.0, 1.0]))
    idle = 0.1569 + 2.450e-2 * 30 - 7.415e-4 * 900 + 5.975e-5 * 27000
    assert f[0] == pytest.approx(idle)
    assert f[1] == pytest.approx(idle + 0.07224 + 9.681e-2 * 30 + 1.075e-3 * 900)


def test_open_gap_lane_change_crosses_the_border_at_1_9_s() -> None:
    sc = constant_traffic(
        xl=[150.0, 80.0], vxl=30.0, al=0.0, xf=[-150.0, -80.0], vxf=30.0
    )
    pl = MPCPlanner(PHYS)
    res = rollout(pl, sc)
    out, tr = res.outcome, res.traj
    assert tr is not None
    assert np.all(out.success) and not np.any(out.collided)
    np.testing.assert_allclose(out.lane_change_time, 1.9, atol=0.051)
    np.testing.assert_allclose(out.final_y, PHYS.w_l, atol=0.02)
    # near bang-bang at a_y_plan: full lateral acceleration for the first 1.7 s
    assert np.all(tr.ay[:17] > 0.99 * PHYS.a_y_plan)
    assert np.all(tr.info["mpc_wait"] == 0)
    assert pl.stats["fallback"] == 0


def test_closed_gap_keeps_the_ego_out_of_the_target_lane() -> None:
    # L and F bumper to bumper right next to the ego, same speed: no gap at all
    sc = constant_traffic(xl=[2.5, 4.0], vxl=30.0, al=0.0, xf=[-2.5, -1.0], vxf=30.0)
    pl = MPCPlanner(PHYS)
    res = rollout(pl, sc)
    tr = res.traj
    assert tr is not None
    y = tr.states["y"]
    assert y.max() <= PHYS.y_s + 1e-3
    assert not np.any(res.outcome.collided)
    assert not np.any(res.outcome.occupancy_violation)
    assert np.all(tr.info["mpc_wait"][5:] == 1)
    # it waits at the edge of its lane, ready to go
    assert np.all(y[-1] > PHYS.y_s - 0.1)


def test_paper_like_mode_always_enters() -> None:
    # "always" follows the lateral plan regardless of the gap: into the closed gap
    sc = constant_traffic(xl=[2.5], vxl=30.0, al=0.0, xf=[-2.5], vxf=30.0)
    res = rollout(MPCPlanner(PHYS, MPCConfig(lane_decision="always")), sc)
    assert res.outcome.collided[0]
    assert res.traj is not None
    assert res.traj.states["y"].max() > PHYS.y_s


def test_gap_opening_later_is_taken() -> None:
    # closed at first (L 3 m ahead, F 3 m behind); L pulls away, F is slower
    sc = constant_traffic(xl=[3.0], vxl=30.0, al=2.0, xf=[-3.0], vxf=29.0)
    res = rollout(MPCPlanner(PHYS), sc)
    assert res.outcome.success[0] and not res.outcome.collided[0]
    assert res.traj is not None
    assert res.traj.info["mpc_wait"][0, 0] == 1  # it waited first


def test_hard_constraints_hold_in_closed_loop_on_random_scenarios() -> None:
    sc = ScenarioBatch.concat([sample_class(c, 60, seed=11) for c in (1, 2, 3, 4)])
    pl = MPCPlanner(PHYS)
    res = rollout(pl, sc)
    tr = res.traj
    assert tr is not None
    alive = tr.alive[:-1]
    ax, ay = tr.ax[alive], tr.ay[alive]
    J = pl.cfg.jerk
    assert np.all(ax >= -PHYS.a_x_d - 1e-12) and np.all(ax <= PHYS.a_x_a + 1e-12)
    assert np.all(np.abs(ay) <= PHYS.a_y_plan + 1e-12)
    # jerk against the previously applied action (0 before the first step)
    both = alive[1:] & alive[:-1]
    dax = np.abs(np.diff(tr.ax, axis=0, prepend=0.0))
    day = np.abs(np.diff(tr.ay, axis=0, prepend=0.0))
    assert dax[0].max() <= J + 1e-12 and day[0].max() <= J + 1e-12
    assert np.all(dax[1:][both] <= J + 1e-9) and np.all(day[1:][both] <= J + 1e-9)
    assert np.all(tr.states["vx"] >= 0)
    # the solver statistics add up, and fallbacks are rare
    st = pl.stats
    assert st["admm"] + st["osqp"] + st["failed"] == st["qp"]
    assert st["fallback"] <= 1e-3 * st["steps"]
    assert np.all(np.isin(tr.info["mpc_status"], [0, 1, 2]))
    # the MPC ignores F's reaction, so some runs collide, but most succeed
    assert res.outcome.success.mean() > 0.7


def test_batched_solution_agrees_with_unbatched_osqp() -> None:
    sc = sample_class(3, 64, seed=2)
    pl = MPCPlanner(PHYS)
    captured = []
    orig = pl.solver_lon.solve

    def spy(q, l, u, h=None, **kw):
        r = orig(q, l, u, h, **kw)
        captured.append((q, l, u, h, r.x))
        return r

    pl.solver_lon.solve = spy  # type: ignore[method-assign]
    rollout(pl, sc, record=False)
    ref = OSQPReference(pl.s_lon, eps=1e-8, max_iter=200_000)
    dev0 = []
    for q, l, u, h, x in captured[::10]:
        for b in range(q.shape[0]):
            xr, ok = ref.solve_one(q[b], l[b], u[b], h[b])
            assert ok
            dev0.append(abs(x[b, 0] - xr[0]))
    dev0 = np.array(dev0)
    assert np.percentile(dev0, 99) < 0.03
    assert dev0.max() < 0.1


def test_unsolved_problems_get_the_counted_safe_fallback() -> None:
    bad = ADMMSettings(max_iter=1, check_every=1, osqp_fallback=False)
    pl = MPCPlanner(PHYS, MPCConfig(solver_lat=bad, solver_lon=bad))
    sc = constant_traffic(xl=[60.0], vxl=30.0, al=0.0, xf=[-60.0], vxf=30.0)
    sc = ScenarioBatch(
        state0=TrafficState.from_arrays(
            x=0.0, y=0.5, vx=30.0, vy=0.8, xl=60.0, vxl=30.0, xf=-60.0, vxf=30.0
        ),
        leader=sc.leader,
        follower=sc.follower,
        cfg=sc.cfg,
        cls=sc.cls,
    )
    res = rollout(pl, sc)
    tr = res.traj
    assert tr is not None
    assert np.all(tr.info["mpc_status"] == STATUS_FAILED)
    assert pl.stats["fallback"] == 100
    # brake as hard as the jerk limit allows, and stop the lateral motion
    np.testing.assert_allclose(tr.ax[:6, 0], [-1, -2, -3, -4, -5, -6])
    assert tr.ay[0, 0] == pytest.approx(-PHYS.a_y_plan)
    assert tr.states["y"].max() < 0.5 + 0.8 * 0.8


def test_accel_envelope_bounds_every_admissible_plan() -> None:
    rng = np.random.default_rng(4)
    a_prev = rng.uniform(-6, 4, 50)
    lo, hi = accel_envelope(a_prev, 1.0, -6.0, 4.0, 30)
    a = np.empty((50, 30))
    prev = a_prev
    for k in range(30):
        prev = np.clip(prev + rng.uniform(-1, 1, 50), -6, 4)
        a[:, k] = prev
    assert np.all(a >= lo - 1e-12) and np.all(a <= hi + 1e-12)
    assert np.all(np.abs(np.diff(lo, axis=1)) <= 1 + 1e-12)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match=r"mpc\.horizon"):
        MPCConfig(horizon=1)
    with pytest.raises(ValueError, match=r"mpc\.lane_decision"):
        MPCConfig(lane_decision="never")
    with pytest.raises(ValueError, match=r"mpc\.jerk"):
        MPCConfig(jerk=0.0)
    with pytest.raises(ValueError, match="dt"):
        MPCPlanner(PHYS, dt=0.0)


def test_same_inputs_same_plan() -> None:
    sc = sample_class(4, 20, seed=5)
    a = rollout(MPCPlanner(PHYS), sc).traj
    b = rollout(MPCPlanner(PHYS), sc).traj
    assert a is not None and b is not None
    np.testing.assert_array_equal(a.ax, b.ax)
    np.testing.assert_array_equal(a.ay, b.ay)
