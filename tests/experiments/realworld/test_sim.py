"""The all-vehicle closed loop: oriented-box collisions, whom E hit, the three kinds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safin.experiments.realworld.criticality import criticality, criticality_reference
from safin.experiments.realworld.modes import (
    event_setup,
    reactive_world,
    replay_world,
)
from safin.experiments.realworld.sim import (
    at_fault,
    obb_margin,
    obb_margin_reference,
    simulate,
)
from tests.experiments.realworld.conftest import road_with, synthetic_event


def keep_lane(obs):
    """Stay in the lane at constant speed."""
    b = obs.state.batch
    return np.zeros(b), -2.0 * obs.state.y - 2.0 * obs.state.vy


def change_now(obs):
    """Steer into the target lane at once, whatever is there."""
    s = obs.state
    return np.zeros(s.batch), np.clip(3.0 * (3.5 - s.y) - 2.5 * s.vy, -3.0, 3.0)


box = st.tuples(
    st.floats(-6, 6),
    st.floats(-4, 4),
    st.floats(-math.pi, math.pi),
    st.floats(1.0, 6.0),
    st.floats(0.5, 2.5),
)


@settings(max_examples=300, deadline=None)
@given(box, box)
def test_obb_margin_matches_the_projection_reference(a, b):
    m = float(
        obb_margin(*(np.asarray([v]) for v in a), *(np.asarray([v]) for v in b))[0]
    )
    assert m == pytest.approx(obb_margin_reference(a, b), abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(box, box)
def test_obb_overlap_agrees_with_point_sampling(a, b):
    """Brute force: a negative margin iff some sampled point of A lies inside B."""
    m = obb_margin_reference(a, b)
    if abs(m) < 0.05:
        return  # too close to decide with a finite sample
    xa, ya, ha, la, wa = a
    xb, yb, hb, lb, wb = b
    u, v = np.meshgrid(np.linspace(-0.5, 0.5, 61), np.linspace(-0.5, 0.5, 61))
    px = xa + np.cos(ha) * u * la - np.sin(ha) * v * wa
    py = ya + np.sin(ha) * u * la + np.cos(ha) * v * wa
    dx, dy = px - xb, py - yb
    ub = dx * np.cos(hb) + dy * np.sin(hb)
    vb = -dx * np.sin(hb) + dy * np.cos(hb)
    inside = (np.abs(ub) <= lb / 2) & (np.abs(vb) <= wb / 2)
    assert bool(inside.any()) == (m < 0)


def test_rotation_matters():
    """A 5 m box yawed by 10 deg reaches 0.43 m further sideways than an upright one."""
    z = np.zeros(1)
    up = obb_margin(z, z, z, 5.0, 2.0, z, z + 2.2, z, 5.0, 2.0)
    yawed = obb_margin(z, z, z + math.radians(10), 5.0, 2.0, z, z + 2.2, z, 5.0, 2.0)
    assert up[0] == pytest.approx(0.2)
    assert yawed[0] < 0


def test_replay_follows_the_log_and_counts_every_vehicle():
    # A stopped vehicle (id 6) 30 m ahead of E in its own lane becomes P.
    ev = synthetic_event(road_with([(6, 80.0, 0.0, 0.0)]))
    s = event_setup(ev)
    assert ev.own_leader_id == 6
    tr = simulate(keep_lane, replay_world(s))
    p = s.traffic.index("own_leader")
    np.testing.assert_allclose(tr.x[:, 0, :], s.traffic.x[:, : tr.t.shape[0]].T)
    assert tr.collided[0]
    assert s.traffic.roles[int(tr.collided_row[0])] == "own_leader"
    assert tr.collided_row[0] == p
    assert at_fault(replay_world(s), tr)[0]  # E drove into it


def test_collision_with_a_vehicle_that_is_neither_l_nor_f():
    # E starts beside vehicle 5 (target lane, 30 m ahead of L) and changes at once.
    ev = synthetic_event()
    s = event_setup(ev)
    five = int(np.flatnonzero(s.traffic.ids == 5)[0])
    assert s.traffic.roles[five] == "other"
    w = replay_world(s)
    w = dataclasses.replace(w, ego_x0=np.asarray([s.traffic.x[five, 0] - 1.0]))
    tr = simulate(change_now, w)
    assert tr.collided[0]
    assert int(tr.collided_row[0]) == five
    assert at_fault(w, tr)[0]  # a side collision while changing lanes
    # Side-swiped from a lane beside, with E inside its own lane: still at fault.
    w2 = dataclasses.replace(w, ego_x0=np.asarray([s.traffic.x[five, 0] + 1.0]))
    tr2 = simulate(change_now, w2)
    assert tr2.collided[0] and at_fault(w2, tr2)[0]


def test_reactive_follower_brakes_for_e_but_replay_rear_ends_it():
    # An own-lane follower (id 6) 12 m behind E at 20 m/s while E keeps 15 m/s.
    ev = synthetic_event(road_with([(6, 38.0, 20.0, 0.0)]))
    s = event_setup(ev)
    rep = simulate(keep_lane, replay_world(s))
    w = replay_world(s)
    assert rep.collided[0]
    assert s.traffic.roles[int(rep.collided_row[0])] == "own_follower"
    assert not at_fault(w, rep)[0]  # hit from behind inside its lane
    rea = simulate(keep_lane, reactive_world(s))
    assert not rea.collided[0]
    q = s.traffic.index("own_follower")
    assert np.nanmin(rea.accel[:, 0, q]) < -1.0  # it braked for E
    assert rea.x[-1, 0, q] < rea.ego["x"][-1, 0]


def test_collided_runs_freeze():
    ev = synthetic_event(road_with([(6, 80.0, 0.0, 0.0)]))
    s = event_setup(ev)
    tr = simulate(keep_lane, replay_world(s))
    k = int(tr.collision_step[0])
    assert np.all(tr.ego["x"][k:, 0] == tr.ego["x"][k, 0])
    assert not tr.alive[k:, 0].any()


def test_criticality_matches_its_scalar_reference():
    ev = synthetic_event(road_with([(6, 30.0, 16.0, 0.0), (7, 95.0, 14.0, 0.0)]))
    s = event_setup(ev)
    for w in (replay_world(s), reactive_world(s)):
        for planner in (keep_lane, change_now):
            tr = simulate(planner, w)
            got = criticality(w, tr)
            ref = criticality_reference(w, tr, 0)
            for k, v in ref.items():
                assert float(got[k][0]) == pytest.approx(v, rel=1e-9), k


def test_ttc_and_drac_by_hand():
    """E at 15 m/s, a vehicle 10 m (then 9.5 m) behind at 20 m/s: TTC 1.9 s, DRAC 1.32."""
    # The window starts at t = 1 s (E at s = 65 m): the bumper gap is 10 m then.
    ev = synthetic_event(road_with([(6, 30.5, 20.0, 0.0)]))
    s = event_setup(ev)
    w = dataclasses.replace(replay_world(s), n_steps=1)
    tr = simulate(keep_lane, w)
    c = criticality(w, tr)
    assert c["min_ttc"][0] == pytest.approx(9.5 / 5.0, rel=1e-6)
    assert c["max_drac"][0] == pytest.approx(25.0 / 19.0, rel=1e-6)


def test_the_supervisor_sees_the_own_lane_leader():
    """P is the nearest vehicle ahead in E's lane at every step, passed in the state."""
    ev = synthetic_event(road_with([(6, 80.0, 0.0, 0.0)]))
    s = event_setup(ev)
    seen = []

    def spy(obs):
        seen.append((obs.state.xp.copy(), obs.state.has_p.copy(), obs.ap.copy()))
        return keep_lane(obs)

    w = replay_world(s)
    tr = simulate(spy, w)
    p = s.traffic.index("own_leader")
    xp, has_p, ap = seen[0]
    assert has_p[0] and xp[0] == pytest.approx(s.traffic.x[p, 0])
    assert ap[0] == pytest.approx(0.0)
    assert int(tr.collided_row[0]) == p


def test_safin_keeps_off_a_stopped_own_lane_leader():
    """With P in its state SafIn does not drive into a stopped P."""
    from safin.planners.registry import make_planner

    ev = synthetic_event(road_with([(6, 110.0, 0.0, 0.0)], gap_l=8.0, gap_f=8.0))
    s = event_setup(ev)
    w = replay_world(s)
    pl = make_planner("safin", s.phys, assess="aggressive", dt=s.dt)
    tr = simulate(pl, w)
    assert not tr.collided[0]


def test_safin_keeps_clear_of_a_vehicle_riding_into_the_target_lane():
    """A vehicle beyond the target lane, beside E and 0.4 m into the target lane.

    MPC and only NN, steering to the target-lane centre, side-swipe it; SafIn's
    lateral cap (safin.safety.side) keeps E below it and still completes the change.
    """
    from safin.experiments.realworld.sim import SIDE_CLEARANCE, side_bound
    from safin.planners.registry import make_planner

    # its centre just inside lane 2 (on the border it would count as F)
    road = road_with([(6, 48.0, 15.0, 2 * 3.5 - 1.7)])
    road.n_lanes = 3
    s = event_setup(synthetic_event(road))
    six = int(np.flatnonzero(s.traffic.ids == 6)[0])
    w = replay_world(s)
    _, we = w.ego_size
    # the bound at the start: its lower edge, less E's half width and the clearance
    y0 = side_bound(
        w,
        s.traffic.x[None, :, 0],
        s.traffic.vx[None, :, 0],
        0,
        w.ego_x0,
        w.ego_vx0,
        np.zeros(1),
    )
    want = 5.3 - 0.5 * s.traffic.width[six] - 0.5 * we - SIDE_CLEARANCE
    assert y0[0] == pytest.approx(want)
    for m in ("mpc", "nn"):
        tr = simulate(make_planner(m, s.phys, dt=s.dt), w)
        assert tr.collided[0] and int(tr.collided_row[0]) == six
    tr = simulate(make_planner("safin", s.phys, assess="aggressive", dt=s.dt), w)
    assert not tr.collided[0]
    assert tr.ego["y"][-1, 0] >= s.phys.w_l / 2  # a completed lane change
    assert tr.ego["y"].max() <= want + 1e-6


def _one_collision(
    other: tuple[float, float, float, float], ego_v: float = 10.0, ego_y: float = 0.0
) -> tuple[object, object]:
    """A World/RunTrace pair holding one first collision: E (5 x 2 m, heading 0) at
    (0, ego_y) against a 5 x 2 m vehicle at (x, y, heading, speed) ``other``."""
    from types import SimpleNamespace

    x, y, h, v = other
    w = SimpleNamespace(
        batch=1,
        ego_size=(5.0, 2.0),
        traffic=SimpleNamespace(length=np.array([5.0]), width=np.array([2.0])),
        phys=SimpleNamespace(w_l=3.5),
    )
    tr = SimpleNamespace(
        collision_step=np.array([0]),
        collided_row=np.array([0]),
        collided=np.array([True]),
        ego={
            "x": np.zeros((1, 1)),
            "y": np.full((1, 1), ego_y),
            "heading": np.zeros((1, 1)),
            "vx": np.full((1, 1), ego_v),
            "vy": np.zeros((1, 1)),
        },
        x=np.full((1, 1, 1), x),
        y=np.full((1, 1), y),
        heading=np.full((1, 1), h),
        vx=np.full((1, 1, 1), v),
    )
    return w, tr


@pytest.mark.parametrize(
    ("other", "ego_v", "ego_y", "kind", "fault"),
    [
        ((-4.9, 0.0, 0.0, 12.0), 10.0, 0.0, "rear", False),  # hit from behind
        ((-4.9, 0.3, 0.0, 12.0), 10.0, 1.5, "rear", False),  # ... changing lanes too
        ((4.9, 0.0, 0.0, 8.0), 10.0, 0.0, "front", True),  # E drives into it
        ((4.9, 0.0, 0.0, 0.0), 10.0, 0.0, "stopped_track", True),
        ((-4.9, 0.0, 0.0, 12.0), 0.0, 0.0, "stopped_ego", False),
        ((-0.5, 1.9, 0.1, 10.0), 10.0, 0.0, "lateral", False),  # swiped, E in lane
        ((-0.5, 3.4, 0.0, 10.0), 10.0, 1.5, "lateral", True),  # E straddling
    ],
)
def test_collision_types_and_fault_follow_nuplan(
    other: tuple[float, float, float, float],
    ego_v: float,
    ego_y: float,
    kind: str,
    fault: bool,
) -> None:
    from safin.experiments.realworld.sim import COLLISION_TYPES, collision_type

    w, tr = _one_collision(other, ego_v, ego_y)
    assert COLLISION_TYPES[int(collision_type(w, tr)[0])] == kind  # type: ignore[arg-type]
    assert bool(at_fault(w, tr)[0]) is fault  # type: ignore[arg-type]


def test_segment_box_test_against_dense_sampling() -> None:
    from safin.experiments.realworld.sim import _segment_hits_box

    rng = np.random.default_rng(7)
    n = 4000
    a = rng.uniform(-6, 6, (2, n))
    b = rng.uniform(-6, 6, (2, n))
    hl, hw = rng.uniform(0.5, 3, n), rng.uniform(0.5, 2, n)
    hit = _segment_hits_box(a[0], a[1], b[0], b[1], hl, hw)
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    px, py = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
    inside = ((np.abs(px) <= hl) & (np.abs(py) <= hw)).any(axis=0)
    assert np.all(hit[inside])  # a sampled point inside: the test must say hit
    # A hit that no sample saw grazes the box within one sample spacing.
    miss = hit & ~inside
    out_x = np.maximum(np.abs(px) - hl, 0.0)
    out_y = np.maximum(np.abs(py) - hw, 0.0)
    gap = np.hypot(out_x, out_y).min(axis=0)
    seg = np.hypot(b[0] - a[0], b[1] - a[1])
    assert np.all(gap[miss] <= seg[miss] / 4000 + 1e-12)
    assert 0.2 < hit.mean() < 0.9


def _step0(w):
    tr = w.traffic
    return tr.x[None, :, 0], tr.vx[None, :, 0]


def test_floor_bound_from_original_lane_traffic():
    """A vehicle behind E in the original lane sets no floor while E overlaps it
    laterally, and once E has moved out, the floor keeps E's body clear above it;
    as B it does so only once beside E."""
    from safin.experiments.realworld.sim import (
        SIDE_CLEARANCE,
        _ego_half_extent,
        side_floor_bound,
    )

    road = road_with([(6, 40.0, 20.0, 0.0)])
    s = event_setup(synthetic_event(road))
    six = int(np.flatnonzero(s.traffic.ids == 6)[0])
    w = replay_world(s)
    xs, vs = _step0(w)
    ex, evx, zero = w.ego_x0, w.ego_vx0, np.zeros(1)
    assert np.isneginf(side_floor_bound(w, xs, vs, 0, ex, zero, evx, zero))[0]
    ey = np.full(1, s.phys.w_l)
    got = side_floor_bound(w, xs, vs, 0, ex, ey, evx, zero)
    want = (
        0.5 * s.traffic.width[six] + _ego_half_extent(w, evx, zero)[0] + SIDE_CLEARANCE
    )
    assert got[0] == pytest.approx(want)
    # far behind and slower: it cannot come alongside within the horizon
    far = xs.copy()
    far[0, six] = ex[0] - 200.0
    assert np.isneginf(side_floor_bound(w, far, vs, 0, ex, ey, evx, zero))[0]
    # as B (the original lane's follower) it sets no floor while wholly behind E
    # (the evasion analysis keeps clear of it), and sets it once beside E
    b = np.array([six])
    le = w.ego_size[0]
    gap = 0.5 * (le + s.traffic.length[six])
    for dx, floored in ((gap + 0.5, False), (gap - 0.5, True), (0.0, True)):
        at = xs.copy()
        at[0, six] = ex[0] - dx
        got = side_floor_bound(w, at, vs, 0, ex, ey, evx, zero, b)
        assert np.isfinite(got[0]) == floored, dx
    none = side_floor_bound(w, xs, vs, 0, ex, ey, evx, zero, np.array([-1]))
    assert none[0] == side_floor_bound(w, xs, vs, 0, ex, ey, evx, zero)[0]


def test_l_and_f_are_looked_up_every_step():
    """A vehicle that cuts in between E and L becomes L; an E past L has L as its F."""
    from safin.experiments.realworld.sim import target_lane_rows

    w_l = 3.5
    road = road_with([(7, 60.0, 15.0, w_l)])
    s = event_setup(synthetic_event(road))
    w = replay_world(s)
    xs, _ = _step0(w)
    tr = s.traffic
    seven = int(np.flatnonzero(tr.ids == 7)[0])
    lr, fr = target_lane_rows(w, xs, tr.y[:, 0], tr.present[:, 0], w.ego_x0)
    assert (lr[0], fr[0]) == (seven, w.follower)
    ahead = np.array([xs[0, w.leader] + 5.0])
    lr, fr = target_lane_rows(w, xs, tr.y[:, 0], tr.present[:, 0], ahead)
    assert fr[0] == w.leader and lr[0] not in (w.leader, w.follower, seven)
    # no vehicle in the target lane: the recorded rows
    gone = np.zeros_like(tr.present[:, 0])
    lr, fr = target_lane_rows(w, xs, tr.y[:, 0], gone, w.ego_x0)
    assert (lr[0], fr[0]) == (-1, -1)


def test_own_follower_is_the_vehicle_behind_in_the_original_lane():
    """B is the nearest vehicle behind E in its original lane, wherever E is
    laterally (the evasion back must keep clear of it); one ahead is P, not B."""
    from safin.experiments.realworld.sim import own_follower_rows

    road = road_with([(6, 40.0, 20.0, 0.0)])
    s = event_setup(synthetic_event(road))
    six = int(np.flatnonzero(s.traffic.ids == 6)[0])
    w = replay_world(s)
    xs, _ = _step0(w)
    row, has = own_follower_rows(w, xs, 0, w.ego_x0)
    assert has[0] and row[0] == six
    # nobody behind E: a vehicle ahead in the lane is P, not B
    _, has = own_follower_rows(w, xs, 0, np.array([xs[0, six] - 10.0]))
    assert not has[0]


def test_the_supervisor_sees_the_own_follower():
    """The observation carries B's position and speed (NaN where none)."""
    road = road_with([(6, 40.0, 20.0, 0.0)])
    s = event_setup(synthetic_event(road))
    six = int(np.flatnonzero(s.traffic.ids == 6)[0])
    seen = []

    def spy(obs):
        seen.append(obs.own_follower.copy())
        return keep_lane(obs)

    simulate(spy, dataclasses.replace(replay_world(s), n_steps=2))
    assert seen[0][0, 0] == pytest.approx(s.traffic.x[six, 0])
    assert seen[0][0, 1] == pytest.approx(s.traffic.vx[six, 0])


@pytest.mark.parametrize(("y", "cuts_in"), [(2.1, True), (3.5, False)])
def test_a_vehicle_reaching_into_the_original_lane_is_p(y: float, cuts_in: bool):
    """A target-lane vehicle ahead whose lower edge reaches below the lane border
    is P before its centre crosses; one in the middle of the target lane is not."""
    from safin.experiments.realworld.sim import own_leader_rows

    road = road_with([(7, 62.0, 15.0, y)])
    s = event_setup(synthetic_event(road))
    seven = int(np.flatnonzero(s.traffic.ids == 7)[0])
    w = replay_world(s)
    xs, _ = _step0(w)
    row, has = own_leader_rows(w, xs, 0, w.ego_x0)
    assert bool(has[0] and row[0] == seven) is cuts_in
