"""CommonRoad reader: a written synthetic file and the real NGSIM US-101 files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from safin.integrations.commonroad import (
    commonroad_io_available,
    read_commonroad,
    read_commonroad_xml,
)

# Obstacles and lanelets per file of the CommonRoad NGSIM US-101 conversion.
US101_COUNTS = {
    "USA_US101-11_1_T-1": (32, 5),
    "USA_US101-13_1_T-1": (43, 12),
    "USA_US101-14_1_T-1": (34, 12),
    "USA_US101-18_1_T-1": (45, 12),
    "USA_US101-23_1_T-1": (57, 18),
    "USA_US101-28_1_T-1": (34, 12),
    "USA_US101-2_1_T-1": (40, 10),
    "USA_US101-3_1_T-1": (34, 12),
    "USA_US101-6_1_T-1": (29, 5),
}


def test_stdlib_reader_round_trips_a_written_file(make_road, write_xml, tmp_path):
    scn = make_road().scenario()
    path = tmp_path / "SYN-1.xml"
    write_xml(scn, path)
    got = read_commonroad_xml(path)
    assert got.name == "SYN-1"
    assert got.dt == pytest.approx(0.1)
    assert [ll.id for ll in got.lanelets] == [ll.id for ll in scn.lanelets]
    for a, b in zip(got.lanelets, scn.lanelets, strict=True):
        np.testing.assert_allclose(a.left, b.left)
        np.testing.assert_allclose(a.center, b.center)
        assert (a.adj_left, a.adj_right, a.successors, a.predecessors) == (
            b.adj_left,
            b.adj_right,
            b.successors,
            b.predecessors,
        )
    assert [tr.id for tr in got.tracks] == [tr.id for tr in scn.tracks]
    for a, b in zip(got.tracks, scn.tracks, strict=True):
        assert (a.length, a.width, a.kind) == (b.length, b.width, "car")
        for name in ("t", "x", "y", "heading", "v", "a"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), err_msg=name)
        assert a.lane is None


def test_stdlib_reader_resamples_bounds_of_unequal_length(tmp_path):
    path = tmp_path / "uneven.xml"
    path.write_text(
        '<commonRoad timeStepSize="0.1"><lanelet id="1">'
        "<leftBound><point><x>0</x><y>2</y></point><point><x>5</x><y>2</y></point>"
        "<point><x>10</x><y>2</y></point></leftBound>"
        "<rightBound><point><x>0</x><y>-2</y></point><point><x>10</x><y>-2</y></point>"
        "</rightBound></lanelet></commonRoad>"
    )
    ll = read_commonroad_xml(path).lanelets[0]
    assert ll.left.shape == ll.right.shape == (3, 2)
    np.testing.assert_allclose(ll.center, [[0, 0], [5, 0], [10, 0]])
    np.testing.assert_allclose(ll.width, 4.0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("<notCommonRoad/>", "expected <commonRoad>"),
        ("<commonRoad", "not valid XML"),
        ("<commonRoad/>", "timeStepSize"),
    ],
)
def test_stdlib_reader_rejects_bad_files(tmp_path, text, match):
    path = tmp_path / "bad.xml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_commonroad_xml(path)


def test_missing_file_and_bad_backend(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        read_commonroad_xml(tmp_path / "absent.xml")
    with pytest.raises(ValueError, match="backend"):
        read_commonroad(tmp_path / "absent.xml", backend="lxml")  # type: ignore[arg-type]


def test_real_files_counts_speeds_and_adjacency(ngsim_dir: Path):
    files = sorted(ngsim_dir.glob("*.xml"))
    assert {f.stem for f in files} >= set(US101_COUNTS)
    for f in files:
        scn = read_commonroad_xml(f)
        if scn.name not in US101_COUNTS:
            continue
        assert (len(scn.tracks), len(scn.lanelets)) == US101_COUNTS[scn.name]
        assert scn.dt == pytest.approx(0.1)
        v = np.concatenate([tr.v for tr in scn.tracks])
        assert np.all(v >= 0) and v.max() < 30.0  # congested freeway, < 108 km/h
        assert 9.0 < np.median(v) < 20.0
        for tr in scn.tracks:
            np.testing.assert_allclose(np.diff(tr.t), 0.1, atol=1e-9)
            assert 2.5 < tr.length < 25.0 and 1.0 < tr.width < 3.0
            # Positions and speeds agree: displacement per step ≈ mean speed * dt.
            if len(tr) > 2:
                step = np.hypot(np.diff(tr.x), np.diff(tr.y))
                mean_v = 0.5 * (tr.v[1:] + tr.v[:-1])
                assert np.median(np.abs(step / 0.1 - mean_v)) < 0.5
        by_id = {ll.id: ll for ll in scn.lanelets}
        for ll in scn.lanelets:
            # Same-direction adjacency is symmetric and lanes are about 3-4 m wide.
            if ll.adj_left is not None:
                assert by_id[ll.adj_left].adj_right == ll.id
            if ll.adj_right is not None:
                assert by_id[ll.adj_right].adj_left == ll.id
            for s in ll.successors:
                assert ll.id in by_id[s].predecessors
            assert 2.7 < float(np.median(ll.width)) < 4.5
        assert any(ll.adj_left is not None for ll in scn.lanelets)


@pytest.mark.skipif(not commonroad_io_available(), reason="commonroad-io not installed")
def test_commonroad_io_backend_matches_stdlib(ngsim_dir: Path):
    for f in sorted(ngsim_dir.glob("*.xml"))[:3]:
        a = read_commonroad(f, backend="stdlib")
        b = read_commonroad(f, backend="commonroad-io")
        assert a.name == b.name
        assert [t.id for t in a.tracks] == [t.id for t in b.tracks]
        for ta, tb in zip(a.tracks, b.tracks, strict=True):
            assert (ta.length, ta.width, ta.kind) == (tb.length, tb.width, tb.kind)
            for name in ("t", "x", "y", "heading", "v", "a"):
                np.testing.assert_allclose(getattr(ta, name), getattr(tb, name))
        for la, lb in zip(a.lanelets, b.lanelets, strict=True):
            assert (la.id, la.adj_left, la.adj_right, la.successors) == (
                lb.id,
                lb.adj_left,
                lb.adj_right,
                lb.successors,
            )
            np.testing.assert_allclose(la.center, lb.center)
