"""The SafIn shield inside highway-env: frame/action bridge and a short closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

pytest.importorskip("highway_env")
gym = pytest.importorskip("gymnasium")

from safin.integrations.highway_env import (  # noqa: E402
    BRAKING_TARGET_SPEEDS,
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


def test_shield_physics_from_the_measured_mismatch():
    import math

    from safin.integrations.highway_env import MODEL_MISMATCH, shield_physics

    p = shield_physics(5.0, 2.0)
    assert p.p_m == pytest.approx(5.0 + 2.0 * math.sin(MODEL_MISMATCH["heading"]))
    assert (p.err_x, p.err_v, p.latency) == (0.1, 0.1, 0.0)
    assert not p.exact_world
    with pytest.raises(ValueError, match="margins"):
        highway_physics(err_x=-0.1)


def test_continuous_shield_runs_the_robust_supervisor():
    from safin.safety.robust import RobustSupervisor

    env = SafinHighwayShield(
        make_highway_env(density=1.0, duration=2.0), task="lane-change",
        action_mode="safin",
    )  # fmt: skip
    env.reset(seed=0)
    env.step(np.array([0.0, 1.0]))
    (sh,) = env._shields.values()
    assert isinstance(sh.supervisor, RobustSupervisor)
    # L and F reach the observer as identities: the same vehicle in the same lane
    # pair keeps its identity, another vehicle or another pair gets a new one.
    pair = env._pair
    a, b = object(), object()
    first = env._slot_ids(pair, a, b)
    np.testing.assert_array_equal(env._slot_ids(pair, a, b), first)
    other = env._slot_ids(pair, a, object())
    assert other[0, 0] == first[0, 0] and other[0, 1] != first[0, 1]
    flipped = dataclasses.replace(pair, origin=pair.target, target=pair.origin)
    again = env._slot_ids(flipped, a, b)
    assert again[0, 0] not in first[0] and again[0, 1] not in first[0]
    assert first[0, 2] == -1  # no P slot on highway-env
    # and the observer carries a bound only while the identity stays
    obs = sh.supervisor.observer
    seen = []
    obs_cls = type(obs)
    orig = obs_cls.__call__

    def spy(self, measured, ids=None):
        seen.append(None if ids is None else np.array(ids))
        return orig(self, measured, ids)

    obs_cls.__call__ = spy
    try:
        env.step(np.array([0.0, 1.0]))
    finally:
        obs_cls.__call__ = orig
    assert seen and seen[-1] is not None and seen[-1].shape == (1, 3)
    env.close()


def test_rejects_other_action_types():
    env = gym.make(
        "highway-v0",
        config={
            "lanes_count": 2,
            "vehicles_count": 3,
            "action": {"type": "DiscreteAction"},
        },
    )
    with pytest.raises(ValueError, match="DiscreteMetaAction or ContinuousAction"):
        SafinHighwayShield(env)
    with pytest.raises(ValueError, match="task"):
        SafinHighwayShield(make_highway_env(), task="race")


def _run(shield, seeds):
    env = SafinHighwayShield(
        make_highway_env(vehicles_count=10, density=2.0, duration=4.0),
        shield=shield,
        task="lane-change",
        action_mode="safin",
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


# ---------------------------------------------------- highway-env as users configure it


def _checked(env):
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("action", ["DiscreteMetaAction", "ContinuousAction"])
def test_wrapper_passes_check_env(action, monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # check_env also renders "human"
    act = {"type": action} | (
        {"target_speeds": TARGET_SPEEDS} if action == "DiscreteMetaAction" else {}
    )
    cfg = {"vehicles_count": 8, "lanes_count": 3, "action": act,
           "policy_frequency": 5 if action == "DiscreteMetaAction" else 10}  # fmt: skip
    env = SafinHighwayShield(gym.make("highway-v0", config=cfg))
    msgs = _checked(env)
    # only gymnasium's remarks that a wrapped environment is being checked and
    # that highway-env's own observation space is unbounded
    advice = ("different from the unwrapped", "infinity")
    assert all(any(a in m for a in advice) for m in msgs), msgs


def test_default_keeps_highway_envs_task():
    """Unshielded, the wrapper changes nothing: same observations, rewards, ends."""
    raw = gym.make("highway-v0", config={"vehicles_count": 8})
    with pytest.warns(UserWarning, match="lowest target speed is 20 m/s"):
        wrapped = SafinHighwayShield(
            gym.make("highway-v0", config={"vehicles_count": 8}), shield=False
        )
    assert wrapped.action_space == raw.action_space
    assert wrapped.observation_space == raw.observation_space
    o1, _ = raw.reset(seed=3)
    o2, _ = wrapped.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    for a in (3, 2, 1, 0, 4):
        s1, s2 = raw.step(a), wrapped.step(a)
        np.testing.assert_array_equal(s1[0], s2[0])
        assert s1[1:4] == s2[1:4]


TARGET_SPEEDS = list(BRAKING_TARGET_SPEEDS)


def _two_lane_scene(others, ego_speed=25.0, policy_frequency=1):
    """highway-v0 (DiscreteMetaAction) with the ego at x = 100 m in lane 0 and
    ``others`` = [(x, lane, speed), ...] as highway-env IDM vehicles."""
    from highway_env.vehicle.behavior import IDMVehicle

    env = SafinHighwayShield(gym.make("highway-v0", config={
        "lanes_count": 2, "vehicles_count": 1, "policy_frequency": policy_frequency,
        "action": {"type": "DiscreteMetaAction", "target_speeds": TARGET_SPEEDS}}))  # fmt: skip
    env.reset(seed=0)
    u = env.unwrapped
    road, ego = u.road, u.vehicle
    lane0 = road.network.get_lane(("0", "1", 0))
    ego.position = lane0.position(100.0, 0.0)
    ego.heading = lane0.heading_at(100.0)
    ego.speed = ego.target_speed = ego_speed
    ego.target_lane_index = ("0", "1", 0)
    ego.speed_index = ego.speed_to_index(ego_speed)
    ego.on_state_update()
    road.vehicles = [ego]
    for x, lane, v in others:
        ln = road.network.get_lane(("0", "1", lane))
        road.vehicles.append(IDMVehicle(road, ln.position(x, 0.0), ln.heading_at(x), v,
                                        target_lane_index=("0", "1", lane)))  # fmt: skip
    env._home = ("0", "1", 0)
    return env


LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = range(5)


def test_discrete_default_target_speeds_warn_and_a_trap_is_decision_2():
    """highway-env's default target speeds (20-30 m/s) cannot brake the ego: warned.

    Behind a slow leader, with a car alongside in the other lane, no meta-action is
    safe: the shield applies the one with the largest margin and says decision 2.
    """
    cfg = {"lanes_count": 2, "vehicles_count": 1}
    with pytest.warns(UserWarning, match="target speeds down to 0"):
        SafinHighwayShield(gym.make("highway-v0", config=cfg))
    env = _two_lane_scene([(112.0, 0, 5.0), (100.0, 1, 25.0)])
    _, _, _, _, info = env.step(FASTER)
    assert info["safe_actions"] == []
    assert info["decision"] == 2


def test_discrete_lane_change_into_a_car_alongside_is_replaced():
    env = _two_lane_scene([(102.0, 1, 25.0)])  # a car right beside, in lane 1
    _, _, _, _, info = env.step(LANE_RIGHT)
    assert info["agent_action"] == LANE_RIGHT
    assert info["decision"] == 1 and info["applied_action"] != LANE_RIGHT
    assert LANE_RIGHT not in info["safe_actions"]
    assert info["applied_action"] in (IDLE, FASTER, SLOWER)
    assert not info["crashed"]


def test_discrete_lane_change_into_a_wide_gap_proceeds():
    env = _two_lane_scene([(190.0, 1, 25.0), (10.0, 1, 25.0)])
    _, _, _, _, info = env.step(LANE_RIGHT)
    assert info["decision"] == 0 and info["applied_action"] == LANE_RIGHT
    assert info["mode"] == 1  # checked with F aggressive
    # LANE_LEFT is not available on the left edge: highway-env keeps the lane, as IDLE
    assert LANE_LEFT in info["safe_actions"]


def test_discrete_faster_towards_a_slow_leader_is_replaced_by_the_nearest():
    # the own-lane leader 40 m ahead at 20 m/s: after the 1 s period under FASTER
    # (to 30 m/s) or IDLE (25) the ego could not stop behind it if it braked at
    # 6 m/s^2; SLOWER (to 20) can: the safe action nearest to FASTER
    env = _two_lane_scene([(140.0, 0, 20.0)])
    _, _, _, _, info = env.step(FASTER)
    assert info["decision"] == 1
    assert FASTER not in info["safe_actions"]
    assert info["applied_action"] == SLOWER


def test_discrete_period_is_the_policy_period():
    """The same scene, judged over 1 s (policy_frequency 1) and 0.2 s (5 Hz)."""
    slow = _two_lane_scene([(135.0, 1, 25.0)], policy_frequency=1)
    fast = _two_lane_scene([(135.0, 1, 25.0)], policy_frequency=5)
    assert (slow.substeps, fast.substeps) == (15, 3)
    assert slow.dt == pytest.approx(1.0) and fast.dt == pytest.approx(0.2)


def test_continuous_long_period_warns():
    with pytest.warns(UserWarning, match="policy_frequency"):
        SafinHighwayShield(make_highway_env(policy_frequency=2))


def test_lateral_margin_covers_the_tilted_box() -> None:
    """w_v = w + 2m covers the corners of a 5 x 2 m box turned by up to ψ_max, plus
    the lateral one-step error, against an untilted vehicle; tight at ψ_max."""
    import math

    from safin.integrations.highway_env import MODEL_MISMATCH, shield_physics
    from safin.integrations.highway_frame import lateral_margin

    psi_max, err_y = MODEL_MISMATCH["heading"], MODEL_MISMATCH["err_y"]
    m = lateral_margin(5.0, 2.0, psi_max, err_y)
    w_v = 2.0 + 2.0 * m
    assert shield_physics(5.0, 2.0).w_v == pytest.approx(w_v)
    for psi in np.linspace(0.0, psi_max, 52):
        c, s = math.cos(psi), math.sin(psi)
        corners = [u * 2.5 * s + v * 1.0 * c for u in (-1, 1) for v in (-1, 1)]
        reach = max(corners)  # the box's lateral half extent, from its corners
        assert reach + 1.0 + err_y <= w_v + 1e-12
    assert reach + 1.0 + err_y == pytest.approx(w_v)


def test_discrete_shield_physics_from_the_measured_heading():
    """The discrete shield: no error bounds (its prediction is highway-env's own),
    p_m = l + w·sin(ψ_max) and the rotated box's width margin at err_y = 0; the
    default of a discrete shield."""
    from safin.integrations.highway_frame import (
        DISCRETE_MISMATCH,
        discrete_shield_physics,
        lateral_margin,
    )

    psi = DISCRETE_MISMATCH["heading"]
    p = discrete_shield_physics(5.0, 2.0)
    assert p.p_m == pytest.approx(5.0 + 2.0 * math.sin(psi))
    assert p.w_v == pytest.approx(2.0 + 2.0 * lateral_margin(5.0, 2.0, psi, 0.0))
    assert (p.err_x, p.err_v, p.latency) == (0.0, 0.0, 0.0)
    assert 0.9 < p.p_m - 5.0 < 1.0 and 0.5 < (p.w_v - 2.0) / 2 < 0.52
    from safin.integrations.highway_env import BRAKING_TARGET_SPEEDS

    env = SafinHighwayShield(
        make_highway_env(
            density=1.0, duration=1.0, action="discrete",
            target_speeds=BRAKING_TARGET_SPEEDS,
        ),
        action_mode="highway",
    )  # fmt: skip
    assert env.phys == discrete_shield_physics(5.0, 2.0)
    env.close()
