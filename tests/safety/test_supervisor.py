"""The proceed / hesitate / abort supervisor (docs/method.md §6), alone and in closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics, SimConfig
from safin.safety.assessment import AlwaysAggressive, AlwaysCautious, Oracle
from safin.safety.evasion import (
    evasion_command,
    predict_worst,
    safe_evasion,
    safe_evasion_vectorized,
)
from safin.safety.supervisor import Decision, Supervisor, candidate_safe
from safin.sim.behavior import Behavior
from safin.sim.dynamics import integrate, integrate_clipped, integrate_command
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch, sample_class
from safin.sim.state import STATE_FIELDS, Observation, TrafficState
from safin.types import PlanStep
from tests.helpers import uniform_states

PHYS = Physics()
DT = 0.1


def _obs(s: TrafficState, f_mode: int = 1) -> Observation:
    n = s.batch
    return Observation(
        s, 0.0, np.zeros(n), np.zeros(n), np.full(n, f_mode, dtype=np.int8)
    )


def _const(ax: float, ay: float):
    def planner(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        n = obs.state.batch
        return np.full(n, ax), np.full(n, ay)

    return planner


def _state(**kw: float) -> TrafficState:
    base = dict(x=0.0, y=0.0, vx=30.0, vy=0.0, xl=30.0, vxl=30.0, xf=-30.0, vxf=30.0)
    base.update(kw)
    return TrafficState.from_arrays(**base)


def test_proceed_when_safe_keeps_the_planner_action() -> None:
    sup = Supervisor(_const(0.5, 1.0), PHYS, AlwaysAggressive())
    out = sup(_obs(_state()))
    assert isinstance(out, PlanStep)
    assert out.info["decision"][0] == Decision.PROCEED
    assert out.info["decision"].dtype == np.int8 and out.info["mode"].dtype == np.int8
    assert out.info["mode"][0] == 1
    assert out.ax[0] == 0.5 and out.ay[0] == 1.0 and out.command is None


def test_hesitate_uses_the_paper_rule_with_a_y_plan() -> None:
    # In the target lane, L 26 m ahead but 7 m/s slower: moving further in (a longer
    # evasion) fails, stopping the lateral motion passes.
    s = _state(y=3.2, vx=27.0, vy=0.5, xl=26.0, vxl=20.0, xf=-38.0, vxf=28.0)
    assert safe_evasion(s, True, PHYS).safe[0]
    # Paper Eq. 'evasion': a_y = min(max(−v_y/δt, −a_ym), a_ym), a_ym = a_y_plan ...
    for a_ym, want in ((None, -PHYS.a_y_plan), (10.0, -0.5 / DT)):
        out = Supervisor(_const(0.0, 2.0), PHYS, hesitate_a_y=a_ym)(_obs(s))
        assert out.info["decision"][0] == Decision.HESITATE
        assert out.ay[0] == pytest.approx(want)
        assert out.ax[0] == 0.0 and out.command is None


def test_abort_executes_the_current_evasion() -> None:
    s = _state(y=2.3, vx=22.0, vy=0.2, xl=39.0, vxl=29.0, xf=-17.0, vxf=28.0)
    res = safe_evasion(s, True, PHYS)
    assert res.safe[0]
    out = Supervisor(_const(0.0, 2.0), PHYS, AlwaysAggressive())(_obs(s))
    assert out.info["decision"][0] == Decision.ABORT
    assert out.command is not None
    want = evasion_command(s, res, DT, PHYS, ax_free=np.array([0.0]))
    for f in ("ax", "tx", "ay", "ty"):
        np.testing.assert_allclose(getattr(out.command, f), getattr(want, f))
    _, vx1, _, vy1 = integrate_command(s.x, s.vx, s.y, s.vy, out.command)
    assert out.ax[0] == pytest.approx((vx1[0] - s.vx[0]) / DT)
    assert out.ay[0] == pytest.approx((vy1[0] - s.vy[0]) / DT)


def test_mixed_batch_gets_one_command_with_hold_rows() -> None:
    rows = [
        _state(),  # proceeds
        _state(y=2.3, vx=22.0, vy=0.2, xl=39.0, vxl=29.0, xf=-17.0, vxf=28.0),  # aborts
    ]
    s = TrafficState(
        *(np.concatenate([getattr(r, f) for r in rows]) for f in STATE_FIELDS)
    )
    out = Supervisor(_const(1.0, 2.0), PHYS, AlwaysAggressive())(_obs(s))
    np.testing.assert_array_equal(
        out.info["decision"], [Decision.PROCEED, Decision.ABORT]
    )
    assert out.command is not None
    x, vx, y, vy = integrate_command(s.x, s.vx, s.y, s.vy, out.command)
    xe, vxe = integrate_clipped(s.x[:1], s.vx[:1], np.array([1.0]), DT)
    ye, vye = integrate(s.y[:1], s.vy[:1], np.array([2.0]), DT)
    np.testing.assert_allclose(
        [x[0], vx[0], y[0], vy[0]], [xe[0], vxe[0], ye[0], vye[0]]
    )


def test_accepted_candidates_have_safe_predicted_states(
    rng: np.random.Generator,
) -> None:
    n = 3000
    s = uniform_states(rng, n)
    # Only the rows whose current state is safe (the supervisor's precondition).
    s = s.take(safe_evasion_vectorized(s, True, PHYS).safe)
    n = s.batch
    ax, ay = rng.uniform(-8, 6, n), rng.uniform(-3, 3, n)
    out = Supervisor(lambda o: (ax, ay), PHYS, AlwaysAggressive())(_obs(s))
    dec = out.info["decision"]
    assert set(np.unique(dec)) == {0, 1, 2}
    keep = dec != Decision.ABORT
    nxt = predict_worst(
        s.take(keep), out.ax[keep], out.ay[keep], np.ones(keep.sum(), bool), DT, PHYS
    )
    assert np.all(safe_evasion_vectorized(nxt, True, PHYS).safe)
    # Aborting rows: their own evasion, continued one step, is still safe.
    ab = ~keep
    assert out.command is not None
    sub = s.take(ab)
    cmd = out.command
    x, vx, y, vy = integrate_command(
        sub.x,
        sub.vx,
        sub.y,
        sub.vy,
        type(cmd)(cmd.ax[ab], cmd.tx[ab], cmd.ay[ab], cmd.ty[ab]),
    )
    w = predict_worst(
        sub,
        np.zeros(sub.batch),
        np.zeros(sub.batch),
        np.ones(sub.batch, bool),
        DT,
        PHYS,
    )
    after = w.replace(x=x, vx=vx, y=y, vy=vy)
    assert np.all(safe_evasion_vectorized(after, True, PHYS).safe)


def test_wraps_planstep_planners_and_forwards_reset() -> None:
    class Inner:
        def __init__(self) -> None:
            self.batches: list[int] = []

        def reset(self, batch: int) -> None:
            self.batches.append(batch)

        def __call__(self, obs: Observation) -> PlanStep:
            n = obs.state.batch
            return PlanStep(np.zeros(n), np.ones(n), None, {"tag": np.arange(n)})

    inner = Inner()
    sup = Supervisor(inner, PHYS)
    sup.reset(3)
    assert inner.batches == [3]
    s = TrafficState(*(np.repeat(getattr(_state(), f), 3) for f in STATE_FIELDS))
    out = sup(_obs(s))
    np.testing.assert_array_equal(out.info["planner_tag"], [0, 1, 2])
    assert set(out.info) == {"planner_tag", "decision", "mode"}


def test_assessment_sets_the_mode() -> None:
    s = TrafficState(*(np.repeat(getattr(_state(), f), 2) for f in STATE_FIELDS))
    obs = Observation(s, 0.0, np.zeros(2), np.zeros(2), np.array([1, 0], dtype=np.int8))
    np.testing.assert_array_equal(
        Supervisor(_const(0, 0), PHYS, Oracle())(obs).info["mode"], [1, 0]
    )
    np.testing.assert_array_equal(
        Supervisor(_const(0, 0), PHYS, AlwaysCautious())(obs).info["mode"], [0, 0]
    )


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="dt"):
        Supervisor(_const(0, 0), PHYS, dt=0.0)
    with pytest.raises(ValueError, match="hesitate_a_y"):
        Supervisor(_const(0, 0), PHYS, hesitate_a_y=-1.0)
    with pytest.raises(ValueError, match="non-finite"):
        Supervisor(_const(np.nan, 0), PHYS)(_obs(_state()))


def test_within_step_check_rejects_a_dip_between_the_instants() -> None:
    # A cautious F (worst case: brakes at 6) 0.3 m/s faster, 5 mm beyond p_m + tol.
    # The evasion (a_x = +4) closes in by 0.3²/(2·10) = 4.5 mm only: safe now. The
    # candidate a_x = +2 closes in by 0.3²/(2·8) = 5.6 mm at s = 0.0375 s and has
    # recovered by dt: both instants pass, the gap between them does not.
    g0 = PHYS.p_m + PHYS.tol + 0.005
    s = _state(y=3.5, vy=0.0, vx=20.0, xl=60.0, vxl=20.0, xf=-g0, vxf=20.3)
    ax, ay = np.array([2.0]), np.array([0.0])
    aggr = np.zeros(1, dtype=bool)
    assert safe_evasion(s, False, PHYS).safe[0]
    nxt = predict_worst(s, ax, ay, aggr, DT, PHYS)
    assert nxt.x[0] - nxt.xf[0] > g0
    assert safe_evasion(nxt, False, PHYS).safe[0]
    assert candidate_safe(s, ax, ay, aggr, DT, PHYS, within_step=False)[0]
    assert not candidate_safe(s, ax, ay, aggr, DT, PHYS)[0]
    dec = Supervisor(_const(2.0, 0.0), PHYS, AlwaysCautious())(_obs(s, f_mode=0))
    assert dec.info["decision"][0] != Decision.PROCEED


# ---------------------------------------------------------------------- closed loop


class RandomPlanner:
    """Piecewise-constant random 'NN' actions, re-drawn every few steps."""

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.k = 0
        self.ax = self.ay = np.zeros(0)

    def reset(self, batch: int) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.k = 0
        self.ax, self.ay = np.zeros(batch), np.zeros(batch)

    def __call__(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        n = obs.state.batch
        redraw = self.rng.random(n) < 0.3
        self.ax = np.where(redraw, self.rng.uniform(-8, 6, n), self.ax)
        # Biased towards the target lane and back, beyond the comfort limits.
        target = np.where(self.rng.random(n) < 0.8, 3.5, 0.0)
        ay = np.clip(2.0 * (target - obs.state.y) - 2.5 * obs.state.vy, -3, 3)
        self.ay = np.where(redraw, ay + self.rng.normal(0, 1.0, n), self.ay)
        return self.ax, self.ay


def _schedule(n: int, rng: np.random.Generator, k: int = 8) -> Behavior:
    times = np.concatenate(
        [np.zeros((n, 1)), np.sort(rng.uniform(0, 10, (n, k - 1)), axis=1)], axis=1
    )
    return Behavior.schedule(times, rng.uniform(-6.0, 4.0, (n, k)))


@pytest.mark.parametrize(
    ("a_y_evasion", "ax_search"),
    [(2.0, ()), (1.0, ()), (2.0, (-6.0, -3.0, -1.0, 0.0, 1.0, 4.0))],
    ids=["a_y_2", "a_y_1", "a_y_2-ax-search"],
)
def test_closed_loop_never_violates_under_arbitrary_traffic(
    a_y_evasion: float, ax_search: tuple[float, ...]
) -> None:
    """Random planner + supervisor(AlwaysAggressive); L and F drive arbitrary
    piecewise-constant accelerations in [−6, 4]: no occupancy violation, no collision,
    and every visited state keeps a safe evasion (the induction of docs/method.md §6)."""
    rng = np.random.default_rng(11)
    n = 1500
    phys = Physics(a_y_evasion=a_y_evasion)
    cfg = SimConfig(physics=phys)
    s0 = TrafficState.from_arrays(
        x=np.zeros(n),
        y=np.zeros(n),
        vx=rng.uniform(0, 35, n),
        vy=np.zeros(n),
        xl=rng.uniform(7, 37, n),
        vxl=rng.uniform(0, 35, n),
        xf=-rng.uniform(7, 37, n),
        vxf=rng.uniform(0, 35, n),
    )
    sc = ScenarioBatch(
        s0, _schedule(n, rng), _schedule(n, rng), cfg, np.zeros(n, dtype=np.int8)
    )
    sup = Supervisor(RandomPlanner(3), phys, AlwaysAggressive(), ax_search=ax_search)
    res = rollout(sup, sc, record=True)
    o = res.outcome
    assert not o.collided.any()
    assert not o.occupancy_violation.any()
    traj = res.traj
    assert traj is not None
    dec = traj.info["decision"]
    assert (dec == Decision.PROCEED).mean() > 0.3
    assert (dec == Decision.HESITATE).any() and (dec == Decision.ABORT).any()
    # It does change lanes (fully in the target lane at some time, often).
    assert (traj.states["y"].max(axis=0) > phys.w_l - phys.y_s).mean() > 0.2
    for k in range(traj.t.shape[0]):
        st = TrafficState(
            *(np.ascontiguousarray(traj.states[f][k]) for f in STATE_FIELDS)
        )
        assert safe_evasion_vectorized(st, True, phys).safe.all(), k
    if ax_search:
        adjusted = traj.info["ax_adjusted"]
        assert adjusted.any()
        assert not (adjusted & (dec == Decision.ABORT)).any()


def test_ax_search_keeps_safety_and_raises_success() -> None:
    """The a_x search (an extension of docs/method.md §6) changes lanes more often, still safely."""
    from safin.planners.basic import FeedbackLaneChange

    cfg = SimConfig()
    sc = sample_class(4, 1000, seed=2, cfg=cfg)
    plain = rollout(
        Supervisor(FeedbackLaneChange(cfg.physics), cfg.physics), sc, record=False
    )
    search = rollout(
        Supervisor(
            FeedbackLaneChange(cfg.physics),
            cfg.physics,
            ax_search=(-6.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0),
        ),
        sc,
        record=False,
    )
    for r in (plain, search):
        assert not r.outcome.collided.any()
        assert not r.outcome.occupancy_violation.any()
    assert search.outcome.success.mean() > plain.outcome.success.mean() + 0.1
    with pytest.raises(ValueError, match="ax_search"):
        Supervisor(FeedbackLaneChange(cfg.physics), cfg.physics, ax_search=(9.0,))


def test_closed_loop_on_the_paper_classes_with_idm_followers() -> None:
    """docs/method.md §8.1 scenarios (IDM F, constant L): treating F as aggressive is the
    unconditional guarantee."""
    from safin.planners.basic import FeedbackLaneChange

    cfg = SimConfig()
    for cls, success in ((1, 0.3), (4, 0.02)):
        sc = sample_class(cls, 1000, seed=1, cfg=cfg)
        res = rollout(
            Supervisor(FeedbackLaneChange(cfg.physics), cfg.physics), sc, record=False
        )
        assert not res.outcome.collided.any()
        assert not res.outcome.occupancy_violation.any()
        assert res.outcome.success.mean() > success


def test_small_batch_candidate_path_equals_the_vectorized_one(
    rng: np.random.Generator,
) -> None:
    n = 3000
    s = uniform_states(rng, n, v=(0, 35), vy=(-1.5, 1.5), gap=(4, 40))
    ax, ay = rng.uniform(-9, 7, n), rng.uniform(-3, 3, n)
    aggr = rng.random(n) < 0.5
    for within in (True, False):
        big = candidate_safe(s, ax, ay, aggr, DT, PHYS, within_step=within)
        small = np.concatenate(
            [
                candidate_safe(
                    s.take(slice(i, i + 3)),
                    ax[i : i + 3],
                    ay[i : i + 3],
                    aggr[i : i + 3],
                    DT,
                    PHYS,
                    within_step=within,
                )
                for i in range(0, n, 3)
            ]
        )
        np.testing.assert_array_equal(small, big)
        assert big.any() and (~big).any()


def _substep_violations(
    n: int, seed: int, within_step: bool, cautious: bool, sub: int = 20
) -> int:
    """Local stepping loop that checks occupancy at ``sub`` instants inside every
    step (continuous time), with L and F at piecewise-constant accelerations in
    [−6, 4] (F braking at exactly 6 when it is cautious: the worst case)."""
    from safin.sim.dynamics import hold_command
    from safin.types import EgoCommand

    rng = np.random.default_rng(seed)
    s = TrafficState.from_arrays(
        x=np.zeros(n), y=np.zeros(n), vx=rng.uniform(0, 35, n), vy=np.zeros(n),
        xl=rng.uniform(7, 37, n), vxl=rng.uniform(0, 35, n),
        xf=-rng.uniform(7, 37, n), vxf=rng.uniform(0, 35, n),
    )  # fmt: skip

    def planner(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        ay = np.clip(2 * (3.5 - o.state.y) - 2.5 * o.state.vy, -3, 3)
        return rng.uniform(-8, 6, n), ay + rng.normal(0, 1, n)

    assess = AlwaysCautious() if cautious else AlwaysAggressive()
    sup = Supervisor(planner, PHYS, assess, within_step=within_step)
    al, af = rng.uniform(-6, 4, n), rng.uniform(-6, 4, n)
    if cautious:
        af = np.full(n, -PHYS.a_x_f_d)
    bad = np.zeros(n, dtype=bool)
    for k in range(100):
        change = rng.random(n) < 0.1
        al = np.where(change, rng.uniform(-6, 4, n), al)
        if not cautious:
            af = np.where(change, rng.uniform(-6, 4, n), af)
        out = sup(Observation(s, k * DT, af, al, np.ones(n, dtype=np.int8)))
        cmd = (
            out.command if out.command is not None else hold_command(out.ax, out.ay, DT)
        )
        for j in range(1, sub + 1):
            tau = DT * j / sub
            part = EgoCommand(
                cmd.ax, np.minimum(cmd.tx, tau), cmd.ay, np.minimum(cmd.ty, tau)
            )
            x, _, y, _ = integrate_command(s.x, s.vx, s.y, s.vy, part)
            xl, _ = integrate_clipped(s.xl, s.vxl, al, tau)
            xf, _ = integrate_clipped(s.xf, s.vxf, af, tau)
            close = (np.abs(xl - x) < PHYS.p_m) | (np.abs(x - xf) < PHYS.p_m)
            bad |= (y > PHYS.y_s) & close
        x, vx, y, vy = integrate_command(s.x, s.vx, s.y, s.vy, cmd)
        xl, vxl = integrate_clipped(s.xl, s.vxl, al, DT)
        xf, vxf = integrate_clipped(s.xf, s.vxf, af, DT)
        s = TrafficState(x, y, vx, vy, xl, vxl, xf, vxf)
    return int(bad.sum())


@pytest.mark.parametrize("cautious", [False, True], ids=["aggressive", "cautious"])
def test_no_occupancy_violation_even_between_the_steps(cautious: bool) -> None:
    """Random actions beyond the limits (a_x in [−8, 6]): safe in continuous time."""
    assert _substep_violations(1000, seed=5, within_step=True, cautious=cautious) == 0


def test_checking_only_the_next_instant_is_not_enough() -> None:
    """Without the in-step check (the paper's check, docs/method.md §10.4) the same runs violate p_m between
    the 0.1 s instants (by up to ~0.8 m): the reason ``within_step`` is on."""
    assert _substep_violations(1000, seed=5, within_step=False, cautious=True) > 0


def test_filter_equals_pulling_from_a_planner() -> None:
    """Supervisor.filter(obs, a_x, a_y) is the same safety layer as wrapping a planner."""
    from safin.planners.basic import FeedbackLaneChange
    from safin.sim.rollout import leader_desired_speed, traffic_accels
    from safin.sim.state import Observation

    cfg = SimConfig()
    sc = sample_class(3, 300, seed=4, cfg=cfg)
    planner = FeedbackLaneChange(cfg.physics)
    sup = Supervisor(planner, cfg.physics)
    al, af = traffic_accels(
        sc.state0, 0.0, sc.leader, sc.follower, cfg, leader_desired_speed(sc)
    )
    obs = Observation(sc.state0, 0.0, af, al, sc.follower.mode)
    pulled = sup(obs)
    pushed = sup.filter(obs, *planner(obs))
    np.testing.assert_array_equal(pulled.ax, pushed.ax)
    np.testing.assert_array_equal(pulled.info["decision"], pushed.info["decision"])
    with pytest.raises(ValueError, match="not finite"):
        sup.filter(obs, np.full(300, np.nan), np.zeros(300))


class _Alternating:
    """F assessed cautious on the even rows, aggressive on the odd ones."""

    def __call__(self, obs: Observation) -> np.ndarray:
        return np.arange(obs.state.batch) % 2 == 1


@pytest.mark.parametrize("search", [(), (-6.0, -2.0, 0.0, 2.0, 4.0)])
def test_assessment_used_only_to_avoid_an_abort(
    rng: np.random.Generator, search: tuple[float, ...]
) -> None:
    """``to-avoid-abort``: the worst case's choice wherever it is not an abort; the
    assessed (cautious) mode's choice only where the worst case would abort."""
    n = 4000
    s = uniform_states(rng, n)
    s = s.take(safe_evasion_vectorized(s, False, PHYS).safe)
    n = s.batch
    ax, ay = rng.uniform(-8, 6, n), rng.uniform(-3, 3, n)

    def run(assess: object, use: str) -> PlanStep:
        sup = Supervisor(
            lambda o: (ax, ay), PHYS, assess, ax_search=search, assessment_use=use
        )
        return sup(_obs(s))

    new = run(_Alternating(), "to-avoid-abort")
    worst = run(AlwaysAggressive(), "always")
    paper = run(_Alternating(), "always")
    cautious = run(AlwaysCautious(), "always")
    d_new, d_w = new.info["decision"], worst.info["decision"]
    odd = np.arange(n) % 2 == 1
    plain = odd | (d_w != Decision.ABORT)
    # wherever F is assessed aggressive or the worst case does not abort: the worst case
    np.testing.assert_array_equal(d_new[plain], d_w[plain])
    np.testing.assert_array_equal(
        new.ax[plain & (d_w != 2)], worst.ax[plain & (d_w != 2)]
    )
    np.testing.assert_array_equal(
        new.ay[plain & (d_w != 2)], worst.ay[plain & (d_w != 2)]
    )
    assert np.all(new.info["mode"][plain & (d_w != 2)] == 1)
    # where the worst case aborts and F is assessed cautious: the cautious choice
    fb = ~plain
    assert fb.sum() > 20
    np.testing.assert_array_equal(d_new[fb], cautious.info["decision"][fb])
    ok = fb & (d_new != Decision.ABORT)
    assert ok.sum() > 10
    np.testing.assert_array_equal(new.ax[ok], cautious.ax[ok])
    np.testing.assert_array_equal(new.ay[ok], cautious.ay[ok])
    assert np.all(new.info["mode"][ok] == 0)
    # it relies on 'cautious' in fewer rows than the paper's rule, never in more
    relied_new = new.info["mode"] == 0
    relied_paper = paper.info["mode"] == 0
    assert np.all(relied_paper[relied_new]) and relied_new.sum() < relied_paper.sum()
    # with F always aggressive the two rules coincide
    same = run(AlwaysAggressive(), "to-avoid-abort")
    np.testing.assert_array_equal(same.info["decision"], d_w)
    np.testing.assert_array_equal(same.ax, worst.ax)
    with pytest.raises(ValueError, match="assessment_use"):
        Supervisor(_const(0, 0), PHYS, assessment_use="sometimes")
