"""Gymnasium environments over safin's simulator (needs ``pip install gymnasium``).

Importing this package registers:

* ``safin/LaneChange-v0``: :class:`~safin.envs.lane_change.LaneChangeEnv`, one
  scenario per episode; ``gym.make_vec("safin/LaneChange-v0", num_envs=B,
  vectorization_mode="vector_entry_point")`` gives the natively batched
  :class:`~safin.envs.vector.LaneChangeVectorEnv`;
* ``safin/LaneChangeVector-v0``: the vector environment for ``gym.make_vec`` too
  (it accepts the same keyword arguments).

In a process that has not imported this package (stable-baselines3's
``SubprocVecEnv`` workers, for example), the id ``"safin.envs:safin/LaneChange-v0"``
makes gymnasium import it. ``render_mode="rgb_array"`` / ``"human"``:
:mod:`safin.envs.render`.

The task (observation, action, reward, termination) is documented in
:mod:`safin.envs.core`.
"""

from __future__ import annotations

try:
    import gymnasium as _gym
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError(
        "safin.envs needs gymnasium: pip install 'gymnasium>=1.0'"
    ) from exc

from safin.envs.core import (
    LaneChangeCore,
    RewardConfig,
    ScenarioSource,
    lane_change_reward,
)
from safin.envs.lane_change import LaneChangeEnv
from safin.envs.shield import AgentAction, Shield
from safin.envs.vector import LaneChangeVectorEnv

__all__ = [
    "AgentAction",
    "LaneChangeCore",
    "LaneChangeEnv",
    "LaneChangeVectorEnv",
    "RewardConfig",
    "ScenarioSource",
    "Shield",
    "lane_change_reward",
]

ENV_ID = "safin/LaneChange-v0"
VECTOR_ENV_ID = "safin/LaneChangeVector-v0"


def _register() -> None:
    registry = _gym.envs.registration.registry
    if ENV_ID not in registry:
        _gym.register(
            id=ENV_ID,
            entry_point="safin.envs.lane_change:LaneChangeEnv",
            vector_entry_point="safin.envs.vector:LaneChangeVectorEnv",
            disable_env_checker=False,
        )
    if VECTOR_ENV_ID not in registry:
        _gym.register(
            id=VECTOR_ENV_ID,
            vector_entry_point="safin.envs.vector:LaneChangeVectorEnv",
        )


_register()
