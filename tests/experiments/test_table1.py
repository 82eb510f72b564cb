"""Table 1 runner: same numbers serial, parallel, resumed and on Ray; table files."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from safin.experiments import table1 as t1
from safin.experiments.table1 import Table1Config, aggregate, run_table1, wilson

CFG = Table1Config(
    n=2500, classes=(1, 4), methods=("feedback", "lane-keep"), chunk=1000, jobs=1
)


def _rows(path: Path) -> list[dict[str, str]]:
    with (path / "table1.csv").open() as f:
        return list(csv.DictReader(f))


KEYS = (
    "class",
    "method",
    "n",
    "lane_change_time",
    "final_y",
    "success_rate",
    "collision_rate",
)


def test_columns_and_values(tmp_path: Path) -> None:
    rows = run_table1(CFG, tmp_path, progress=False)
    assert len(rows) == 4
    got = _rows(tmp_path)
    assert list(got[0])[:7] == list(KEYS)
    fb = [r for r in rows if r["method"] == "feedback"]
    lk = [r for r in rows if r["method"] == "lane-keep"]
    assert all(r["n"] == 2500 for r in rows)
    # MPC-free baselines: success + collision = 1 (SPEC 7), lane keeping never collides.
    for r in fb:
        assert r["success_rate"] + r["collision_rate"] == pytest.approx(1.0)
    assert all(r["collision_rate"] == 0 and r["success_rate"] == 0 for r in lk)
    # The harder class collides more (SPEC 8.1 calibration).
    assert fb[1]["collision_rate"] > fb[0]["collision_rate"]
    md = (tmp_path / "table1.md").read_text()
    assert "| 1 |" in md and "(1.90)" not in md  # no paper cell for these methods


def test_resume_and_parallel_give_identical_numbers(tmp_path: Path) -> None:
    a = run_table1(CFG, tmp_path / "a", progress=False)

    # Stop after the first (class, method), then resume.
    class Stop(Exception):
        pass

    def stop(row: dict[str, object]) -> None:
        raise Stop

    with pytest.raises(Stop):
        run_table1(CFG, tmp_path / "b", progress=False, on_row=stop)
    # Delete one chunk of a finished job to simulate a kill mid-job.
    chunk = next((tmp_path / "b" / "parts").rglob("chunk00001-*.npz"))
    chunk.unlink()
    b = run_table1(CFG, tmp_path / "b", progress=False)
    c = run_table1(dataclasses.replace(CFG, jobs=2), tmp_path / "c", progress=False)
    for ra, rb, rc in zip(a, b, c, strict=True):
        for k in KEYS:
            assert ra[k] == rb[k] == rc[k] or (
                np.isnan(ra[k]) and np.isnan(rb[k]) and np.isnan(rc[k])
            )


def test_ray_backend_equals_local(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    cfg = Table1Config(n=2000, classes=(3,), methods=("feedback",), chunk=1000, jobs=2)
    local = run_table1(cfg, tmp_path / "local", progress=False)
    ray_rows = run_table1(cfg, tmp_path / "ray", progress=False, backend="ray")
    for k in KEYS:
        assert local[0][k] == ray_rows[0][k]


def test_other_seed_refused(tmp_path: Path) -> None:
    run_table1(CFG, tmp_path, progress=False)
    with pytest.raises(ValueError, match="another seed"):
        run_table1(dataclasses.replace(CFG, seed=3), tmp_path, progress=False)


def test_chunks_of_other_weights_refused(tmp_path: Path) -> None:
    cfg = Table1Config(n=200, classes=(1,), methods=("nn",), chunk=100, jobs=1)
    run_table1(cfg, tmp_path, progress=False)
    w = tmp_path / "parts" / "nn" / "weights.json"
    recorded = w.read_text()
    assert "planner_al_x.safetensors" in recorded
    w.write_text(
        recorded.replace(
            '"planner_al_x.safetensors": "', '"planner_al_x.safetensors": "0'
        )
    )
    with pytest.raises(ValueError, match="other network weights"):
        run_table1(cfg, tmp_path, progress=False)
    assert t1.method_weights(t1.METHODS["mpc"]) == {}
    assert set(t1.method_weights(t1.METHODS["safin-nn-paper"])) == {
        "planner_x.safetensors",
        "planner_y.safetensors",
        "assessor_wide.safetensors",
        "supervisor",
    }
    assert '"to-avoid-abort"' in t1.method_weights(t1.METHODS["safin"])["supervisor"]
    assert '"always"' in t1.method_weights(t1.METHODS["safin-paper"])["supervisor"]


def test_wilson_and_aggregate() -> None:
    lo, hi = wilson(0, 200_000)
    assert lo == 0 and 0 < hi < 2e-5
    lo, hi = wilson(50, 100)
    assert lo < 0.5 < hi
    parts = [
        {
            "collided": np.array([True, False, False, False]),
            "collided_with": np.array([2, 0, 0, 0], dtype=np.int8),
            "success": np.array([False, True, True, False]),
            "lane_change_time": np.array([np.nan, 1.9, 2.1, np.nan], dtype=np.float32),
            "final_y": np.array([2.0, 3.5, 3.3, 0.5], dtype=np.float32),
            "occupancy_violation": np.array([True, False, False, False]),
            "f_aggressive": np.array([True, True, False, False]),
            "count_decision": np.array(
                [[5, 0, 0], [9, 1, 0], [10, 0, 0], [2, 3, 5]], dtype=np.int16
            ),
        }
    ]
    r = aggregate(parts)
    assert r["collision_rate"] == 0.25 and r["success_rate"] == 0.5
    assert r["lane_change_time"] == pytest.approx(2.0)
    assert r["final_y"] == pytest.approx((3.5 + 3.3 + 0.5) / 3)
    assert r["abort_frac"] == pytest.approx(5 / 35)
    assert r["runs_with_abort"] == 0.25
    assert r["collision_rate_f_aggressive"] == 0.5
    assert t1.PAPER_TABLE1[(4, "safin")][2] == 38.76


def test_table_builds_up_over_invocations(tmp_path: Path) -> None:
    run_table1(
        dataclasses.replace(CFG, methods=("lane-keep",)), tmp_path, progress=False
    )
    run_table1(
        dataclasses.replace(CFG, methods=("feedback",)), tmp_path, progress=False
    )
    rows = _rows(tmp_path)
    assert [(r["class"], r["method"]) for r in rows] == [
        ("1", "feedback"),
        ("1", "lane-keep"),
        ("4", "feedback"),
        ("4", "lane-keep"),
    ]
    # run.json keeps the earlier invocation whose rows the table still shows
    import json

    run = json.loads((tmp_path / "run.json").read_text())
    assert run["config"]["methods"] == ["feedback"]
    assert [r["config"]["methods"] for r in run["earlier_runs"]] == [["lane-keep"]]
    # A different n does not reuse chunks of another size.
    run_table1(
        dataclasses.replace(CFG, n=1500, methods=("feedback",)),
        tmp_path,
        progress=False,
    )
    assert {r["n"] for r in _rows(tmp_path) if r["method"] == "feedback"} == {"1500"}


def test_cli_reproduce_table1_small_with_the_paper_methods(tmp_path: Path) -> None:
    """`safin reproduce table1 --n 2000` with the shipped NN and SafIn (issue 6)."""
    from safin.cli import main

    out = tmp_path / "t1"
    argv = [
        "reproduce",
        "table1",
        "--n",
        "2000",
        "--classes",
        "4",
        "--methods",
        "nn,safin",
        "--jobs",
        "1",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(argv) == 0
    rows = {r["method"]: r for r in _rows(out)}
    assert set(rows) == {"nn", "safin"}
    assert float(rows["safin"]["collision_rate"]) == 0.0
    assert float(rows["nn"]["collision_rate"]) > 0.1
    assert float(rows["safin"]["success_rate"]) > 0.5
    assert (
        "(38.76)" in (out / "table1.md").read_text()
    )  # the paper's SafIn success, class 4


def test_aggregate_pads_code_counts_across_chunks() -> None:
    base = {
        "collided": np.array([False]),
        "collided_with": np.array([0], dtype=np.int8),
        "success": np.array([True]),
        "lane_change_time": np.array([1.9], dtype=np.float32),
        "final_y": np.array([3.5], dtype=np.float32),
        "occupancy_violation": np.array([False]),
        "f_aggressive": np.array([True]),
    }
    a = {**base, "count_decision": np.array([[5, 1]], dtype=np.int16)}
    b = {**base, "count_decision": np.array([[3, 1, 1]], dtype=np.int16)}
    r = aggregate([a, b])
    assert r["n"] == 2
    assert r["abort_frac"] == pytest.approx(1 / 11)


def test_class_5_rows_count_collisions_with_p(tmp_path: Path) -> None:
    """Class 5 (class 4 + a braking own-lane leader): lane keeping hits P, and the
    supervisor keeps every gap; the rows add the P columns, the others do not."""
    cfg = Table1Config(
        n=400, classes=(4, 5), methods=("lane-keep", "safin"), chunk=400, jobs=1
    )
    rows = {
        (r["class"], r["method"]): r for r in run_table1(cfg, tmp_path, progress=False)
    }
    lk5, sf5 = rows[(5, "lane-keep")], rows[(5, "safin")]
    assert lk5["collision_own_leader_rate"] == pytest.approx(lk5["collision_rate"])
    assert lk5["collision_rate"] > 0.3
    assert sf5["collision_rate"] == 0 and sf5["occupancy_violation_rate"] == 0
    assert sf5["min_gap_own_leader"] >= 5.0
    assert "collision_own_leader_rate" not in rows[(4, "safin")]
    # Class 5 is harder than class 4 for the supervisor, not easier.
    assert sf5["success_rate"] <= rows[(4, "safin")]["success_rate"]
    with pytest.raises(ValueError, match="--classes"):
        Table1Config(classes=(6,))
