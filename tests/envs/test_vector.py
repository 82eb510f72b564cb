"""The natively batched vector environment: shapes, seeding, autoreset, the shield."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.vector import AutoresetMode  # noqa: E402

import safin.envs  # noqa: E402, F401
from safin.envs.lane_change import LaneChangeEnv  # noqa: E402
from safin.envs.vector import LaneChangeVectorEnv  # noqa: E402


def test_make_vec_gives_the_native_batched_env():
    v = gym.make_vec(
        "safin/LaneChange-v0", num_envs=5, vectorization_mode="vector_entry_point"
    )
    assert isinstance(v, LaneChangeVectorEnv)
    obs, info = v.reset(seed=0)
    assert obs.shape == (5, 7) and obs.dtype == np.float32
    assert v.observation_space.contains(obs)
    o, r, te, tr, info = v.step(v.action_space.sample())
    assert o.shape == (5, 7) and r.shape == te.shape == tr.shape == (5,)
    assert r.dtype == np.float64 and te.dtype == np.bool_
    assert info["collided"].shape == (5,) and info["_collided"].all()
    assert v.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    v2 = gym.make_vec("safin/LaneChangeVector-v0", num_envs=2)
    assert isinstance(v2, LaneChangeVectorEnv)


def test_rows_are_the_single_envs_episodes_step_for_step():
    b, seed = 6, 11
    v = LaneChangeVectorEnv(b, shield=True, assess="aggressive")
    obs, _ = v.reset(seed=seed)
    rng = np.random.default_rng(0)
    acts = rng.uniform(v.core.low, v.core.high, size=(30, b, 2)).astype(np.float32)
    vec_obs = [obs]
    vec_done = np.zeros(b, dtype=bool)
    for k in range(30):
        o, _, te, tr, _ = v.step(acts[k])
        vec_obs.append(np.where((vec_done)[:, None], np.nan, o))
        vec_done |= te | tr
    single = LaneChangeEnv(shield=True, assess="aggressive")
    for i in range(b):
        o, _ = single.reset(seed=seed) if i == 0 else single.reset()
        np.testing.assert_array_equal(o, vec_obs[0][i])
        for k in range(30):
            if np.isnan(vec_obs[k + 1][i]).any():
                break
            o, _, te, tr, _ = single.step(acts[k, i])
            np.testing.assert_allclose(o, vec_obs[k + 1][i], rtol=0, atol=1e-5)
            if te or tr:
                break


def test_next_step_autoreset():
    v = LaneChangeVectorEnv(4)
    v.reset(seed=2)
    push = np.tile([0.0, 2.0], (4, 1)).astype(
        np.float32
    )  # always ends (hit/success/off)
    done_seen = False
    for _ in range(100):
        _, _, te, tr, _ = v.step(push)
        if (te | tr).any():
            done = te | tr
            o2, r2, te2, tr2, info2 = v.step(push)
            assert np.all(r2[done] == 0.0)
            assert not te2[done].any() and not tr2[done].any()
            assert np.all(info2["t"][done] == 0.0)  # the new episode's first obs
            assert not info2["_collided"][done].any()
            np.testing.assert_array_equal(o2[done][:, 0], 0.0)  # fresh p_y = 0
            done_seen = True
            break
    assert done_seen


def test_same_step_autoreset_gives_final_obs():
    v = LaneChangeVectorEnv(4, autoreset_mode="SameStep")
    v.reset(seed=2)
    push = np.tile([0.0, 2.0], (4, 1)).astype(np.float32)
    for _ in range(100):
        o, _, te, tr, info = v.step(push)
        done = te | tr
        if done.any():
            i = int(np.flatnonzero(done)[0])
            assert info["_final_obs"][i] and info["final_obs"][i].shape == (7,)
            assert info["final_obs"][i][0] > 0.5  # the old episode's p_y
            assert o[i][0] == 0.0  # the new episode's
            break
    else:
        pytest.fail("no episode ended")


def test_disabled_autoreset_and_reset_mask():
    v = LaneChangeVectorEnv(3, autoreset_mode=AutoresetMode.DISABLED)
    v.reset(seed=5)
    for _ in range(5):
        v.step(np.zeros((3, 2), dtype=np.float32))
    o, info = v.reset(options={"reset_mask": np.array([False, True, False])})
    assert info["t"][1] == 0.0 and info["t"][0] == pytest.approx(0.5)
    assert o[1][0] == 0.0
    with pytest.raises(ValueError, match="reset_mask"):
        v.reset(options={"reset_mask": np.ones(2, dtype=bool)})


def test_seeding_reproducible():
    def run(seed):
        v = LaneChangeVectorEnv(8)
        v.action_space.seed(1)
        out = [v.reset(seed=seed)[0]]
        for _ in range(40):
            o, r, *_ = v.step(v.action_space.sample())
            out += [o, r[:, None].astype(np.float32)]
        return np.concatenate(out, axis=1)

    np.testing.assert_array_equal(run(0), run(0))
    assert not np.array_equal(run(0), run(1))
    with pytest.raises(ValueError, match="seed"):
        LaneChangeVectorEnv(2).reset(seed=[1, 2])


def test_shield_prevents_collisions_of_a_reckless_agent():
    """A constant full lateral push collides often; under SafIn (F treated as
    aggressive, the sampled F respect its worst case) never (docs/method.md §6)."""
    b = 64

    def collisions(shield):
        v = LaneChangeVectorEnv(b, shield=shield, assess="aggressive", classes=(3, 4))
        v.reset(seed=0)
        push = np.tile([0.0, 2.0], (b, 1)).astype(np.float32)
        n = 0
        for _ in range(300):
            _, _, _, _, info = v.step(push)
            n += int(np.sum(info["collided"] & info["_collided"]))
        return n

    assert collisions(False) > 20
    assert collisions(True) == 0
