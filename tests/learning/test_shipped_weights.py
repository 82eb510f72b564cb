"""Provenance of the shipped weights: every JSON names its training commit and the
content fingerprint of its data, and the planners' data is the committed manifest's."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "src" / "safin" / "data"
PLANNERS = ("planner_al_x", "planner_al_y", "planner_x", "planner_y")
ASSESSORS = ("assessor", "assessor_wide")


def meta(name: str) -> dict:
    return json.loads((DATA / f"{name}.json").read_text())


@pytest.mark.parametrize("name", PLANNERS + ASSESSORS)
def test_every_shipped_network_records_its_commit_and_data(name: str) -> None:
    m = meta(name)
    assert re.fullmatch(r"[0-9a-f]{40}", m.get("commit") or ""), (
        f"{name}: no training commit"
    )
    assert re.fullmatch(r"[0-9a-f]{64}", m["data"]["fingerprint_sha256"])
    assert m["metrics"]["epochs_run"] > m["metrics"]["best_epoch"], (
        f"{name} stopped at its epoch cap, not at its early stop"
    )
    assert m["config"]["epochs"] > m["metrics"]["epochs_run"]


@pytest.mark.parametrize("name", PLANNERS)
def test_the_planners_were_trained_on_the_committed_planner_data(name: str) -> None:
    from safin.learning.synthesize import data_fingerprint

    manifest = json.loads((ROOT / "results" / "planner_data_manifest.json").read_text())
    assert all("sha256" in e for e in manifest["shards"])  # a content fingerprint
    fp = data_fingerprint(manifest["shards"])
    assert manifest["fingerprint_sha256"] == fp
    m = meta(name)
    assert m["data"]["fingerprint_sha256"] == fp
    assert m["data"]["rows"] == manifest["rows"]
