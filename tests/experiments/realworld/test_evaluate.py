"""``safin reproduce realworld --modes`` and ``safin falsify --realworld`` end to end."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from safin.cli import main
from safin.experiments.realworld.evaluate import CSV_COLUMNS, wilson
from safin.experiments.realworld.events import extract_events
from safin.experiments.realworld.modes import event_setup, perturbed_world
from safin.experiments.realworld.sim import at_fault, simulate
from safin.planners.registry import make_planner
from tests.experiments.realworld.conftest import road_with
from tests.integrations.conftest import write_commonroad_xml

REQUIRED = (
    "event", "mode", "variant", "method", "collided", "collided_with", "success",
    "lane_change_time", "final_y", "min_gap_leader", "min_gap_follower", "min_ttc",
    "checker_collided",
)  # fmt: skip


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("syn-data")
    # The basic lane change plus a slow own-lane leader and an own-lane follower.
    road = road_with([(6, 95.0, 12.0, 0.0), (7, 25.0, 15.0, 0.0)])
    write_commonroad_xml(road.scenario(), d / "SYN-1.xml")
    return d


def test_reproduce_realworld_every_mode(data_dir: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    rc = main([
        "reproduce", "realworld", "--data", str(data_dir), "--out", str(out),
        "--methods", "nn,safin", "--modes", "replay,reactive,challenging",
        "--variants", "6", "--checker", "none", "--quiet",
    ])  # fmt: skip
    assert rc == 0
    assert set(REQUIRED) <= set(CSV_COLUMNS)
    rows = list(csv.DictReader((out / "realworld.csv").read_text().splitlines()))
    # 1 event x (1 replay + 1 reactive + 6 challenging) x 2 methods.
    assert len(rows) == 16
    assert {r["mode"] for r in rows} == {"replay", "reactive", "challenging"}
    ch = [r for r in rows if r["mode"] == "challenging"]
    assert sorted({r["variant"] for r in ch}) == [f"c{i}" for i in range(6)]
    for r in rows:
        if r["collided"] == "1":
            assert r["collided_with"] in (
                "leader", "follower", "own_leader", "own_follower", "other",
            )  # fmt: skip
        assert r["own_leader"] == "4"  # vehicle 4 is nearer than the slow 6
    md = (out / "realworld.md").read_text()
    for mode in ("## replay", "## reactive", "## challenging"):
        assert mode in md
    assert len(list((out / "realworld_figures").glob("*.png"))) == 1
    manifest = json.loads((out / "commonroad" / "manifest.json").read_text())
    assert len(manifest["runs"]) == 16
    xml = (out / "commonroad" / manifest["runs"][0]["file"]).read_text()
    assert xml.count("<dynamicObstacle") == 1 + 6  # ego + L, F, 4 (P), 5, 6, 7
    meta = json.loads((out / "realworld.json").read_text())
    assert meta["run"]["config"]["modes"] == ["replay", "reactive", "challenging"]


@pytest.mark.parametrize(
    ("args", "msg"),
    [
        (["--modes", "teleport"], "--modes: unknown mode"),
        (["--variants", "0"], "--variants: must be >= 1"),
        (["--methods", "warp"], "--methods: unknown method"),
    ],
)
def test_bad_input_exits_2(data_dir: Path, tmp_path: Path, capsys, args, msg) -> None:
    rc = main(["reproduce", "realworld", "--data", str(data_dir), "--out",
               str(tmp_path / "o"), *args])  # fmt: skip
    assert rc == 2
    assert msg in capsys.readouterr().err


def test_falsify_realworld_finds_collisions_of_only_nn(
    data_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "fz"
    rc = main([
        "falsify", "--realworld", str(data_dir), "--planner", "nn", "--budget", "48",
        "--population", "16", "--out", str(out), "--quiet",
    ])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["simulations"] == 48
    assert (out / s["events"][0]["worst_file"]).is_file()
    assert s["closest_margin_m"] <= s["events"][0]["recorded_margin_m"]
    for e in s["events"]:
        assert (e["at_fault_perturbation"] is None) == (e["at_fault_collisions"] == 0)
    # A second run with the same settings resumes every event from its file.
    part = out / "events" / f"{s['events'][0]['event']}.json"
    stamp = part.stat().st_mtime_ns
    assert main([
        "falsify", "--realworld", str(data_dir), "--planner", "nn", "--budget", "48",
        "--population", "16", "--out", str(out), "--quiet",
    ]) == 0  # fmt: skip
    assert part.stat().st_mtime_ns == stamp
    assert (
        json.loads((out / "summary.json").read_text())["collisions_found"]
        == (s["collisions_found"])
    )


def test_falsify_realworld_keeps_the_deepest_at_fault_run(tmp_path: Path) -> None:
    # lane-keep runs into a slow own-lane leader close ahead: E's fault (front)
    data_dir = tmp_path / "d"
    data_dir.mkdir()
    road = road_with([(6, 64.0, 11.0, 0.0)])
    write_commonroad_xml(road.scenario(), data_dir / "SYN-P.xml")
    out = tmp_path / "fk"
    rc = main([
        "falsify", "--realworld", str(data_dir), "--planner", "lane-keep", "--budget",
        "24", "--population", "8", "--out", str(out), "--quiet",
    ])  # fmt: skip
    assert rc == 0
    (e,) = json.loads((out / "summary.json").read_text())["events"]
    assert e["at_fault_collisions"] > 0
    assert sum(e["at_fault_types"].values()) == e["at_fault_collisions"]
    assert set(e["at_fault_types"]) <= {"front", "stopped_track", "lateral"}
    assert (out / e["at_fault_file"]).is_file()
    assert e["at_fault_replayed"]
    (ev,) = [x for x in extract_events(data_dir) if x.name == e["event"]]
    setup = event_setup(ev)
    w = perturbed_world(setup, np.array([e["at_fault_perturbation"]]), "replay")
    tr = simulate(make_planner("lane-keep", setup.phys, dt=setup.dt), w)
    assert bool(at_fault(w, tr)[0])
    assert e["at_fault_margin_m"] >= e["closest_margin_m"]


def test_falsify_realworld_with_reactive_others_and_follower(
    data_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "fr"
    rc = main([
        "falsify", "--realworld", str(data_dir), "--planner", "nn", "--budget", "32",
        "--population", "8", "--others", "reactive", "--follower", "reactive",
        "--out", str(out), "--quiet",
    ])  # fmt: skip
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["others"] == "reactive" and s["run"]["config"]["others"] == "reactive"
    assert s["follower"] == "reactive" and s["run"]["config"]["follower"] == "reactive"
    assert sum(s["collision_types"].values()) == s["collisions_found"]
    assert s["at_fault_collisions"] <= s["collisions_found"]
    assert sum(s["at_fault_types"].values()) == s["at_fault_collisions"]
    assert (
        0
        <= s["at_fault_ego_in_lane"]
        <= s["at_fault_collisions"] - s["at_fault_types"].get("lateral", 0)
    )


def test_falsify_realworld_bad_dir(tmp_path: Path, capsys) -> None:
    rc = main(
        ["falsify", "--realworld", str(tmp_path / "nope"), "--out", str(tmp_path)]
    )
    assert rc == 2
    assert "--realworld" in capsys.readouterr().err


def test_wilson_interval() -> None:
    lo, hi = wilson(0, 54)
    assert lo == pytest.approx(0.0, abs=1e-12)
    assert hi == pytest.approx(0.0664, abs=1e-3)
    lo, hi = wilson(27, 54)
    assert lo < 0.5 < hi
