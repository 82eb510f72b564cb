"""Lane-change extraction (safin.experiments.realworld): geometry, rules, dedup, files."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from safin.experiments.realworld import (
    ExtractionRules,
    LaneChangeEvent,
    assign_lanelets,
    deduplicate,
    event_to_scenario_dict,
    extract_events,
    extract_events_from_recordings,
    find_events,
    map_offset,
    points_in_polygon,
    project_onto_polyline,
    recording_from_commonroad,
    scan_crossings,
)

# ------------------------------------------------------------------------ geometry


def test_points_in_polygon_square_and_concave():
    square = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], dtype=float)
    pts = np.array([[1, 1], [3, 1], [-0.1, 1], [1.9, 1.9]], dtype=float)
    assert points_in_polygon(square, pts).tolist() == [True, False, False, True]
    u_shape = np.array([[0, 0], [3, 0], [3, 3], [2, 3], [2, 1], [1, 1], [1, 3], [0, 3]])
    q = np.array([[0.5, 2.0], [1.5, 2.0], [2.5, 2.0], [1.5, 0.5]], dtype=float)
    assert points_in_polygon(u_shape.astype(float), q).tolist() == [
        True,
        False,
        True,
        True,
    ]


def test_project_onto_polyline_frenet_coordinates():
    line = np.array([[0, 0], [10, 0], [10, 10]], dtype=float)
    pts = np.array([[5, 1], [5, -2], [11, 5], [-3, 0.5], [10, 14]], dtype=float)
    s, d, psi = project_onto_polyline(line, pts)
    np.testing.assert_allclose(s, [5, 5, 15, -3, 24])
    np.testing.assert_allclose(d, [1, -2, -1, 0.5, 0])  # left of travel is +
    np.testing.assert_allclose(psi, [0, 0, np.pi / 2, 0, np.pi / 2])


def test_assign_lanelets_inside_margin_and_off_road(make_road):
    road = make_road()
    lls = road.lanelets()
    s = np.array([10.0, 10.0, 130.0, 10.0, 10.0])
    y = np.array([0.0, 3.5, 3.4, -1.75 - 0.3, -1.75 - 2.0])  # last two: outside
    x, yy = road.xy(s, y)
    ids = assign_lanelets(lls, np.stack([x, yy], axis=1))
    assert ids.tolist() == [100, 110, 111, 100, -1]


def test_map_offset_measures_a_misregistered_map(make_road):
    road = make_road()
    for v in road.vehicles:
        v.y = v.y - 0.4  # everyone drives 0.4 m right of the lane centres
    scn = road.scenario()
    assert map_offset(scn) == pytest.approx(-0.4, abs=1e-6)
    rec = recording_from_commonroad(scn)
    # The lanes moved 0.4 m right: the old centre line is 0.4 m left of the new one.
    _, d, _ = project_onto_polyline(rec.lanes.centers[100], scn.lanelets[0].center)
    np.testing.assert_allclose(d, 0.4, atol=1e-9)
    ev = find_events(rec, ExtractionRules())[0]
    assert ev.ego_y[0] == pytest.approx(0.0, abs=1e-9)


# --------------------------------------------------------------- synthetic events


def _events(road, **rules):
    return find_events(
        recording_from_commonroad(road.scenario()), ExtractionRules(**rules)
    )


def test_synthetic_left_lane_change_in_the_paper_frame(make_road):
    rec = recording_from_commonroad(make_road().scenario())
    # Two lanelets per lane are chained into one lane; E's lane is constant across
    # the lanelet joint at s = 120 m (E passes it at t = 4.67 s).
    assert set(rec.lanes.centers) == {100, 110}
    assert rec.lanes.adjacent(100, 110)
    crossings = scan_crossings(rec, ExtractionRules())
    assert len(crossings) == 1
    events = find_events(rec, ExtractionRules())
    assert len(events) == 1
    ev = events[0]
    assert (ev.ego_id, ev.leader_id, ev.follower_id) == (1, 2, 3)
    assert (ev.original_lane, ev.target_lane, ev.direction) == (100, 110, "left")
    # First sample past the border t = 4 s (cosine from 1.95 s to 5.95 s); the window
    # starts 3 s before.
    assert ev.t0 == pytest.approx(1.0)
    assert ev.t_cross == pytest.approx(3.0)
    assert ev.duration == pytest.approx(8.0)
    np.testing.assert_allclose(np.diff(ev.t), 0.1, atol=1e-9)
    assert ev.lane_width == pytest.approx(3.5, abs=1e-9)
    assert ev.ego_x[0] == 0.0
    assert ev.ego_y[0] == pytest.approx(0.0, abs=1e-9)
    assert ev.ego_y[-1] == pytest.approx(3.5, abs=1e-9)
    y_true = 3.5 * 0.5 * (1 - np.cos(np.pi * np.clip((ev.t + 1.0 - 1.95) / 4.0, 0, 1)))
    np.testing.assert_allclose(ev.ego_y, y_true, atol=1e-9)
    np.testing.assert_allclose(ev.ego_x, 15.0 * ev.t, atol=1e-9)
    np.testing.assert_allclose(ev.ego_vx, 15.0, atol=1e-9)
    assert ev.ego_vy.max() == pytest.approx(3.5 * np.pi / 8.0, rel=0.02)
    np.testing.assert_allclose(ev.leader_x, 20.0 + 15.0 * ev.t, atol=1e-9)
    np.testing.assert_allclose(ev.follower_x, -21.0 + 14.0 * ev.t, atol=1e-9)
    np.testing.assert_allclose(ev.follower_vx, 14.0, atol=1e-9)
    assert ev.ego_size == (4.5, 1.8)


def test_synthetic_right_lane_change_is_positive_toward_the_target(make_road):
    (ev,) = _events(make_road(right=True))
    assert ev.direction == "right"
    assert (ev.original_lane, ev.target_lane) == (110, 100)
    assert ev.ego_y[0] == pytest.approx(0.0, abs=1e-9)
    assert ev.ego_y[-1] == pytest.approx(3.5, abs=1e-9)
    assert np.all(ev.ego_vy >= -1e-9)


def test_rule_leader_and_follower_must_exist(make_road):
    assert _events(make_road(with_follower=False)) == []
    c = scan_crossings(
        recording_from_commonroad(make_road(with_follower=False).scenario()),
        ExtractionRules(),
    )
    assert len(c) == 1 and c[0].leader is not None and c[0].follower is None


def test_rule_positive_gaps_at_the_window_start(make_road):
    # F's centre 3 m behind E at the window start: bumper gap 3 - 4.5 < 0.
    road = make_road(gap_f=2.0)  # F is 1 m/s slower: 3 m behind at t0 = 1 s
    assert _events(road) == []
    (ev,) = _events(road, min_gap=-2.0)
    assert ev.follower_x[0] == pytest.approx(-3.0)
    assert _events(make_road(), min_gap=15.4) != []
    assert _events(make_road(), min_gap=15.6) == []  # bumper gaps are 15.5 m


def test_rule_minimum_time_before_the_crossing(make_road):
    road = make_road(lc_start=-0.55)  # crosses at t = 1.45 s, observed from t = 0
    (ev,) = _events(road)
    assert ev.t0 == 0.0 and ev.t_cross == pytest.approx(1.5)
    assert _events(road, min_before=1.5) != []
    assert _events(road, min_before=1.6, max_before=3.0) == []


def test_rule_minimum_time_after_the_crossing(make_road):
    road = make_road(leader_end=4.5)  # L's log ends 0.5 s after the crossing
    assert _events(road) == []
    (ev,) = _events(road, min_after=0.5)
    assert ev.after == pytest.approx(0.5) and ev.t[-1] == pytest.approx(3.5)


def test_rule_window_is_capped(make_road):
    (ev,) = _events(make_road(t_end=20.0))
    assert ev.duration == pytest.approx(10.0)
    (ev,) = _events(make_road(t_end=20.0), max_before=2.0, max_window=5.0)
    assert (ev.t0, ev.t_cross, ev.duration) == pytest.approx((2.0, 2.0, 5.0))


def test_rule_same_gap_at_the_crossing(make_road):
    road = make_road()
    # A vehicle enters the target lane 8 m ahead of E at t = 3.5 s (from a lane
    # beyond the recording), so at the crossing E's leader is no longer L.
    t = np.round(np.arange(3.5, 9.0 + 1e-9, 0.1), 10)
    road.add(9, t, 50.0 + 8.0 + 15.0 * t, np.full_like(t, 3.5))
    assert _events(road) == []
    (ev,) = _events(road, same_gap=False)
    assert ev.leader_id == 2


def test_rule_start_offset(make_road):
    road = make_road(lc_start=-2.05, lc_duration=6.0)  # crosses at 0.95 s
    (ev,) = _events(road)
    assert ev.ego_y[0] == pytest.approx(0.915, abs=1e-3)
    assert _events(road, max_start_offset=0.85) == []


def test_rules_are_validated():
    with pytest.raises(ValueError, match=r"rules\.min_before"):
        ExtractionRules(min_before=-1.0)
    with pytest.raises(ValueError, match=r"rules\.max_before"):
        ExtractionRules(min_before=2.0, max_before=1.0)
    with pytest.raises(ValueError, match=r"rules\.max_window"):
        ExtractionRules(max_window=1.0)
    with pytest.raises(ValueError, match=r"rules\.min_gap"):
        ExtractionRules(min_gap=float("nan"))


# ----------------------------------------------------------------- de-duplication


def _shifted(road, *, drop: int, dx: float, name: str):
    """The same recording cut ``drop`` samples later, in a translated frame."""
    scn = road.scenario(name=name, source=f"{name}.xml")
    shift = np.array([dx, 0.0])
    lls = tuple(
        dataclasses.replace(
            ll,
            left=ll.left + shift,
            right=ll.right + shift,
            center=ll.center + shift,
        )
        for ll in scn.lanelets
    )
    tracks = tuple(
        dataclasses.replace(
            tr,
            t=np.round(tr.t[drop:] - drop * 0.1, 10),
            x=tr.x[drop:] + dx,
            y=tr.y[drop:],
            heading=tr.heading[drop:],
            v=tr.v[drop:],
            a=tr.a[drop:],
        )
        for tr in scn.tracks
    )
    return dataclasses.replace(scn, lanelets=lls, tracks=tracks)


def test_deduplicate_merges_the_same_lane_change_in_two_files(make_road):
    road = make_road(t_end=12.0)
    a = recording_from_commonroad(road.scenario(name="A", source="A.xml"))
    b = recording_from_commonroad(_shifted(road, drop=15, dx=37.0, name="B"))
    events = extract_events_from_recordings([a, b], ExtractionRules(), dedup=False)
    assert [e.source for e in events] == ["A.xml", "B.xml"]
    # B's clock is 1.5 s behind: its window starts at its t = 0, 2.5 s before.
    assert (events[0].t_cross, events[1].t_cross) == pytest.approx((3.0, 2.5))
    kept = deduplicate(events)
    assert len(kept) == 1
    assert kept[0].source == "A.xml" and kept[0].also_in == ("B.xml",)
    assert len(extract_events_from_recordings([a, b], ExtractionRules())) == 1


def test_deduplicate_keeps_different_vehicles(make_road):
    a = recording_from_commonroad(make_road().scenario(name="A", source="A.xml"))
    other = make_road()
    e = other.vehicles[0]
    e.s = 50.0 + 16.0 * e.t  # same sizes, a different speed trace
    b = recording_from_commonroad(other.scenario(name="B", source="B.xml"))
    assert len(extract_events_from_recordings([a, b], ExtractionRules())) == 2
    # Within one file nothing is merged, even identical events.
    (ev,) = find_events(a, ExtractionRules())
    assert len(deduplicate([ev, ev])) == 2


def test_extract_events_reads_a_folder_of_files(make_road, write_xml, tmp_path):
    road = make_road(t_end=12.0)
    write_xml(road.scenario(name="A", source="A.xml"), tmp_path / "A.xml")
    write_xml(_shifted(road, drop=15, dx=37.0, name="B"), tmp_path / "B.xml")
    assert len(extract_events(tmp_path, dedup=False)) == 2
    (ev,) = extract_events(tmp_path)
    assert ev.name == "A-E1-t4.0"
    with pytest.raises(ValueError, match="data_dir"):
        extract_events(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"no \.xml"):
        extract_events(tmp_path / "empty")


# ---------------------------------------------------------------------- scenarios


def test_event_to_scenario_dict_is_a_valid_spec_scenario(make_road):
    scenario = pytest.importorskip("safin.sim.scenario")
    (ev,) = _events(make_road())
    d = event_to_scenario_dict(ev)
    assert d["ego"] == {"x": 0.0, "y": 0.0, "vx": pytest.approx(15.0), "vy": 0.0}
    assert d["leader"]["x"] == pytest.approx(20.0)
    assert d["follower"]["x"] == pytest.approx(-21.0)
    assert d["leader"]["behavior"]["type"] == "trajectory"
    assert d["leader"]["behavior"]["t"][0] == 0.0
    assert d["horizon"] == pytest.approx(8.0)
    assert d["params"] == {"w_l": 3.5, "w_v": 1.8, "l_v": 4.5, "p_m": 4.5}
    batch = scenario.parse_scenario(d)
    assert batch.cfg.n_steps == 80
    assert batch.cfg.physics.w_l == 3.5
    assert batch.state0.xl[0] == pytest.approx(20.0)

    d2 = event_to_scenario_dict(
        ev, lane_width="spec", sizes="spec", ego_lateral="recorded", horizon=10.0
    )
    assert "params" not in d2 and d2["horizon"] == 10.0
    assert d2["ego"]["y"] == pytest.approx(0.0, abs=1e-9)
    scenario.parse_scenario(d2)


def test_state0_and_summary(make_road):
    (ev,) = _events(make_road(lc_start=-0.55))  # window starts mid-manoeuvre
    st = ev.state0()
    assert st == pytest.approx(
        {"x": 0.0, "y": 0.0, "vx": 15.0, "vy": 0.0, "xl": 20.0, "vxl": 15.0,
         "xf": -20.0, "vxf": 14.0}
    )  # fmt: skip
    rec = ev.state0("recorded")
    assert rec["y"] == pytest.approx(ev.ego_y[0]) and rec["y"] > 0.1
    assert rec["vy"] == pytest.approx(ev.ego_vy[0]) and rec["vy"] > 0.1
    row = ev.summary()
    assert row["gap_leader"] == pytest.approx(15.5)
    assert row["gap_follower"] == pytest.approx(15.5)
    assert (row["before"], row["direction"]) == (pytest.approx(1.5), "left")


def test_event_to_scenario_dict_rejects_bad_options(make_road):
    (ev,) = _events(make_road())
    with pytest.raises(ValueError, match="lane_width"):
        event_to_scenario_dict(ev, lane_width="rescale")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="horizon"):
        event_to_scenario_dict(ev, horizon=0.0)


# ---------------------------------------------------------------------- real data

# Events per file of the CommonRoad NGSIM US-101 conversion under the default rules
# (regression values; the counts behind the rules are in the module docstring).
US101_EVENTS = {
    "USA_US101-11_1_T-1.xml": 1,
    "USA_US101-13_1_T-1.xml": 4,
    "USA_US101-28_1_T-1.xml": 1,
    "USA_US101-2_1_T-1.xml": 2,
    "USA_US101-3_1_T-1.xml": 1,
}


@pytest.fixture(scope="module")
def real_events(ngsim_dir: Path) -> list[LaneChangeEvent]:
    """Events of the real files before de-duplication (extracted once: ~3 s)."""
    return extract_events(ngsim_dir, dedup=False)


def test_real_files_events(real_events):
    events = deduplicate(real_events)
    counts: dict[str, int] = {}
    for ev in events:
        counts[ev.source] = counts.get(ev.source, 0) + 1
    assert counts == US101_EVENTS
    assert len(real_events) == len(events) == 9
    rules = ExtractionRules()
    for ev in events:
        ctx = ev.name
        assert ev.before >= rules.min_before - 1e-9, ctx
        assert ev.after >= rules.min_after - 1e-9, ctx
        assert ev.duration <= rules.max_window + 1e-9, ctx
        assert 3.0 < ev.lane_width < 4.0, ctx
        assert ev.ego_y[0] <= rules.max_start_offset, ctx
        # E really changes lanes: from its lane to past the border.
        k = round(ev.t_cross / 0.1)
        assert ev.ego_y[k - 1] < ev.ego_y[k], ctx
        assert ev.ego_y[-1] > 0.5 * ev.lane_width, ctx
        # L ahead of E and F behind, bumper to bumper, at the window start.
        le = ev.ego_size[0]
        assert ev.leader_x[0] - 0.5 * (le + ev.leader_size[0]) > 0, ctx
        assert -ev.follower_x[0] - 0.5 * (le + ev.follower_size[0]) > 0, ctx
        for v in (ev.ego_vx, ev.leader_vx, ev.follower_vx):
            assert np.all((v > 3.0) & (v < 30.0)), ctx
        # Logged positions and speeds agree (mean speed over each step).
        for x, v in ((ev.leader_x, ev.leader_vx), (ev.follower_x, ev.follower_vx)):
            assert np.mean(np.abs(np.diff(x) / 0.1 - 0.5 * (v[1:] + v[:-1]))) < 0.5, ctx


def test_real_events_become_valid_scenarios(real_events):
    scenario = pytest.importorskip("safin.sim.scenario")
    for ev in real_events:
        d = event_to_scenario_dict(ev)
        batch = scenario.parse_scenario(d)
        assert batch.cfg.physics.w_l == pytest.approx(ev.lane_width, abs=0.005)
        assert batch.state0.x[0] == 0.0 and batch.state0.y[0] == 0.0
        assert batch.cfg.horizon <= ev.duration + 1e-9
