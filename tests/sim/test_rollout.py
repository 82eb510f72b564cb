"""The batched rollout against the scalar reference, and its metrics (docs/method.md §2, 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from safin.config import SimConfig
from safin.planners.basic import FeedbackLaneChange, LaneKeep
from safin.sim.behavior import Behavior
from safin.sim.reference import simulate_scalar
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch, sample_class
from safin.sim.state import TrafficState


def _one(
    state: dict[str, float],
    leader: Behavior,
    follower: Behavior,
    cfg: SimConfig | None = None,
) -> ScenarioBatch:
    return ScenarioBatch(
        TrafficState.from_arrays(**state),
        leader,
        follower,
        cfg or SimConfig(),
        np.zeros(1, dtype=np.int8),
    )


@pytest.mark.parametrize("cls", [1, 2, 3, 4])
def test_batched_equals_scalar_reference(cls: int) -> None:
    sc = sample_class(cls, 300, seed=7)
    planner = FeedbackLaneChange()
    res = rollout(planner, sc, record=False)
    o = res.outcome
    s0 = sc.state0

    def policy(st: tuple[float, ...]) -> tuple[float, float]:
        obs_state = TrafficState.from_arrays(
            **dict(
                zip(("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf"), st, strict=True)
            )
        )
        from safin.sim.state import Observation

        ax, ay = planner(
            Observation(
                obs_state, 0.0, np.zeros(1), np.zeros(1), np.zeros(1, dtype=np.int8)
            )
        )
        return float(ax[0]), float(ay[0])

    for i in range(sc.batch):
        ref = simulate_scalar(
            tuple(
                float(getattr(s0, f)[i])
                for f in ("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf")
            ),  # type: ignore[arg-type]
            float(sc.leader.sched_a[i, 0]),
            int(sc.follower.mode[i]),
            float(sc.follower.h_s[i]),
            float(sc.follower.t_g[i]),
            policy,
            sc.cfg,
        )
        assert bool(o.collided[i]) == ref.collided, i
        assert bool(o.success[i]) == ref.success, i
        if ref.collided:
            assert o.collision_time[i] == pytest.approx(ref.collision_time)
        else:
            assert math.isnan(o.collision_time[i])
        assert o.final_y[i] == pytest.approx(ref.final_y, abs=1e-9)
        if ref.success:
            assert o.lane_change_time[i] == pytest.approx(ref.lane_change_time)


def test_aggressive_idm_behind_constant_leader_matches_spec() -> None:
    """Issue 2 'done when': an aggressive IDM F behind a braking L, to within centimetres.

    The reference integrates the IDM of docs/method.md §2.3 with 100 substeps per 0.1 s step of ZOH
    (the same model), and L in closed form.
    """
    cfg = SimConfig()
    sc = _one(
        dict(x=0.0, y=0.0, vx=30.0, vy=0.0, xl=15.0, vxl=30.0, xf=-12.0, vxf=30.0),
        Behavior.constant([-1.0]),
        Behavior.idm([1], [6.0], [1.5]),
    )
    res = rollout(LaneKeep(), sc)
    assert res.traj is not None
    t = res.traj.t
    # L in closed form.
    np.testing.assert_allclose(
        res.traj.states["xl"][:, 0], 15 + 30 * t - 0.5 * t**2, atol=1e-9
    )
    # F: the IDM evaluated once per step (held over the step) in plain Python.
    from safin.sim.reference import idm_scalar

    xf, vf, xl, vl = -12.0, 30.0, 15.0, 30.0
    for k in range(cfg.n_steps):
        a = idm_scalar(xl - xf - 5.0, vf, vl, vl, 6.0, 1.5, cfg.idm)
        xf, vf = xf + vf * 0.1 + 0.5 * a * 0.01, vf + a * 0.1
        xl, vl = xl + vl * 0.1 - 0.5 * 0.01, vl - 0.1
        assert abs(res.traj.states["xf"][k + 1, 0] - xf) < 0.02
    assert not res.outcome.collided[0]


def test_collision_freezes_and_is_timed() -> None:
    # Ego already in the target lane, stopped L 20 m ahead, ego at 20 m/s, no braking.
    sc = _one(
        dict(x=0.0, y=3.5, vx=20.0, vy=0.0, xl=20.0, vxl=0.0, xf=-50.0, vxf=0.0),
        Behavior.constant([0.0]),
        Behavior.constant([0.0]),
    )

    def go(obs):  # type: ignore[no-untyped-def]
        return np.zeros(1), np.zeros(1)

    res = rollout(go, sc)
    o, tr = res.outcome, res.traj
    assert tr is not None
    # |x - 20| < 5 first at x > 15, i.e. 20 t > 15 -> t = 0.8 s on the grid.
    assert o.collided[0] and o.collided_with[0] == 1
    assert o.collision_time[0] == pytest.approx(0.8)
    k = 8
    assert np.all(tr.states["x"][k:, 0] == tr.states["x"][k, 0])
    assert not tr.alive[k, 0] and tr.alive[k - 1, 0]
    assert not o.success[0]


def test_lane_change_time_is_grid_crossing() -> None:
    """Bang-bang at a_y = 1 crosses y = 1.75 at t = 1.9 s on the 0.1 s grid (docs/method.md §1)."""
    sc = _one(
        dict(x=0.0, y=0.0, vx=30.0, vy=0.0, xl=200.0, vxl=30.0, xf=-200.0, vxf=30.0),
        Behavior.constant([0.0]),
        Behavior.constant([0.0]),
    )
    res = rollout(FeedbackLaneChange(), sc)
    assert res.outcome.success[0]
    assert res.outcome.lane_change_time[0] == pytest.approx(1.9)
    assert res.outcome.final_y[0] == pytest.approx(3.5, abs=0.02)


def test_chunked_equals_unchunked() -> None:
    sc = sample_class(3, 1000, seed=3)
    a = rollout(FeedbackLaneChange(), sc, record=False).outcome
    b = rollout(FeedbackLaneChange(), sc, record=False, chunk_size=256).outcome
    for f in a.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_mixed_behaviours_in_one_batch() -> None:
    """constant, idm, schedule and trajectory rows together equal each run alone."""
    cfg = SimConfig(horizon=3.0)
    st = dict(x=0.0, y=0.0, vx=20.0, vy=0.0, xl=20.0, vxl=20.0, xf=-20.0, vxf=20.0)
    t = np.arange(0, 3.01, 0.1)
    leaders = [
        Behavior.constant([-2.0]),
        Behavior.idm([1], [6.0], [1.5], [25.0]),
        Behavior.schedule([np.array([0.0, 1.0])], [np.array([1.0, -3.0])]),
        Behavior.trajectory([t], [20 + 20 * t - 0.5 * t**2], [20 - t]),
    ]
    singles = [
        rollout(FeedbackLaneChange(), _one(st, b, Behavior.idm([0], [6.0], [1.5]), cfg))
        for b in leaders
    ]
    mixed_sc = ScenarioBatch.concat(
        [_one(st, b, Behavior.idm([0], [6.0], [1.5]), cfg) for b in leaders]
    )
    mixed = rollout(FeedbackLaneChange(), mixed_sc)
    assert mixed.traj is not None
    for i, s in enumerate(singles):
        assert s.traj is not None
        for f in ("x", "xl", "vxl", "xf"):
            np.testing.assert_allclose(
                mixed.traj.states[f][:, i], s.traj.states[f][:, 0], atol=1e-12
            )
    # The replayed leader follows its log exactly.
    np.testing.assert_allclose(
        mixed.traj.states["xl"][:, 3], 20 + 20 * t - 0.5 * t**2, atol=1e-9
    )
    # The schedule switches at t = 1 s.
    vxl = mixed.traj.states["vxl"][:, 2]
    assert vxl[10] == pytest.approx(21.0) and vxl[20] == pytest.approx(18.0)


def test_sampler_is_reproducible_and_chunk_independent() -> None:
    a = sample_class(2, 25_000, seed=11)
    b = sample_class(2, 5_000, seed=11, start=20_000)
    np.testing.assert_array_equal(a.state0.xl[20_000:], b.state0.xl)
    np.testing.assert_array_equal(a.follower.mode[20_000:], b.follower.mode)
    c = sample_class(2, 100, seed=12)
    assert not np.array_equal(a.state0.xl[:100], c.state0.xl)
    # Ranges of docs/method.md §8.1.
    s = a.state0
    assert s.xl.min() >= 7 and s.xl.max() <= 37
    assert (-s.xf).min() >= 7 and (-s.xf).max() <= 37
    assert a.leader.sched_a.max() <= 0 and a.leader.sched_a.min() >= -6
    assert 0.45 < np.mean(a.follower.mode == 1) < 0.55
    assert s.vx.min() >= 25 and s.vx.max() <= 35
