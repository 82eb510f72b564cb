"""The own-lane leader P in the state, scenario files, the sampler and the rollout."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safin.config import SimConfig
from safin.sim.behavior import Behavior
from safin.sim.rollout import COLLIDED_OWN_LEADER, rollout
from safin.sim.scenario import (
    ScenarioBatch,
    ScenarioError,
    parse_scenario,
    sample_class,
    scenario_to_dict,
)
from safin.sim.state import Observation, TrafficState

SCEN: dict[str, Any] = {
    "name": "p",
    "ego": {"x": 0.0, "y": 0.0, "vx": 30.0, "vy": 0.0},
    "leader": {"x": 12.0, "vx": 28.0, "behavior": {"type": "constant", "accel": -2}},
    "follower": {
        "x": -12.0, "vx": 30.0,
        "behavior": {"type": "idm", "mode": "aggressive", "h_s": 6, "t_g": 1.5},
    },
    "own_leader": {
        "x": 30.0, "vx": 30.0,
        "behavior": {"type": "schedule", "times": [0, 1.0, 4.0], "accels": [0, -6, 0]},
    },
}  # fmt: skip


def _lane_keep(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
    n = obs.state.batch
    return np.zeros(n), np.zeros(n)


def test_parse_and_round_trip() -> None:
    sc = parse_scenario(SCEN)
    assert sc.own_leader is not None
    assert sc.state0.xp is not None
    assert sc.state0.xp.tolist() == [30.0]
    assert sc.state0.p_mask().tolist() == [True]
    d = scenario_to_dict(sc, 0)
    assert d["own_leader"] == SCEN["own_leader"] | {
        "behavior": {"type": "schedule", "times": [0.0, 1.0, 4.0],
                     "accels": [0.0, -6.0, 0.0]},
    }  # fmt: skip
    again = parse_scenario(json.loads(json.dumps(d)))
    assert again.state0.xp is not None
    assert again.state0.xp.tolist() == [30.0]
    # Without the key: no P fields at all.
    plain = {k: v for k, v in SCEN.items() if k != "own_leader"}
    sc0 = parse_scenario(plain)
    assert sc0.own_leader is None
    assert sc0.state0.xp is None
    assert "own_leader" not in scenario_to_dict(sc0, 0)


@pytest.mark.parametrize("behavior", [
    {"type": "constant", "accel": -3.0},
    {"type": "idm", "mode": "aggressive", "h_s": 2.0, "t_g": 1.0, "v_m": 20.0},
    {"type": "trajectory", "t": [0, 5, 10], "x": [30, 150, 250], "vx": [30, 18, 20]},
])  # fmt: skip
def test_every_behaviour_of_l_drives_p(behavior: dict[str, Any]) -> None:
    obj = copy.deepcopy(SCEN)
    obj["own_leader"]["behavior"] = behavior
    obj["ego"]["vx"] = 5.0  # far behind P: no collision freezes the run
    sc = parse_scenario(obj)
    res = rollout(_lane_keep, sc, record=True)
    assert res.traj is not None
    assert res.traj.ap is not None
    xp = res.traj.states["xp"][:, 0]
    if behavior["type"] == "trajectory":
        assert xp[50] == pytest.approx(150.0)
    elif behavior["type"] == "constant":
        assert res.traj.states["vxp"][10, 0] == pytest.approx(27.0)
    else:  # IDM on a free road towards v_m = 20 m/s
        assert res.traj.states["vxp"][-1, 0] < 22.0


@pytest.mark.parametrize(("change", "field"), [
    ({"own_leader": {"x": 3.0, "vx": 30.0,
                     "behavior": {"type": "constant", "accel": 0}}}, "own_leader.x"),
    ({"own_leader": {"x": 30.0, "vx": -1.0,
                     "behavior": {"type": "constant", "accel": 0}}}, "own_leader.vx"),
    ({"own_leader": {"x": 30.0, "vx": 30.0}}, "own_leader.behavior"),
    ({"own_leader": {"x": 30.0, "vx": 30.0, "y": 0,
                     "behavior": {"type": "constant", "accel": 0}}}, "own_leader.y"),
    ({"own_leader": {"x": 30.0, "vx": 30.0,
                     "behavior": {"type": "constant", "accel": -9}}},
     "own_leader.behavior.accel"),
    ({"own_leader": {"x": 30.0, "vx": 30.0,
                     "behavior": {"type": "idm", "mode": "cautious", "h_s": 2,
                                  "t_g": 1}}}, "own_leader.behavior.mode"),
    ({"own_leader": {"x": 30.0, "vx": 30.0,
                     "behavior": {"type": "trajectory", "t": [0, 1], "x": [31, 60],
                                  "vx": [30, 30]}}}, "own_leader.behavior.x[0]"),
    ({"own_leader": [1, 2]}, "own_leader"),
])  # fmt: skip
def test_bad_own_leader_names_the_field(change: dict[str, Any], field: str) -> None:
    obj = copy.deepcopy(SCEN) | change
    with pytest.raises(ScenarioError) as e:
        parse_scenario(obj)
    assert str(e.value).startswith(field), str(e.value)


def test_cli_exits_2_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from safin.cli import main

    obj = copy.deepcopy(SCEN)
    obj["own_leader"]["x"] = 2.0
    path, out = tmp_path / "s.json", tmp_path / "r.json"
    path.write_text(json.dumps(obj))
    assert (
        main(["simulate", str(path), "--planner", "lane-keep", "--out", str(out)]) == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "own_leader.x" in err[0]
    assert not out.exists()


def test_collision_with_p_is_counted_and_named(tmp_path: Path) -> None:
    res = rollout(_lane_keep, parse_scenario(SCEN), record=True)
    o = res.outcome
    assert o.collided[0]
    assert o.collided_with[0] == COLLIDED_OWN_LEADER
    assert o.occupancy_violation[0]
    assert o.min_gap_own_leader is not None
    assert o.min_gap_own_leader[0] < 5.0
    # The rollout freezes at the collision, at a rectangle overlap with P.
    assert res.traj is not None
    k = round(float(o.collision_time[0]) / 0.1)
    st = res.traj.states
    assert abs(st["xp"][k, 0] - st["x"][k, 0]) < 5.0
    assert abs(st["xp"][k - 1, 0] - st["x"][k - 1, 0]) >= 5.0
    # The CLI's result file names it.
    from safin.cli import main

    path, out = tmp_path / "s.json", tmp_path / "r.json"
    path.write_text(json.dumps(SCEN))
    main(["simulate", str(path), "--planner", "lane-keep", "--out", str(out)])
    r = json.loads(out.read_text())
    assert r["collided_with"] == "own_leader"
    assert len(r["own_leader"]["x"]) == len(r["t"])


def test_p_beside_in_the_target_lane_is_no_collision() -> None:
    obj = copy.deepcopy(SCEN)
    obj["ego"]["y"] = 3.5
    obj["own_leader"]["x"] = 5.0
    obj["own_leader"]["behavior"] = {"type": "constant", "accel": -6.0}
    obj["leader"] = {
        "x": 80.0,
        "vx": 30.0,
        "behavior": {"type": "constant", "accel": 0},
    }
    obj["follower"]["x"] = -100.0
    res = rollout(_lane_keep, parse_scenario(obj), record=False)
    assert not res.outcome.collided[0], res.outcome.collided_with
    assert res.outcome.min_gap_own_leader is not None
    assert np.isinf(res.outcome.min_gap_own_leader[0])


def _class4_with_placeholder(n: int) -> tuple[ScenarioBatch, ScenarioBatch]:
    sc = sample_class(4, n, seed=3)
    b = sc.batch
    st = sc.state0.with_own_leader(np.full(b, 10.0), np.zeros(b), np.zeros(b, bool))
    return sc, dataclasses.replace(
        sc, state0=st, own_leader=Behavior.constant(np.zeros(b))
    )


def test_absent_p_leaves_the_rollout_bit_for_bit() -> None:
    """Rows without P (has_p false, a P placeholder in E's way) give exactly the
    P-free outcome, also under the supervisor."""
    from safin.planners.registry import make_planner

    sc, with_none = _class4_with_placeholder(300)
    for name in ("nn", "safin"):
        pl = make_planner(name, sc.cfg.physics, assess="aggressive")
        a = rollout(pl, sc, record=False).outcome
        b = rollout(pl, with_none, record=False).outcome
        for f in (
            "collided", "collision_time", "collided_with", "success",
            "lane_change_time", "final_y", "min_gap_leader", "min_gap_follower",
            "occupancy_violation",
        ):  # fmt: skip
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        assert a.min_gap_own_leader is None
        assert b.min_gap_own_leader is not None
        assert np.isinf(b.min_gap_own_leader).all()


def test_concat_mixes_batches_with_and_without_p() -> None:
    a = parse_scenario(SCEN)
    b = parse_scenario({k: v for k, v in SCEN.items() if k != "own_leader"})
    both = ScenarioBatch.concat([b, a, b])
    assert both.state0.p_mask().tolist() == [False, True, False]
    o = rollout(_lane_keep, both, record=False).outcome
    ref_a = rollout(_lane_keep, a, record=False).outcome
    ref_b = rollout(_lane_keep, b, record=False).outcome
    assert o.collided_with.tolist() == [
        ref_b.collided_with[0],
        ref_a.collided_with[0],
        ref_b.collided_with[0],
    ]
    assert both.take(np.array([1])).state0.p_mask().tolist() == [True]


def test_state_p_fields_validate() -> None:
    s = TrafficState.from_arrays(
        x=0, y=0, vx=1, vy=0, xl=10, vxl=1, xf=-10, vxf=1, xp=20, vxp=-1
    )
    with pytest.raises(ValueError, match=r"state\.vxp"):
        s.validate()
    with pytest.raises(ValueError, match="xp and vxp"):
        TrafficState.from_arrays(
            x=0, y=0, vx=1, vy=0, xl=10, vxl=1, xf=-10, vxf=1, xp=2
        )
    bad = dataclasses.replace(s, has_p=None)
    with pytest.raises(ValueError, match=r"state\.xp"):
        bad.validate()
    sc = parse_scenario(SCEN)
    with pytest.raises(ValueError, match="own_leader"):
        dataclasses.replace(sc, own_leader=None)


def test_class_5_is_class_4_plus_a_braking_p() -> None:
    c4 = sample_class(4, 600, seed=0, start=9_800)
    c5 = sample_class(5, 600, seed=0, start=9_800)
    for f in ("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf"):
        np.testing.assert_array_equal(getattr(c4.state0, f), getattr(c5.state0, f))
    np.testing.assert_array_equal(c4.follower.h_s, c5.follower.h_s)
    assert (c5.cls == 5).all()
    assert c5.own_leader is not None
    s = c5.state0
    assert s.xp is not None
    assert s.vxp is not None
    phys = c5.cfg.physics
    # Every run starts P-safe: braking at once keeps p_m to a P braking at D.
    need = phys.p_m + np.maximum(s.vx**2 - s.vxp**2, 0) / (2 * phys.a_x_d)
    assert (s.xp - s.x >= need + 0.5 - 1e-9).all()
    assert (np.abs(s.vxp - s.vx) <= 5.0 + 1e-9).all()
    # P brakes once, in [-6, -2] m/s², from a time in [0, 6] s for 1-5 s.
    a = c5.own_leader.sched_a
    t = c5.own_leader.sched_t
    assert ((a[:, 0] >= -6) & (a[:, 0] <= -2)).all() and (a[:, 1] == 0).all()
    assert ((t[:, 0] >= 0) & (t[:, 0] <= 6)).all()
    assert (((t[:, 1] - t[:, 0]) >= 1) & ((t[:, 1] - t[:, 0]) <= 5)).all()
    # Chunking does not change the draws.
    whole = sample_class(5, 1_000, seed=0, start=9_500)
    np.testing.assert_array_equal(whole.state0.xp[300:900], s.xp)  # type: ignore[index]
    # The scenario file of a class-5 row replays to the same outcome.
    row = c5.take(np.array([7]))
    d = scenario_to_dict(c5, 7)
    again = parse_scenario(json.loads(json.dumps(d)))
    o1 = rollout(_lane_keep, row, record=False).outcome
    o2 = rollout(_lane_keep, again, record=False).outcome
    assert o1.collided_with.tolist() == o2.collided_with.tolist()
    np.testing.assert_allclose(o1.final_y, o2.final_y)


def test_horizon_of_tiny_config_works_with_p(tiny_cfg: SimConfig) -> None:
    sc = dataclasses.replace(parse_scenario(SCEN), cfg=tiny_cfg)
    res = rollout(_lane_keep, sc, record=True)
    assert res.traj is not None
    assert res.traj.states["xp"].shape == (21, 1)
