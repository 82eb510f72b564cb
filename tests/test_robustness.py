"""Robustness (issue 8): bad input on every command, corrupted files, determinism, no pickle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safin.cli import main
from safin.experiments.table1 import run_chunk

BAD_COMMANDS = [
    (["reproduce", "table1", "--n", "0"], "expected a positive integer"),
    (["reproduce", "table1", "--n", "-5"], "expected a positive integer"),
    (["reproduce", "table1", "--classes", "7"], "--classes: expected values in 1-5"),
    (["reproduce", "table1", "--methods", "teleport"], "--methods: unknown method"),
    (
        ["reproduce", "table1", "--a-y-evasion", "nan"],
        "--a-y-evasion: must be positive",
    ),
    (["reproduce", "table1", "--backend", "mars"], "invalid choice"),
    (["reproduce", "realworld"], "--data DIR is required"),
    (["reproduce", "realworld", "--data", "{missing}"], "is not a directory"),
    (["reproduce", "nonsense"], "invalid choice"),
    (["reproduce", "ceiling", "--classes", "7"], "--classes: expected values in 1-5"),
    (["reproduce", "ceiling", "--table1", "{missing}"], "is not a directory"),
    (
        ["synthesize", "planner-data", "--n-sims", "0", "--out", "{out}"],
        "expected a positive integer",
    ),
    (
        [
            "synthesize",
            "planner-data",
            "--n-sims",
            "8",
            "--shard-sims",
            "6",
            "--out",
            "{out}",
        ],
        "multiple of 4",
    ),
    (
        [
            "synthesize",
            "planner-data",
            "--n-sims",
            "8",
            "--planner",
            "warp",
            "--out",
            "{out}",
        ],
        "--planner: expected one of",
    ),
    (
        [
            "synthesize",
            "assessor-data",
            "--n",
            "10",
            "--dp-range",
            "40,5",
            "--out",
            "{out}",
        ],
        "--dp-range: need finite lo <= hi",
    ),
    (
        [
            "synthesize",
            "assessor-data",
            "--n",
            "10",
            "--v-range",
            "x",
            "--out",
            "{out}",
        ],
        "--v-range: expected comma-separated numbers",
    ),
    (["train", "planners", "--data", "{missing}"], "is not a directory"),
    (
        ["train", "planners", "--data", "{emptydir}", "--out", "{out}"],
        "no Parquet shards",
    ),
    (["verify", "--n", "0"], "expected a positive integer"),
    (["simulate", "{scenario}", "--planner", "onnx:{missing}"], "missing.onnx"),
    (["export", "onnx", "{emptydir}"], "is a directory"),
]


@pytest.mark.parametrize(("args", "message"), BAD_COMMANDS)
def test_every_command_rejects_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    from tests.sim.test_scenario import EXAMPLE

    scenario = tmp_path / "s.json"
    scenario.write_text(json.dumps(EXAMPLE))
    (tmp_path / "empty").mkdir()
    subs = {
        "{missing}": str(tmp_path / "missing.onnx"),
        "{out}": str(tmp_path / "out"),
        "{emptydir}": str(tmp_path / "empty"),
        "{scenario}": str(scenario),
    }
    argv = [
        subs.get(a, a).replace("{missing}", str(tmp_path / "missing")) for a in args
    ]
    argv = [a.replace("onnx:{missing}", "") for a in argv]
    if "onnx:" in args[-1]:
        argv[-1] = "onnx:" + str(tmp_path / "missing.onnx")
    if argv[0] == "reproduce" and "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err, err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.csv"))


def test_same_seed_bit_identical_chunks() -> None:
    a, _ = run_chunk(3, "feedback", 2.0, 5, 0, 300)
    b, _ = run_chunk(3, "feedback", 2.0, 5, 0, 300)
    assert a == b
    c, _ = run_chunk(3, "feedback", 2.0, 6, 0, 300)
    assert a != c


def test_chunk_files_never_need_pickle(tmp_path: Path) -> None:
    data, _ = run_chunk(1, "lane-keep", 2.0, 0, 0, 50)
    p = tmp_path / "c.npz"
    p.write_bytes(data)
    with np.load(p, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_truncated_chunk_file_is_named(tmp_path: Path) -> None:
    from safin.experiments.table1 import Table1Config, run_table1

    cfg = Table1Config(n=200, classes=(1,), methods=("lane-keep",), chunk=100, jobs=1)
    run_table1(cfg, tmp_path, progress=False)
    chunk = next((tmp_path / "parts").rglob("chunk00001-*.npz"))
    chunk.write_bytes(chunk.read_bytes()[:40])
    with pytest.raises(ValueError, match=r"chunk00001-n100.npz: unreadable chunk file"):
        run_table1(cfg, tmp_path, progress=False)


def test_no_unrestricted_pickle_in_the_package() -> None:
    src = Path(__file__).resolve().parents[1] / "src" / "safin"
    for f in src.rglob("*.py"):
        text = f.read_text()
        assert "pickle.load" not in text, f
        assert "allow_pickle=True" not in text, f
        for line in text.splitlines():
            if "torch.load(" in line:
                assert "weights_only=True" in line, (f, line)
