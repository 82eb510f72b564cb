"""Every command exits 2 with one line when an optional dependency is missing.

Each case runs the CLI in a fresh interpreter whose import system refuses the
dependency (as if it were not installed), so nothing already imported hides it.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import REPO

RAY_CORE_LOG = re.compile(r"^\[\d{4}-\d\d-\d\d [\d:,]+ [DIWEF] \d+ \d+\] \S+:\d+: ")
"""A line of Ray's C++ logger: ``[2026-12-24 06:37:18,324 W 20086 20091] file.h:153: ...``."""

EXAMPLE = str(REPO / "examples" / "paper-figure-3.json")

BLOCKER = r"""
import importlib.abc, sys
BLOCKED = set(sys.argv[1].split(","))
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Block())
from safin.cli import main
sys.exit(main(sys.argv[2:]))
"""


def run_without(
    blocked: str, args: list[str], cwd: Path, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"), OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-c", BLOCKER, blocked, *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=timeout,
        check=False,
    )


@pytest.mark.parametrize(
    ("blocked", "args", "words"),
    [
        (
            "onnxruntime",
            ["simulate", EXAMPLE, "--planner", "onnx:m.onnx"],
            "onnxruntime",
        ),
        (
            "onnxruntime",
            ["simulate", EXAMPLE, "--planner", "safin:onnx:m.onnx"],
            "onnxruntime",
        ),
        ("onnx", ["export", "onnx", "m.onnx"], "onnx"),
        (
            "ray",
            [
                "reproduce",
                "table1",
                "--n",
                "4",
                "--backend",
                "ray",
                "--out",
                "t1",
                "--quiet",
            ],
            "Ray",
        ),
        (
            "ray",
            [
                "synthesize",
                "planner-data",
                "--n-sims",
                "4",
                "--backend",
                "ray",
                "--out",
                "pd",
            ],
            "ray",
        ),
        ("torch", ["train", "planners", "--data", "."], "PyTorch"),
        ("libsumo", ["cosim", "sumo", "--backend", "libsumo", "--n", "1"], "libsumo"),
        ("traci", ["cosim", "sumo", "--n", "1"], "SUMO"),
    ],
)
def test_missing_dependency_exit_2_one_line(
    tmp_path: Path, blocked: str, args: list[str], words: str
) -> None:
    r = run_without(blocked, args, tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("safin: error:")
    assert words in lines[0]
    assert "pip install" in lines[0] or "not installed" in lines[0]
    assert "Traceback" not in r.stderr


def test_message_names_the_extra_for_each_optional_dependency() -> None:
    from safin.cli import OPTIONAL_DEPENDENCIES, missing_dependency_message

    for mod in ("onnxruntime", "libsumo", "ray", "torch", "highway_env", "gymnasium"):
        assert mod in OPTIONAL_DEPENDENCIES
        msg = missing_dependency_message(ModuleNotFoundError("x", name=f"{mod}.sub"))
        assert msg is not None
        assert f"safin[{OPTIONAL_DEPENDENCIES[mod][1]}]" in msg
    # anything else is a bug, not a missing extra: it is not swallowed
    assert missing_dependency_message(ModuleNotFoundError("x", name="numpyy")) is None


def test_highway_and_gymnasium_missing_are_named(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "try:\n"
        "    from safin.integrations.highway_env import make_highway_env\n"
        "    make_highway_env()\n"
        "except ImportError as e:\n"
        "    from safin.cli import missing_dependency_message\n"
        "    print(missing_dependency_message(e)); sys.exit(3)\n"
    )
    blocker = BLOCKER.split("from safin.cli")[0]
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"), OMP_NUM_THREADS="1")
    for blocked, name in (("highway_env", "highway-env"), ("gymnasium", "gymnasium")):
        r = subprocess.run(
            [sys.executable, "-c", blocker + code, blocked],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            env=env,
            timeout=120,
            check=False,
        )
        assert r.returncode == 3, r.stderr
        assert name in r.stdout and "pip install" in r.stdout


def test_unreachable_ray_address_gives_up_in_one_line(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    args = [
        "reproduce",
        "table1",
        "--n",
        "4",
        "--backend",
        "ray",
        "--out",
        "t1",
        "--quiet",
    ]
    # nothing listens on port 1: refused at once
    t0 = time.monotonic()
    r = run_without("nothing", [*args, "--address", "127.0.0.1:1"], tmp_path)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "127.0.0.1:1" in r.stderr
    assert time.monotonic() - t0 < 30
    # no cluster to find for "auto"
    r = run_without("nothing", [*args, "--address", "auto"], tmp_path)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_sigterm_stops_a_run_like_ctrl_c(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"), OMP_NUM_THREADS="1")
    p = subprocess.Popen(
        [sys.executable, "-m", "safin", "verify", "--n", "200000", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        env=env,
    )
    time.sleep(4)
    p.terminate()
    _, err = p.communicate(timeout=30)
    assert p.returncode == 143, err
    assert err.strip().splitlines() == [
        "safin: terminated (completed work is kept; rerun to resume)"
    ]


def test_sigterm_stops_a_hanging_ray_connection(tmp_path: Path) -> None:
    """An address that accepts TCP but never answers as Ray: SIGTERM ends the wait."""
    pytest.importorskip("ray")
    env = dict(
        os.environ,
        PYTHONPATH=str(REPO / "src"),
        OMP_NUM_THREADS="1",
        SAFIN_RAY_TIMEOUT="60",
    )
    args = ["reproduce", "table1", "--n", "4", "--backend", "ray", "--quiet"]
    t0 = time.monotonic()
    p = subprocess.Popen(
        [sys.executable, "-m", "safin", *args, "--address", "10.255.255.1:6379"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        env=env,
    )
    time.sleep(4)
    p.terminate()
    _, err = p.communicate(timeout=30)
    # Where the address is unreachable at once the command has already given up
    # (exit 2); otherwise SIGTERM stops the wait (143). Either way: one line of
    # safin's own, fast. Ray's C++ core can still log a connection warning of its own
    # ("[date time W pid tid] rpc_client.h:...") from a thread safin cannot silence
    # (it does not write through file descriptor 2): 1 run in 6 locally.
    assert p.returncode in (2, 143), err
    ours = [ln for ln in err.strip().splitlines() if not RAY_CORE_LOG.match(ln)]
    assert len(ours) == 1 and ours[0].startswith("safin: "), err
    assert time.monotonic() - t0 < 30
