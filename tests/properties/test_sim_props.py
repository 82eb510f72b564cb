"""Hypothesis properties of the simulator (STYLE 2.7)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from safin.config import IDMConfig, SimConfig
from safin.sim.behavior import Behavior
from safin.sim.idm import idm_accel
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch
from safin.sim.state import TrafficState

finite = st.floats(-50, 50, allow_nan=False)
speed = st.floats(0, 40, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    gap1=st.floats(-5, 100),
    dgap=st.floats(0, 50),
    v=speed,
    vl=speed,
    vm=st.floats(0, 40),
    hs=st.floats(5, 8),
    tg=st.floats(1, 2),
)
def test_idm_never_rises_as_gap_shrinks(
    gap1: float, dgap: float, v: float, vl: float, vm: float, hs: float, tg: float
) -> None:
    c = IDMConfig()
    near = idm_accel(
        np.array([gap1]), np.array([v]), np.array([vl]), np.array([vm]), hs, tg, c
    )
    far = idm_accel(
        np.array([gap1 + dgap]),
        np.array([v]),
        np.array([vl]),
        np.array([vm]),
        hs,
        tg,
        c,
    )
    assert near[0] <= far[0] + 1e-12
    assert -6.0 <= near[0] <= 4.0


@st.composite
def scenario_batches(draw: st.DrawFn) -> ScenarioBatch:
    b = draw(st.integers(1, 6))
    vec = lambda lo, hi: draw(arrays(np.float64, b, elements=st.floats(lo, hi)))  # noqa: E731
    state = TrafficState(
        x=vec(-5, 5),
        y=vec(-1, 4),
        vx=vec(0, 40),
        vy=vec(-1.5, 1.5),
        xl=vec(6, 40),
        vxl=vec(0, 40),
        xf=vec(-40, -6),
        vxf=vec(0, 40),
    )
    k = draw(st.integers(1, 4))
    times = np.sort(
        draw(arrays(np.float64, (b, k), elements=st.floats(0, 3), unique=True)), axis=1
    )
    accels = draw(arrays(np.float64, (b, k), elements=st.floats(-6, 4)))
    leader = Behavior.schedule(list(times), list(accels))
    modes = draw(arrays(np.int8, b, elements=st.sampled_from([0, 1])))
    follower = Behavior.idm(modes, vec(5, 8), vec(1, 2))
    return ScenarioBatch(
        state, leader, follower, SimConfig(horizon=3.0), np.zeros(b, dtype=np.int8)
    )


@settings(max_examples=60, deadline=None)
@given(sc=scenario_batches(), seed=st.integers(0, 2**31))
def test_states_finite_speeds_nonnegative_frozen_stay_frozen(
    sc: ScenarioBatch, seed: int
) -> None:
    rng = np.random.default_rng(seed)

    def random_planner(obs):  # type: ignore[no-untyped-def]
        b = obs.state.batch
        return rng.uniform(-6, 4, b), rng.uniform(-2, 2, b)

    res = rollout(random_planner, sc)
    tr = res.traj
    assert tr is not None
    for f, a in tr.states.items():
        assert np.all(np.isfinite(a)), f
    for f in ("vx", "vxl", "vxf"):
        assert np.all(tr.states[f] >= 0), f
    o = res.outcome
    for i in np.flatnonzero(o.collided):
        k = round(o.collision_time[i] / sc.cfg.dt)
        for f, a in tr.states.items():
            assert np.all(a[k:, i] == a[k, i]), f
        assert not tr.alive[k:, i].any()
    assert np.all(o.success <= ~o.collided)
