"""The robust analysis (latency, perception box) against the brute force, and the
robust supervisor in closed loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safin.config import Physics, SimConfig
from safin.planners.registry import make_planner
from safin.safety import robust
from safin.safety.assessment import Learned, classify
from safin.safety.oracle import oracle_safe_delayed
from safin.safety.robust import (
    IntervalObserver,
    RobustAssessment,
    RobustSupervisor,
    box_corners,
    predict_through,
    robust_safe_evasion,
    worst_corner,
)
from safin.safety.supervisor import Supervisor
from safin.safety.verify_robust import verify_robust
from safin.sim.perception import UniformErrors, make_perception
from safin.sim.rollout import rollout
from safin.sim.scenario import sample_class
from safin.sim.state import Observation
from tests.helpers import uniform_states

WORLD = dataclasses.replace(Physics(), latency=0.2, err_x=0.5, err_v=0.5)


def test_worst_corner_moves_l_back_and_f_forward() -> None:
    s = uniform_states(np.random.default_rng(0), 50, v=(0.0, 30.0))
    c = worst_corner(s, WORLD)
    np.testing.assert_allclose(c.xl, s.xl - 0.5)
    np.testing.assert_allclose(c.vxl, np.maximum(s.vxl - 0.5, 0.0))
    np.testing.assert_allclose(c.xf, s.xf + 0.5)
    np.testing.assert_allclose(c.vxf, s.vxf + 0.5)
    assert worst_corner(s, Physics()) is s


def test_exact_world_verdict_equals_the_plain_analysis() -> None:
    from safin.safety.evasion import safe_evasion

    s = uniform_states(np.random.default_rng(1), 400)
    for aggr in (True, False):
        v = robust_safe_evasion(s, aggr, Physics())
        np.testing.assert_array_equal(v.safe, safe_evasion(s, aggr, Physics()).safe)


def test_corner_is_the_worst_state_of_the_box() -> None:
    """Monotonicity: safe at the corner => safe at each of the 16 box corners."""
    rng = np.random.default_rng(2)
    s = uniform_states(rng, 3000, y=(1.0, 3.5))
    phys = dataclasses.replace(WORLD, latency=0.0)
    for aggr in (True, False):
        at_corner = robust_safe_evasion(s, aggr, phys).safe
        for c in box_corners(s, phys):
            assert np.all(
                robust_safe_evasion(
                    c, aggr, dataclasses.replace(phys, err_x=0, err_v=0)
                ).safe[at_corner]
            )


@pytest.mark.parametrize(
    "world",
    [
        dict(latency=0.2, err_x=0.5, err_v=0.5),
        dict(latency=0.3, err_x=1.0, err_v=0.25),
        dict(latency=0.0, err_x=0.5, err_v=1.0),
    ],
)
def test_no_false_safe_against_the_brute_force(world: dict[str, float]) -> None:
    phys = dataclasses.replace(Physics(), **world)
    t = verify_robust(300, 3, phys, interior=2, dt_max=0.005, n_t2=15)
    for r in t.rows:
        assert r.false_safe == 0, r
        assert r.analysis_safe > 0.2 * r.n  # not vacuous


def test_the_brute_force_catches_a_wrong_corner(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With the box ignored (the measured state taken as the truth) it finds
    false-safe states: the test of the corner can fail."""
    monkeypatch.setattr(robust, "worst_corner", lambda s, p: s)
    t = verify_robust(300, 3, WORLD, interior=0, dt_max=0.005, n_t2=15)
    assert sum(r.false_safe for r in t.rows) > 0


def test_latency_is_modelled_by_the_oracle() -> None:
    """A committed hard acceleration towards L makes a safe state unsafe, for the
    analysis and for the brute force alike."""
    s = uniform_states(np.random.default_rng(4), 1, y=(1.2, 1.2), vy=(0.5, 0.5))
    s = s.replace(x=np.zeros(1), vx=np.array([25.0]), vxl=np.array([20.0]),
                  xf=np.array([-40.0]), vxf=np.array([20.0]))  # fmt: skip
    phys = dataclasses.replace(Physics(), latency=0.3)
    calm = np.zeros((1, 3))
    hard = np.full((1, 3), 4.0)
    # the smallest L gap (1 cm grid) that is safe with the calm commands
    gaps = np.arange(5.0, 60.0, 0.01)
    many = s.take(np.zeros(gaps.size, dtype=int)).replace(xl=gaps)
    ok = robust_safe_evasion(many, True, phys, committed_ax=np.zeros((gaps.size, 3)),
                             committed_ay=np.zeros((gaps.size, 3))).safe  # fmt: skip
    s = s.replace(xl=np.array([gaps[np.argmax(ok)] + 0.02]))
    for cax, expect in ((calm, True), (hard, False)):
        v = robust_safe_evasion(s, True, phys, committed_ax=cax, committed_ay=calm)
        o = oracle_safe_delayed(s, phys, cax, calm, 0.1)
        assert bool(v.safe[0]) == bool(o.safe_aggressive[0]) == expect


def test_predict_through_runs_the_ego_exactly() -> None:
    s = uniform_states(np.random.default_rng(5), 10)
    cax = np.full((10, 2), 1.0)
    cay = np.full((10, 2), 0.5)
    p = predict_through(s, robust.hold_commands(cax, cay, 0.1), True, 0.1, Physics())
    np.testing.assert_allclose(p.x, s.x + 0.2 * s.vx + 0.5 * 0.04)
    np.testing.assert_allclose(p.vy, s.vy + 0.1)
    np.testing.assert_allclose(p.xf, s.xf + 0.2 * s.vxf + 0.5 * 4.0 * 0.04)


def test_observer_bounds_hold_the_truth() -> None:
    """In a rollout with uniform errors the truth is never beyond the observer's
    bounds (L at or ahead of its lower bound, F at or behind its upper one)."""
    cfg = SimConfig(horizon=4.0, physics=WORLD)
    sc = sample_class(2, 64, 0, cfg)
    obs_ = IntervalObserver(WORLD, cfg.dt)
    perc = UniformErrors(WORLD, 1)
    seen: list[bool] = []

    def planner(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        c = obs_(obs.state)
        seen.append(True)
        bounds.append(c)
        return np.zeros(obs.state.batch), np.zeros(obs.state.batch)

    bounds: list = []
    res = rollout(planner, sc, record=True, perception=perc)
    tr = res.traj
    assert tr is not None
    for k, c in enumerate(bounds):
        assert np.all(tr.states["xl"][k] >= c.xl - 1e-9)
        assert np.all(tr.states["vxl"][k] >= c.vxl - 1e-9)
        assert np.all(tr.states["xf"][k] <= c.xf + 1e-9)
        assert np.all(tr.states["vxf"][k] <= c.vxf + 1e-9)


def test_robust_supervisor_reduces_to_the_supervisor() -> None:
    cfg = SimConfig(horizon=4.0)
    sc = sample_class(4, 200, 0, cfg)
    a = rollout(
        make_planner("safin", cfg.physics, assess="aggressive"), sc, record=True
    )
    from safin.planners.neural import shipped_planner
    from safin.planners.registry import AX_SEARCH

    sup = RobustSupervisor(shipped_planner(), cfg.physics, None, 0.1,
                           ax_search=AX_SEARCH, assessment_use="to-avoid-abort")  # fmt: skip
    b = rollout(sup, sc, record=True)
    assert a.traj is not None and b.traj is not None
    for f in a.traj.states:
        np.testing.assert_array_equal(a.traj.states[f], b.traj.states[f])


def test_registry_picks_the_robust_supervisor() -> None:
    assert type(make_planner("safin", Physics(), assess="aggressive")) is Supervisor
    assert isinstance(
        make_planner("safin", WORLD, assess="aggressive"), RobustSupervisor
    )
    nominal = make_planner("safin-nominal", WORLD, assess="aggressive")
    assert type(nominal) is Supervisor
    assert nominal.phys.exact_world


@pytest.mark.parametrize("noise", ["adversarial", "uniform", "bias"])
def test_closed_loop_robust_safin_never_collides_nominal_does(noise: str) -> None:
    cfg = SimConfig(physics=WORLD)
    sc = sample_class(4, 400, 0, cfg)
    res = {}
    for name in ("safin", "safin-nominal"):
        pl = make_planner(name, WORLD, assess="aggressive")
        res[name] = rollout(pl, sc, record=False,
                            perception=make_perception(noise, WORLD, 0)).outcome  # fmt: skip
    assert not res["safin"].collided.any()
    assert not res["safin"].occupancy_violation.any()
    assert res["safin-nominal"].occupancy_violation.sum() > 0
    assert res["safin"].success.mean() > 0.4


def test_robust_assessment_is_cautious_only_over_the_whole_box() -> None:
    def predictor(f: np.ndarray) -> np.ndarray:
        # a_1 falls with F's speed, a_0 rises with L's gap: both vary over the box
        return np.stack([-1.0 - 0.05 * f[:, 4], 0.02 * f[:, 0]], axis=1)

    inner = Learned(predictor, a_th=0.5)
    s = uniform_states(np.random.default_rng(6), 500)
    a1, _ = inner.predict(
        Observation(s, 0.0, np.zeros(500), np.zeros(500), np.zeros(500, dtype=np.int8))
    )
    af = a1 + np.random.default_rng(7).uniform(-1.5, 1.5, 500)
    obs = Observation(s, 0.0, af, np.zeros(500), np.zeros(500, dtype=np.int8))
    phys = dataclasses.replace(Physics(), err_x=1.0, err_v=1.0, err_a=0.3)
    rob = RobustAssessment(inner, phys)(obs)
    plain = inner(obs)
    assert np.all(rob[plain])  # aggressive stays aggressive
    assert rob.sum() > plain.sum()  # some cautious rows are no longer trusted
    # every row still cautious is cautious at every corner and acceleration end
    for c in box_corners(s, phys):
        a1c, a0c = inner.predict(
            Observation(c, 0.0, af, af, np.zeros(500, dtype=np.int8))
        )
        for d in (-0.3, 0.3):
            assert np.all(classify(af + d, a1c, a0c, 0.5)[~rob] == 0)
    assert RobustAssessment.wrap(inner, Physics()) is inner


def test_scalar_path_equals_the_vectorized_verdict() -> None:
    rng = np.random.default_rng(8)
    n = 600
    s = uniform_states(rng, n, y=(0.0, 3.5), v=(0.0, 35.0), gap=(5.0, 30.0))
    phys = dataclasses.replace(Physics(), latency=0.3, err_x=0.5, err_v=0.5)
    cax = rng.uniform(-6.0, 4.0, (n, 3))
    cay = rng.uniform(-1.0, 1.0, (n, 3))
    for aggr in (True, False):
        big = robust_safe_evasion(s, aggr, phys, committed_ax=cax, committed_ay=cay)
        for i in range(n):
            one = robust_safe_evasion(
                s.take([i]),
                aggr,
                phys,
                committed_ax=cax[i : i + 1],
                committed_ay=cay[i : i + 1],
            )
            assert one.safe[0] == big.safe[i], i
            assert one.committed_ok[0] == big.committed_ok[i], i
            np.testing.assert_allclose(one.predicted.xl, big.predicted.xl[i])
            np.testing.assert_allclose(one.predicted.x, big.predicted.x[i])
