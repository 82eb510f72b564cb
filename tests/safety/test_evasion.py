"""The safe-evasion analysis (docs/method.md §5): closed forms, equivalences, physical cases."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from safin.config import Physics
from safin.safety.evasion import (
    LATERAL_MARGIN,
    SCALAR_BATCH_MAX,
    Violation,
    accept_level,
    ego_evasion_position,
    evasion_command,
    evasion_gaps,
    evasion_state,
    follower_min_gap,
    follower_worst_position,
    lateral_times,
    leader_min_gap,
    leader_worst_position,
    predict_worst,
    safe_evasion,
    safe_evasion_fast_scalar,
    safe_evasion_vectorized,
    step_check_needed,
    step_min_gap,
    t2_star,
)
from safin.safety.reference import (
    lateral_times_scalar,
    safe_evasion_reference,
)
from safin.sim.dynamics import integrate_command
from safin.sim.state import TrafficState

PHYS = Physics()


def random_states(
    n: int, rng: np.random.Generator, phys: Physics = PHYS
) -> TrafficState:
    """In-lane, entering and slow states with gaps from collision to far."""
    ys = phys.y_s
    kind = rng.integers(0, 4, n)  # in lane, entering, slow, slow entering
    enter = (kind == 1) | (kind == 3)
    y = np.where(enter, rng.uniform(0.0, ys, n), rng.uniform(ys, 3.6, n))
    vy = np.where(enter, rng.uniform(0.0, 2.0, n), rng.uniform(-1.5, 1.5, n))
    vmax = np.where(kind >= 2, 12.0, 35.0)
    v = rng.uniform(0.0, 1.0, (3, n)) * vmax
    return TrafficState.from_arrays(
        x=rng.uniform(-50, 50, n) * 0 + 10.0,
        y=y,
        vx=v[0],
        vy=vy,
        xl=10.0 + rng.uniform(0.0, 45.0, n),
        vxl=v[1],
        xf=10.0 - rng.uniform(0.0, 45.0, n),
        vxf=v[2],
    )


VARIANTS = {
    "default": PHYS,
    "a_y_1": dataclasses.replace(PHYS, a_y_evasion=1.0),
    "weak_aggressive_F": dataclasses.replace(PHYS, a_x_f_a=2.5),
    "strong_aggressive_F": dataclasses.replace(PHYS, a_x_f_a=5.0),
    "cautious_F_brakes_8": dataclasses.replace(PHYS, a_x_f_d=8.0),
    "cautious_F_brakes_3": dataclasses.replace(PHYS, a_x_f_d=3.0),
    "soft_ego": dataclasses.replace(PHYS, a_x_a=2.0, a_x_d=4.0, p_m=6.0),
}


# ---------------------------------------------------------------- lateral (docs/method.md §5.1)


def _lateral_profile(
    y: float, vy: float, t1: float, t: float, a: float
) -> tuple[float, float]:
    """−a on [0, t1], +a after (no end), each phase integrated exactly."""
    h1 = min(t, t1)
    y, vy = y + vy * h1 - 0.5 * a * h1 * h1, vy - a * h1
    h2 = max(t - t1, 0.0)
    return y + vy * h2 + 0.5 * a * h2 * h2, vy + a * h2


@pytest.mark.parametrize(
    ("y", "vy"), [(3.5, 0.0), (2.0, 1.0), (1.0, -0.2), (0.5, 1.5), (0.76, 0.9)]
)
def test_lateral_profile_ends_at_y_s_at_rest(y: float, vy: float) -> None:
    t1, t_yf, t_in = lateral_times(np.array([y]), np.array([vy]), PHYS)
    assert t_yf[0] > 0
    ye, vye = _lateral_profile(y, vy, float(t1[0]), float(t_yf[0]), PHYS.a_y_evasion)
    assert ye == pytest.approx(PHYS.y_s, abs=1e-6)
    assert vye == pytest.approx(0.0, abs=1e-6)
    if y < PHYS.y_s:  # entering: first upward crossing of y_s
        yi, _ = _lateral_profile(y, vy, float(t1[0]), float(t_in[0]), PHYS.a_y_evasion)
        assert yi == pytest.approx(PHYS.y_s, abs=1e-6)
    else:
        assert t_in[0] == 0.0


def test_lateral_special_cases() -> None:
    a = PHYS.a_y_evasion  # 2
    y = np.array([0.0, 0.5, 0.8, 0.75, 0.75, 0.2])
    vy = np.array([0.0, 0.5, -1.0, 0.0, 0.3, -0.4])
    t1, t_yf, t_in = lateral_times(y, vy, PHYS)
    # Case 1 (out, not moving in), case 2 (R < 0: braking stops short of y_s).
    assert t_yf[0] == 0 and t1[0] == 0
    assert t_yf[1] == 0 and t1[1] == pytest.approx(0.5 / a)
    # Case 3: +a only, crossing of y_s: 0.8 − t + t² = 0.75.
    assert t1[2] == 0
    assert t_yf[2] == pytest.approx((1 - math.sqrt(0.8)) / 2, rel=1e-12)
    # At y_s at rest: out; at y_s moving up: entering at t_in = 0.
    assert t_yf[3] == 0
    assert t_yf[4] > 0 and t_in[4] == 0
    assert t_yf[5] == 0
    for i in range(len(y)):
        assert lateral_times_scalar(float(y[i]), float(vy[i]), PHYS) == pytest.approx(
            (t1[i], t_yf[i], t_in[i]), abs=1e-14
        )


def test_lateral_times_match_scalar_reference(rng: np.random.Generator) -> None:
    n = 5000
    y = rng.uniform(-0.5, 4.0, n)
    vy = rng.uniform(-2.0, 2.0, n)
    t1, t_yf, t_in = lateral_times(y, vy, PHYS)
    ref = np.array(
        [
            lateral_times_scalar(float(a), float(b), PHYS)
            for a, b in zip(y, vy, strict=True)
        ]
    )
    np.testing.assert_allclose(t1, ref[:, 0], atol=1e-9)
    np.testing.assert_allclose(t_yf, ref[:, 1], atol=1e-9)
    np.testing.assert_allclose(t_in, ref[:, 2], atol=1e-9)


# --------------------------------------------------------- worst cases (docs/method.md §5.2)


def test_worst_case_positions() -> None:
    xl, vl = np.array([0.0]), np.array([12.0])
    assert leader_worst_position(xl, vl, 1.0, PHYS)[0] == pytest.approx(12 - 3)
    assert leader_worst_position(xl, vl, 10.0, PHYS)[0] == pytest.approx(144 / 12)
    assert follower_worst_position(xl, vl, 1.0, True, PHYS)[0] == pytest.approx(12 + 2)
    assert follower_worst_position(xl, vl, 10.0, False, PHYS)[0] == pytest.approx(12)
    # Ego: +A for 1 s then −D to rest.
    p = ego_evasion_position(
        np.array([0.0]), np.array([10.0]), 100.0, np.array([1.0]), PHYS
    )
    assert p[0] == pytest.approx(10 + 2 + 14**2 / 12)


# --------------------------------------------------- exact reductions (docs/method.md §5.3-5.6)


def _dense_min(f, t_lo: np.ndarray, t_hi: np.ndarray, n: int = 4001) -> np.ndarray:
    u = np.linspace(0.0, 1.0, n)[None, :]
    t = t_lo[:, None] + (t_hi - t_lo)[:, None] * u
    return np.min(f(t), axis=1)


@pytest.mark.parametrize("variant", ["default", "soft_ego"])
def test_leader_min_gap_matches_dense_sampling(
    variant: str, rng: np.random.Generator
) -> None:
    phys = VARIANTS[variant]
    s = random_states(400, rng, phys)
    _, t_yf, t_in = lateral_times(s.y, s.vy, phys)
    keep = t_yf > 0
    s, t_yf, t_in = s.take(keep), t_yf[keep], t_in[keep]
    t2 = rng.uniform(0, 1, s.batch) * t_yf
    got = leader_min_gap(s, t_in, t_yf, t2, phys)
    c = lambda v: v[:, None]  # noqa: E731
    want = _dense_min(
        lambda t: (
            leader_worst_position(c(s.xl), c(s.vxl), t, phys)
            - ego_evasion_position(c(s.x), c(s.vx), t, c(t2), phys)
        ),
        t_in,
        t_yf,
    )
    assert np.all(got <= want + 1e-9)  # the exact minimum is never above a sample
    np.testing.assert_allclose(got, want, atol=2e-3)


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("aggressive", [True, False])
def test_follower_min_gap_matches_dense_sampling(
    variant: str, aggressive: bool, rng: np.random.Generator
) -> None:
    phys = VARIANTS[variant]
    s = random_states(300, rng, phys)
    _, t_yf, t_in = lateral_times(s.y, s.vy, phys)
    keep = t_yf > 0
    s, t_yf, t_in = s.take(keep), t_yf[keep], t_in[keep]
    t2 = rng.uniform(0, 1, s.batch) * t_yf
    got = follower_min_gap(s, t_in, t_yf, t2, aggressive, phys)
    c = lambda v: v[:, None]  # noqa: E731
    want = _dense_min(
        lambda t: (
            ego_evasion_position(c(s.x), c(s.vx), t, c(t2), phys)
            - follower_worst_position(c(s.xf), c(s.vxf), t, aggressive, phys)
        ),
        t_in,
        t_yf,
    )
    assert np.all(got <= want + 1e-9)
    np.testing.assert_allclose(got, want, atol=2e-3)


def test_t2_star_is_the_largest_leader_safe_t2(rng: np.random.Generator) -> None:
    s = random_states(3000, rng)
    _, t_yf, t_in = lateral_times(s.y, s.vy, PHYS)
    keep = t_yf > 0
    s, t_yf, t_in = s.take(keep), t_yf[keep], t_in[keep]
    t2, feasible = t2_star(s, t_in, t_yf, PHYS)
    m = PHYS.p_m + PHYS.tol
    g0 = leader_min_gap(s, t_in, t_yf, np.zeros(s.batch), PHYS)
    np.testing.assert_array_equal(feasible, g0 >= accept_level(PHYS))
    f = feasible
    g = leader_min_gap(s.take(f), t_in[f], t_yf[f], t2[f], PHYS)
    assert np.all(g >= m - 1e-9)
    binding = t2[f] < t_yf[f] - 1e-9
    assert binding.any() and (~binding).any()
    # Binding: the L gap sits on p_m + tol, and a little more acceleration breaks it.
    np.testing.assert_allclose(g[binding], m, atol=1e-8)
    sb = s.take(np.flatnonzero(f)[binding])
    g_more = leader_min_gap(
        sb, t_in[f][binding], t_yf[f][binding], t2[f][binding] + 1e-4, PHYS
    )
    assert np.all(g_more < m)


# ------------------------------------------------------- equivalences (STYLE 2.7)


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("mode", ["aggressive", "cautious", "mixed"])
def test_batched_equals_scalar_reference(
    variant: str, mode: str, rng: np.random.Generator
) -> None:
    phys = VARIANTS[variant]
    s = random_states(400, rng, phys)
    aggr: np.ndarray | bool = (
        rng.random(s.batch) < 0.5 if mode == "mixed" else mode == "aggressive"
    )
    got = safe_evasion_vectorized(s, aggr, phys)
    ref = safe_evasion_reference(s, aggr, phys)
    # Verdicts may differ only within rounding of the acceptance level.
    differ = got.safe != ref.safe
    assert np.all(np.abs(got.margin[differ] - phys.tol) < 1e-9)
    assert differ.sum() <= 1
    same = ~differ
    np.testing.assert_array_equal(got.reason[same], ref.reason[same])
    for f in ("t1", "t_yf", "t_in"):
        np.testing.assert_allclose(getattr(got, f), getattr(ref, f), atol=1e-9)
    fin = np.isfinite(ref.margin)
    np.testing.assert_array_equal(np.isfinite(got.margin), fin)
    np.testing.assert_allclose(got.margin[fin], ref.margin[fin], atol=1e-7)
    # t_2: equal up to the conditioning of the root (compare its L gap instead).
    close = np.abs(got.t2_best - ref.t2_best) < 1e-6
    far = ~close
    if far.any():
        sub = s.take(far)
        g_got = leader_min_gap(
            sub, got.t_in[far], got.t_yf[far], got.t2_best[far], phys
        )
        g_ref = leader_min_gap(
            sub, ref.t_in[far], ref.t_yf[far], ref.t2_best[far], phys
        )
        np.testing.assert_allclose(g_got, g_ref, atol=1e-8)
    np.testing.assert_array_equal(np.isnan(got.t2[same]), np.isnan(ref.t2[same]))


@pytest.mark.parametrize(
    "variant", ["default", "weak_aggressive_F", "cautious_F_brakes_8"]
)
def test_fast_scalar_path_equals_vectorized(
    variant: str, rng: np.random.Generator
) -> None:
    phys = VARIANTS[variant]
    s = random_states(600, rng, phys)
    aggr = rng.random(s.batch) < 0.5
    vec = safe_evasion_vectorized(s, aggr, phys)
    for i in range(s.batch):
        row = [
            float(getattr(s, f)[i])
            for f in ("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf")
        ]
        out = safe_evasion_fast_scalar(*row, bool(aggr[i]), phys)
        safe, t2b, margin, reason, m_l, m_f = (out[k] for k in (0, 5, 6, 7, 8, 9))
        assert safe == vec.safe[i]
        assert reason == vec.reason[i]
        assert t2b == pytest.approx(vec.t2_best[i], abs=1e-12)
        for got, want in (
            (margin, vec.margin),
            (m_l, vec.margin_leader),
            (m_f, vec.margin_follower),
        ):
            assert got == want[i] or got == pytest.approx(want[i], abs=1e-9)


def test_small_batches_take_the_scalar_path_with_the_same_answers(
    rng: np.random.Generator,
) -> None:
    s = random_states(SCALAR_BATCH_MAX, rng)
    a = safe_evasion(s, True, PHYS)
    b = safe_evasion_vectorized(s, True, PHYS)
    np.testing.assert_array_equal(a.safe, b.safe)
    np.testing.assert_allclose(a.t2_best, b.t2_best, atol=1e-12)
    assert a.margin.dtype == np.float64 and a.reason.dtype == np.uint8
    empty = safe_evasion(s.take(np.zeros(0, dtype=int)), True, PHYS)
    assert empty.safe.shape == (0,)


def test_aggressive_mask_is_checked() -> None:
    s = TrafficState.from_arrays(x=0, y=0, vx=1, vy=0, xl=10, vxl=1, xf=-10, vxf=1)
    with pytest.raises(ValueError, match="aggressive"):
        safe_evasion(s, np.array([True, False]), PHYS)


# ----------------------------------------------------------------- physical cases


def _one(**kw: float) -> TrafficState:
    base = dict(x=0.0, y=3.5, vx=30.0, vy=0.0, xl=25.0, vxl=30.0, xf=-25.0, vxf=30.0)
    base.update(kw)
    return TrafficState.from_arrays(**base)


def test_in_the_original_lane_is_always_safe() -> None:
    r = safe_evasion(_one(y=0.0, xl=1.0, xf=-1.0), True, PHYS)
    assert r.safe[0] and r.t_yf[0] == 0 and r.margin[0] == np.inf and r.t2[0] == 0


def test_centred_in_a_wide_gap_is_safe_for_both_modes() -> None:
    for aggressive in (True, False):
        r = safe_evasion(_one(), aggressive, PHYS)
        assert r.safe[0] and r.reason[0] == Violation.NONE
        # The best evasion accelerates until the L gap is exactly p_m + tol ...
        assert r.margin_leader[0] == pytest.approx(PHYS.tol, abs=1e-9)
        assert r.margin[0] == pytest.approx(PHYS.tol, abs=1e-9)
        # ... which leaves F far behind.
        assert r.margin_follower[0] > 1.0


def test_too_close_to_the_leader_is_unsafe() -> None:
    r = safe_evasion(_one(xl=4.0), True, PHYS)
    assert not r.safe[0] and r.reason[0] & Violation.LEADER and np.isnan(r.t2[0])
    assert r.t2_best[0] == 0 and r.margin[0] < 0


def test_fast_aggressive_follower_is_unsafe_but_cautious_one_is_not() -> None:
    s = _one(xf=-8.0, vxf=36.0)
    agg = safe_evasion(s, True, PHYS)
    cau = safe_evasion(s, False, PHYS)
    assert not agg.safe[0] and agg.reason[0] == Violation.FOLLOWER
    assert cau.safe[0]


def test_ego_stopping_behind_a_stopped_leader() -> None:
    # A stopped L 30 m ahead; braking from 15 m/s takes 18.75 m: safe. From 25 m/s
    # (52 m) it is not, and accelerating cannot help.
    assert safe_evasion(_one(vx=15.0, vxl=0.0, xl=30.0, vxf=0.0), True, PHYS).safe[0]
    r = safe_evasion(_one(vx=25.0, vxl=0.0, xl=30.0, vxf=0.0), True, PHYS)
    assert not r.safe[0] and r.reason[0] & Violation.LEADER


def test_margin_sign_matches_the_verdict(rng: np.random.Generator) -> None:
    s = random_states(4000, rng)
    for aggressive in (True, False):
        r = safe_evasion_vectorized(s, aggressive, PHYS)
        assert np.all(r.margin[r.safe] >= 0.999 * PHYS.tol - 1e-9)
        assert np.all(r.margin[~r.safe] < PHYS.tol)
        assert np.all(np.isnan(r.t2[~r.safe]))
        assert np.all((r.t2_best >= 0) & (r.t2_best <= r.t_yf + 1e-12))


# ---------------------------------------------------------- executing the evasion


@pytest.mark.parametrize("dt", [0.1, 0.05, 0.37])
def test_evasion_command_integrates_to_evasion_state(
    dt: float, rng: np.random.Generator
) -> None:
    s = random_states(2000, rng)
    res = safe_evasion_vectorized(s, rng.random(s.batch) < 0.5, PHYS)
    ax_free = rng.uniform(-6, 4, s.batch)
    cmd = evasion_command(s, res, dt, PHYS, ax_free=ax_free)
    got = integrate_command(s.x, s.vx, s.y, s.vy, cmd)
    want = evasion_state(s, dt, res.t1, res.t_yf, res.t2_best, PHYS, ax_free=ax_free)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, atol=1e-9)
    assert np.all(cmd.tx[:, -1] == dt) and np.all(cmd.ty[:, -1] == dt)
    assert np.all(np.diff(cmd.tx, axis=1) >= 0) and np.all(np.diff(cmd.ty, axis=1) >= 0)


def test_executed_evasion_leaves_the_target_lane_in_time(
    rng: np.random.Generator,
) -> None:
    s = random_states(2000, rng)
    res = safe_evasion_vectorized(s, True, PHYS)
    act = res.t_yf > 0
    # It comes to rest LATERAL_MARGIN below y_s ...
    _, _, y_end, vy_end = evasion_state(s, 50.0, res.t1, res.t_yf, res.t2_best, PHYS)
    regular = act & (res.t1 > 0)
    np.testing.assert_allclose(y_end[regular], PHYS.y_s - LATERAL_MARGIN, atol=1e-11)
    np.testing.assert_allclose(vy_end[regular], 0.0, atol=1e-12)
    assert np.all(y_end[act] < PHYS.y_s)
    # ... and is out of the target lane at t_yf, as the analysis assumes.
    _, _, y_yf, _ = evasion_state(s, res.t_yf, res.t1, res.t_yf, res.t2_best, PHYS)
    assert np.all(y_yf[act] <= PHYS.y_s + 1e-12)


def test_t_yf_zero_abort_brakes_laterally_and_keeps_ax() -> None:
    s = _one(y=0.3, vy=0.6)  # R < 0 at a_y = 2: never reaches y_s
    res = safe_evasion(s, True, PHYS)
    assert res.t_yf[0] == 0
    cmd = evasion_command(s, res, 0.5, PHYS, ax_free=-1.0)
    _, vx, y, vy = integrate_command(s.x, s.vx, s.y, s.vy, cmd)
    assert vy[0] == pytest.approx(0.0, abs=1e-12)
    assert y[0] == pytest.approx(0.3 + 0.36 / 4)
    assert vx[0] == pytest.approx(29.5)


# --------------------------------------------------------------- inside one step


def test_step_min_gap_matches_dense_sampling(rng: np.random.Generator) -> None:
    n, dt = 3000, 0.1
    s = random_states(n, rng)
    ax = rng.uniform(-9, 7, n)
    ay = rng.uniform(-3, 3, n)
    aggr = rng.random(n) < 0.5
    got = step_min_gap(s, ax, ay, aggr, dt, PHYS)
    t = np.linspace(0, dt, 2001)[None, :]
    c = lambda v: v[:, None]  # noqa: E731

    def pos(p, v, a):
        ts = np.where(a < 0, v / np.maximum(-a, 1e-300), np.inf)
        h = np.minimum(t, c(ts))
        return c(p) + h * (c(v) + 0.5 * c(a) * h)

    py = c(s.y) + c(s.vy) * t + 0.5 * c(ay) * t * t
    pe = pos(s.x, s.vx, ax)
    pl = pos(s.xl, s.vxl, np.full(n, -PHYS.a_x_d))
    pf = pos(s.xf, s.vxf, np.where(aggr, PHYS.a_x_f_a, -PHYS.a_x_f_d))
    g = np.where(py > PHYS.y_s, np.minimum(pl - pe, pe - pf), np.inf)
    want = g.min(axis=1) - PHYS.p_m
    fin = np.isfinite(want)
    # Exact: never above a sample, and within the grid resolution of the minimum.
    assert np.all(got[fin] <= want[fin] + 1e-9)
    # (the mask edge on the grid moves by <= 5e-5 s, i.e. <= 2.5e-3 m at 50 m/s)
    np.testing.assert_allclose(got[fin], want[fin], atol=3e-3)
    assert np.all(np.isinf(got[~np.isfinite(want) & (np.abs(s.y - PHYS.y_s) > 0.5)]))


def test_rows_not_flagged_need_no_in_step_check(rng: np.random.Generator) -> None:
    n, dt = 5000, 0.1
    s = random_states(n, rng)
    ax = rng.uniform(-9, 7, n)
    ay = rng.uniform(-3, 3, n)
    aggr = rng.random(n) < 0.5
    nxt = predict_worst(s, ax, ay, aggr, dt, PHYS)
    need = step_check_needed(s, nxt, ay, aggr, dt, PHYS)
    assert need.any() and (~need).any()
    m = step_min_gap(s, ax, ay, aggr, dt, PHYS)
    ends = np.full(n, np.inf)
    for st in (s, nxt):
        inside = st.y > PHYS.y_s
        gaps = np.minimum(st.xl - st.x, st.x - st.xf) - PHYS.p_m
        ends = np.where(inside, np.minimum(ends, gaps), ends)
    ok = ~need & np.isfinite(m)
    # Where no check is flagged, the in-step minimum is one of the two ends.
    np.testing.assert_allclose(m[ok], ends[ok], atol=1e-9)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_one_pass_gaps_equal_the_two_reductions(
    variant: str, rng: np.random.Generator
) -> None:
    phys = VARIANTS[variant]
    s = random_states(1500, rng, phys)
    _, t_yf, t_in = lateral_times(s.y, s.vy, phys)
    t2 = rng.uniform(0, 1, s.batch) * t_yf
    for aggr in (
        np.ones(s.batch, bool),
        np.zeros(s.batch, bool),
        rng.random(s.batch) < 0.5,
    ):
        g_l, g_f = evasion_gaps(s, t_in, t_yf, t2, aggr, phys)
        np.testing.assert_allclose(
            g_l, leader_min_gap(s, t_in, t_yf, t2, phys), atol=1e-12
        )
        want = np.where(
            aggr,
            follower_min_gap(s, t_in, t_yf, t2, True, phys),
            follower_min_gap(s, t_in, t_yf, t2, False, phys),
        )
        np.testing.assert_allclose(g_f, want, atol=1e-12)


def test_regime_iii_of_spec_5_4_never_binds(rng: np.random.Generator) -> None:
    """Where the ego stops inside the window while L still moves, the L gap at the
    ego's stop exceeds the gap at the start of the window (see t2_star)."""
    s = random_states(20000, rng)
    _, t_yf, t_in = lateral_times(s.y, s.vy, PHYS)
    t2 = rng.uniform(0, 1, s.batch) * t_yf
    t_es = t2 + (s.vx + PHYS.a_x_a * t2) / PHYS.a_x_d
    iii = (t_es >= t_in) & (t_es <= t_yf) & (t_es < s.vxl / PHYS.a_x_d) & (t_yf > 0)
    assert iii.sum() > 100

    def g(t: np.ndarray) -> np.ndarray:
        return leader_worst_position(s.xl, s.vxl, t, PHYS) - ego_evasion_position(
            s.x, s.vx, t, t2, PHYS
        )

    assert np.all(g(t_es)[iii] > g(t_in)[iii])
