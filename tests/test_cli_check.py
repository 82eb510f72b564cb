"""`safin check` and `safin verify` in-process (SPEC 11.2)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from safin.cli import main

HEADER = "x,y,vx,vy,xl,vxl,xf,vxf\n"


def test_check_writes_verdicts(tmp_path: Path) -> None:
    st = tmp_path / "s.csv"
    # A comfortable state, and E astride the border with L 6 m ahead and F 8 m behind.
    st.write_text(HEADER + "0,1.0,30,0.5,15,30,-15,30\n0,2.5,30,1,6,20,-8,34\n")
    out = tmp_path / "o.csv"
    assert main(["check", str(st), "--mode", "aggressive", "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert [r["safe"] for r in rows] == ["1", "0"]
    assert float(rows[0]["margin"]) > 0 > float(rows[1]["margin"])
    assert rows[1]["t2"] == ""
    # A lower evasion limit takes longer to get out: t_yf grows.
    out2 = tmp_path / "o2.csv"
    args = ["check", str(st), "--mode", "aggressive", "--out", str(out2)]
    assert main([*args, "--params", '{"a_y_evasion": 1.0}']) == 0
    rows2 = list(csv.DictReader(out2.read_text().splitlines()))
    assert float(rows2[0]["t_yf"]) > float(rows[0]["t_yf"])


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("x,y,vx\n1,2,3\n", "missing column(s) vy"),
        (HEADER + "0,1,30,0,15,30,-15\n", "s.csv:2: expected 8 values"),
        (
            HEADER + "0,1,30,0,15,30,-15,30\n0,1,abc,0,15,30,-15,30\n",
            "s.csv:3: column vx: not a number",
        ),
        (HEADER + "0,nan,30,0,15,30,-15,30\n", "s.csv:2: column y: must be finite"),
        (
            HEADER + "0,1,30,0,15,-3,-15,30\n",
            "s.csv:2: column vxl: speeds must be >= 0",
        ),
        ("", "empty file"),
    ],
)
def test_check_bad_rows(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], body: str, message: str
) -> None:
    st = tmp_path / "s.csv"
    st.write_text(body)
    out = tmp_path / "o.csv"
    assert main(["check", str(st), "--mode", "aggressive", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_check_bad_params(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    st = tmp_path / "s.csv"
    st.write_text(HEADER + "0,1,30,0,15,30,-15,30\n")
    out = tmp_path / "o.csv"
    for params, msg in (
        ('{"warp": 1}', "params.warp: unknown constant"),
        ("{oops", "--params: not valid JSON"),
        ('{"a_y_evasion": -1}', "params.a_y_evasion: must be > 0"),
    ):
        assert (
            main(
                [
                    "check",
                    str(st),
                    "--mode",
                    "cautious",
                    "--out",
                    str(out),
                    "--params",
                    params,
                ]
            )
            == 2
        )
        assert msg in capsys.readouterr().err
    assert not out.exists()


def test_verify_reports_zero_false_safe(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["verify", "--n", "400", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "exact" in out and "paper-faithful" in out


def test_check_with_own_leader_columns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Optional xp, vxp columns add an own-lane leader P; empty cells: no P."""
    st = tmp_path / "s.csv"
    # E in its lane at 30 m/s; P 20 m ahead at 20 m/s is too close to brake behind.
    st.write_text(
        "x,y,vx,vy,xl,vxl,xf,vxf,xp,vxp\n"
        "0,0,30,0,50,30,-50,30,20,20\n0,0,30,0,50,30,-50,30,,\n"
        "0,0,30,0,50,30,-50,30,60,20\n"
    )
    out = tmp_path / "o.csv"
    assert main(["check", str(st), "--mode", "aggressive", "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert [r["safe"] for r in rows] == ["0", "1", "1"]
    assert rows[1]["margin"] == "inf"
    bad = tmp_path / "b.csv"
    bad.write_text("x,y,vx,vy,xl,vxl,xf,vxf,xp,vxp\n0,0,30,0,50,30,-50,30,20,-1\n")
    assert main(["check", str(bad), "--mode", "aggressive", "--out", str(out)]) == 2
    assert "column vxp" in capsys.readouterr().err
    bad.write_text("x,y,vx,vy,xl,vxl,xf,vxf,xp\n0,0,30,0,50,30,-50,30,20\n")
    assert main(["check", str(bad), "--mode", "aggressive", "--out", str(out)]) == 2
    assert "xp and vxp" in capsys.readouterr().err
