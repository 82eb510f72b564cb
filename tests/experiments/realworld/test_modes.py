"""Modes (replay, reactive, challenging, falsifier perturbations) and the IDM agents."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safin.config import IDMConfig
from safin.experiments.realworld.agents import (
    FIT_GRID,
    IdmParams,
    _simulate_follow,
    fit_idm,
    idm_accel_params,
)
from safin.experiments.realworld.modes import (
    challenging_world,
    event_setup,
    perturbed_world,
    reactive_world,
    replay_world,
)
from safin.experiments.realworld.sim import (
    IDM,
    IDM_IGNORE_EGO,
    REPLAY,
    SCHEDULE,
    _slope,
    simulate,
)
from safin.sim.idm import idm_accel
from tests.experiments.realworld.conftest import synthetic_event
from tests.experiments.realworld.test_sim import keep_lane


def test_idm_with_arrays_equals_the_papers_idm():
    rng = np.random.default_rng(0)
    gap = rng.uniform(0.5, 60, 200)
    v, vl = rng.uniform(0, 30, 200), rng.uniform(0, 30, 200)
    vm, hs, tg = (
        rng.uniform(5, 30, 200),
        rng.uniform(1, 8, 200),
        rng.uniform(0.5, 2, 200),
    )
    cfg = IDMConfig()
    ref = idm_accel(gap, v, vl, vm, hs, tg, cfg)
    got = idm_accel_params(
        gap, v, vl, vm, hs, tg, np.full(200, cfg.a), np.full(200, cfg.b)
    )
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    free = idm_accel_params(
        np.full(3, np.inf),
        np.full(3, 10.0),
        np.zeros(3),
        np.full(3, 20.0),
        2.0,
        1.0,
        1.5,
        2.0,
    )
    np.testing.assert_allclose(free, 1.5 * (1 - 0.5**4))


def test_fit_idm_recovers_a_grid_point():
    dt, n = 0.1, 80
    t = np.arange(n) * dt
    lead_v = 15.0 - 1.5 * np.clip(
        t - 2.0, 0.0, 3.0
    )  # the leader slows down, then holds
    lead_x = 40.0 + np.concatenate(
        [[0.0], np.cumsum(0.5 * (lead_v[1:] + lead_v[:-1]) * dt)]
    )
    true = IdmParams(s0=3.0, t_gap=1.2, a=1.5, b=3.0, v0=max(10.0, 1.2 * 16.0))
    params = {
        k: np.asarray([getattr(true, k)]) for k in ("s0", "t_gap", "a", "b", "v0")
    }
    x = _simulate_follow(10.0, 16.0, lead_x, lead_v, np.full(n, 4.5), 4.5, dt, params)[
        0
    ]
    fit = fit_idm(x, np.full(n, 16.0), lead_x, lead_v, np.full(n, 4.5), 4.5, dt)
    assert fit.fitted
    assert fit.rmse < 1e-6
    assert (fit.params.s0, fit.params.t_gap, fit.params.a, fit.params.b) == (
        3.0,
        1.2,
        1.5,
        3.0,
    )
    assert fit.rmse_default > fit.rmse
    assert (
        len(FIT_GRID["s0"])
        * len(FIT_GRID["t_gap"])
        * len(FIT_GRID["a"])
        * len(FIT_GRID["b"])
        == 2160
    )


def test_too_little_following_keeps_the_defaults():
    x = np.arange(10) * 1.5
    fit = fit_idm(
        x,
        np.full(10, 15.0),
        np.full(10, np.nan),
        np.full(10, np.nan),
        np.full(10, np.nan),
        4.5,
        0.1,
    )
    assert not fit.fitted and np.isnan(fit.rmse)


def test_mode_kinds():
    s = event_setup(synthetic_event())
    assert (replay_world(s).kind == REPLAY).all()
    r = reactive_world(s)
    assert (r.kind == IDM).all() and (r.switch == 0).all() and r.f_mode[0] == 0
    w, params = challenging_world(s, 6, seed=3, event_index=0)
    assert w.batch == 6 and len(params) == 6
    assert (w.kind[:, s.leader] == SCHEDULE).all()
    assert (w.kind[:, s.follower] == IDM_IGNORE_EGO).all()
    assert (w.idm["a"][:, s.follower] == 4.0).all()
    for i, p in enumerate(params):
        assert 2.0 <= p["brake_decel"] <= 6.0
        assert p["brake_time"] >= 0.5 - 1e-9
        assert 1.0 - 1e-9 <= p["brake_duration"] <= 3.0 + 1e-9
        assert (p["ego_shift"] > 0) == (i % 2 == 0)  # later (toward L) / earlier
        plan = w.plan[i, s.leader]
        assert plan.min() >= -6.0 and np.isclose(
            plan.min(), -p["brake_decel"], atol=1e-3
        )
    # Seeded: the same seed gives the same variants, another seed others.
    assert challenging_world(s, 6, seed=3, event_index=0)[1] == params
    assert challenging_world(s, 6, seed=4, event_index=0)[1] != params


def test_challenging_gap_is_tighter_and_l_brakes():
    s = event_setup(synthetic_event())
    w, params = challenging_world(s, 6, seed=0, event_index=0)
    tr = simulate(keep_lane, w)
    le = s.event.ego_size[0]
    gap_l0 = (
        s.traffic.x[s.leader, 0]
        - s.event.ego_x[0]
        - 0.5 * (le + s.traffic.length[s.leader])
    )
    gap_f0 = (
        s.event.ego_x[0]
        - s.traffic.x[s.follower, 0]
        - 0.5 * (le + s.traffic.length[s.follower])
    )
    for i, p in enumerate(params):
        gl = (
            tr.x[0, i, s.leader]
            - tr.ego["x"][0, i]
            - 0.5 * (le + s.traffic.length[s.leader])
        )
        gf = (
            tr.ego["x"][0, i]
            - tr.x[0, i, s.follower]
            - 0.5 * (le + s.traffic.length[s.follower])
        )
        assert (gl < gap_l0) if i % 2 == 0 else (gf < gap_f0)
        kb = round(p["brake_time"] / s.dt)
        if kb < w.n_steps - 1:
            assert tr.accel[kb, i, s.leader] == pytest.approx(
                -p["brake_decel"], abs=1e-3
            )


def test_perturbed_world_is_bounded_and_zero_is_the_log():
    s = event_setup(synthetic_event())
    zero = perturbed_world(s, np.zeros((2, 2, 5)))
    slope = _slope(s.traffic.vx, s.dt)[:, : s.n_steps]
    np.testing.assert_allclose(zero.plan[0, s.leader], np.clip(slope[s.leader], -6, 4))
    big = perturbed_world(s, np.full((1, 2, 5), -50.0))
    assert big.plan[0, s.leader].min() >= -6.0
    tr = simulate(keep_lane, perturbed_world(s, np.zeros((1, 2, 5))))
    # With no perturbation L and F reproduce their (constant-speed) logs.
    n = tr.t.shape[0]
    np.testing.assert_allclose(
        tr.x[:, 0, s.leader], s.traffic.x[s.leader, :n], atol=1e-6
    )


def test_perturbed_world_with_reactive_others():
    """``others="reactive"``: L and F keep their schedules, every other vehicle
    drives by its fitted IDM; a bad value is refused."""
    s = event_setup(synthetic_event())
    w = perturbed_world(s, np.zeros((3, 2, 5)), others="reactive")
    rest = [i for i in range(s.traffic.n) if i not in (s.leader, s.follower)]
    assert rest
    assert (w.kind[:, [s.leader, s.follower]] == SCHEDULE).all()
    assert (w.kind[:, rest] == IDM).all()
    assert (perturbed_world(s, np.zeros((3, 2, 5))).kind[:, rest] == REPLAY).all()
    with pytest.raises(ValueError, match="others"):
        perturbed_world(s, np.zeros((1, 2, 5)), others="log")


def test_perturbed_world_with_a_reactive_follower():
    """``follower="reactive"``: F drives by its fitted IDM (E included once E is ahead
    in its lane) plus the perturbation, clipped to F's limits; L keeps its schedule.
    Pushed by +2 m/s² throughout, the recorded F runs into an E that has changed
    lanes in front of it, the reactive one brakes for E."""
    from safin.experiments.realworld.sim import IDM_PERTURBED
    from safin.planners.registry import make_planner

    s = event_setup(synthetic_event())
    f, lead = s.follower, s.leader
    d = np.zeros((1, 2, 5))
    w = perturbed_world(s, d, follower="reactive")
    assert (w.kind[:, f] == IDM_PERTURBED).all() and (w.kind[:, lead] == SCHEDULE).all()
    # with no perturbation F is an IDM driver, step for step
    idm = dataclasses.replace(w, kind=np.where(w.kind == IDM_PERTURBED, IDM, w.kind))
    tr0, tr1 = simulate(keep_lane, w), simulate(keep_lane, idm)
    np.testing.assert_array_equal(tr0.x[:, 0, f], tr1.x[:, 0, f])
    # the perturbation adds to its IDM acceleration, the sum clipped to F's limits
    up = perturbed_world(s, np.full((1, 2, 5), 1.5), follower="reactive")
    a_up = simulate(keep_lane, up).accel[0, 0, f]
    assert a_up == pytest.approx(min(tr0.accel[0, 0, f] + 1.5, s.phys.a_x_f_a))
    flat_out = perturbed_world(s, np.full((1, 2, 5), 50.0), follower="reactive")
    assert simulate(keep_lane, flat_out).accel[:, 0, f].max() <= s.phys.a_x_f_a
    # E changes lanes in front of F; F pushed by +2 m/s² for the whole window
    push = np.zeros((1, 2, 5))
    push[:, 1, :] = 2.0
    changer = make_planner("feedback", s.phys, dt=s.dt)
    rec = simulate(changer, perturbed_world(s, push))
    rea = simulate(changer, perturbed_world(s, push, follower="reactive"))
    assert rec.collided[0] and int(rec.collided_row[0]) == f
    assert not rea.collided[0]
    with pytest.raises(ValueError, match="follower"):
        perturbed_world(s, d, follower="idm")
