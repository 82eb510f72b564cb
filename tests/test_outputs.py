"""What commands write: file modes, no silent overwrite, formats, weights, progress."""

from __future__ import annotations

import csv
import io
import json
import os
import stat
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from safin.cli import main
from safin.io import atomic_write_text, refuse_overwrite, write_json
from tests.conftest import REPO

HEADER = "x,y,vx,vy,xl,vxl,xf,vxf\n"
STATES = (
    HEADER
    + "0,1.0,30,0.5,15,30,-15,30\n0,2.5,30,1,6,20,-8,34\n0,0,30,-0.5,15,30,-15,30\n"
)
EXAMPLE = REPO / "examples" / "paper-figure-3.json"


@pytest.fixture
def umask_027() -> Iterator[None]:
    old = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(old)


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


# ------------------------------------------------------------------ file modes


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077, 0o002])
def test_atomic_writes_honour_the_umask(tmp_path: Path, mask: int) -> None:
    old = os.umask(mask)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        write_json(tmp_path / "b.json", {"a": 1})
        with open(tmp_path / "plain.txt", "w") as f:  # what open() gives
            f.write("x")
    finally:
        os.umask(old)
    want = 0o666 & ~mask
    assert _mode(tmp_path / "plain.txt") == want
    assert _mode(tmp_path / "a.txt") == want
    assert _mode(tmp_path / "b.json") == want


def test_command_outputs_honour_the_umask(tmp_path: Path, umask_027: None) -> None:
    st = tmp_path / "s.csv"
    st.write_text(STATES)
    for ext in ("csv", "parquet", "jsonl"):
        out = tmp_path / f"o.{ext}"
        assert main(["check", str(st), "--mode", "aggressive", "--out", str(out)]) == 0
        assert _mode(out) == 0o640, ext
    res = tmp_path / "r.json"
    assert main(["simulate", str(EXAMPLE), "--planner", "nn", "--out", str(res)]) == 0
    assert _mode(res) == 0o640


def test_saved_weights_honour_the_umask(tmp_path: Path, umask_027: None) -> None:
    from safin.planners.neural import load_shipped, save_mlp

    save_mlp(load_shipped("planner_al_x.safetensors"), tmp_path / "w.safetensors")
    assert _mode(tmp_path / "w.safetensors") == 0o640


# ------------------------------------------------------------------ no silent overwrite


def test_refuse_overwrite(tmp_path: Path) -> None:
    refuse_overwrite(tmp_path / "new", force=False)  # nothing there
    refuse_overwrite(tmp_path, force=False)  # empty directory
    (tmp_path / "f").write_text("old")
    with pytest.raises(ValueError, match=r"not empty.*--force"):
        refuse_overwrite(tmp_path, force=False)
    with pytest.raises(ValueError, match=r"exists.*--force"):
        refuse_overwrite(tmp_path / "f", force=False)
    refuse_overwrite(tmp_path / "f", force=True)


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_file_outputs_refuse_an_earlier_result(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    st = tmp_path / "s.csv"
    st.write_text(STATES)
    cases = [
        (["check", str(st), "--mode", "cautious", "--out"], "o.csv"),
        (["simulate", str(EXAMPLE), "--planner", "lane-keep", "--out"], "r.json"),
        (["export", "onnx"], "m.onnx"),
    ]
    for args, name in cases:
        out = tmp_path / name
        out.write_text("earlier result")
        capsys.readouterr()
        assert main([*args, str(out)]) == 2, args
        line = _one_line(capsys.readouterr().err)
        assert "exists" in line and "--force" in line and str(out) in line
        assert out.read_text() == "earlier result"
        if args[0] == "export" and not _has("onnx"):
            continue
        assert main([*args, str(out), "--force"]) == 0, args
        assert out.read_bytes() != b"earlier result"


def test_plot_refuses_an_earlier_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fig = tmp_path / "f.png"
    fig.write_bytes(b"earlier")
    args = ["simulate", str(EXAMPLE), "--planner", "lane-keep", "--plot", str(fig)]
    assert main(args) == 2
    assert "--plot" in _one_line(capsys.readouterr().err)
    assert fig.read_bytes() == b"earlier"


def _dir_args(args: list[str], out: Path) -> list[str]:
    extra = ["--quiet"] if args[0] in ("falsify", "reproduce") else []
    return [*args, "--out", str(out), *extra]


@pytest.mark.parametrize(
    "args",
    [
        ["falsify", "--planner", "lane-keep", "--budget", "8", "--population", "8"],
        ["synthesize", "assessor-data", "--n", "10"],
        ["reproduce", "table2", "--n", "100"],
        ["reproduce", "figures"],
    ],
)
def test_directory_outputs_refuse_then_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "earlier.txt").write_text("keep me")
    assert main(_dir_args(args, out)) == 2
    line = _one_line(capsys.readouterr().err)
    assert "not empty" in line and "--force" in line
    assert sorted(p.name for p in out.iterdir()) == ["earlier.txt"]
    if args[1] == "figures":
        return  # rendering the figures is covered by the figures tests
    assert main([*_dir_args(args, out), "--force"]) == 0
    assert len(list(out.iterdir())) > 1


def test_cosim_refuses_an_earlier_result(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("traci")
    (tmp_path / "old.json").write_text("{}")
    assert main(["cosim", "sumo", "--n", "1", "--out", str(tmp_path)]) == 2
    assert "not empty" in _one_line(capsys.readouterr().err)


def test_figures_show_progress(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from safin.experiments.figures import reproduce_figures

    reproduce_figures(tmp_path / "f", gif=False, progress=True)
    err = capsys.readouterr().err
    assert "figures" in err and "5/5" in err
    reproduce_figures(tmp_path / "g", gif=False, progress=False)
    assert capsys.readouterr().err == ""


def test_reproduce_all_checks_every_part_before_running(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "fig3.png").write_bytes(b"earlier")
    args = ["reproduce", "all", "--n", "4", "--classes", "1", "--methods", "nn"]
    assert main([*args, "--out", str(out), "--quiet"]) == 2
    assert "figures" in _one_line(capsys.readouterr().err)
    assert not (out / "table1").exists()  # nothing ran


def test_table1_resumes_instead_of_refusing(tmp_path: Path) -> None:
    out = tmp_path / "t1"
    args = ["reproduce", "table1", "--n", "8", "--classes", "1", "--methods", "nn"]
    assert main([*args, "--out", str(out), "--quiet", "--jobs", "1"]) == 0
    first = (out / "table1.csv").read_text()
    chunk = next((out / "parts").rglob("chunk*.npz"))
    mtime = chunk.stat().st_mtime_ns
    assert main([*args, "--out", str(out), "--quiet", "--jobs", "1"]) == 0
    assert (out / "table1.csv").read_text() == first
    assert chunk.stat().st_mtime_ns == mtime  # reused, not recomputed


# ------------------------------------------------------------------ check formats


def _has(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def test_check_writes_by_extension_and_reads_parquet(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    st = tmp_path / "s.csv"
    lines = STATES.strip().splitlines()[1:]
    st.write_text(
        "id," + HEADER + "".join(f"r{i},{ln}\n" for i, ln in enumerate(lines))
    )
    base = ["check", str(st), "--mode", "aggressive", "--out"]
    assert main([*base, str(tmp_path / "o.csv")]) == 0
    assert main([*base, str(tmp_path / "o.parquet")]) == 0
    assert main([*base, str(tmp_path / "o.jsonl")]) == 0
    rows = list(csv.DictReader(io.StringIO((tmp_path / "o.csv").read_text())))
    tab = pq.read_table(tmp_path / "o.parquet")
    js = [json.loads(x) for x in (tmp_path / "o.jsonl").read_text().splitlines()]
    fields = HEADER.strip().split(",")
    assert tab.column_names == ["id", *fields, "safe", "t_yf", "t2", "margin"]
    assert tab.schema.field("safe").type == pa.bool_()
    assert tab.schema.field("margin").type == pa.float64()
    assert [r["safe"] for r in rows] == ["1", "0", "1"]
    assert tab.column("safe").to_pylist() == [True, False, True]
    assert [j["safe"] for j in js] == [True, False, True]
    assert [j["id"] for j in js] == ["r0", "r1", "r2"]
    assert js[0]["vx"] == 30.0 and js[0]["y"] == 1.0  # numbers, not the CSV's text
    assert tab.schema.field("vx").type == pa.float64()
    # the same numbers in every format; the undefined t2 of an unsafe state and the
    # infinite margin of a state already out of the target lane
    m_csv = [float(r["margin"]) for r in rows]
    m_pq = tab.column("margin").to_pylist()
    assert m_csv[0] == m_pq[0] == js[0]["margin"]
    assert rows[1]["t2"] == "" and np.isnan(tab.column("t2").to_pylist()[1])
    assert js[1]["t2"] is None
    assert rows[2]["margin"] == "inf" and m_pq[2] == float("inf")
    assert js[2]["margin"] is None
    # Parquet in, CSV out: the same verdicts
    src = tmp_path / "s.parquet"
    pq.write_table(pq.read_table(tmp_path / "o.parquet").select(["id", *fields]), src)
    assert (
        main(
            [
                "check",
                str(src),
                "--mode",
                "aggressive",
                "--out",
                str(tmp_path / "p.csv"),
            ]
        )
        == 0
    )
    rows2 = list(csv.DictReader(io.StringIO((tmp_path / "p.csv").read_text())))
    assert [r["safe"] for r in rows2] == ["1", "0", "1"]
    assert [float(r["margin"]) for r in rows2] == m_csv


def test_check_parquet_bad_input_names_row_and_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {c: [1.0, 1.0] for c in HEADER.strip().split(",")}
    cols["vxl"] = [30.0, -2.0]
    pq.write_table(pa.table(cols), tmp_path / "s.parquet")
    out = tmp_path / "o.csv"
    assert (
        main(
            [
                "check",
                str(tmp_path / "s.parquet"),
                "--mode",
                "cautious",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    line = _one_line(capsys.readouterr().err)
    assert "row 2" in line and "vxl" in line
    del cols["xf"]
    pq.write_table(pa.table(cols), tmp_path / "s.parquet")
    assert (
        main(
            [
                "check",
                str(tmp_path / "s.parquet"),
                "--mode",
                "cautious",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "missing column(s) xf" in _one_line(capsys.readouterr().err)
    (tmp_path / "bad.parquet").write_text("not parquet")
    assert (
        main(
            [
                "check",
                str(tmp_path / "bad.parquet"),
                "--mode",
                "cautious",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    assert "cannot read Parquet" in _one_line(capsys.readouterr().err)
    assert not out.exists()
    st = tmp_path / "s.csv"
    st.write_text(STATES)
    js = tmp_path / "o.json"
    assert main(["check", str(st), "--mode", "cautious", "--out", str(js)]) == 2
    assert ".jsonl" in _one_line(capsys.readouterr().err)
    assert not js.exists()


# ------------------------------------------------------------------ confidence bounds


def test_confidence_bounds_of_zero_print_as_zero() -> None:
    from safin.experiments.table1 import format_bound, wilson

    for n in (1, 4, 10, 300, 200_000):
        assert wilson(0, n)[0] == 0.0
        assert wilson(n, n)[1] == 1.0
    assert format_bound(0.0) == "0"
    assert format_bound(100.0) == "100"
    _, hi = wilson(0, 200_000)
    assert format_bound(100 * hi) == "0.0019"  # not "0.00"
    assert format_bound(12.345) == "12.35"
    assert format_bound(1.25, 1) == "1.2"


def test_table1_md_prints_a_zero_bound_as_zero(tmp_path: Path) -> None:
    from safin.experiments.table1 import write_tables

    row = {
        "class": 1,
        "method": "safin",
        "n": 200_000,
        "a_y_evasion": 2.0,
        "lane_change_time": 2.0,
        "final_y": 3.3,
        "success_rate": 0.9,
        "collision_rate": 0.0,
        "success_ci_low": 0.898,
        "success_ci_high": 0.902,
        "collision_ci_low": 0.0,
        "collision_ci_high": 1.92e-05,
    }
    write_tables([row], tmp_path)
    md = (tmp_path / "table1.md").read_text()
    assert "0.00 [0, 0.0019]" in md
    csv_text = (tmp_path / "table1.csv").read_text()
    assert ",0,1.92e-05," in csv_text


# ------------------------------------------------------------------ --weights


def _retrained(tmp_path: Path) -> Path:
    """A weights folder with a changed NN_x (what `safin train` would write)."""
    from safin.planners.neural import MLP, load_shipped, save_mlp

    mlp = load_shipped("planner_al_x.safetensors")
    t = mlp.tensors()
    t["output_mean"] = t["output_mean"] - 3.0  # brakes 3 m/s^2 harder
    d = tmp_path / "weights"
    d.mkdir()
    save_mlp(MLP.from_tensors(t, name="retrained"), d / "planner_al_x.safetensors")
    return d


def test_weights_dir_replaces_only_the_files_it_holds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from safin.planners import neural

    d = _retrained(tmp_path)
    monkeypatch.delenv("SAFIN_WEIGHTS", raising=False)
    shipped_x = neural.shipped_path("planner_al_x.safetensors")
    monkeypatch.setenv("SAFIN_WEIGHTS", str(d))
    assert (
        neural.shipped_path("planner_al_x.safetensors")
        == d / "planner_al_x.safetensors"
    )
    assert neural.shipped_path("planner_al_y.safetensors").parent == shipped_x.parent
    with pytest.raises(ValueError, match="not a directory"):
        neural.use_weights(tmp_path / "nope")
    with pytest.raises(ValueError, match="holds none of"):
        neural.use_weights(tmp_path)


def test_weights_env_takes_commas_and_refuses_a_missing_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # SAFIN_WEIGHTS="a,b" as --weights takes it; a folder that is not there must
    # not fall back to the shipped weights in silence
    from safin.planners import neural

    d = _retrained(tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    monkeypatch.setenv("SAFIN_WEIGHTS", f"{other},{d}")
    assert neural.weights_dirs() == (other, d)
    assert (
        neural.shipped_path("planner_al_x.safetensors")
        == d / "planner_al_x.safetensors"
    )
    monkeypatch.setenv("SAFIN_WEIGHTS", f"{d}{os.pathsep}{tmp_path / 'gone'}")
    with pytest.raises(ValueError, match=r"SAFIN_WEIGHTS: .*gone is not a directory"):
        neural.shipped_path("planner_al_x.safetensors")


def test_weights_option_changes_what_commands_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("SAFIN_WEIGHTS", raising=False)
    d = _retrained(tmp_path)
    sim = ["simulate", str(EXAMPLE), "--planner", "nn", "--out"]
    assert main([*sim, str(tmp_path / "a.json")]) == 0
    monkeypatch.setenv("SAFIN_WEIGHTS", "")  # restored after the test
    assert main([*sim, str(tmp_path / "b.json"), "--weights", str(d)]) == 0
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    ax_a, ax_b = a["ego"]["ax"][0], b["ego"]["ax"][0]
    assert ax_b < ax_a - 1.0
    # the environment variable does the same
    monkeypatch.setenv("SAFIN_WEIGHTS", str(d))
    assert main([*sim, str(tmp_path / "c.json")]) == 0
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["ego"]["ax"] == b["ego"]["ax"]
    # a bad folder: exit 2, one line
    capsys.readouterr()
    assert (
        main([*sim, str(tmp_path / "d.json"), "--weights", str(tmp_path / "no")]) == 2
    )
    assert "--weights" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", "x.json"],
        ["reproduce", "table1"],
        ["falsify", "--out", "o"],
        ["export", "onnx", "o.onnx"],
        ["cosim", "sumo"],
    ],
)
def test_weights_option_on_every_command_that_loads_networks(args: list[str]) -> None:
    from safin.cli import _build_parser

    ns = _build_parser().parse_args([*args, "--weights", "A", "--weights", "B"])
    assert ns.weights == ["A", "B"]


def test_weights_reach_table1_and_its_key(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("SAFIN_WEIGHTS", raising=False)
    d = _retrained(tmp_path)
    base = [
        "reproduce",
        "table1",
        "--n",
        "8",
        "--classes",
        "1",
        "--methods",
        "nn",
        "--quiet",
        "--jobs",
        "1",
    ]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    monkeypatch.setenv("SAFIN_WEIGHTS", "")
    assert main([*base, "--out", str(tmp_path / "b"), "--weights", str(d)]) == 0
    run = json.loads((tmp_path / "b" / "run.json").read_text())
    assert run["weights"] == str(d.resolve())
    # other weights, other results: a resumed run into "a" with them is refused
    assert main([*base, "--out", str(tmp_path / "a"), "--weights", str(d)]) == 2


# ------------------------------------------------------------------ ONNX metadata


@pytest.mark.skipif(not _has("onnx") or not _has("onnxruntime"), reason="needs onnx")
def test_exported_onnx_carries_metadata(tmp_path: Path) -> None:
    import hashlib

    import onnxruntime as ort

    from safin import __version__
    from safin.planners.neural import shipped_path

    out = tmp_path / "m.onnx"
    assert main(["export", "onnx", str(out)]) == 0
    meta = ort.InferenceSession(str(out)).get_modelmeta().custom_metadata_map
    assert meta["safin.version"] == __version__
    assert meta["safin.input_name"] == "features"
    assert meta["safin.input_order"] == "p_y,v_x,v_y,dp_l,v_xl,dp_f,v_xf,a_xl"
    inputs = json.loads(meta["safin.inputs"])
    assert [i["unit"] for i in inputs] == [
        "m",
        "m/s",
        "m/s",
        "m",
        "m/s",
        "m",
        "m/s",
        "m/s^2",
    ]
    outputs = json.loads(meta["safin.outputs"])
    assert [o["name"] for o in outputs] == ["a_x", "a_y"]
    sha = json.loads(meta["safin.weights_sha256"])
    want = hashlib.sha256(
        shipped_path("planner_al_x.safetensors").read_bytes()
    ).hexdigest()
    assert sha["nn_x"] == want
    out7 = tmp_path / "m7.onnx"
    assert main(["export", "onnx", str(out7), "--planner", "nn-paper"]) == 0
    meta7 = ort.InferenceSession(str(out7)).get_modelmeta().custom_metadata_map
    assert meta7["safin.input_order"].split(",")[-1] == "v_xf"


# ------------------------------------------------------------------ progress bars


def test_progress_outside_a_terminal_writes_sparse_whole_lines(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import time

    from safin.progress import progress_bar

    buf = io.StringIO()
    monkeypatch.setenv("SAFIN_PROGRESS_INTERVAL", "0.2")
    t0 = time.monotonic()
    with progress_bar(total=1000, desc="work", file=buf) as bar:
        for _ in range(1000):
            bar.update(1)
            time.sleep(0.001)
    wall = time.monotonic() - t0
    text = buf.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert lines[-1].startswith("work: 100%")
    # the first line, the last, and at most one per 0.2 s in between
    assert 2 <= len(lines) <= 2 + wall / 0.2 + 1


def test_verify_shows_progress_and_quiet_hides_it(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["verify", "--n", "200"]) == 0
    err = capsys.readouterr().err
    assert "brute-force oracle" in err and "200/200" in err
    assert main(["verify", "--n", "200", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


# ------------------------------------------------------------------ the README's example


def test_readme_example_scenario_is_the_papers_figure_3(tmp_path: Path) -> None:
    from safin.experiments.figures import example_scenario
    from safin.sim.scenario import load_scenario_file, scenario_to_dict

    readme = (REPO / "README.md").read_text()
    assert "examples/paper-figure-3.json" in readme
    mine = scenario_to_dict(load_scenario_file(EXAMPLE), 0)
    ref = scenario_to_dict(example_scenario(), 0)
    mine.pop("name"), ref.pop("name"), mine.pop("params", None)
    assert mine == ref
    out = tmp_path / "r.json"
    # the paper's 'only NN' (its seven inputs) changes lanes and is hit by F
    args = ["simulate", str(EXAMPLE), "--out", str(out), "--force", "--planner"]
    assert main([*args, "nn-paper"]) == 0
    nn = json.loads(out.read_text())
    assert nn["collided"] and nn["collided_with"] == "follower"
    assert (
        main(
            [
                "simulate",
                str(EXAMPLE),
                "--planner",
                "safin",
                "--out",
                str(out),
                "--force",
            ]
        )
        == 0
    )
    sf = json.loads(out.read_text())
    assert not sf["collided"] and "abort" in sf["decision"]


def test_check_parquet_with_own_leader_columns(tmp_path: Path) -> None:
    """The optional xp, vxp columns work from Parquet too (null cells: no P)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    base = {"x": 0.0, "y": 0.0, "vx": 30.0, "vy": 0.0, "xl": 50.0, "vxl": 30.0}
    rows = [
        {**base, "xf": -50.0, "vxf": 30.0, "xp": 20.0, "vxp": 20.0},
        {**base, "xf": -50.0, "vxf": 30.0, "xp": None, "vxp": None},
        {**base, "xf": -50.0, "vxf": 30.0, "xp": 60.0, "vxp": 20.0},
    ]
    pq.write_table(pa.Table.from_pylist(rows), tmp_path / "s.parquet")
    out = tmp_path / "o.parquet"
    args = ["check", str(tmp_path / "s.parquet"), "--mode", "aggressive"]
    assert main([*args, "--out", str(out)]) == 0
    assert pq.read_table(out).column("safe").to_pylist() == [False, True, True]


def test_run_metadata_marks_a_dirty_tree(tmp_path: Path) -> None:
    """A checkout with uncommitted changes to the package says so in its commit."""
    import shutil
    import subprocess

    if shutil.which("git") is None:
        pytest.skip("no git")
    repo = tmp_path / "repo"
    pkg = repo / "pkg"
    pkg.mkdir(parents=True)
    src = Path(__file__).resolve().parents[1] / "src" / "safin" / "io.py"
    (pkg / "io.py").write_text(src.read_text())
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@t", "PATH": os.environ["PATH"]}  # fmt: skip
    for cmd in (["init", "-q"], ["add", "."], ["commit", "-qm", "x"]):
        subprocess.run(["git", "-C", str(repo), *cmd], check=True, env=env)
    probe = (
        "import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('m', {str(pkg / 'io.py')!r})\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
        "print(m.git_commit())\n"
    )
    clean = subprocess.run([sys.executable, "-c", probe], capture_output=True,
                           text=True, check=True).stdout.strip()  # fmt: skip
    assert len(clean) == 40 and "+" not in clean
    (pkg / "io.py").write_text(src.read_text() + "\n# changed\n")
    dirty = subprocess.run([sys.executable, "-c", probe], capture_output=True,
                           text=True, check=True).stdout.strip()  # fmt: skip
    assert dirty == clean + "+dirty"
