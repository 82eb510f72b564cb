"""NGSIM reader on small synthetic files in the NGSIM formats, and extraction from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from safin.experiments.realworld import (
    ExtractionRules,
    find_events,
    recording_from_ngsim,
)
from safin.integrations.ngsim import FT, NGSIM_COLUMNS, read_ngsim, read_ngsim_table

LANE_FT = 12.0  # NGSIM lanes are 12 ft wide; lane k's centre is at Local_X = 12 k - 6


def _rows() -> list[list[float]]:
    """E (id 7, 16 ft long) moves from lane 2 to lane 1 between L (15 ft) and F (14 ft).

    Frames 1000-1090 (9 s). E: 50 ft/s, Local_X 18 -> 6 ft by a cosine from
    t = 2 s to 6 s (crosses Local_X = 12 at t = 4 s, frame 1040). L (id 8) 60 ft
    ahead of E's front in lane 1 at 50 ft/s, F (id 9) 60 ft behind at 48 ft/s.
    Vehicle 10 drives in lane 3 with a gap in its frames (1000-1019, 1030-1049).
    """
    rows: list[list[float]] = []
    frames = np.arange(1000, 1091)
    for f in frames:
        t = (f - 1000) * 0.1
        u = np.clip((t - 2.0) / 4.0, 0.0, 1.0)
        x_e = 18.0 - 12.0 * 0.5 * (1.0 - np.cos(np.pi * u))
        lane_e = 2 if x_e > LANE_FT else 1
        cars = [
            (7, x_e, 200.0 + 50.0 * t, 16.0, 6.0, 2, 50.0, lane_e),
            (8, 6.0, 260.0 + 50.0 * t, 15.0, 6.0, 2, 50.0, 1),
            (9, 6.0, 140.0 + 48.0 * t, 14.0, 5.5, 2, 48.0, 1),
        ]
        if 1000 <= f < 1020 or 1030 <= f < 1050:
            cars.append((10, 30.0, 100.0 + 40.0 * t, 40.0, 8.5, 3, 40.0, 3))
        for vid, lx, ly, ln, wd, cls, vel, lane in cars:
            rows.append(
                [
                    vid, f, 91, 1118846979700 + 100 * f, lx, ly, 6451000.0 + lx,
                    1873000.0 + ly, ln, wd, cls, vel, 0.0, lane, 0, 0, 0.0, 0.0,
                ]
            )  # fmt: skip
    return rows


def _write_txt(path: Path, rows: list[list[float]]) -> None:
    lines = [
        "   ".join(f"{v:.3f}" if isinstance(v, float) else str(v) for v in r)
        for r in rows
    ]
    path.write_text("\n".join(lines) + "\n")


def _write_csv(path: Path, rows: list[list[float]], location: str) -> None:
    header = ",".join([*NGSIM_COLUMNS, "Location"])
    lines = [header] + [",".join(str(v) for v in r) + f",{location}" for r in rows]
    path.write_text("\n".join(lines) + "\n")


def test_text_file_is_converted_to_si_centres(tmp_path):
    path = tmp_path / "trajectories-test.txt"
    rows = _rows()
    _write_txt(path, rows)
    assert read_ngsim_table(path).shape == (len(rows), 18)
    tracks = {tr.id: tr for tr in read_ngsim(path)}
    e = tracks[7]
    assert len(e) == 91
    np.testing.assert_allclose(e.t[[0, -1]], [100.0, 109.0])
    assert e.length == pytest.approx(16.0 * FT) and e.width == pytest.approx(6.0 * FT)
    # Centre = front bumper (Local_Y) minus half the length; y = -Local_X.
    assert e.x[0] == pytest.approx(200.0 * FT - 8.0 * FT)
    assert e.y[0] == pytest.approx(-18.0 * FT)
    assert e.y[-1] == pytest.approx(-6.0 * FT, abs=1e-6)
    np.testing.assert_allclose(e.v, 50.0 * FT)
    assert e.kind == "car"
    assert e.lane is not None and e.lane[0] == 2 and e.lane[-1] == 1
    # Heading from the motion: straight ahead, then turning left (toward +y).
    assert abs(e.heading[0]) < 1e-9 and e.heading[40] > 0.05
    # Vehicle 10 has a frame gap: two tracks, the second with a fresh id.
    assert tracks[10].kind == "truck" and len(tracks[10]) == 20
    assert tracks[11].length == pytest.approx(40.0 * FT) and len(tracks[11]) == 20
    assert tracks[11].t[0] == pytest.approx(103.0)


def test_csv_export_with_location_filter_matches_text(tmp_path):
    rows = _rows()
    _write_txt(tmp_path / "a.txt", rows)
    _write_csv(tmp_path / "b.csv", rows, "us-101")
    other = [[r[0] + 1000, *r[1:]] for r in rows[:5]]
    with (tmp_path / "b.csv").open("a") as fh:
        fh.write("\n".join(",".join(str(v) for v in r) + ",i-80" for r in other) + "\n")
    a = read_ngsim(tmp_path / "a.txt")
    b = read_ngsim(tmp_path / "b.csv", location="US-101")
    assert [t.id for t in a] == [t.id for t in b]
    for ta, tb in zip(a, b, strict=True):
        for name in ("t", "x", "y", "v", "heading"):
            np.testing.assert_allclose(getattr(ta, name), getattr(tb, name), atol=2e-3)
    # Without the filter the four i-80 vehicles (ids 1007-1010) come too.
    assert len(read_ngsim(tmp_path / "b.csv")) == len(a) + 4


def test_duplicate_rows_and_vehicle_filter(tmp_path):
    rows = _rows()
    _write_txt(tmp_path / "d.txt", rows + rows[:3])
    tracks = read_ngsim(tmp_path / "d.txt", vehicle_ids=[7, 8])
    assert sorted(t.id for t in tracks) == [7, 8]
    assert all(len(t) == 91 for t in tracks)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("", "empty"),
        ("1 2 3\n", "not an NGSIM text file"),
        ("a,b\n1,2\n", "missing NGSIM"),
    ],
)
def test_bad_files_are_rejected(tmp_path, content, match):
    path = tmp_path / "bad.txt"
    path.write_text(content)
    with pytest.raises(ValueError, match=match):
        read_ngsim(path)


def test_extraction_finds_the_synthetic_lane_change(tmp_path):
    path = tmp_path / "trajectories-test.txt"
    _write_txt(path, _rows())
    rec = recording_from_ngsim(path)
    assert rec.lanes.adjacent(1, 2) and rec.lanes.adjacent(2, 3)
    assert not rec.lanes.adjacent(1, 3)
    events = find_events(rec, ExtractionRules())
    assert len(events) == 1
    ev = events[0]
    assert (ev.ego_id, ev.leader_id, ev.follower_id) == (7, 8, 9)
    assert (ev.original_lane, ev.target_lane, ev.direction) == (2, 1, "left")
    # Lane centres from the median positions: 12 ft apart.
    assert ev.lane_width == pytest.approx(LANE_FT * FT, abs=0.05)
    # Crossing at frame 1040 (t = 104 s); window from 3 s before to the file's end.
    assert ev.t0 == pytest.approx(101.0)
    assert ev.t_cross == pytest.approx(3.0)
    assert ev.duration == pytest.approx(8.0)
    assert ev.ego_y[0] == pytest.approx(0.0, abs=0.05)
    assert ev.ego_y[-1] == pytest.approx(LANE_FT * FT, abs=0.05)
    # Centre distances at t = 1 s: fronts 60 ft (L) and 62 ft (F) from E's front.
    assert ev.leader_x[0] == pytest.approx((60.0 - 7.5 + 8.0) * FT, abs=1e-6)
    assert ev.follower_x[0] == pytest.approx(-(62.0 + 7.0 - 8.0) * FT, abs=1e-6)
    np.testing.assert_allclose(ev.leader_vx, 50.0 * FT, rtol=1e-6)
