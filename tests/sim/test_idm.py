"""Physical-scenario and equivalence tests of the IDM (docs/method.md §2.3)."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import IDMConfig, SimConfig
from safin.planners.basic import LaneKeep
from safin.sim.behavior import Behavior
from safin.sim.idm import AGGRESSIVE, CAUTIOUS, follower_idm_accel, idm_accel
from safin.sim.reference import idm_scalar
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch
from safin.sim.state import TrafficState
from tests.helpers import idm_paper

CFG = IDMConfig()


def test_idm_matches_scalar_reference(rng: np.random.Generator) -> None:
    n = 2000
    gap = rng.uniform(-2, 60, n)
    v = rng.uniform(0, 40, n)
    vl = rng.uniform(0, 40, n)
    vm = rng.uniform(0, 40, n)
    hs = rng.uniform(5, 8, n)
    tg = rng.uniform(1, 2, n)
    got = idm_accel(gap, v, vl, vm, hs, tg, CFG)
    want = [idm_scalar(*args, CFG) for args in zip(gap, v, vl, vm, hs, tg, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_free_road_is_free() -> None:
    a = idm_accel(
        np.array([np.inf]),
        np.array([10.0]),
        np.array([0.0]),
        np.array([20.0]),
        5.0,
        1.0,
        CFG,
    )
    assert a[0] == pytest.approx(4.0 * (1 - 0.5**4))


def test_paper_v_m_brakes_at_equal_speed() -> None:
    """With v_m = v_lead (docs/method.md §2.3 note) F brakes a little even when matching its leader."""
    a = idm_accel(
        np.array([1e6]),
        np.array([30.0]),
        np.array([30.0]),
        np.array([30.0]),
        6.0,
        1.5,
        CFG,
    )
    assert a[0] < 0


@pytest.mark.parametrize("mode", [CAUTIOUS, AGGRESSIVE])
def test_follower_stops_behind_stopped_leader(mode: int) -> None:
    """HighwayEnv's test_stop_before_obstacle: F stops about h_s behind a stopped vehicle.

    A stopped L is 60 m ahead of F; E sits stopped next to L in the original lane
    (so the cautious F, which follows E while E is ahead, faces the same obstacle).
    """
    h_s = 6.0
    cfg = SimConfig(horizon=60.0)
    state = TrafficState.from_arrays(
        x=60.0, y=0.0, vx=0.0, vy=0.0, xl=60.0, vxl=0.0, xf=0.0, vxf=15.0
    )
    sc = ScenarioBatch(
        state,
        Behavior.constant([0.0]),
        Behavior.idm([mode], [h_s], [1.5]),
        cfg,
        np.zeros(1, dtype=np.int8),
    )

    def stay(obs):  # type: ignore[no-untyped-def]
        return np.zeros(1), np.zeros(1)

    res = rollout(stay, sc)
    assert res.traj is not None
    xf = res.traj.states["xf"][-1, 0]
    vxf = res.traj.states["vxf"][-1, 0]
    bumper_gap = 60.0 - xf - cfg.physics.l_v
    assert vxf < 0.05
    assert bumper_gap == pytest.approx(h_s, abs=0.5)
    assert np.all(res.traj.states["vxf"] >= 0)


@pytest.mark.parametrize("mode", [CAUTIOUS, AGGRESSIVE])
def test_follower_approaches_leader_speed_on_open_road(mode: int) -> None:
    """Far behind a leader at 25 m/s, F (v_m = v_lead) settles just below that speed."""
    cfg = SimConfig(horizon=60.0)
    state = TrafficState.from_arrays(
        x=-400.0, y=0.0, vx=25.0, vy=0.0, xl=2000.0, vxl=25.0, xf=0.0, vxf=15.0
    )
    sc = ScenarioBatch(
        state,
        Behavior.constant([0.0]),
        Behavior.idm([mode], [6.0], [1.5]),
        cfg,
        np.zeros(1, dtype=np.int8),
    )
    res = rollout(LaneKeep(), sc)
    assert res.traj is not None
    v_end = res.traj.states["vxf"][-1, 0]
    assert 22.0 < v_end <= 25.0


def test_cautious_follows_ego_only_when_ahead() -> None:
    x = np.array([10.0, -10.0])
    a_c = follower_idm_accel(
        x,
        np.full(2, 20.0),
        np.full(2, 50.0),
        np.full(2, 20.0),
        np.zeros(2),
        np.full(2, 20.0),
        np.array([CAUTIOUS] * 2),
        6.0,
        1.5,
        5.0,
        CFG,
    )
    a_a = follower_idm_accel(
        x,
        np.full(2, 20.0),
        np.full(2, 50.0),
        np.full(2, 20.0),
        np.zeros(2),
        np.full(2, 20.0),
        np.array([AGGRESSIVE] * 2),
        6.0,
        1.5,
        5.0,
        CFG,
    )
    assert a_c[0] < a_a[0]  # E 10 m ahead: the cautious F brakes harder
    assert a_c[1] == pytest.approx(a_a[1])  # E behind F: both follow L


# ---------------------------------------------------------------- pinned constants
# The paper's IDM: a = a_{x,a} = 4, b = a_{x,d} = 6 (section 3.2), δ = 4 and the
# clip to [−6, 4] (Treiber's exponent; the vehicles' limits). Written out with
# literals (tests.helpers.idm_paper), so that a changed default (e.g. b = 3) fails
# here and in the rollout.


def test_idm_constants_are_the_papers() -> None:
    cfg = IDMConfig()
    assert (cfg.a, cfg.b, cfg.delta) == (4.0, 6.0, 4.0)
    assert (cfg.a_min, cfg.a_max) == (-6.0, 4.0)
    assert (cfg.min_gap, cfg.min_v_m) == (0.1, 1.0)
    assert SimConfig().idm == cfg
    # a hand-computed point: gap 20 m, v = 30, v_lead = 28, h_s = 6, t_g = 1.5:
    # s* = 6 + 45 + 60/(2·sqrt 24) = 57.1237 m; 4·(1 − (30/28)^4 − (s*/20)^2) < −6
    assert idm_paper(20.0, 30.0, 28.0, 6.0, 1.5) == -6.0
    # gap 60 m at equal speeds 25, h_s = 5, t_g = 1: s* = 30; 4·(1 − 1 − 0.25) = −1
    assert idm_paper(60.0, 25.0, 25.0, 5.0, 1.0) == pytest.approx(-1.0, abs=1e-12)


def test_idm_matches_the_papers_constants(rng: np.random.Generator) -> None:
    n = 3000
    gap = rng.uniform(0.0, 80.0, n)
    v = rng.uniform(0.0, 40.0, n)
    vl = rng.uniform(0.0, 40.0, n)
    hs = rng.uniform(5, 8, n)
    tg = rng.uniform(1, 2, n)
    got = idm_accel(gap, v, vl, vl, hs, tg, CFG)
    want = [idm_paper(*a) for a in zip(gap, v, vl, hs, tg, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # the b of the desired gap matters on these states (a test that can fail)
    soft = IDMConfig(b=3.0)
    assert np.abs(idm_accel(gap, v, vl, vl, hs, tg, soft) - got).max() > 0.1


def test_rollout_drives_f_by_the_papers_idm() -> None:
    """Every step of a sampled scenario batch: F's applied acceleration is the paper's IDM."""
    from safin.sim.scenario import sample_class

    sc = ScenarioBatch.concat([sample_class(c, 50, seed=3) for c in (1, 4)])
    res = rollout(LaneKeep(), sc)
    tr = res.traj
    assert tr is not None
    st = tr.states
    mode, hs, tg = sc.follower.mode, sc.follower.h_s, sc.follower.t_g
    l_v = sc.cfg.physics.l_v
    assert l_v == 5.0
    checked = 0
    for k in range(tr.af.shape[0]):
        for b in np.flatnonzero(tr.alive[k + 1])[::7]:
            follows_e = mode[b] == CAUTIOUS and st["x"][k, b] > st["xf"][k, b]
            lead = "x" if follows_e else "xl"
            vlead = "vx" if follows_e else "vxl"
            gap = st[lead][k, b] - st["xf"][k, b] - l_v
            want = idm_paper(gap, st["vxf"][k, b], st[vlead][k, b], hs[b], tg[b])
            assert tr.af[k, b] == pytest.approx(want, abs=1e-9)
            checked += 1
    assert checked > 500
