"""The own-lane leader P in the analysis, the oracle and the supervisor."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics, SimConfig
from safin.safety.assessment import AlwaysAggressive
from safin.safety.evasion import (
    Violation,
    robust_margin,
    safe_evasion,
    safe_evasion_vectorized,
)
from safin.safety.oracle import oracle_safe, own_lane_window_start
from safin.safety.own_leader import (
    own_lane_entry_time,
    own_lane_level,
    own_leader_min_gap,
    own_leader_step_min_gap,
    own_leader_t2,
)
from safin.safety.reference import (
    own_lane_entry_scalar,
    own_leader_min_gap_scalar,
    safe_evasion_reference,
)
from safin.safety.supervisor import Decision, Supervisor, candidate_safe
from safin.safety.worst_case import lateral_times
from safin.sim.behavior import Behavior
from safin.sim.dynamics import integrate_clipped, integrate_command
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch
from safin.sim.state import OWN_LEADER_FIELDS, STATE_FIELDS, Observation, TrafficState
from safin.types import EgoCommand
from tests.helpers import uniform_states

PHYS = Physics()
DT = 0.1


def _p_states(
    rng: np.random.Generator, n: int, *, p_frac: float = 0.9, slow: bool = False
) -> TrafficState:
    """Random states with an own-lane leader on most rows, E anywhere laterally."""
    v = (0.0, 15.0) if slow else (0.0, 35.0)
    s = uniform_states(rng, n, y=(-0.5, 3.6), v=v, vy=(-1.5, 1.5), gap=(3.0, 45.0))
    return s.with_own_leader(
        rng.uniform(3.0, 80.0, n), rng.uniform(*v, n), rng.random(n) < p_frac
    )


# ------------------------------------------------------------- window and t_2 limit


def test_entry_time_closed_form_equals_the_bisection(rng: np.random.Generator) -> None:
    n = 4000
    y, vy = rng.uniform(-0.5, 4.0, n), rng.uniform(-2.5, 2.5, n)
    t = own_lane_entry_time(y, vy, PHYS)
    ref = np.array(
        [own_lane_entry_scalar(a, b, PHYS) for a, b in zip(y, vy, strict=True)]
    )
    np.testing.assert_allclose(t, ref, atol=1e-9)
    above = y > own_lane_level(PHYS) + 1e-5
    assert (t[above] > 0).all() and (t[~above & (y < own_lane_level(PHYS))] == 0).all()
    # The oracle's own bisection (no guard): the analysis starts its window earlier.
    t_orc = own_lane_window_start(y, vy, PHYS)
    assert (t <= t_orc + 1e-9).all()
    # t_P <= t_yf: the window starts before the ego leaves the target lane.
    _, t_yf, _ = lateral_times(y, vy, PHYS)
    assert (t[t_yf > 0] <= t_yf[t_yf > 0] + 1e-12).all()


def test_p_gap_is_non_increasing_in_t2_and_the_limit_is_tight(
    rng: np.random.Generator,
) -> None:
    s = _p_states(rng, 3000, p_frac=1.0)
    _, t_yf, _ = lateral_times(s.y, s.vy, PHYS)
    t_p = own_lane_entry_time(s.y, s.vy, PHYS)
    prev = own_leader_min_gap(s, t_p, np.zeros(s.batch), PHYS)
    for f in np.linspace(0.05, 1.0, 20):
        g = own_leader_min_gap(s, t_p, f * t_yf, PHYS)
        assert (g <= prev + 1e-9).all()
        prev = g
    t2, feasible = own_leader_t2(s, t_p, t_yf, PHYS)
    m = PHYS.p_m + PHYS.tol
    g = own_leader_min_gap(s, t_p, t2, PHYS)
    ok = feasible & (t_yf > 0)
    assert (g[ok] >= m - 1e-9).all()
    # Tight: a little more acceleration breaks the P gap (unless t_2 = t_yf).
    inner = ok & (t2 < t_yf - 1e-6)
    g_more = own_leader_min_gap(s, t_p, np.minimum(t2 + 1e-4, t_yf), PHYS)
    assert (g_more[inner] < m).all()
    assert inner.sum() > 100


def test_p_min_gap_equals_the_generic_scalar(rng: np.random.Generator) -> None:
    s = _p_states(rng, 500, p_frac=1.0)
    t_p = own_lane_entry_time(s.y, s.vy, PHYS)
    t2 = rng.uniform(0.0, 3.0, s.batch)
    g = own_leader_min_gap(s, t_p, t2, PHYS)
    assert s.xp is not None
    assert s.vxp is not None
    ref = [
        own_leader_min_gap_scalar(
            float(s.x[i]), float(s.vx[i]), float(s.xp[i]), float(s.vxp[i]),
            float(t_p[i]), float(t2[i]), PHYS,
        )
        for i in range(s.batch)
    ]  # fmt: skip
    np.testing.assert_allclose(g, ref, atol=1e-9)


# --------------------------------------------------------------------- the verdict


@pytest.mark.parametrize("aggressive", [True, False], ids=["aggressive", "cautious"])
@pytest.mark.parametrize("slow", [False, True], ids=["fast", "slow"])
def test_batched_equals_the_scalar_reference(
    rng: np.random.Generator, aggressive: bool, slow: bool
) -> None:
    s = _p_states(rng, 1500, slow=slow)
    a = safe_evasion_vectorized(s, aggressive, PHYS)
    r = safe_evasion_reference(s, aggressive, PHYS)
    np.testing.assert_array_equal(a.safe, r.safe)
    np.testing.assert_array_equal(a.reason, r.reason)
    np.testing.assert_allclose(a.t2_best, r.t2_best, atol=1e-9)
    assert a.margin_own_leader is not None
    assert r.margin_own_leader is not None
    fin = np.isfinite(r.margin)
    np.testing.assert_allclose(a.margin[fin], r.margin[fin], atol=1e-7)
    assert (np.isfinite(a.margin) == fin).all()
    # The P constraint does bind (and alone) on some rows.
    assert ((a.reason & Violation.OWN_LEADER) > 0).sum() > 50
    assert (a.reason == Violation.OWN_LEADER).sum() > 20


@pytest.mark.parametrize("slow", [False, True], ids=["fast", "slow"])
def test_no_false_safe_against_the_oracle(rng: np.random.Generator, slow: bool) -> None:
    s = _p_states(rng, 600, slow=slow)
    ea = safe_evasion_vectorized(s, True, PHYS)
    ec = safe_evasion_vectorized(s, False, PHYS)
    orc = oracle_safe(s, PHYS, extra_t2=[ea.t2_best])
    for res, mode in ((ea, True), (ec, False)):
        assert not (res.safe & ~orc.safe(mode)).any()
        # Conservative only by a little (the hull and the t_2 grid).
        assert (~res.safe & orc.safe(mode)).mean() < 0.02
    assert ea.safe.any() and (~ea.safe).any()


def test_rows_without_p_are_unchanged(rng: np.random.Generator) -> None:
    s = _p_states(rng, 2000, p_frac=0.5)
    base = s.without_own_leader()
    hp = s.p_mask()
    for mode in (True, False):
        a = safe_evasion(s, mode, PHYS)
        b = safe_evasion(base, mode, PHYS)
        for f in ("safe", "t1", "t_yf", "t_in", "t2_best", "reason", "margin"):
            np.testing.assert_array_equal(getattr(a, f)[~hp], getattr(b, f)[~hp])
        assert b.margin_own_leader is None
        assert a.margin_own_leader is not None
        assert np.isinf(a.margin_own_leader[~hp]).all()
        # P only removes safe states.
        assert not (a.safe & ~b.safe).any()
        assert (b.safe & ~a.safe)[hp].any()
    # All rows without P: the P-free verdict exactly (also for the small batches).
    none = s.with_own_leader(s.xp, s.vxp, np.zeros(s.batch, dtype=bool))  # type: ignore[arg-type]
    for k in (1, 3, 2000):
        a, b = (
            safe_evasion(none.take(slice(k)), True, PHYS),
            safe_evasion(base.take(slice(k)), True, PHYS),
        )
        np.testing.assert_array_equal(a.safe, b.safe)
        np.testing.assert_array_equal(a.margin, b.margin)


def test_out_of_the_target_lane_braking_must_keep_the_p_gap() -> None:
    # E in its lane (t_yf = 0), 30 m/s, P 20 m ahead at 20 m/s: braking at once
    # needs p_m + (30² − 20²)/12 = 46.7 m; at 50 m it is safe.
    s = TrafficState.from_arrays(
        x=0.0, y=0.0, vx=30.0, vy=0.0, xl=100.0, vxl=30.0, xf=-100.0, vxf=30.0,
        xp=[20.0, 50.0], vxp=20.0,
    )  # fmt: skip
    r = safe_evasion(s, True, PHYS)
    assert r.t_yf.tolist() == [0.0, 0.0]
    assert r.safe.tolist() == [False, True]
    assert r.reason[0] == Violation.OWN_LEADER
    assert r.margin_own_leader is not None
    expected = 50.0 - (30.0**2 - 20.0**2) / 12.0 - PHYS.p_m
    assert r.margin_own_leader[1] == pytest.approx(expected)
    rm = robust_margin(s, True, PHYS)
    assert rm[1] == pytest.approx(expected)
    assert rm[0] < 0


def test_p_in_the_target_lane_window_limits_t2() -> None:
    # Back from the target lane with P just ahead in the original lane: the P gap
    # limits the acceleration (t_2) although L is far away.
    s = TrafficState.from_arrays(
        x=0.0, y=3.5, vx=30.0, vy=0.0, xl=200.0, vxl=30.0, xf=-100.0, vxf=20.0,
        xp=12.0, vxp=30.0,
    )  # fmt: skip
    r = safe_evasion(s, True, PHYS)
    r0 = safe_evasion(s.without_own_leader(), True, PHYS)
    assert r.safe[0]
    assert r0.t2_best[0] == pytest.approx(r0.t_yf[0])
    assert r.t2_best[0] < r0.t2_best[0]


# ------------------------------------------------------------------- the supervisor


class _RandomPlanner:
    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.ax = self.ay = np.zeros(0)

    def reset(self, batch: int) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.ax, self.ay = np.zeros(batch), np.zeros(batch)

    def __call__(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        n = obs.state.batch
        redraw = self.rng.random(n) < 0.3
        self.ax = np.where(redraw, self.rng.uniform(-8, 6, n), self.ax)
        target = np.where(self.rng.random(n) < 0.8, 3.5, 0.0)
        ay = np.clip(2.0 * (target - obs.state.y) - 2.5 * obs.state.vy, -3, 3)
        self.ay = np.where(redraw, ay + self.rng.normal(0, 1.0, n), self.ay)
        return self.ax, self.ay


def _schedule(n: int, rng: np.random.Generator, k: int = 8) -> Behavior:
    times = np.concatenate(
        [np.zeros((n, 1)), np.sort(rng.uniform(0, 10, (n, k - 1)), axis=1)], axis=1
    )
    return Behavior.schedule(times, rng.uniform(-6.0, 4.0, (n, k)))


def test_closed_loop_keeps_the_p_gap_under_arbitrary_traffic() -> None:
    """Random planner under the supervisor; L, F and P drive arbitrary schedules in
    [−6, 4] m/s²; every run starts P-safe: no collision, no occupancy violation
    (also P's), and every visited state keeps a safe evasion."""
    rng = np.random.default_rng(21)
    n = 800
    cfg = SimConfig(physics=PHYS)
    v = rng.uniform(0, 35, n)
    vp = rng.uniform(0, 35, n)
    g0 = PHYS.p_m + np.maximum(v * v - vp * vp, 0) / (2 * PHYS.a_x_d)
    s0 = TrafficState.from_arrays(
        x=np.zeros(n), y=np.zeros(n), vx=v, vy=np.zeros(n),
        xl=rng.uniform(7, 37, n), vxl=rng.uniform(0, 35, n),
        xf=-rng.uniform(7, 37, n), vxf=rng.uniform(0, 35, n),
        xp=g0 + rng.uniform(0.1, 25, n), vxp=vp,
    )  # fmt: skip
    sc = ScenarioBatch(
        s0, _schedule(n, rng), _schedule(n, rng), cfg, np.zeros(n, dtype=np.int8),
        own_leader=_schedule(n, rng),
    )  # fmt: skip
    sup = Supervisor(
        _RandomPlanner(3), PHYS, AlwaysAggressive(), ax_search=(-6.0, -3.0, 0.0, 2.0)
    )
    res = rollout(sup, sc, record=True)
    o = res.outcome
    assert not o.collided.any()
    assert not o.occupancy_violation.any()
    assert o.min_gap_own_leader is not None
    assert (o.min_gap_own_leader >= PHYS.p_m).all()
    traj = res.traj
    assert traj is not None
    dec = traj.info["decision"]
    assert (dec == Decision.ABORT).any() and (dec == Decision.HESITATE).any()
    assert (traj.states["y"].max(axis=0) > 2.75).mean() > 0.1
    hp = np.ones(n, dtype=bool)
    for k in range(0, traj.t.shape[0], 5):
        st = TrafficState(
            *(np.ascontiguousarray(traj.states[f][k]) for f in STATE_FIELDS),
            np.ascontiguousarray(traj.states["xp"][k]),
            np.ascontiguousarray(traj.states["vxp"][k]),
            hp,
        )
        assert safe_evasion(st, True, PHYS).safe.all(), k
    # Without the supervisor the same traffic hits P.
    bare = rollout(_RandomPlanner(3), sc, record=False).outcome
    assert (bare.collided_with == 3).sum() > 10


def test_p_gap_holds_between_the_steps() -> None:
    """Random actions beyond the limits, P braking arbitrarily: the P gap >= p_m in
    continuous time (checked on 10 sub-steps of every step) while E overlaps the
    original lane."""
    rng = np.random.default_rng(8)
    n, sub = 800, 10
    v, vp = rng.uniform(0, 35, n), rng.uniform(0, 35, n)
    g0 = PHYS.p_m + np.maximum(v * v - vp * vp, 0) / (2 * PHYS.a_x_d)
    s = TrafficState.from_arrays(
        x=np.zeros(n), y=rng.uniform(0, 3.5, n) * (rng.random(n) < 0.3), vx=v,
        vy=np.zeros(n), xl=np.full(n, 1e4), vxl=np.full(n, 35.0), xf=np.full(n, -1e4),
        vxf=np.zeros(n), xp=g0 + rng.uniform(0.01, 5, n), vxp=vp,
    )  # fmt: skip
    # Start only from safe states.
    keep = safe_evasion(s, True, PHYS).safe
    s = s.take(np.flatnonzero(keep))
    n = s.batch

    def planner(o: Observation) -> tuple[np.ndarray, np.ndarray]:
        ay = np.clip(2 * (3.5 - o.state.y) - 2.5 * o.state.vy, -3, 3)
        return rng.uniform(-8, 6, n), ay + rng.normal(0, 1, n)

    sup = Supervisor(planner, PHYS, AlwaysAggressive())
    ap = rng.uniform(-6, 4, n)
    bad = np.zeros(n, dtype=bool)
    level = own_lane_level(PHYS)
    for k in range(60):
        ap = np.where(rng.random(n) < 0.2, rng.uniform(-6, 4, n), ap)
        out = sup(Observation(s, k * DT, np.zeros(n), np.zeros(n), np.ones(n, np.int8)))
        cmd = out.command
        if cmd is None:
            from safin.sim.dynamics import hold_command

            cmd = hold_command(out.ax, out.ay, DT)
        assert s.xp is not None
        assert s.vxp is not None
        for j in range(1, sub + 1):
            tau = DT * j / sub
            part = EgoCommand(
                cmd.ax, np.minimum(cmd.tx, tau), cmd.ay, np.minimum(cmd.ty, tau)
            )
            x, _, y, _ = integrate_command(s.x, s.vx, s.y, s.vy, part)
            xp, _ = integrate_clipped(s.xp, s.vxp, ap, tau)
            bad |= (y < level) & (xp - x < PHYS.p_m)
        x, vx, y, vy = integrate_command(s.x, s.vx, s.y, s.vy, cmd)
        xp, vxp = integrate_clipped(s.xp, s.vxp, ap, DT)
        s = TrafficState(
            x, y, vx, vy, s.xl, s.vxl, s.xf, s.vxf, xp, vxp, np.ones(n, dtype=bool)
        )
    assert not bad.any()


def test_abort_out_of_the_target_lane_brakes_behind_p() -> None:
    # E in its lane, hesitation and proceed both unsafe against a hard-braking P:
    # the abort brakes at D instead of keeping the planner's a_x.
    s = TrafficState.from_arrays(
        x=0.0, y=0.0, vx=30.0, vy=0.0, xl=200.0, vxl=30.0, xf=-200.0, vxf=20.0,
        xp=5.0 + (30.0**2 - 25.0**2) / 12.0 + 1e-4, vxp=25.0,
    )  # fmt: skip
    assert safe_evasion(s, True, PHYS).safe[0]
    sup = Supervisor(lambda o: (np.array([2.0]), np.array([0.0])), PHYS)
    out = sup(Observation(s, 0.0, np.zeros(1), np.zeros(1), np.ones(1, np.int8)))
    assert out.info["decision"][0] == Decision.ABORT
    assert out.ax[0] == pytest.approx(-PHYS.a_x_d)
    # The same state without P proceeds.
    out0 = Supervisor(lambda o: (np.array([2.0]), np.array([0.0])), PHYS)(
        Observation(
            s.without_own_leader(), 0.0, np.zeros(1), np.zeros(1), np.ones(1, np.int8)
        )
    )
    assert out0.info["decision"][0] == Decision.PROCEED


def test_candidate_check_with_p_tiles_and_takes_p(rng: np.random.Generator) -> None:
    s = _p_states(rng, 400)
    ax, ay = rng.uniform(-6, 4, 400), rng.uniform(-2, 2, 400)
    aggr = np.ones(400, dtype=bool)
    full = candidate_safe(s, ax, ay, aggr, DT, PHYS)
    for idx in (np.arange(3), np.arange(7, 11)):
        part = candidate_safe(s.take(idx), ax[idx], ay[idx], aggr[idx], DT, PHYS)
        np.testing.assert_array_equal(part, full[idx])
    t = s.tile(3)
    assert t.batch == 1200
    assert all(getattr(t, f) is not None for f in OWN_LEADER_FIELDS)
    np.testing.assert_array_equal(t.take(slice(400, 800)).xp, s.xp)  # type: ignore[arg-type]


def test_step_min_gap_equals_a_fine_grid(rng: np.random.Generator) -> None:
    s = _p_states(rng, 500, p_frac=1.0)
    ax = rng.uniform(-8, 6, 500)
    g = own_leader_step_min_gap(s, ax, DT, PHYS)
    assert s.xp is not None
    assert s.vxp is not None
    best = np.full(500, np.inf)
    for tau in np.linspace(0, DT, 2001):
        x, _ = integrate_clipped(s.x, s.vx, ax, tau)
        xp, _ = integrate_clipped(s.xp, s.vxp, np.full(500, -PHYS.a_x_d), tau)
        best = np.minimum(best, xp - x - PHYS.p_m)
    assert (g <= best + 1e-9).all()
    np.testing.assert_allclose(g, best, atol=1e-6)


@pytest.mark.parametrize("aggressive", [True, False], ids=["aggressive", "cautious"])
def test_small_batch_scalar_path_equals_the_vectorized_one(
    rng: np.random.Generator, aggressive: bool
) -> None:
    s = _p_states(rng, 1200, p_frac=0.8)
    full = safe_evasion_vectorized(s, aggressive, PHYS)
    assert full.margin_own_leader is not None
    for start in range(0, 1200, 3):
        idx = np.arange(start, start + 3)
        part = safe_evasion(s.take(idx), aggressive, PHYS)
        assert part.margin_own_leader is not None
        np.testing.assert_array_equal(part.safe, full.safe[idx])
        np.testing.assert_array_equal(part.reason, full.reason[idx])
        np.testing.assert_allclose(part.t2_best, full.t2_best[idx], atol=1e-12)
        np.testing.assert_allclose(part.margin, full.margin[idx], atol=1e-9)
        np.testing.assert_allclose(
            part.margin_own_leader, full.margin_own_leader[idx], atol=1e-9
        )
    t = own_lane_entry_time(s.y, s.vy, PHYS)
    from safin.safety.own_leader_scalar import own_lane_entry_time_scalar

    ts = [
        own_lane_entry_time_scalar(a, b, PHYS) for a, b in zip(s.y, s.vy, strict=True)
    ]
    np.testing.assert_allclose(t, ts, atol=1e-12)


def _brake_min_gap(g: float, v: float, vp: float, tau: float, d: float) -> float:
    """Brute force: E coasts for tau then brakes at d, P brakes at d; min gap."""
    t = np.linspace(0.0, tau + v / d + 1.0, 200_001)
    te = np.clip(t - tau, 0.0, v / d)
    xe = v * np.minimum(t, tau) + v * te - 0.5 * d * te * te
    tp = np.minimum(t, vp / d)
    xp = g + vp * tp - 0.5 * d * tp * tp
    return float(np.min(xp - xe))


@pytest.mark.parametrize("tau", [0.0, 0.1, 0.3])
def test_p_safe_gap_is_the_tight_braking_bound(tau: float) -> None:
    import dataclasses

    from safin.safety.own_leader import p_safe_gap, p_safe_gap_reference

    phys = dataclasses.replace(Physics(), latency=tau)
    rng = np.random.default_rng(11)
    for _ in range(60):
        v, vp = rng.uniform(0.0, 40.0, 2)
        g = float(p_safe_gap(np.array([v]), np.array([vp]), phys)[0])
        assert g == pytest.approx(p_safe_gap_reference(v, vp, phys), abs=1e-12)
        d = phys.a_x_d
        assert _brake_min_gap(g, v, vp, tau, d) >= phys.p_m - 1e-6  # P-safe
        if v * tau + (v * v - vp * vp) / (2 * d) > 0.05:  # tight where it binds
            assert _brake_min_gap(g - 0.05, v, vp, tau, d) < phys.p_m


def test_p_safe_gap_covers_the_error_box() -> None:
    """Every measured state within the box of a P-safe truth is P-safe again."""
    import dataclasses

    from safin.safety.own_leader import p_safe_gap

    phys = dataclasses.replace(Physics(), latency=0.2, err_x=0.5, err_v=0.5)
    exact = dataclasses.replace(phys, err_x=0.0, err_v=0.0)
    rng = np.random.default_rng(12)
    v = rng.uniform(0, 40, 5000)
    vp = rng.uniform(0, 40, 5000)
    g = p_safe_gap(v, vp, phys)
    # Any state 2 err away (the box around a measurement around the truth)
    ex, ev = rng.uniform(-2, 2, (2, 5000)) * 0.5
    moved_g = g + ex
    moved_vp = np.maximum(vp + ev, 0.0)
    assert np.all(moved_g >= p_safe_gap(v, moved_vp, exact) - 1e-9)
