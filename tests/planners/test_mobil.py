"""IDM + MOBIL: highway-env's IDM, the safety criterion, and the MPC's lateral motion."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics, SimConfig
from safin.planners.mobil import MobilConfig, MobilPlanner, highway_idm
from safin.planners.mpc import MPCPlanner
from safin.sim.behavior import Behavior
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch
from safin.sim.state import Observation, TrafficState

PHYS = Physics()


def test_highway_idm_by_hand() -> None:
    c = MobilConfig()
    v, v0, d, vl = 30.0, 30.0, 40.0, 25.0
    d_star = 10.0 + v * 1.5 + v * (v - vl) / (2 * np.sqrt(3.0 * 5.0))
    want = 3.0 * (1 - (v / v0) ** 4) - 3.0 * (d_star / d) ** 2
    got = highway_idm(np.array([v]), np.array([v0]), np.array([d]), np.array([vl]), c)
    assert got[0] == pytest.approx(max(want, -6.0))
    one = np.ones(1)
    free = highway_idm(20.0 * one, 30.0 * one, np.inf * one, 0.0 * one, c)
    assert free[0] == pytest.approx(3.0 * (1 - (20 / 30) ** 4))


def test_highway_idm_matches_highway_env() -> None:
    behavior = pytest.importorskip("highway_env.vehicle.behavior")
    idm = behavior.IDMVehicle
    c = MobilConfig()
    assert (c.politeness, c.b_safe, c.a_gain, c.decision_period) == (
        idm.POLITENESS,
        idm.LANE_CHANGE_MAX_BRAKING_IMPOSED,
        idm.LANE_CHANGE_MIN_ACC_GAIN,
        idm.LANE_CHANGE_DELAY,
    )
    assert (c.acc, -c.dec, c.s0, c.t_gap, c.delta, c.acc_max) == (
        idm.COMFORT_ACC_MAX,
        idm.COMFORT_ACC_MIN,
        idm.DISTANCE_WANTED,
        idm.TIME_WANTED,
        idm.DELTA,
        idm.ACC_MAX,
    )


def _obs(t: float = 0.0, **kw: float) -> Observation:
    # highway-env's IDM wants ~67 m at 30 m/s: distant traffic by default
    base = dict(x=0.0, y=0.0, vx=30.0, vy=0.0, xl=200.0, vxl=30.0, xf=-200.0, vxf=30.0)
    base.update(kw)
    s = TrafficState.from_arrays(**base)
    return Observation(s, t, np.zeros(1), np.zeros(1), np.zeros(1, np.int8))


def test_safe_gap_starts_the_change_unsafe_one_waits() -> None:
    pl = MobilPlanner(PHYS)
    out = pl(_obs())
    assert out.info["mobil_changing"][0] == 1 and out.ay[0] > 0
    # F 40 m behind at 30 m/s: its predicted braking behind E exceeds b_safe
    c = MobilConfig()
    one = np.ones(1)
    a_f = highway_idm(30.0 * one, 30.0 * one, 40.0 * one, 30.0 * one, c)
    assert a_f[0] < -c.b_safe
    pl = MobilPlanner(PHYS)
    out = pl(_obs(xf=-40.0))
    assert out.info["mobil_changing"][0] == 0 and out.ay[0] == 0.0
    # ... and so does the ego's own braking behind an L 40 m ahead (mandatory change)
    pl = MobilPlanner(PHYS)
    out = pl(_obs(xl=40.0))
    assert out.info["mobil_changing"][0] == 0


def test_decisions_only_every_period() -> None:
    pl = MobilPlanner(PHYS)
    pl(_obs(xf=-40.0))  # t = 0: unsafe, waits
    out = pl(_obs(t=0.5))  # safe now, but no decision before t = 1 s
    assert out.info["mobil_changing"][0] == 0
    out = pl(_obs(t=1.0))
    assert out.info["mobil_changing"][0] == 1


def test_lateral_motion_is_the_mpcs() -> None:
    """With distant traffic MOBIL changes at t = 0; its lateral trajectory is the MPC's
    closed-loop one (the lateral QP sees only the lateral state)."""
    cfg = SimConfig(horizon=4.0)
    s0 = TrafficState.from_arrays(
        x=0.0, y=0.0, vx=30.0, vy=0.0, xl=200.0, vxl=30.0, xf=-200.0, vxf=30.0
    )
    sc = ScenarioBatch(
        s0,
        Behavior.constant(np.zeros(1)),
        Behavior.constant(np.zeros(1)),
        cfg,
        np.zeros(1, np.int8),
    )
    y_mobil = rollout(MobilPlanner(PHYS), sc).traj
    y_mpc = rollout(MPCPlanner(PHYS), sc).traj
    assert y_mobil is not None and y_mpc is not None
    np.testing.assert_allclose(
        y_mobil.states["y"][:, 0], y_mpc.states["y"][:, 0], atol=1e-9
    )


def test_follows_the_own_lane_leader_while_in_the_original_lane() -> None:
    """P ahead in the original lane brakes the ego by highway-env's IDM behind P,
    until the ego's centre has crossed into the target lane."""
    c = MobilConfig()
    one = np.ones(1)

    def obs_p(y: float, xp: float, vxp: float) -> Observation:
        o = _obs(y=y)
        s = o.state.with_own_leader(xp * one, vxp * one, np.ones(1, bool))
        return Observation(s, 0.0, np.zeros(1), np.zeros(1), np.zeros(1, np.int8))

    want = highway_idm(30.0 * one, 30.0 * one, 30.0 * one, 20.0 * one, c)
    assert want[0] < -3.0
    out = MobilPlanner(PHYS)(obs_p(0.0, 30.0, 20.0))
    assert out.ax[0] == pytest.approx(max(want[0], -PHYS.a_x_d))
    # with E's centre past the lane border P no longer counts
    past = MobilPlanner(PHYS)(obs_p(0.6 * PHYS.w_l, 30.0, 20.0))
    no_p = MobilPlanner(PHYS)(_obs(y=0.6 * PHYS.w_l))
    assert past.ax[0] == no_p.ax[0] > -1.0
