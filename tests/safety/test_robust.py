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
from safin.safety.evasion import safe_evasion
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
            # the one-state path's verdict is safe_evasion's of its predicted state
            ref = safe_evasion(one.predicted, aggr, phys)
            for f in ("safe", "t_yf", "t2", "t2_best", "margin", "reason"):
                np.testing.assert_array_equal(getattr(one.evasion, f), getattr(ref, f))


# ------------------------------------------------ the own-lane leader P in the box


def _with_p(n: int, seed: int, **kw: tuple[float, float]):
    """Random states with an own-lane leader P 5-40 m ahead of E."""
    rng = np.random.default_rng(seed)
    s = uniform_states(rng, n, **kw)
    return s.with_own_leader(rng.uniform(5.0, 40.0, n), rng.uniform(0.0, 35.0, n))


def test_worst_corner_moves_p_back_and_slower_like_l() -> None:
    s = _with_p(50, 20, v=(0.0, 30.0))
    c = worst_corner(s, WORLD)
    assert c.xp is not None and c.vxp is not None and s.xp is not None
    np.testing.assert_allclose(c.xp, s.xp - 0.5)
    np.testing.assert_allclose(c.vxp, np.maximum(s.vxp - 0.5, 0.0))
    np.testing.assert_array_equal(c.p_mask(), s.p_mask())
    np.testing.assert_allclose(c.xl, s.xl - 0.5)  # L and F as before
    np.testing.assert_allclose(c.xf, s.xf + 0.5)


def test_observer_carries_p_lower_bound() -> None:
    """P's lower bound is max(measured − e, last bound braked at D for dt)."""
    phys = dataclasses.replace(Physics(), err_x=0.5, err_v=0.5)
    ob = IntervalObserver(phys, 0.1)
    s0 = uniform_states(np.random.default_rng(21), 1).with_own_leader(30.0, 20.0)
    c0 = ob(s0)
    assert c0.xp is not None and c0.vxp is not None
    assert c0.xp[0] == pytest.approx(29.5) and c0.vxp[0] == pytest.approx(19.5)
    # a measurement 1 m further back and 1 m/s slower than the braked bound allows
    lo_x = 29.5 + 19.5 * 0.1 - 0.5 * 6.0 * 0.01
    lo_v = 19.5 - 0.6
    c1 = ob(s0.replace(xp=np.array([lo_x - 0.5]), vxp=np.array([lo_v - 0.5])))
    assert c1.xp is not None and c1.vxp is not None
    assert c1.xp[0] == pytest.approx(lo_x) and c1.vxp[0] == pytest.approx(lo_v)
    # a measurement ahead of the bound moves it up
    c2 = ob(s0.replace(xp=np.array([lo_x + 5.0]), vxp=np.array([25.0])))
    assert c2.xp is not None and c2.vxp is not None
    assert c2.xp[0] == pytest.approx(lo_x + 4.5) and c2.vxp[0] == pytest.approx(24.5)


def test_observer_bounds_hold_the_truth_of_p() -> None:
    """In a class-5 rollout with uniform errors P is never behind its lower bound."""
    cfg = SimConfig(horizon=4.0, physics=WORLD)
    sc = sample_class(5, 64, 0, cfg)
    ob = IntervalObserver(WORLD, cfg.dt)
    bounds: list = []

    def planner(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        bounds.append(ob(obs.state))
        return np.zeros(obs.state.batch), np.zeros(obs.state.batch)

    tr = rollout(planner, sc, record=True, perception=UniformErrors(WORLD, 1)).traj
    assert tr is not None
    below = False
    for k, c in enumerate(bounds):
        live = tr.alive[k]  # a collided run's state freezes; the bounds go on
        assert np.all(tr.states["xp"][k][live] >= c.xp[live] - 1e-9)
        assert np.all(tr.states["vxp"][k][live] >= c.vxp[live] - 1e-9)
        below |= bool(np.any(c.xp < tr.states["xp"][k] - 1e-9))
    assert below  # the bound is a bound (the box reaches P), not the truth


def test_safe_at_the_corner_is_safe_for_every_true_p_in_the_box() -> None:
    """Brute-force property: a state with P judged safe at the corner (after the
    latency's committed commands) is safe for the oracle at random true states of
    its box, P's position and speed included."""
    rng = np.random.default_rng(22)
    n = 400
    s = _with_p(n, 23, y=(0.0, 3.5), gap=(5.0, 30.0))
    s = s.replace(y=np.where(rng.random(n) < 0.3, rng.uniform(-0.5, 1.0, n), s.y))
    cax = rng.uniform(-6.0, 4.0, (n, 2))
    cay = rng.uniform(-1.0, 1.0, (n, 2))
    for aggr in (True, False):
        says = robust_safe_evasion(
            s, aggr, WORLD, committed_ax=cax, committed_ay=cay
        ).safe
        assert says.sum() > 0.2 * n
        rows = np.flatnonzero(says)
        sub = s.take(rows)
        assert sub.xp is not None and sub.vxp is not None
        for _ in range(4):
            u = rng.uniform(-1.0, 1.0, (6, rows.size))
            truth = sub.replace(
                xl=sub.xl + 0.5 * u[0], vxl=np.maximum(sub.vxl + 0.5 * u[1], 0.0),
                xf=sub.xf + 0.5 * u[2], vxf=np.maximum(sub.vxf + 0.5 * u[3], 0.0),
                xp=sub.xp + 0.5 * u[4], vxp=np.maximum(sub.vxp + 0.5 * u[5], 0.0),
            )  # fmt: skip
            o = oracle_safe_delayed(truth, WORLD, cax[rows], cay[rows], 0.1,
                                    dt_max=0.005, n_t2=15)  # fmt: skip
            assert np.all(o.safe(aggr)), rows[~o.safe(aggr)]


def test_p_in_the_committed_steps_is_modelled_by_both() -> None:
    """An ego in its own lane behind P: committed hard acceleration makes a state
    that is safe with calm commands unsafe, for the analysis and the brute force."""
    s = uniform_states(np.random.default_rng(24), 1, y=(0.0, 0.0), vy=(0.0, 0.0))
    s = s.replace(x=np.zeros(1), vx=np.array([25.0]), xl=np.array([80.0]),
                  xf=np.array([-60.0]), vxf=np.array([10.0]))  # fmt: skip
    phys = dataclasses.replace(WORLD, latency=0.3)
    calm = np.zeros((1, 3))
    hard = np.full((1, 3), 4.0)
    gaps = np.arange(5.0, 60.0, 0.01)
    idx = np.zeros(gaps.size, dtype=int)
    many = s.take(idx).with_own_leader(gaps, np.full(gaps.size, 20.0))
    ok = robust_safe_evasion(many, True, phys, committed_ax=np.zeros((gaps.size, 3)),
                             committed_ay=np.zeros((gaps.size, 3))).safe  # fmt: skip
    assert ok.any() and not ok.all()
    s = s.with_own_leader(gaps[np.argmax(ok)] + 0.02, 20.0)
    truth = s.replace(xp=s.xp - 0.5, vxp=s.vxp - 0.5)  # the box's lower corner
    for cax, expect in ((calm, True), (hard, False)):
        v = robust_safe_evasion(s, True, phys, committed_ax=cax, committed_ay=calm)
        o = oracle_safe_delayed(truth, phys, cax, calm, 0.1)
        assert bool(v.safe[0]) == bool(o.safe_aggressive[0]) == expect


def test_verify_robust_with_p_has_no_false_safe() -> None:
    t = verify_robust(200, 5, WORLD, interior=1, dt_max=0.005, n_t2=15, with_p=True)
    assert t.with_p
    assert t.near_boundary > 0.1 * 200
    for r in t.rows:
        assert r.false_safe == 0, r
        assert r.analysis_safe > 0.2 * r.n


def test_the_brute_force_catches_p_taken_as_exact(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With P's box ignored (L's and F's kept) the brute force finds false-safe
    states: it models P's perception error."""
    plain = robust.worst_corner

    def no_p_box(s, p):  # type: ignore[no-untyped-def]
        c = plain(s, p)
        return c if s.xp is None else c.replace(xp=s.xp, vxp=s.vxp)

    monkeypatch.setattr(robust, "worst_corner", no_p_box)
    t = verify_robust(200, 5, WORLD, interior=0, dt_max=0.005, n_t2=15, with_p=True)
    assert sum(r.false_safe for r in t.rows) > 0


def test_scalar_path_equals_the_vectorized_verdict_with_p() -> None:
    rng = np.random.default_rng(25)
    n = 400
    s = _with_p(n, 26, y=(0.0, 3.5), v=(0.0, 35.0), gap=(5.0, 30.0))
    s = s.replace(y=np.where(rng.random(n) < 0.3, rng.uniform(-0.5, 2.8, n), s.y))
    phys = dataclasses.replace(Physics(), latency=0.3, err_x=0.5, err_v=0.5)
    cax = rng.uniform(-6.0, 4.0, (n, 3))
    cay = rng.uniform(-1.0, 1.0, (n, 3))
    for aggr in (True, False):
        big = robust_safe_evasion(s, aggr, phys, committed_ax=cax, committed_ay=cay)
        assert 0.1 * n < big.safe.sum() < 0.9 * n
        for i in range(n):
            one = robust_safe_evasion(
                s.take([i]), aggr, phys,
                committed_ax=cax[i : i + 1], committed_ay=cay[i : i + 1],
            )  # fmt: skip
            assert one.safe[0] == big.safe[i], i
            assert one.committed_ok[0] == big.committed_ok[i], i
            assert one.predicted.xp is not None and big.predicted.xp is not None
            np.testing.assert_allclose(one.predicted.xp, big.predicted.xp[i])


@pytest.mark.parametrize("noise", ["adversarial", "uniform"])
def test_closed_loop_robust_safin_with_p_never_collides(noise: str) -> None:
    cfg = SimConfig(physics=WORLD)
    sc = sample_class(5, 200, 0, cfg)
    pl = make_planner("safin", WORLD, assess="aggressive")
    out = rollout(pl, sc, record=False,
                  perception=make_perception(noise, WORLD, 0)).outcome  # fmt: skip
    assert not out.collided.any()
    assert not out.occupancy_violation.any()


def test_verify_robust_does_not_depend_on_jobs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The brute force runs in fixed blocks of rows, so processes change nothing."""
    import safin.safety.verify_robust as vr

    monkeypatch.setattr(vr, "BLOCK", 64)  # three blocks of 150 rows
    one = verify_robust(150, 4, WORLD, interior=1, dt_max=0.005, n_t2=10, jobs=1)
    two = verify_robust(150, 4, WORLD, interior=1, dt_max=0.005, n_t2=10, jobs=2)
    assert one.rows == two.rows


def test_observer_forgets_a_vehicle_that_leaves_its_slot() -> None:
    """With identities, a row whose L (F, P) is a new vehicle starts from the new
    measurement alone; rows with the same vehicles carry their bounds as before."""
    phys = dataclasses.replace(Physics(), err_x=0.5, err_v=0.5)
    s0 = uniform_states(np.random.default_rng(3), 4).with_own_leader(
        np.full(4, 30.0), np.full(4, 20.0)
    )
    ids0 = np.array([[1, 2, 3]] * 4)
    # the next measurement puts every vehicle far behind (L, P) / ahead (F) of the
    # carried bounds; rows 1, 2, 3 have a new L, F, P
    s1 = s0.replace(xl=s0.xl - 10, xf=s0.xf + 10, xp=s0.xp - 10)
    ids1 = ids0.copy()
    ids1[1, 0], ids1[2, 1], ids1[3, 2] = 7, 8, 9
    plain = IntervalObserver(phys, 0.1)
    plain(s0)
    carried = plain(s1)  # without ids: the same vehicles, bounds carried everywhere
    ob = IntervalObserver(phys, 0.1)
    ob(s0, ids0)
    got = ob(s1, ids1)
    fresh = IntervalObserver(phys, 0.1)(s1)  # the new measurement alone
    assert got.xp is not None and carried.xp is not None and fresh.xp is not None
    for field, row in (("xl", 1), ("xf", 2), ("xp", 3)):
        g, c, f = getattr(got, field), getattr(carried, field), getattr(fresh, field)
        assert g[row] == f[row] != c[row]
        assert g[0] == c[0] != f[0]  # row 0 kept all its vehicles
