"""Scenario files (docs/formats.md §1): round trip and strict validation."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safin.sim.scenario import (
    ScenarioError,
    load_scenario_file,
    parse_scenario,
    scenario_to_dict,
)

EXAMPLE: dict[str, Any] = {
    "name": "paper-figure-3",
    "dt": 0.1,
    "horizon": 10.0,
    "ego": {"x": 0.0, "y": 0.0, "vx": 30.0, "vy": 0.0},
    "leader": {"x": 10.0, "vx": 30.0, "behavior": {"type": "constant", "accel": 0.0}},
    "follower": {
        "x": -10.0,
        "vx": 30.0,
        "behavior": {"type": "idm", "mode": "aggressive", "h_s": 6.0, "t_g": 1.5},
    },
    "params": {"a_y_evasion": 2.0},
}


def test_spec_example_parses() -> None:
    sc = parse_scenario(EXAMPLE)
    assert sc.batch == 1
    assert sc.cfg.physics.a_y_evasion == 2.0
    assert sc.follower.mode[0] == 1
    assert sc.names == ("paper-figure-3",)


@pytest.mark.parametrize(
    "behavior",
    [
        {"type": "constant", "accel": -2.5},
        {"type": "idm", "mode": "cautious", "h_s": 5.5, "t_g": 1.2},
        {"type": "schedule", "times": [0.0, 2.0, 4.5], "accels": [0.0, 4.0, -1.0]},
        {
            "type": "trajectory",
            "t": [0.0, 0.1, 0.2],
            "x": [-10.0, -7.0, -4.0],
            "vx": [30.0, 30.0, 30.0],
        },
    ],
)
def test_round_trip(behavior: dict[str, Any]) -> None:
    obj = copy.deepcopy(EXAMPLE)
    obj["follower"]["behavior"] = behavior
    sc = parse_scenario(obj)
    back = scenario_to_dict(sc, 0)
    assert back["follower"]["behavior"] == behavior
    again = parse_scenario(json.loads(json.dumps(back)))
    np.testing.assert_array_equal(again.state0.to_matrix(), sc.state0.to_matrix())


def _mutate(
    path: list[str | int], value: Any = None, delete: bool = False
) -> dict[str, Any]:
    obj = copy.deepcopy(EXAMPLE)
    node: Any = obj
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return obj


BAD = [
    (["bogus"], 1, False, "bogus: unknown key"),
    (["ego", "vz"], 1.0, False, "ego.vz: unknown key"),
    (["ego", "vx"], None, True, "ego.vx: missing"),
    (["leader", "behavior"], None, True, "leader.behavior: missing"),
    (["ego", "vx"], "fast", False, "ego.vx: expected a number"),
    (["ego", "vx"], -3.0, False, "ego.vx: must be >= 0"),
    (["ego", "y"], float("nan"), False, "ego.y: must be finite"),
    (["leader", "x"], float("inf"), False, "leader.x: must be finite"),
    (["dt"], 0.0, False, "dt: must be > 0"),
    (["horizon"], -1.0, False, "horizon: must be > 0"),
    (["horizon"], 1.05, False, "horizon: must be a whole number"),
    (["params", "a_y_evasion"], -1.0, False, "params.a_y_evasion: must be > 0"),
    (["params", "warp"], 9.0, False, "params.warp: unknown constant"),
    (["params", "l_v"], -5.0, False, "params.l_v: must be > 0"),
    (
        ["leader", "behavior", "type"],
        "teleport",
        False,
        "leader.behavior.type: unknown behaviour",
    ),
    (
        ["leader", "behavior", "accel"],
        12.0,
        False,
        "leader.behavior.accel: must be <= 4",
    ),
    (["follower", "behavior", "mode"], "sleepy", False, "follower.behavior.mode"),
    (["follower", "behavior", "h_s"], 0.0, False, "follower.behavior.h_s: must be > 0"),
    (
        ["follower", "behavior", "t_g"],
        True,
        False,
        "follower.behavior.t_g: expected a number",
    ),
    (["follower", "x"], 8.0, False, "leader.x: L must be at least"),
    (["name"], 3, False, "name: expected a string"),
]


@pytest.mark.parametrize(("path", "value", "delete", "message"), BAD)
def test_bad_fields_are_named(
    path: list[str | int], value: Any, delete: bool, message: str
) -> None:
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(_mutate(path, value, delete))
    assert message in str(ei.value)
    assert "\n" not in str(ei.value)


def test_schedule_and_trajectory_validation() -> None:
    obj = _mutate(
        ["follower", "behavior"],
        {"type": "schedule", "times": [0.0, 2.0, 1.0], "accels": [0, 1, 2]},
    )
    with pytest.raises(
        ScenarioError,
        match=r"follower.behavior.times\[2\]: times must be strictly increasing",
    ):
        parse_scenario(obj)
    obj = _mutate(
        ["follower", "behavior"], {"type": "schedule", "times": [0.0], "accels": [0, 1]}
    )
    with pytest.raises(ScenarioError, match=r"follower.behavior.accels: expected 1"):
        parse_scenario(obj)
    obj = _mutate(
        ["follower", "behavior"],
        {"type": "trajectory", "t": [0.0, 0.1], "x": [0.0, 3.0], "vx": [30.0, 30.0]},
    )
    with pytest.raises(
        ScenarioError, match=r"follower.behavior.x.0.: the trajectory must start"
    ):
        parse_scenario(obj)
    obj = _mutate(
        ["follower", "behavior"],
        {"type": "trajectory", "t": [0.0, 0.1], "x": [-10.0, -7.0], "vx": [30.0, -1.0]},
    )
    with pytest.raises(ScenarioError, match=r"follower.behavior.vx\[1\]: must be >= 0"):
        parse_scenario(obj)


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    p.write_text("{not json")
    with pytest.raises(ScenarioError, match=r"s.json: not valid JSON"):
        load_scenario_file(p)
    p.write_text("[]")
    with pytest.raises(ScenarioError, match=r"s.json: scenario: expected an object"):
        load_scenario_file(p)


def test_class_sampling_uses_the_papers_ranges() -> None:
    """h_s ~ U[5, 8] m, t_g ~ U[1, 2] s, F aggressive w.p. 0.5, speeds U[25, 35] (paper)."""
    from safin.config import SimConfig
    from safin.sim.scenario import CLASSES, sample_class

    expect = {1: (4.0, 37.0), 2: (0.0, 37.0), 3: (4.0, 17.0), 4: (0.0, 17.0)}
    for c, spec in CLASSES.items():
        assert (spec.h_s, spec.t_g, spec.p_aggressive) == ((5.0, 8.0), (1.0, 2.0), 0.5)
        assert spec.a_l == (-6.0, expect[c][0]) and spec.v == (25.0, 35.0)
        assert spec.dp == spec.dp_f == (7.0, expect[c][1])
        sc = sample_class(c, 20_000, seed=2, cfg=SimConfig())
        hs, tg = sc.follower.h_s, sc.follower.t_g
        assert 5.0 <= hs.min() < 5.01 and 7.99 < hs.max() <= 8.0
        assert 1.0 <= tg.min() < 1.01 and 1.99 < tg.max() <= 2.0
        assert abs(hs.mean() - 6.5) < 0.05 and abs(tg.mean() - 1.5) < 0.02
        assert abs((sc.follower.mode == 1).mean() - 0.5) < 0.02
        s = sc.state0
        for v in (s.vx, s.vxl, s.vxf):
            assert 25.0 <= v.min() < 25.05 and 34.95 < v.max() <= 35.0
        dp, dpf = s.xl - s.x, s.x - s.xf
        top = expect[c][1]
        assert 7.0 <= dp.min() < 7.05 and top - 0.05 < dp.max() <= top
        assert 7.0 <= dpf.min() < 7.05 and top - 0.05 < dpf.max() <= top
