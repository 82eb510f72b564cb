"""The lateral cap towards traffic beyond the target lane (safin.safety.side)."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics
from safin.planners.basic import LaneKeep
from safin.safety.evasion import safe_evasion
from safin.safety.side import (
    side_cap,
    side_cap_scalar,
    side_floor,
    side_floor_scalar,
    side_peak_scalar,
)
from safin.safety.supervisor import Supervisor
from safin.sim.state import Observation, TrafficState


def _peak_brute(y: float, vy: float, a: float, b: float, dt: float) -> float:
    """Highest p_y of one step at ``a`` then braking at ``b``, by fine time stepping."""
    n = 500
    h = dt / n
    top = y
    for _ in range(n):  # the step, at a
        y, vy = y + vy * h + 0.5 * a * h * h, vy + a * h
        top = max(top, y)
    while vy > 0.0:  # braking until the lateral speed is 0
        hh = min(1e-3, vy / b)
        y, vy = y + vy * hh - 0.5 * b * hh * hh, vy - b * hh
        top = max(top, y)
    return top


def _cap_brute(y: float, vy: float, y_max: float, b: float, dt: float) -> float:
    """Largest a whose brute-force peak stays <= y_max, by bisection."""
    lo, hi = -1e4, 1e4
    for _ in range(45):
        mid = 0.5 * (lo + hi)
        if _peak_brute(y, vy, mid, b, dt) <= y_max:
            lo = mid
        else:
            hi = mid
    return lo


def test_side_cap_matches_brute_force(rng):
    for _ in range(40):
        y = rng.uniform(-1.0, 4.0)
        vy = rng.uniform(-2.0, 2.0)
        y_max = rng.uniform(0.0, 4.0)
        b = rng.uniform(0.5, 3.0)
        a = side_cap_scalar(y, vy, y_max, b, 0.1)
        if y > y_max:  # already beyond: no action keeps the peak below
            assert a == -np.inf
            continue
        assert a == pytest.approx(_cap_brute(y, vy, y_max, b, 0.1), abs=2e-3)
        # the closed form is exactly on the bound, and the peak rises with a
        assert side_peak_scalar(y, vy, a, b, 0.1) == pytest.approx(y_max, abs=1e-9)
        assert side_peak_scalar(y, vy, a + 1e-3, b, 0.1) > y_max


def test_side_cap_vectorised_equals_scalar(rng):
    n = 5000
    y, vy = rng.uniform(-1, 4, n), rng.uniform(-2, 2, n)
    y_max = np.where(rng.random(n) < 0.2, np.inf, rng.uniform(0, 4, n))
    got = side_cap(y, vy, y_max, 1.0, 0.1)
    want = [side_cap_scalar(*t, 1.0, 0.1) for t in zip(y, vy, y_max, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    assert np.isneginf(got).any() and np.isfinite(got).any()
    assert np.all(np.isposinf(got) == np.isinf(y_max))


def _states(rng, b: int) -> TrafficState:
    x = np.zeros(b)
    return TrafficState(
        x,
        rng.uniform(0.0, 3.0, b),
        np.full(b, 25.0),
        rng.uniform(0.0, 1.5, b),
        x + rng.uniform(30, 80, b),
        np.full(b, 25.0),
        x - rng.uniform(30, 80, b),
        np.full(b, 25.0),
    )


def test_supervisor_caps_a_y_below_the_side_bound(rng):
    b = 400
    phys = Physics()
    s = _states(rng, b)
    zeros = np.zeros(b)

    def obs(side):
        return Observation(s, 0.0, zeros, zeros, np.ones(b, np.int8), side_ymax=side)

    sup = Supervisor(LaneKeep(), phys)
    push = np.full(b, 1.0)  # a planner that pushes towards the target lane
    free = sup.filter(obs(None), zeros, push)
    same = sup.filter(obs(np.full(b, np.inf)), zeros, push)
    np.testing.assert_array_equal(free.ay, same.ay)
    np.testing.assert_array_equal(free.info["decision"], same.info["decision"])
    y_max = s.y + rng.uniform(0.0, 1.0, b)
    capped = sup.filter(obs(y_max), zeros, push)
    cap = np.maximum(side_cap(s.y, s.vy, y_max, phys.a_y_plan, 0.1), -phys.a_y_evasion)
    proceed = capped.info["decision"] == 0
    assert proceed.sum() > 100
    assert np.all(capped.ay[proceed] <= np.minimum(push, cap)[proceed] + 1e-12)
    assert capped.info["side_capped"].sum() > 50
    # where the cap binds and is reachable, the peak after braking at a_y_plan is <= Y
    for i in np.flatnonzero(proceed & capped.info["side_capped"])[:50]:
        if cap[i] > -phys.a_y_evasion:
            peak = _peak_brute(s.y[i], s.vy[i], capped.ay[i], phys.a_y_plan, 0.1)
            assert peak <= y_max[i] + 1e-6


def _low_brute(y: float, vy: float, a: float, b: float, dt: float) -> float:
    """Lowest p_y of one step at ``a`` then braking (upwards) at ``b``, by time stepping."""
    return -_peak_brute(-y, -vy, -a, b, dt)


def test_side_floor_is_the_mirrored_cap_and_matches_brute_force(rng):
    for _ in range(40):
        y = rng.uniform(0.0, 4.0)
        vy = rng.uniform(-2.0, 2.0)
        y_min = rng.uniform(0.0, 4.0)
        b = rng.uniform(0.5, 3.0)
        a = side_floor_scalar(y, vy, y_min, b, 0.1)
        if y < y_min:  # already below: no action keeps the lowest point above
            assert a == np.inf
            continue
        # the smallest a whose lowest point stays >= y_min, by bisection on brute force
        lo, hi = -1e4, 1e4
        for _ in range(45):
            mid = 0.5 * (lo + hi)
            if _low_brute(y, vy, mid, b, 0.1) >= y_min:
                hi = mid
            else:
                lo = mid
        assert a == pytest.approx(hi, abs=2e-3)
    n = 3000
    y, vy = rng.uniform(0, 4, n), rng.uniform(-2, 2, n)
    y_min = np.where(rng.random(n) < 0.2, -np.inf, rng.uniform(0, 4, n))
    got = side_floor(y, vy, y_min, 1.0, 0.1)
    want = [side_floor_scalar(*t, 1.0, 0.1) for t in zip(y, vy, y_min, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    assert np.all(np.isneginf(got) == np.isneginf(y_min))


def _in_target_lane(rng, b: int, phys: Physics) -> TrafficState:
    """E in the target lane, moving down; F close behind and much faster (abort)."""
    x = np.zeros(b)
    return TrafficState(
        x,
        np.full(b, phys.w_l) - rng.uniform(0.0, 1.2, b),
        np.full(b, 20.0),
        -rng.uniform(0.0, 1.0, b),
        x + rng.uniform(30, 60, b),
        np.full(b, 20.0),
        x - rng.uniform(6.0, 9.0, b),
        np.full(b, 30.0),
    )


def test_supervisor_floor_and_kept_abort(rng):
    """Traffic below E: a_y is raised to the floor, and an abort whose return would cut
    below it keeps E in the target lane (towards its centre), braking if L is close."""
    b = 300
    phys = Physics()
    s = _in_target_lane(rng, b, phys)
    zeros = np.zeros(b)

    def obs(y_min):
        return Observation(s, 0.0, zeros, zeros, np.ones(b, np.int8), side_ymin=y_min)

    down = np.full(b, -2.0)  # a planner that heads back to the original lane
    free = Supervisor(LaneKeep(), phys).filter(obs(None), zeros, down)
    same = Supervisor(LaneKeep(), phys).filter(obs(np.full(b, -np.inf)), zeros, down)
    np.testing.assert_array_equal(free.ay, same.ay)
    np.testing.assert_array_equal(free.info["decision"], same.info["decision"])
    abort = free.info["decision"] == 2
    assert abort.sum() > 100  # F 6-9 m behind at +10 m/s: nothing but an abort
    assert np.all(free.ay[abort] < 0.0)  # ... which heads back down
    y_min = s.y - rng.uniform(0.05, 0.5, b)
    assert np.all(y_min > phys.y_s)
    sup = Supervisor(LaneKeep(), phys)
    sup.reset(b)
    out = sup.filter(obs(y_min), zeros, down)
    kept = out.info["side_kept"]
    np.testing.assert_array_equal(kept, out.info["decision"] == 2)
    assert kept.sum() > 100
    stop = np.clip(-s.vy / 0.1, -phys.a_y_evasion, phys.a_y_evasion)
    floor = np.minimum(side_floor(s.y, s.vy, y_min, phys.a_y_plan, 0.1), stop)
    assert np.all(out.ay >= np.minimum(floor, phys.a_y_evasion) - 1e-12)
    # kept rows head for the target-lane centre and never below the floor's path
    for i in np.flatnonzero(kept)[:40]:
        low = _low_brute(s.y[i], s.vy[i], out.ay[i], phys.a_y_plan, 0.1)
        if floor[i] < phys.a_y_evasion:
            assert low >= y_min[i] - 1e-6
    # the command applies those accelerations for the whole step
    cmd = out.command
    assert cmd is not None
    np.testing.assert_allclose(
        cmd.ay[kept], out.ay[kept][:, None] * np.ones_like(cmd.ay[kept])
    )
    # a kept row clear of the original lane stays kept at the next step even once
    # the traffic below has gone; one still straddling the border is released only
    # where its return is a safe evasion (not across the path of the closing F)
    again = sup.filter(obs(np.full(b, -np.inf)), zeros, down)
    still = kept & (again.info["decision"] == 2)
    clear = s.y >= (phys.w_l + phys.w_v) / 2
    back_ok = safe_evasion(s, again.info["mode"].astype(bool), phys).safe
    assert (still & clear).any() and (still & ~clear & ~back_ok).any()
    np.testing.assert_array_equal(
        again.info["side_kept"][still], (clear | ~back_ok)[still]
    )


def test_kept_row_straddling_is_released_for_a_safe_return_only(rng):
    """Once the traffic below has gone, a kept row still across the border goes back
    where its return is a safe evasion, and stays kept where it is not."""
    b = 400
    phys = Physics()
    y = np.full(b, phys.y_s + 0.5) + rng.uniform(0.0, 0.4, b)  # straddling
    assert np.all(y < (phys.w_l + phys.w_v) / 2)
    # L ahead and slower, F behind and closing: aborts, some with a safe return
    s = TrafficState(
        np.zeros(b), y, np.full(b, 20.0), np.zeros(b),
        rng.uniform(6.0, 30.0, b), rng.uniform(10.0, 20.0, b),
        -rng.uniform(5.0, 60.0, b), rng.uniform(20.0, 30.0, b),
    )  # fmt: skip
    zeros = np.zeros(b)

    def obs(y_min):
        return Observation(s, 0.0, zeros, zeros, np.ones(b, np.int8), side_ymin=y_min)

    sup = Supervisor(LaneKeep(), phys)
    sup.reset(b)
    first = sup.filter(obs(y - 0.05), zeros, np.full(b, -2.0))
    kept = first.info["side_kept"]
    assert kept.sum() > 100
    again = sup.filter(obs(np.full(b, -np.inf)), zeros, np.full(b, -2.0))
    still = kept & (again.info["decision"] == 2)
    back_ok = safe_evasion(s, again.info["mode"].astype(bool), phys).safe
    assert (still & back_ok).any() and (still & ~back_ok).any()
    np.testing.assert_array_equal(again.info["side_kept"][still], ~back_ok[still])


def test_kept_row_crosses_before_f_arrives_or_holds_between_the_streams():
    """A kept row below y_P goes across at full a_y where it is across (y_P +
    KEEP_TILT_MARGIN) before F closes to p_m at its current closing speed; where F
    would arrive first, or a target-lane vehicle is beside E, it holds its lateral
    position (stops its lateral motion) between the two streams."""
    from safin.safety.supervisor import KEEP_TILT_MARGIN

    phys = Physics()
    dt = 0.1
    h = (phys.w_l + phys.w_v) / 2

    # straddling, at rest laterally; L 7 m ahead (nothing but an abort); F 12 m behind
    def state(vxf: float, xf: float = -12.0, xl: float = 7.0) -> TrafficState:
        return TrafficState.from_arrays(
            x=[0.0], y=[1.4], vx=[8.0], vy=[0.0], xl=[xl], vxl=[8.0], xf=[xf], vxf=[vxf]
        )

    def step(s: TrafficState) -> tuple[float, bool]:
        sup = Supervisor(LaneKeep(), phys, dt=dt)
        sup.reset(1)
        one = np.ones(1)
        o = Observation(
            s, 0.0, 0 * one, 0 * one, np.ones(1, np.int8), side_ymin=np.full(1, 1.2)
        )
        out = sup.filter(o, -6.0 * one, -2.0 * one)  # heads down: aborts
        return float(out.ay[0]), bool(out.info["side_kept"][0])

    t_up = np.sqrt(2.0 * (h + KEEP_TILT_MARGIN - 1.4) / phys.a_y_evasion)
    slow = (12.0 - phys.p_m) / (t_up * 1.2) + 8.0  # F arrives after E is across
    fast = (12.0 - phys.p_m) / (t_up * 0.8) + 8.0  # ... before
    ay, kept = step(state(slow))
    assert kept and ay == pytest.approx(phys.a_y_evasion)
    ay, kept = step(state(fast))
    assert kept and ay == pytest.approx(0.0, abs=1e-12)
    # a target-lane vehicle beside E (L within p_m ahead): hold too
    ay, kept = step(state(0.0, xf=-60.0, xl=3.0))
    assert kept and ay == pytest.approx(0.0, abs=1e-12)
