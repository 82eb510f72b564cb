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


# ------------------------------------------------- the paper's MPC ("always", Table 1)


def _occupied_gaps(res) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """Smallest centre distances to F and to L over the steps with p_y > y_s."""
    st = res.traj.states
    occ = st["y"] > PHYS.y_s
    gf = np.where(occ, st["x"] - st["xf"], np.inf).min(axis=0)
    gl = np.where(occ, st["xl"] - st["x"], np.inf).min(axis=0)
    return gf, gl


@pytest.mark.parametrize(
    ("xl", "xf", "sign"),
    [(150.0, -4.5, 1.0), (4.5, -150.0, -1.0)],
    ids=["F-close-behind", "L-close-ahead"],
)
def test_always_mode_keeps_the_gap_window_it_can_reach(
    xl: float, xf: float, sign: float
) -> None:
    """F 4.5 m behind (or L 4.5 m ahead): the ego first gains (or gives up) the
    missing 0.5 m, and in the target lane stays p_m = 5 m from both."""
    sc = constant_traffic(xl=[xl], vxl=30.0, al=0.0, xf=[xf], vxf=30.0)
    res = rollout(MPCPlanner(PHYS, MPCConfig(lane_decision="always")), sc)
    assert res.traj is not None
    gf, gl = _occupied_gaps(res)
    assert gf[0] >= PHYS.p_m - 1e-3 and gl[0] >= PHYS.p_m - 1e-3
    assert res.outcome.success[0]
    assert sign * res.traj.ax[0, 0] > 0.99  # at the jerk limit, at once
    np.testing.assert_array_equal(res.traj.info["mpc_wait"], 0)


def test_always_mode_enters_a_window_it_cannot_reach() -> None:
    """A 10 m window with F 2 m behind: 'always' enters and collides (the paper's
    MPC, success + collision = 100 %), and its planned shortfall says so."""
    sc = constant_traffic(xl=[8.0], vxl=30.0, al=0.0, xf=[-2.0], vxf=30.0)
    res = rollout(MPCPlanner(PHYS, MPCConfig(lane_decision="always")), sc)
    assert res.traj is not None
    assert res.outcome.collided[0] and not res.outcome.success[0]
    assert res.traj.info["mpc_gap_short"][0, 0] > MPCConfig().viol_tol
    assert res.traj.states["y"].max() > PHYS.y_s


def test_always_mode_honours_every_window_it_plans_for() -> None:
    """Random constant traffic (the MPC's prediction is then exact): wherever the
    plan's shortfall stayed within viol_tol, the closed loop keeps p_m to L and F in
    the target lane to within 1e-3 m; the others are entered anyway."""
    rng = np.random.default_rng(7)
    n = 300
    sc = constant_traffic(
        xl=rng.uniform(3, 40, n),
        vxl=rng.uniform(25, 35, n),
        al=rng.uniform(-3, 2, n),
        xf=-rng.uniform(3, 40, n),
        vxf=rng.uniform(25, 35, n),
    )
    res = rollout(MPCPlanner(PHYS, MPCConfig(lane_decision="always")), sc)
    tr = res.traj
    assert tr is not None
    short = np.where(tr.alive[:-1], tr.info["mpc_gap_short"], 0.0).max(axis=0)
    planned = short <= MPCConfig().viol_tol
    gf, gl = _occupied_gaps(res)
    achieved = np.maximum(PHYS.p_m - gf, PHYS.p_m - gl)
    assert planned.sum() >= 100
    assert achieved[planned].max() < 1e-3
    assert np.all(tr.states["y"][-1][planned] > PHYS.y_s)  # all of them entered
    assert achieved[~planned].max() > 1.0
    np.testing.assert_array_equal(tr.info["mpc_wait"], 0)


def test_mpc_limits_are_the_papers() -> None:
    """Pinned: |a_x| within [−6, 4], |a_y| ≤ 1, jerk 1 m/s² per 0.1 s step, 3 s horizon;
    and the closed loop reaches those limits (a smaller limit would show)."""
    p = Physics()
    assert (p.a_x_a, p.a_x_d, p.a_y_plan, p.a_y_evasion) == (4.0, 6.0, 1.0, 2.0)
    assert (p.a_x_f_a, p.a_x_f_d, p.a_th) == (4.0, 6.0, 0.5)
    assert (p.w_l, p.w_v, p.l_v, p.p_m, p.y_s) == (3.5, 2.0, 5.0, 5.0, 0.75)
    c = MPCConfig()
    assert (c.horizon, c.jerk, c.w_f) == (30, 1.0, 1.0)
    assert SimConfig().dt == 0.1 and SimConfig().horizon == 10.0
    sc = sample_class(4, 60, seed=11)
    res = rollout(MPCPlanner(PHYS, MPCConfig(lane_decision="always")), sc)
    tr = res.traj
    assert tr is not None
    alive = tr.alive[:-1]
    ax, ay = tr.ax[alive], tr.ay[alive]
    assert ax.min() == pytest.approx(-6.0) and ax.max() == pytest.approx(4.0)
    assert ay.min() == pytest.approx(-1.0) and ay.max() == pytest.approx(1.0)
    both = alive[1:] & alive[:-1]
    dax = np.abs(np.diff(tr.ax, axis=0))[both]
    assert dax.max() == pytest.approx(1.0, abs=1e-9)
