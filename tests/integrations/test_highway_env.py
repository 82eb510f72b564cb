"""The SafIn shield inside highway-env: frame/action bridge and a short closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("highway_env")
gym = pytest.importorskip("gymnasium")

from safin.integrations.highway_env import (  # noqa: E402
    HighwayBridge,
    SafinHighwayShield,
    highway_physics,
    make_highway_env,
)


@pytest.mark.parametrize(
    ("v", "psi", "ax", "ay"),
    [(25.0, 0.0, 0.0, 1.0), (25.0, 0.05, 1.0, -2.0), (30.0, -0.03, -4.0, 2.0)],
)
def test_bridge_inverts_highway_env_kinematics(v, psi, ax, ay):
    """The steering from to_highway gives the asked a_y on highway-env's own Vehicle."""
    from highway_env.vehicle.kinematics import Vehicle

    br = HighwayBridge()
    a, d = br.to_highway(ax, ay, v, psi)
    np.testing.assert_allclose(br.from_highway(a, d, v, psi), (ax, ay), atol=1e-4)
    veh = Vehicle(None, np.array([0.0, 0.0]), psi, v)
    veh.act({"acceleration": a, "steering": d})
    beta = math.atan(0.5 * math.tan(d))

    def rear_vy():
        return veh.speed * math.cos(beta) * math.sin(veh.heading)

    vy0, dt = rear_vy(), 0.01
    for _ in range(10):
        veh.step(dt)
    assert (rear_vy() - vy0) / 0.1 == pytest.approx(ay, abs=0.05)


def test_physics_margins():
    p = highway_physics(lateral_margin=0.5, longitudinal_margin=1.0)
    assert (p.w_l, p.w_v, p.l_v, p.p_m) == (4.0, 3.0, 5.0, 6.0)
    with pytest.raises(ValueError, match="lateral_margin"):
        highway_physics(lateral_margin=1.0)


def test_rejects_discrete_actions():
    env = gym.make("highway-v0", config={"lanes_count": 2, "vehicles_count": 3})
    with pytest.raises(ValueError, match="ContinuousAction"):
        SafinHighwayShield(env)


def _run(shield, seeds):
    env = SafinHighwayShield(
        make_highway_env(vehicles_count=10, density=2.0, duration=4.0), shield=shield
    )
    crashes, target, decisions = 0, 0, []
    for seed in seeds:
        _, info = env.reset(seed=seed)
        while True:
            _x, y, vx, vy, _xl, vxl, _xf, _vxf = info["safin_state"]
            rem, stop = env.phys.w_l - y, vy * abs(vy) / 2.0
            a = np.array([0.5 * (vxl - vx), 1.0 if rem - stop > 1e-3 else -1.0])
            _, _, te, tr, info = env.step(a)
            decisions.append(info.get("decision", -1))
            if te or tr:
                break
        crashes += bool(info["crashed"])
        target += info["crash_kind"] == "target"
    return crashes, target, decisions


def test_shield_on_highway_env_traffic():
    """A traffic-blind lane change crashes into target-lane traffic; shielded it does not
    (on these seeds; on highway-env this is a test, not a proof)."""
    seeds = range(10)
    _, target, _ = _run(False, seeds)
    assert target >= 2
    _, target_s, decisions = _run(True, seeds)
    assert target_s == 0
    assert set(decisions) >= {0, 1}
