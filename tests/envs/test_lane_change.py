"""safin/LaneChange-v0: gymnasium conformity, scenarios, reward, termination, shield."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import safin.envs  # noqa: E402, F401  (registers the environments)
from safin.envs.core import RewardConfig, ScenarioSource  # noqa: E402
from safin.envs.lane_change import LaneChangeEnv  # noqa: E402
from safin.sim.scenario import parse_scenario, sample_class  # noqa: E402

# check_env's advice about unbounded observations and non-normalised actions.
_ADVICE = ("infinity", "symmetric and normalized")


def _scenario(**over):
    d = {
        "ego": {"x": 0.0, "y": 0.0, "vx": 30.0, "vy": 0.0},
        "leader": {
            "x": 200.0,
            "vx": 30.0,
            "behavior": {"type": "constant", "accel": 0.0},
        },
        "follower": {
            "x": -200.0,
            "vx": 30.0,
            "behavior": {"type": "idm", "mode": "aggressive", "h_s": 6.0, "t_g": 1.5},
        },
    }
    d.update(over)
    return parse_scenario(d)


def _check(env):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    bad = [
        str(w.message) for w in caught if not any(a in str(w.message) for a in _ADVICE)
    ]
    assert not bad, bad


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"shield": True, "assess": "aggressive"},
        {"shield": True},  # the learned assessment
        {"normalize_actions": True},
    ],
)
def test_check_env_passes(kw):
    _check(gym.make("safin/LaneChange-v0", **kw).unwrapped)


def test_spaces_follow_physical_bounds():
    env = LaneChangeEnv()
    p = env.core.phys
    np.testing.assert_array_equal(env.action_space.low, [-p.a_x_d, -p.a_y_evasion])
    np.testing.assert_array_equal(env.action_space.high, [p.a_x_a, p.a_y_evasion])
    assert env.observation_space.shape == (7,)
    assert env.observation_space.dtype == np.float32


def test_first_scenario_is_row_zero_of_its_class_stream():
    env = LaneChangeEnv()
    obs, info = env.reset(seed=7)
    src = env.core.source
    cls = info["scenario_class"]
    sc = sample_class(cls, 1, src._stream_seed, src.cfg)
    s = sc.state0
    want = [
        s.y[0],
        s.vx[0],
        s.vy[0],
        s.xl[0] - s.x[0],
        s.vxl[0],
        s.x[0] - s.xf[0],
        s.vxf[0],
    ]
    np.testing.assert_allclose(obs, np.asarray(want, dtype=np.float32))


def test_seed_reproducible_and_seeds_differ():
    def run(seed):
        env = LaneChangeEnv(shield=True, assess="aggressive")
        env.action_space.seed(0)
        out = [env.reset(seed=seed)[0]]
        for _ in range(150):
            o, r, te, tr, _ = env.step(env.action_space.sample())
            out.append(np.append(o, r))
            if te or tr:
                out.append(env.reset()[0])
        return np.concatenate(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_source_draws_same_sequence_one_at_a_time_or_batched():
    from safin.config import SimConfig

    a, b = ScenarioSource(SimConfig()), ScenarioSource(SimConfig())
    ra, rb = np.random.default_rng(1), np.random.default_rng(1)
    a.seed(ra)
    b.seed(rb)
    many = a.draw(ra, 9)
    one = [b.draw(rb, 1) for _ in range(9)]
    np.testing.assert_array_equal(
        many.state0.to_matrix(), np.concatenate([o.state0.to_matrix() for o in one])
    )
    np.testing.assert_array_equal(many.cls, np.concatenate([o.cls for o in one]))


def test_fixed_scenario_file_and_index(tmp_path):
    p = tmp_path / "s.json"
    d = {
        "ego": {"x": 0.0, "y": 0.0, "vx": 30.0, "vy": 0.0},
        "leader": {
            "x": 15.0,
            "vx": 31.0,
            "behavior": {"type": "constant", "accel": -1.0},
        },
        "follower": {
            "x": -12.0,
            "vx": 29.0,
            "behavior": {"type": "idm", "mode": "cautious", "h_s": 6.0, "t_g": 1.5},
        },
    }
    p.write_text(json.dumps(d))
    env = LaneChangeEnv(scenarios=p)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [0, 30, 0, 15, 31, 12, 29])
    obs, _ = env.reset(options={"scenario_index": 0})
    np.testing.assert_allclose(obs, [0, 30, 0, 15, 31, 12, 29])
    with pytest.raises(ValueError, match="scenario_index"):
        env.reset(options={"scenario_index": 3})
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"nope": 1})


def test_success_terminates_with_progress_and_bonus():
    w = RewardConfig(comfort=0.0)
    env = LaneChangeEnv(scenarios=_scenario(), reward=w)
    env.reset(seed=0)
    total, info = 0.0, {}
    for _ in range(100):
        y, vy = env.core.s.y[0], env.core.s.vy[0]
        ay = 1.0 if (3.5 - y) - vy * abs(vy) / 2.0 > 0 else -1.0
        _, r, te, tr, info = env.step(np.array([0.0, ay], dtype=np.float32))
        total += r
        if te or tr:
            break
    assert te and info["success"] and not info["collided"]
    y_end = env.core.s.y[0]
    assert y_end >= 3.5 - 0.75
    # progress telescopes: (|w_l − 0| − |w_l − y_end|) / w_l, plus the bonus
    assert total == pytest.approx((3.5 - abs(3.5 - y_end)) / 3.5 + 1.0, abs=1e-9)


def test_collision_terminates_with_penalty():
    sc = _scenario(
        leader={"x": 3.0, "vx": 30.0, "behavior": {"type": "constant", "accel": 0.0}}
    )
    env = LaneChangeEnv(scenarios=sc)
    env.reset(seed=0)
    for _ in range(100):
        _, r, te, tr, info = env.step(np.array([0.0, 2.0], dtype=np.float32))
        if te or tr:
            break
    assert te and info["collided"] and info["collided_with"] == 1
    assert r < -1.0


def test_truncation_at_horizon():
    env = LaneChangeEnv(scenarios=_scenario())
    env.reset(seed=0)
    n = 0
    while True:
        _, _, te, tr, _ = env.step(np.zeros(2, dtype=np.float32))
        n += 1
        if te or tr:
            break
    assert tr and not te and n == 100


def test_shield_overrides_unsafe_action_and_reports_decision():
    sc = _scenario(
        leader={"x": 3.0, "vx": 30.0, "behavior": {"type": "constant", "accel": 0.0}}
    )
    env = LaneChangeEnv(scenarios=sc, shield=True, assess="aggressive")
    env.reset(seed=0)
    decisions = []
    for _ in range(100):
        _, _, te, tr, info = env.step(np.array([0.0, 2.0], dtype=np.float32))
        decisions.append(info["decision"])
        assert not info["collided"]
        if te or tr:
            break
    assert max(decisions) >= 1 and info["mode"] == 1


def test_bad_inputs_raise_value_error():
    with pytest.raises(ValueError, match="classes"):
        LaneChangeEnv(classes=(5,))
    with pytest.raises(ValueError, match="assess"):
        LaneChangeEnv(shield=True, assess="psychic")
    with pytest.raises(ValueError, match="reward"):
        RewardConfig(collision_penalty=-1.0)
    env = LaneChangeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"s\.json"):
        LaneChangeEnv(scenarios="/nonexistent/s.json")
