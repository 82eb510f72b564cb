"""stable-baselines3 on safin/LaneChange-v0: make_vec_env by id, its checker, PPO."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("stable_baselines3")

import safin.envs  # noqa: F401  (registers the environments)
from safin.envs.lane_change import LaneChangeEnv


def test_make_vec_env_by_id_as_it_is():
    """SB3's make_vec_env asks for render_mode="rgb_array" first: it must be taken."""
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("safin/LaneChange-v0", n_envs=3, seed=0,
                        env_kwargs={"shield": True, "assess": "aggressive"})  # fmt: skip
    assert venv.render_mode == "rgb_array"
    obs = venv.reset()
    assert obs.shape == (3, 7)
    hit = 0
    for _ in range(60):
        obs, rew, _dones, infos = venv.step(np.tile([0.0, 2.0], (3, 1)))
        assert rew.shape == (3,) and len(infos) == 3
        hit += sum(bool(i["collided"]) for i in infos)
        assert {i["decision"] for i in infos} <= {0, 1, 2}
    assert hit == 0  # the shield holds under SB3's wrappers too
    frames = venv.get_images()
    assert len(frames) == 3 and frames[0].shape == (192, 640, 3)
    venv.close()


def test_sb3_env_checker_passes():
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice only (unbounded observations)
        check_env(LaneChangeEnv(normalize_actions=True, shield=True), warn=True)


_SUBPROC = """
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv
import sys
assert "safin" not in sys.modules
v = make_vec_env("safin.envs:safin/LaneChange-v0", n_envs=2,
                 vec_env_cls=SubprocVecEnv, env_kwargs={"shield": True})
print(v.reset().shape, v.step(v.action_space.sample()[None].repeat(2, 0))[1].shape)
v.close()
"""


def test_make_vec_env_in_worker_processes_without_a_prior_import():
    """With "module:id", gymnasium imports safin.envs itself (also in SB3's workers)."""
    out = subprocess.run(
        [sys.executable, "-c", _SUBPROC], capture_output=True, text=True,
        timeout=300, check=True,
    )  # fmt: skip
    assert out.stdout.split("\n")[0] == "(2, 7) (2,)"


def test_ppo_learns_a_few_steps_with_the_shield():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("safin/LaneChange-v0", n_envs=2, seed=1,
                        env_kwargs={"shield": True, "normalize_actions": True})  # fmt: skip
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=1,
                device="cpu")  # fmt: skip
    model.learn(total_timesteps=128)
    assert model.num_timesteps == 128
    act, _ = model.predict(venv.reset(), deterministic=True)
    assert act.shape == (2, 2) and np.all(np.abs(act) <= 1.0)
    venv.close()
