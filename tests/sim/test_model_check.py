"""Replayed trajectories against the worst-case model (issue 19, point 4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safin.cli import main
from safin.sim.model_check import (
    model_excess_fields,
    trajectory_model_excess,
)
from safin.sim.scenario import parse_scenario


def _scenario(step: float, a_l: float, a_f: float) -> dict[str, object]:
    """L and F replay exact constant-acceleration motion sampled every ``step`` s."""
    t = np.arange(0.0, 3.0 + 1e-9, step)

    def traj(x0: float, v0: float, a: float) -> dict[str, object]:
        tau = np.minimum(t, v0 / -a) if a < 0 else t
        return {
            "type": "trajectory",
            "t": t.tolist(),
            "x": (x0 + v0 * tau + 0.5 * a * tau**2).tolist(),
            "vx": np.maximum(v0 + a * tau, 0.0).tolist(),
        }

    return {
        "name": f"replay-{step:g}",
        "horizon": 3.0,
        "ego": {"x": 0.0, "y": 0.0, "vx": 25.0, "vy": 0.0},
        "leader": {"x": 30.0, "vx": 25.0, "behavior": traj(30.0, 25.0, a_l)},
        "follower": {"x": -30.0, "vx": 25.0, "behavior": traj(-30.0, 25.0, a_f)},
    }


def test_sparse_samples_of_hard_braking_leave_the_model() -> None:
    """1 s samples of braking at −6: linear interpolation puts L 0.27 m per step behind
    the one-step worst case (D dt/2 − D dt²/2), 54 m/s² beyond a_x_d as an
    acceleration; F accelerating at +4 ends 0.18 m ahead."""
    sc = parse_scenario(_scenario(1.0, -6.0, 4.0))
    ex = trajectory_model_excess(sc)
    assert ex.leader_shortfall[0] == pytest.approx(0.27, abs=1e-9)
    assert ex.leader_accel[0] == pytest.approx(54.0, abs=1e-6)
    assert ex.follower_shortfall[0] == pytest.approx(0.18, abs=1e-9)
    assert bool(ex.exceeds[0])


def test_samples_on_the_simulation_grid_stay_inside() -> None:
    sc = parse_scenario(_scenario(0.1, -6.0, 4.0))
    ex = trajectory_model_excess(sc)
    assert not bool(ex.exceeds[0])
    assert model_excess_fields(sc)["model_excess_leader_m"] < 1e-9


def test_simulate_warns_and_strict_model_refuses(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "s.json"
    f.write_text(json.dumps(_scenario(1.0, -6.0, 0.0)))
    out = tmp_path / "r.json"
    args = ["simulate", str(f), "--planner", "lane-keep", "--out", str(out)]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "warning: replay-1: leader.behavior" in err and "0.27 m" in err
    assert "follower" not in err
    out.unlink()
    assert main([*args, "--strict-model"]) == 2
    err = capsys.readouterr().err
    assert "leader.behavior" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    f.write_text(json.dumps(_scenario(0.1, -6.0, 0.0)))
    assert main([*args, "--strict-model"]) == 0
    assert capsys.readouterr().err == ""


def test_realworld_rows_report_the_excess() -> None:
    from safin.experiments.realworld.evaluate import CSV_COLUMNS

    assert {"model_excess_leader_m", "model_excess_follower_m"} <= set(CSV_COLUMNS)
