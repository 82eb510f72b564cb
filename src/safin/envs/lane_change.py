"""``safin/LaneChange-v0``: one lane-change scenario per episode (gymnasium).

The task (observation, action, reward, termination) is documented in
:mod:`safin.envs.core`; this is that core with one episode. Example::

    import gymnasium as gym
    import safin.envs  # registers the environments

    env = gym.make("safin/LaneChange-v0", shield=True, render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    info["decision"], info["mode"]  # the supervisor's choice and F's assessed mode
    frame = env.render()  # (192, 640, 3) uint8
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safin.config import SimConfig
from safin.envs.core import (
    LaneChangeCore,
    RewardConfig,
    ScenarioSource,
    info_row,
)
from safin.envs.render import (
    RENDER_MODES,
    HumanWindow,
    RenderConfig,
    display_available,
    render_frame,
)
from safin.sim.scenario import ScenarioBatch

__all__ = ["LaneChangeEnv", "make_core"]


def make_core(
    batch: int,
    *,
    cfg: SimConfig | None,
    classes: Sequence[int],
    scenarios: ScenarioBatch | str | Path | None,
    reward: RewardConfig | None,
    shield: bool | str,
    assess: str,
) -> LaneChangeCore:
    """Build the batched core shared by the single and the vector environment."""
    source = ScenarioSource(cfg or SimConfig(), classes, scenarios)
    sh: Any = None
    if isinstance(shield, str):
        from safin.envs.shield import FilterShield

        sh = FilterShield(shield, source.cfg.physics, dt=source.cfg.dt)
    elif shield:
        from safin.envs.shield import Shield

        sh = Shield(source.cfg.physics, assess, dt=source.cfg.dt)
    return LaneChangeCore(batch, source, reward or RewardConfig(), sh)


def _spaces(core: LaneChangeCore, normalize: bool) -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-np.inf, np.inf, shape=(7,), dtype=np.float32)
    if normalize:
        act = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    else:
        act = spaces.Box(core.low, core.high, dtype=np.float32)
    return obs, act


def _to_physical(core: LaneChangeCore, a: np.ndarray, normalize: bool) -> np.ndarray:
    """(B, 2) agent actions to (a_x, a_y) [m/s^2]."""
    if not normalize:
        return a
    lo, hi = core.low.astype(np.float64), core.high.astype(np.float64)
    out: np.ndarray = lo + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (hi - lo)
    return out


class LaneChangeEnv(gym.Env[np.ndarray, np.ndarray]):
    """One lane-change scenario per episode over safin's simulator.

    Args:
        cfg: Simulation config (dt, horizon, physics) of sampled scenarios.
        classes: Experimental classes (docs/method.md §8.1) to draw scenarios from, uniformly.
        scenarios: A fixed :class:`ScenarioBatch`, a scenario file (docs/formats.md §1) or a
            ``.jsonl`` file of them, cycled through in order (``reset(options=
            {"scenario_index": i})`` picks one) instead of sampling.
        reward: Reward weights.
        shield: Pass every action through the SafIn supervisor (True), or through
            RSS (``"rss"``) or the CBF filter (``"cbf"``) instead.
        assess: F's assessment for the shield: ``learned``, ``aggressive``, ``oracle``.
        normalize_actions: Act in [−1, 1]^2 instead of physical units.
        render_mode: ``"rgb_array"`` (``render()`` returns the current frame, an
            (H, W, 3) uint8 image of the road, E, L, F and the supervisor's
            decision: :func:`safin.envs.render.render_frame`), ``"human"`` (a pygame
            window at 1 / dt frames per second, needs a display) or None.
        render_config: Frame size and view (:class:`safin.envs.render.RenderConfig`).

    ``info`` after a step: ``collided``, ``collided_with`` (0/1 L/2 F), ``success``,
    ``offroad``, ``t`` [s], applied ``ax``, ``ay`` [m/s^2], ``scenario_class``, and with
    the shield ``decision`` (0 proceed, 1 hesitate, 2 abort) and ``mode`` (1
    aggressive, 0 cautious).
    """

    metadata: dict[str, Any] = {  # noqa: RUF012
        # "human" is listed only where a window can open (gymnasium's check_env
        # makes an environment in every listed mode).
        "render_modes": ["rgb_array", "human"]
        if display_available()
        else ["rgb_array"],
        "render_fps": 10,
    }

    def __init__(
        self,
        cfg: SimConfig | None = None,
        classes: Sequence[int] = (1, 2, 3, 4),
        scenarios: ScenarioBatch | str | Path | None = None,
        reward: RewardConfig | None = None,
        shield: bool | str = False,
        assess: str = "learned",
        normalize_actions: bool = False,
        render_mode: str | None = None,
        render_config: RenderConfig | None = None,
    ) -> None:
        if render_mode not in (None, *RENDER_MODES):
            raise ValueError(
                f"render_mode: expected one of {', '.join(RENDER_MODES)} or None, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.render_config = render_config or RenderConfig()
        self.core = make_core(
            1,
            cfg=cfg,
            classes=classes,
            scenarios=scenarios,
            reward=reward,
            shield=shield,
            assess=assess,
        )
        self.normalize_actions = normalize_actions
        self.observation_space, self.action_space = _spaces(
            self.core, normalize_actions
        )
        self.shielded = bool(shield)
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.core.cfg.dt}
        self._shown: tuple[int, int] = (-1, -1)  # decision, mode of the last step
        self._window: HumanWindow | None = None
        if render_mode == "human":
            self._window = HumanWindow(
                self.metadata["render_fps"], "safin/LaneChange-v0"
            )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``seed`` restarts the scenario stream (gymnasium rules)."""
        super().reset(seed=seed)
        if seed is not None or self.core.sc is None:
            self.core.source.seed(self.np_random)
        index = None
        if options:
            unknown = set(options) - {"scenario_index"}
            if unknown:
                raise ValueError(f"options: unknown key(s) {sorted(unknown)}")
            index = int(options["scenario_index"])
        self.core.reset_rows(np.arange(1), self.np_random, index)
        self._shown = (-1, -1)
        if self.render_mode == "human":
            self.render()
        return self.core.observe()[0], {
            "scenario_class": int(self.core.scenarios.cls[0]),
            "t": 0.0,
        }

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance the episode by one step of dt with the agent's action."""
        a = np.asarray(action, dtype=np.float64).reshape(1, -1)
        r = self.core.step(_to_physical(self.core, a, self.normalize_actions))
        if "decision" in r.info:
            self._shown = (int(r.info["decision"][0]), int(r.info["mode"][0]))
        if self.render_mode == "human":
            self.render()
        return (
            r.obs[0],
            float(r.reward[0]),
            bool(r.terminated[0]),
            bool(r.truncated[0]),
            info_row(r.info, 0),
        )

    def render(self) -> np.ndarray | None:
        """The current frame (``rgb_array``), or show it (``human``); None otherwise.

        The frame shows the state after the last step and that step's decision.
        """
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; returning None")
            return None
        s = self.core._state()
        frame = render_frame(
            s.to_matrix()[0],
            self.core.phys,
            t=float(self.core.k[0] * self.core.cfg.dt),
            decision=self._shown[0],
            mode=self._shown[1],
            config=self.render_config,
        )
        if self._window is not None:
            self._window.show(frame)
            return None
        return frame

    def close(self) -> None:
        """Close the window of ``human`` mode, if any."""
        if self._window is not None:
            self._window.close()
            self._window = None
        super().close()
