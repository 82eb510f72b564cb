"""scripts/results.sh: the script that re-runs every weight-dependent result.

Its end-to-end run (SCALE=small, every step) takes minutes, so it is not part of the
suite; these checks catch what breaks it without running it.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

from safin.experiments.table1 import METHODS
from safin.planners.registry import PLANNER_CHOICES

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "results.sh"


def test_the_script_parses() -> None:
    r = subprocess.run(
        ["bash", "-n", str(SCRIPT)], check=False, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize(
    ("var", "value", "msg"),
    [
        ("SCALE", "huge", "SCALE: expected full or small, got 'huge'"),
        ("PARTS", "table1,tabel2", "PARTS: unknown part 'tabel2'"),
    ],
)
def test_a_bad_setting_is_refused(var: str, value: str, msg: str) -> None:
    env = {**os.environ, var: value, "OUT": "/nonexistent/never-made"}
    r = subprocess.run(
        ["bash", str(SCRIPT)], check=False, env=env, capture_output=True, text=True
    )
    assert r.returncode == 2
    assert msg in r.stderr


def test_every_method_and_planner_it_names_exists() -> None:
    text = SCRIPT.read_text()
    (methods,) = re.findall(r"^\s*NN_METHODS=(\S+)$", text, flags=re.MULTILINE)
    table1 = set(methods.split(",")) | {"rss", "cbf"}
    assert table1 <= set(METHODS), table1 - set(METHODS)
    planners = set(re.findall(r"--planner ([a-z][\w-]*)", text))
    planners |= {pa.split(":")[0] for pa in re.findall(r"\b(\w+:learned)\b", text)}
    planners |= {"safin-nominal", "rss", "mobil", "cbf", "nn"}
    assert planners <= set(PLANNER_CHOICES), planners - set(PLANNER_CHOICES)


def test_every_part_it_lists_is_a_step_and_every_step_is_listed() -> None:
    text = SCRIPT.read_text()
    (listed,) = re.findall(r"^ALL_PARTS=(\S+)$", text, flags=re.MULTILINE)
    used = set(re.findall(r"\bpart ([a-z][\w-]*)(?:;| \|\| | &&)", text))
    assert set(listed.split(",")) == used
