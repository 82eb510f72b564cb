"""The CLI in-process: simulate (docs/formats.md §2) and bad input (exit 2, one line, nothing written)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safin.cli import main
from tests.sim.test_scenario import EXAMPLE


def _write(tmp_path: Path, obj: object, name: str = "s.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(obj))
    return p


def test_simulate_writes_result_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sc = _write(tmp_path, EXAMPLE)
    out, fig = tmp_path / "r.json", tmp_path / "f.png"
    assert (
        main(
            [
                "simulate",
                str(sc),
                "--planner",
                "feedback",
                "--out",
                str(out),
                "--plot",
                str(fig),
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    for key in (
        "collided",
        "collision_time",
        "success",
        "lane_change_time",
        "final_y",
        "t",
    ):
        assert key in r
    for key in ("x", "y", "vx", "vy", "ax", "ay"):
        assert len(r["ego"][key]) == len(r["t"]) == 101
    for role in ("leader", "follower"):
        assert len(r[role]["x"]) == len(r[role]["vx"]) == 101
    assert fig.stat().st_size > 10_000
    assert "paper-figure-3" in capsys.readouterr().out


def test_simulate_batch_in_order(tmp_path: Path) -> None:
    lines = []
    for i, ax in enumerate([-2.0, 0.0, 1.0]):
        obj = json.loads(json.dumps(EXAMPLE))
        obj["name"] = f"s{i}"
        obj["leader"]["behavior"]["accel"] = ax
        if i == 1:
            obj["params"] = {
                "a_y_evasion": 1.0
            }  # a different config group in the middle
        lines.append(json.dumps(obj))
    p = tmp_path / "b.jsonl"
    p.write_text("\n".join(lines) + "\n")
    out = tmp_path / "r.jsonl"
    assert (
        main(
            ["simulate", "--batch", str(p), "--planner", "lane-keep", "--out", str(out)]
        )
        == 0
    )
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["name"] for r in rows] == ["s0", "s1", "s2"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["simulate"], "give SCENARIO.json or --batch"),
        (["simulate", "{sc}", "--planner", "warp"], "--planner: expected one of"),
        (["simulate", "{sc}", "--assess", "psychic"], "invalid choice"),
        (["simulate", "{sc}", "--frobnicate"], "unrecognized arguments"),
        (["simulate", "{missing}"], "cannot read"),
        (["simulate", "{bad}"], "ego.vx: must be >= 0"),
        (["simulate", "{nan}"], "ego.y: must be finite"),
        (["simulate", "--batch", "{badbatch}"], "b.jsonl:2: ego: expected an object"),
        (["bogus-command"], "invalid choice"),
    ],
)
def test_bad_input_exit_2_one_line_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    good = _write(tmp_path, EXAMPLE)
    bad_obj = json.loads(json.dumps(EXAMPLE))
    bad_obj["ego"]["vx"] = -1
    bad = _write(tmp_path, bad_obj, "bad.json")
    nan = tmp_path / "nan.json"
    nan.write_text(json.dumps(EXAMPLE).replace('"y": 0.0', '"y": NaN', 1))
    badbatch = tmp_path / "b.jsonl"
    badbatch.write_text(
        json.dumps(EXAMPLE) + "\n" + json.dumps({**EXAMPLE, "ego": 3}) + "\n"
    )
    subs = {
        "{sc}": str(good),
        "{missing}": str(tmp_path / "nope.json"),
        "{bad}": str(bad),
        "{nan}": str(nan),
        "{badbatch}": str(badbatch),
    }
    out = tmp_path / "out.json"
    argv = [subs.get(a, a) for a in args]
    if argv and argv[0] == "simulate":
        argv += ["--out", str(out)]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()
