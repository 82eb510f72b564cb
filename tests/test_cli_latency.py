"""The world's latency and perception errors on the command line (--params, --noise)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from safin.cli import main

HEADER = "x,y,vx,vy,xl,vxl,xf,vxf"
WORLD = '{"latency": 0.2, "err_x": 0.5, "err_v": 0.5}'


def _scenario(tmp_path: Path) -> Path:
    p = tmp_path / "s.json"
    p.write_text(
        json.dumps(
            {
                "name": "t",
                "horizon": 2.0,
                "ego": {"x": 0, "y": 0, "vx": 25, "vy": 0},
                "leader": {
                    "x": 20,
                    "vx": 25,
                    "behavior": {"type": "constant", "accel": 0},
                },
                "follower": {
                    "x": -20,
                    "vx": 25,
                    "behavior": {"type": "constant", "accel": 0},
                },
            }
        )
    )
    return p


def _commands(tmp_path: Path) -> dict[str, list[str]]:
    st = tmp_path / "st.csv"
    st.write_text(HEADER + "\n0,1.0,30,0.5,15,30,-15,30\n")
    scen = _scenario(tmp_path)
    return {
        "simulate": ["simulate", str(scen)],
        "check": [
            "check",
            str(st),
            "--mode",
            "aggressive",
            "--out",
            str(tmp_path / "o.csv"),
        ],
        "verify": ["verify", "--n", "10"],
        "reproduce": ["reproduce", "table1", "--n", "10", "--out", str(tmp_path / "r")],
        "falsify": ["falsify", "--budget", "8", "--out", str(tmp_path / "f")],
    }


@pytest.mark.parametrize("cmd", ["simulate", "check", "verify", "reproduce", "falsify"])
@pytest.mark.parametrize(
    ("params", "field"),
    [
        ('{"latency": -0.1}', "params.latency: must be >= 0"),
        ('{"err_x": -1}', "params.err_x: must be >= 0"),
        ('{"err_v": -0.5}', "params.err_v: must be >= 0"),
        ('{"err_a": -2}', "params.err_a: must be >= 0"),
    ],
)
def test_negative_latency_or_bound_exits_2_naming_the_field(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    cmd: str,
    params: str,
    field: str,
) -> None:
    argv = _commands(tmp_path)[cmd]
    assert main([*argv, "--params", params]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]


@pytest.mark.parametrize("cmd", ["simulate", "check", "reproduce", "falsify"])
def test_latency_off_the_step_grid_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], cmd: str
) -> None:
    argv = _commands(tmp_path)[cmd]
    assert main([*argv, "--params", '{"latency": 0.25}']) == 2
    assert "params.latency: must be a multiple" in capsys.readouterr().err


@pytest.mark.parametrize("noise", ["none", "uniform", "bias", "adversarial"])
def test_simulate_in_the_world(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], noise: str
) -> None:
    scen = _scenario(tmp_path)
    out = tmp_path / "r.json"
    args = [
        "simulate",
        str(scen),
        "--params",
        WORLD,
        "--noise",
        noise,
        "--out",
        str(out),
    ]
    assert main([*args, "--planner", "safin", "--assess", "aggressive"]) == 0
    assert json.loads(out.read_text())["collided"] is False
    assert main([*args, "--planner", "safin-nominal", "--force"]) == 0


def test_check_reads_the_committed_commands(tmp_path: Path) -> None:
    st = tmp_path / "st.csv"
    cols = "ax_1,ay_1,ax_2,ay_2"
    # the same measured state, with calm and with hard committed accelerations
    base = "0,1.2,25,0.5,{xl},20,-40,20"
    rows = []
    for xl in [6.0 + 0.25 * i for i in range(60)]:
        rows.append(base.format(xl=xl) + ",0,0,0,0")
        rows.append(base.format(xl=xl) + ",4,0,4,0")
    st.write_text(f"{HEADER},{cols}\n" + "\n".join(rows) + "\n")
    out = tmp_path / "o.csv"
    args = [
        "check",
        str(st),
        "--mode",
        "aggressive",
        "--out",
        str(out),
        "--params",
        WORLD,
    ]
    assert main(args) == 0
    got = [r["safe"] for r in csv.DictReader(out.read_text().splitlines())]
    calm, hard = got[0::2], got[1::2]
    assert all(h <= c for c, h in zip(calm, hard, strict=True))
    assert calm != hard  # the committed accelerations matter somewhere
    # a partial set of committed columns is refused, naming the missing one
    st.write_text(f"{HEADER},ax_1\n" + base.format(xl=20.0) + ",0\n")
    assert main(args) == 2


def test_check_without_committed_columns_assumes_zero_commands(tmp_path: Path) -> None:
    st = tmp_path / "st.csv"
    st.write_text(HEADER + "\n0,1.0,30,0.5,15,30,-15,30\n0,2.5,30,1,6,20,-8,34\n")
    out = tmp_path / "o.csv"
    assert (
        main(
            [
                "check",
                str(st),
                "--mode",
                "aggressive",
                "--out",
                str(out),
                "--params",
                WORLD,
            ]
        )
        == 0
    )
    assert [r["safe"] for r in csv.DictReader(out.read_text().splitlines())] == [
        "1",
        "0",
    ]


def test_falsify_searches_the_errors(tmp_path: Path) -> None:
    out = tmp_path / "f"
    argv = ["falsify", "--planner", "safin", "--assess", "aggressive", "--budget", "16",
            "--population", "8", "--out", str(out), "--params", WORLD, "--quiet"]  # fmt: skip
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["collisions_found"] == 0
    assert s["params"] == {"latency": 0.2, "err_v": 0.5, "err_x": 0.5}
    assert len(s["worst"][0]["errors_in_bounds_units"]["segments"]) == 2


def test_reproduce_robustness_resumes(tmp_path: Path) -> None:
    out = tmp_path / "rob"
    argv = ["reproduce", "robustness", "--n", "16", "--classes", "1", "--latencies", "0,0.2",
            "--errors", "0", "--out", str(out), "--jobs", "1", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    rows = list(csv.DictReader((out / "robustness.csv").read_text().splitlines()))
    assert [(r["latency"], r["err"]) for r in rows] == [("0", "0"), ("0.2", "0")]
    assert (out / "robustness.png").stat().st_size > 0
    argv[argv.index("--errors") + 1] = "0.5"
    argv[argv.index("--latencies") + 1] = "0"
    assert main(argv) == 0  # a second invocation adds its cell to the same table
    rows = list(csv.DictReader((out / "robustness.csv").read_text().splitlines()))
    assert len(rows) == 3


def test_check_judges_the_own_leader_in_the_box(tmp_path: Path) -> None:
    """The optional P columns with latency and errors: P's lower corner counts (a P
    that is just safe when exact is unsafe 0.5 m and 0.5 m/s worse), and a row
    with empty P cells has no P."""
    st = tmp_path / "st.csv"
    rows = [f"0,0,20,0,80,30,-80,10,{5.0 + 0.05 * i},20" for i in range(400)]
    rows.append("0,0,20,0,80,30,-80,10,,")
    st.write_text(f"{HEADER},xp,vxp\n" + "\n".join(rows) + "\n")
    got = {}
    for name, params in (("exact", "{}"), ("world", WORLD)):
        out = tmp_path / f"{name}.csv"
        args = ["check", str(st), "--mode", "aggressive", "--out", str(out),
                "--params", params]  # fmt: skip
        assert main(args) == 0
        got[name] = [r["safe"] for r in csv.DictReader(out.read_text().splitlines())]
    exact, world = got["exact"][:-1], got["world"][:-1]
    assert got["exact"][-1] == got["world"][-1] == "1"  # no P: nothing ahead
    assert all(w <= e for e, w in zip(exact, world, strict=True))
    assert exact.index("1") < world.index("1")  # the box needs a larger P gap
    assert "0" in world and "1" in world


def test_falsify_with_p_searches_p_errors_too(tmp_path: Path) -> None:
    out = tmp_path / "f"
    argv = ["falsify", "--planner", "safin", "--assess", "aggressive", "--budget", "16",
            "--population", "8", "--out", str(out), "--params", WORLD, "--with-p",
            "--quiet"]  # fmt: skip
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["collisions_found"] == 0
    e = s["worst"][0]["errors_in_bounds_units"]
    assert e["channels"][-2:] == ["xp", "vxp"]
    assert all(len(seg) == 8 for seg in e["segments"])
