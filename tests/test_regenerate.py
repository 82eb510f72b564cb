"""scripts/regenerate.sh end to end on a small scale: every shipped weight file is made."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "regenerate.sh"
STEMS = (
    "planner_al_x",
    "planner_al_y",
    "planner_x",
    "planner_y",
    "assessor",
    "assessor_wide",
)


def _run(work: Path, dest: Path) -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "SCALE": "small",
        "WORK": str(work),
        "DEST": str(dest),
        "PYTHON": sys.executable,
        "JOBS": "1",
        "OMP_NUM_THREADS": "1",
    }
    return subprocess.run(
        ["bash", str(SCRIPT)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


def test_regenerate_small_scale_end_to_end(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from safin.learning.synthesize import data_fingerprint
    from safin.planners.neural import NNPlanner

    work, dest = tmp_path / "work", tmp_path / "data"
    r = _run(work, dest)
    assert r.returncode == 0, r.stderr[-2000:]
    shipped = ROOT / "src" / "safin" / "data"
    for stem in STEMS:
        assert (shipped / f"{stem}.safetensors").is_file()  # the set the package ships
        meta = json.loads((dest / f"{stem}.json").read_text())
        assert (dest / f"{stem}.safetensors").stat().st_size > 0
        assert meta["name"] == stem and "commit" in meta
    # the planners record the content fingerprint of the data they were trained on
    manifest = json.loads((work / "planner" / "manifest.json").read_text())
    assert manifest["complete"] and all("sha256" in e for e in manifest["shards"])
    fp = data_fingerprint(manifest["shards"])
    for stem in STEMS[:4]:
        meta = json.loads((dest / f"{stem}.json").read_text())
        assert meta["data"]["fingerprint_sha256"] == fp
    assert json.loads((dest / "planner_x.json").read_text())["inputs"][-1] == "v_xf"
    assert json.loads((dest / "planner_al_y.json").read_text())["config"]["hidden"] == [
        32,
        32,
    ]
    NNPlanner(dest / "planner_x.safetensors", dest / "planner_y.safetensors")
    # resumable: a second run redoes nothing and leaves the weights as they are
    before = {p.name: p.read_bytes() for p in dest.iterdir()}
    again = _run(work, dest)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "training into" not in again.stderr
    assert {p.name: p.read_bytes() for p in dest.iterdir()} == before


def test_regenerate_refuses_an_unknown_scale(tmp_path: Path) -> None:
    env = {**os.environ, "SCALE": "huge", "WORK": str(tmp_path)}
    r = subprocess.run(
        ["bash", str(SCRIPT)], env=env, capture_output=True, text=True, check=False
    )
    assert r.returncode == 2 and "SCALE" in r.stderr
