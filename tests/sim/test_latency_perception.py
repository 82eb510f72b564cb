"""The world's reaction latency and perception errors in the simulator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safin.config import Physics, SimConfig
from safin.experiments.table1 import run_chunk
from safin.sim.perception import (
    BiasErrors,
    OptimisticErrors,
    ScheduledErrors,
    UniformErrors,
    make_perception,
)
from safin.sim.rollout import rollout
from safin.sim.scenario import sample_class
from safin.sim.state import Observation

WORLD = dataclasses.replace(Physics(), err_x=0.5, err_v=0.4, err_a=0.3)


def _ramp(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
    """a_x = 1 + t, a_y = 0.1 t: every step's command is different."""
    b = obs.state.batch
    return np.full(b, 1.0 + obs.t), np.full(b, 0.1 * obs.t)


@pytest.mark.parametrize("tau", [0.1, 0.2, 0.3])
def test_a_command_acts_tau_later(tau: float) -> None:
    phys = dataclasses.replace(Physics(), latency=tau)
    cfg = SimConfig(horizon=2.0, physics=phys)
    sc = sample_class(1, 8, 0, cfg)
    tr = rollout(_ramp, sc, record=True).traj
    ref = rollout(
        _ramp, sample_class(1, 8, 0, SimConfig(horizon=2.0)), record=True
    ).traj
    assert tr is not None and ref is not None
    n = round(tau / 0.1)
    alive = tr.alive[1:].all(axis=1)
    np.testing.assert_array_equal(tr.ax[:n], 0.0)  # the initial queue: a_x = a_y = 0
    np.testing.assert_array_equal(tr.ay[:n], 0.0)
    k = np.flatnonzero(alive)[-1]
    np.testing.assert_allclose(tr.ax[n : k + 1], ref.ax[: k + 1 - n])
    np.testing.assert_allclose(tr.ay[n : k + 1], ref.ay[: k + 1 - n])


def test_latency_must_be_a_multiple_of_dt() -> None:
    with pytest.raises(ValueError, match=r"params\.latency: must be a multiple"):
        SimConfig(physics=dataclasses.replace(Physics(), latency=0.15))
    for name in ("latency", "err_x", "err_v", "err_a"):
        with pytest.raises(ValueError, match=rf"params\.{name}: must be >= 0"):
            dataclasses.replace(Physics(), **{name: -0.1})


def test_latency_zero_is_bit_for_bit_today() -> None:
    a, _ = run_chunk(4, "safin", 2.0, 0, 0, 64)
    zero = (("err_a", 0.0), ("err_v", 0.0), ("err_x", 0.0), ("latency", 0.0))
    b, _ = run_chunk(4, "safin", 2.0, 0, 0, 64, zero, "uniform")
    import io

    za, zb = np.load(io.BytesIO(a)), np.load(io.BytesIO(b))
    for k in za.files:
        np.testing.assert_array_equal(za[k], zb[k])


def _observed(mode: str, phys: Physics, horizon: float = 3.0, cls: int = 2) -> tuple:
    cfg = SimConfig(horizon=horizon, physics=phys)
    sc = sample_class(cls, 32, 0, cfg)
    seen: list[Observation] = []

    def planner(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        seen.append(obs)
        return np.zeros(obs.state.batch), np.zeros(obs.state.batch)

    res = rollout(planner, sc, record=True, perception=make_perception(mode, phys, 3))
    return seen, res.traj


@pytest.mark.parametrize("mode", ["uniform", "bias", "adversarial"])
def test_errors_stay_within_the_bounds_and_the_ego_is_exact(mode: str) -> None:
    seen, tr = _observed(mode, WORLD)
    for k, obs in enumerate(seen):
        s = obs.state
        for f, bound in (("xl", 0.5), ("vxl", 0.4), ("xf", 0.5), ("vxf", 0.4)):
            assert np.all(np.abs(getattr(s, f) - tr.states[f][k]) <= bound + 1e-12)
        for f in ("x", "y", "vx", "vy"):
            np.testing.assert_array_equal(getattr(s, f), tr.states[f][k])
        assert np.all(np.abs(obs.af - tr.af[k]) <= 0.3 + 1e-12)
        assert np.all(np.abs(obs.al - tr.al[k]) <= 0.3 + 1e-12)
        assert np.all(s.vxl >= 0) and np.all(s.vxf >= 0)


def test_none_is_exact_and_the_modes_differ() -> None:
    assert make_perception("none", WORLD) is None
    assert make_perception("uniform", Physics()) is None  # no bounds, no errors
    seen, tr = _observed("none", WORLD)
    np.testing.assert_array_equal(seen[5].state.xl, tr.states["xl"][5])
    with pytest.raises(ValueError, match="--noise: expected one of"):
        make_perception("gaussian", WORLD)


def test_uniform_is_fresh_each_step_bias_is_slow_adversarial_is_the_corner() -> None:
    u = UniformErrors(WORLD, 0)
    u.reset(1000)
    e0, e1 = u.unit_errors(0, 0.0, 1000), u.unit_errors(1, 0.1, 1000)
    assert abs(np.corrcoef(e0[:, 0], e1[:, 0])[0, 1]) < 0.1
    assert e0.min() < -0.9 and e0.max() > 0.9
    bias = BiasErrors(WORLD, 0)
    bias.reset(1000)
    b0, b1 = bias.unit_errors(0, 0.0, 1000), bias.unit_errors(1, 0.1, 1000)
    assert np.max(np.abs(b1 - b0)) <= 2 * np.pi * 0.1 / 4.0 + 1e-12  # period >= 4 s
    assert np.max(np.abs(b0)) <= 1.0
    corner = OptimisticErrors(WORLD).unit_errors(0, 0.0, 3)
    np.testing.assert_array_equal(corner[0], [1, 1, -1, -1, 1, -1])


def test_scheduled_errors_follow_their_segments() -> None:
    unit = np.zeros((2, 2, 6))
    unit[:, 1, 0] = 1.0
    sch = ScheduledErrors(WORLD, unit, 10.0)
    assert np.all(sch.unit_errors(0, 4.9, 2)[:, 0] == 0.0)
    assert np.all(sch.unit_errors(60, 6.0, 2)[:, 0] == 1.0)
    with pytest.raises(ValueError, match="expected"):
        ScheduledErrors(WORLD, np.zeros((2, 6)), 10.0)


def _observed_p(mode: str, horizon: float = 3.0) -> tuple:
    """As :func:`_observed` on class 5 (an own-lane leader P in every run)."""
    return _observed(mode, WORLD, horizon, cls=5)


@pytest.mark.parametrize("mode", ["uniform", "bias", "adversarial"])
def test_errors_reach_the_own_leader_within_the_bounds(mode: str) -> None:
    seen, tr = _observed_p(mode)
    moved = False
    for k, obs in enumerate(seen):
        s = obs.state
        assert s.xp is not None and s.vxp is not None
        np.testing.assert_array_equal(s.p_mask(), True)
        assert np.all(np.abs(s.xp - tr.states["xp"][k]) <= 0.5 + 1e-12)
        assert np.all(np.abs(s.vxp - tr.states["vxp"][k]) <= 0.4 + 1e-12)
        assert np.all(s.vxp >= 0)
        moved |= bool(np.any(s.xp != tr.states["xp"][k]))
    assert moved
    if mode == "adversarial":  # the optimistic corner: P seen ahead (and faster)
        np.testing.assert_allclose(seen[3].state.xp, tr.states["xp"][3] + 0.5)


@pytest.mark.parametrize("cls", [UniformErrors, BiasErrors])
def test_p_errors_leave_the_draws_of_l_and_f_unchanged(cls: type) -> None:
    """P's errors come from their own stream: L's and F's are the same draws with
    and without P (so every P-free result stays bit for bit)."""
    sc = sample_class(5, 16, 0, SimConfig(physics=WORLD))
    with_p = sc.state0
    without = with_p.without_own_leader()
    a, b = cls(WORLD, 7), cls(WORLD, 7)
    a.reset(16)
    b.reset(16)
    z = np.zeros(16)
    for k in range(3):
        ma, _, _ = a(k, 0.1 * k, with_p, z, z)
        mb, _, _ = b(k, 0.1 * k, without, z, z)
        np.testing.assert_array_equal(ma.to_matrix(), mb.to_matrix())
        assert ma.xp is not None and mb.xp is None


def test_scheduled_errors_may_carry_p_channels() -> None:
    unit = np.zeros((2, 1, 8))
    unit[:, 0, 6] = 1.0
    unit[:, 0, 7] = -1.0
    sc = sample_class(5, 2, 0, SimConfig(physics=WORLD))
    s = sc.state0
    z = np.zeros(2)
    m, _, _ = ScheduledErrors(WORLD, unit, 10.0)(0, 0.0, s, z, z)
    assert m.xp is not None and s.xp is not None and m.vxp is not None
    np.testing.assert_allclose(m.xp, s.xp + 0.5)
    np.testing.assert_allclose(m.vxp, np.maximum(s.vxp - 0.4, 0.0))
    m6, _, _ = ScheduledErrors(WORLD, unit[:, :, :6], 10.0)(0, 0.0, s, z, z)
    np.testing.assert_array_equal(m6.xp, s.xp)  # no P channels: P exact
