"""RSS: the numpy formulas against Intel's ad-rss, brute force, and the planner's rule."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics
from safin.planners.rss import RESPONSE_LAT, RESPONSE_LON, RSSPlanner
from safin.safety.rss import (
    RSSParams,
    adrss_safe_distances,
    rss_params,
    safe_lateral_distance,
    safe_lateral_distance_scalar,
    safe_longitudinal_distance,
    safe_longitudinal_distance_scalar,
)
from safin.sim.state import Observation, TrafficState


def _draws(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    # speeds 0-60 m/s, lateral speeds ±4 m/s; every fifth row at exactly 0 (the
    # branches of ad-rss's sign tests)
    vf, vl = rng.uniform(0, 60, n), rng.uniform(0, 60, n)
    a, b = rng.uniform(-4, 4, n), rng.uniform(-4, 4, n)
    for arr in (vf, vl, a, b):
        arr[rng.random(n) < 0.05] = 0.0
    return vf, vl, a, b


def test_agrees_with_adrss_on_100k_constellations() -> None:
    pytest.importorskip("ad_rss")
    rng = np.random.default_rng(7)
    n = 100_000
    vf, vl, a, b = _draws(rng, n)
    # four parameter sets: this world's mapping, a longer response time, ad-rss-like
    # values, and a speed cap that binds
    sets = [
        rss_params(Physics(), 0.1),
        RSSParams(response_time=0.5),
        RSSParams(1.0, 3.5, 4.0, 8.0, 0.2, 0.8, 0.1, 0.5, 100.0),
        RSSParams(0.8, 4.0, 6.0, 6.0, 1.0, 2.0, 0.0, 0.0, 30.0),
    ]
    for k, p in enumerate(sets):
        sl = slice(k * n // 4, (k + 1) * n // 4)
        lon_ref, lat_ref = adrss_safe_distances(vf[sl], vl[sl], a[sl], b[sl], p)
        lon = safe_longitudinal_distance(vf[sl], vl[sl], p)
        lat = safe_lateral_distance(a[sl], b[sl], p)
        assert np.max(np.abs(lon - lon_ref)) <= 1e-9
        assert np.max(np.abs(lat - lat_ref)) <= 1e-9
        # both branches of the clamp at 0 occur
        floor = p.min_lon_distance
        assert (lon_ref == floor).any() and (lon_ref > floor).any()
        assert (lat_ref == 0).any() and (lat_ref > 0).any()


def test_scalar_reference_matches(rng: np.random.Generator) -> None:
    vf, vl, a, b = _draws(rng, 2000)
    p = RSSParams(response_time=0.3, max_speed_on_acceleration=40.0)
    lon = safe_longitudinal_distance(vf, vl, p)
    lat = safe_lateral_distance(a, b, p)
    for i in range(vf.size):
        assert lon[i] == pytest.approx(
            safe_longitudinal_distance_scalar(vf[i], vl[i], p), abs=1e-12
        )
        assert lat[i] == pytest.approx(
            safe_lateral_distance_scalar(a[i], b[i], p), abs=1e-12
        )


def _brute_min_gap_lon(gap: float, vf: float, vl: float, p: RSSParams) -> float:
    """Smallest bumper gap when the rear car accelerates for ρ then brakes with
    brake_min, the front car brakes with brake_max (fine Euler-exact grid)."""
    t = np.linspace(0.0, 40.0, 400_001)
    rho = p.response_time
    a_f = np.where(t < rho, p.lon_accel_max, -p.lon_brake_min)
    dt = t[1] - t[0]
    xf, v, xl, w = 0.0, vf, gap, vl
    worst = gap
    for k in range(t.size - 1):
        a = a_f[k] if v > 0 or a_f[k] > 0 else 0.0
        v_new = max(v + a * dt, 0.0)
        xf += 0.5 * (v + v_new) * dt
        v = v_new
        w_new = max(w - p.lon_brake_max * dt, 0.0)
        xl += 0.5 * (w + w_new) * dt
        w = w_new
        worst = min(worst, xl - xf)
        if v == 0 and w == 0:
            break
    return worst


@pytest.mark.parametrize(
    ("vf", "vl"), [(30.0, 30.0), (35.0, 25.0), (20.0, 33.0), (5.0, 0.0)]
)
def test_safe_longitudinal_distance_is_tight_by_brute_force(
    vf: float, vl: float
) -> None:
    p = rss_params(Physics(), 0.1)
    d = float(safe_longitudinal_distance(np.array([vf]), np.array([vl]), p)[0])
    # a gap just above the safe distance never closes; just below, it does (when > 0)
    assert _brute_min_gap_lon(d + 1e-3, vf, vl, p) >= -1e-6
    if d > 0.01:
        assert _brute_min_gap_lon(d - 0.01, vf, vl, p) < 0


def _obs(**kw: float) -> Observation:
    base = dict(x=0.0, y=0.0, vx=30.0, vy=0.0, xl=60.0, vxl=30.0, xf=-60.0, vxf=30.0)
    base.update(kw)
    s = TrafficState.from_arrays(**base)
    return Observation(s, 0.0, np.zeros(1), np.zeros(1), np.zeros(1, np.int8))


def _nominal(ax: float, ay: float):  # type: ignore[no-untyped-def]
    def f(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        b = obs.state.batch
        return np.full(b, ax), np.full(b, ay)

    return f


def test_far_traffic_keeps_the_nominal_action() -> None:
    pl = RSSPlanner(_nominal(1.0, 0.8), Physics())
    out = pl(_obs())
    assert out.ax[0] == 1.0 and out.ay[0] == 0.8
    assert out.info["rss_response"][0] == 0


def test_lateral_approach_to_a_close_leader_brakes_laterally() -> None:
    # L 8 m ahead (bumper gap 3 m, unsafe longitudinally), E moving towards the target
    # lane 0.1 m before the lateral safe distance: first safe, then dangerous with
    # lateral last safe -> lateral response only
    phys = Physics()
    p = rss_params(phys, 0.1)
    vy = 0.8
    d_lat = float(safe_lateral_distance(np.array([vy]), np.array([0.0]), p)[0])
    pl = RSSPlanner(_nominal(2.0, 1.0), phys)
    y_safe = phys.w_l - phys.w_v - d_lat - 0.1
    out = pl(_obs(y=y_safe, vy=vy, xl=8.0))
    assert out.info["rss_response"][0] == 0  # laterally still safe
    out = pl(_obs(y=y_safe + 0.2, vy=vy, xl=8.0))
    assert out.info["rss_response"][0] == RESPONSE_LAT
    assert out.ay[0] == -phys.a_y_evasion
    assert out.ax[0] == 2.0  # no longitudinal restriction: lon was not the last safe


def test_leader_braking_in_the_target_lane_brakes_longitudinally() -> None:
    phys = Physics()
    pl = RSSPlanner(_nominal(1.0, 0.0), phys)
    # E in the target lane behind L: safe longitudinally (gap 40 m)...
    out = pl(_obs(y=phys.w_l, xl=45.0))
    assert out.info["rss_response"][0] == 0
    # ... then L slows (gap 10 m at 30 vs 20 m/s): dangerous, lon was the last safe
    out = pl(_obs(y=phys.w_l, xl=15.0, vxl=20.0))
    assert out.info["rss_response"][0] == RESPONSE_LON
    assert out.ax[0] == -phys.a_x_d
    assert out.ay[0] == 0.0


def test_follower_too_close_behind_is_its_responsibility() -> None:
    phys = Physics()
    pl = RSSPlanner(_nominal(0.5, 0.0), phys)
    pl(_obs(y=phys.w_l, xf=-60.0))
    out = pl(_obs(y=phys.w_l, xf=-8.0, vxf=35.0))
    assert out.info["rss_dangerous"][0] == 1
    assert out.info["rss_response"][0] == 0  # the ego leads: no ego response
    assert out.ax[0] == 0.5


def test_own_lane_leader_is_a_third_pair() -> None:
    # E in its own lane 8 m behind a slower P: dangerous from the first step with
    # lateral overlap, so longitudinally safe before (as ad-rss assumes): brake
    phys = Physics()
    pl = RSSPlanner(_nominal(1.0, 0.0), phys)
    s = TrafficState.from_arrays(
        x=0.0,
        y=0.0,
        vx=30.0,
        vy=0.0,
        xl=60.0,
        vxl=30.0,
        xf=-60.0,
        vxf=30.0,
        xp=8.0,
        vxp=25.0,
    )
    obs = Observation(
        s, 0.0, np.zeros(1), np.zeros(1), np.zeros(1, np.int8), np.zeros(1)
    )
    out = pl(obs)
    assert out.info["rss_response"][0] == RESPONSE_LON
    assert out.ax[0] == -phys.a_x_d
