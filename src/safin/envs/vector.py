"""A natively batched :class:`gymnasium.vector.VectorEnv` over safin's simulator.

``num_envs`` lane-change episodes are held as one struct-of-arrays batch and stepped
together by one call of :func:`safin.sim.rollout.advance` (and one supervisor call
when shielded), not as ``num_envs`` copies of :class:`~safin.envs.lane_change.
LaneChangeEnv`. The task is the one of :mod:`safin.envs.core`.

Autoreset follows gymnasium 1.x (``metadata["autoreset_mode"]``):

* ``NEXT_STEP`` (default): the step after an episode ended resets that row, ignores
  its action and returns its first observation with reward 0, not terminated, not
  truncated.
* ``SAME_STEP``: a row that ends is reset in the same step; the returned observation
  is the new episode's first, the last one is in ``info["final_obs"]`` (and its
  info in ``info["final_info"]``).
* ``DISABLED``: rows are reset only by ``reset(options={"reset_mask": mask})``.

Seeding: ``reset(seed=s)`` seeds one generator for the batch; the scenarios of a
vector environment seeded with s are, in the order they are drawn (rows 0..B−1
first, then each autoreset in row order), the episodes of a single environment
seeded with s.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from safin.config import SimConfig
from safin.envs.core import RewardConfig, info_row
from safin.envs.lane_change import _spaces, _to_physical, make_core
from safin.sim.scenario import ScenarioBatch

__all__ = ["LaneChangeVectorEnv"]


def _with_masks(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in info.items():
        out[k] = v
        out[f"_{k}"] = mask.copy()
    return out


class LaneChangeVectorEnv(VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """``num_envs`` lane-change episodes stepped as one batch.

    Args:
        num_envs: Batch size B.
        cfg, classes, scenarios, reward, shield, assess, normalize_actions: As
            :class:`~safin.envs.lane_change.LaneChangeEnv`.
        autoreset_mode: A :class:`gymnasium.vector.AutoresetMode` (or its value).
        render_mode: Not supported (must be None).
    """

    def __init__(
        self,
        num_envs: int = 8,
        cfg: SimConfig | None = None,
        classes: Sequence[int] = (1, 2, 3, 4),
        scenarios: ScenarioBatch | str | Path | None = None,
        reward: RewardConfig | None = None,
        shield: bool | str = False,
        assess: str = "learned",
        normalize_actions: bool = False,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode: not supported, got {render_mode!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise ValueError(f"num_envs: expected an int, got {num_envs!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode: expected one of {[m.value for m in AutoresetMode]}, "
                f"got {autoreset_mode!r}"
            ) from None
        self.core = make_core(
            int(num_envs),
            cfg=cfg,
            classes=classes,
            scenarios=scenarios,
            reward=reward,
            shield=shield,
            assess=assess,
        )
        self.num_envs = int(num_envs)
        self.normalize_actions = normalize_actions
        self.shielded = bool(shield)
        self.single_observation_space, self.single_action_space = _spaces(
            self.core, normalize_actions
        )
        self.observation_space = batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(
        self,
        *,
        seed: int | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every row (or the rows of ``options["reset_mask"]``).

        Args:
            seed: One int for the whole batch (gymnasium's list of seeds is refused:
                the rows share one scenario stream).
            options: ``reset_mask`` (B,) bool: rows to reset (the others keep
                running); ``scenario_index``: with fixed scenarios, start every reset
                row on that one.
        """
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError(
                f"seed: expected one int for the batch, got {type(seed).__name__}"
            )
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        first = self.core.sc is None
        if seed is not None or first:
            self.core.source.seed(self.np_random)
        opts = dict(options or {})
        unknown = set(opts) - {"reset_mask", "scenario_index"}
        if unknown:
            raise ValueError(f"options: unknown key(s) {sorted(unknown)}")
        mask = np.ones(self.num_envs, dtype=bool)
        if "reset_mask" in opts:
            mask = np.asarray(opts["reset_mask"], dtype=bool)
            if mask.shape != (self.num_envs,):
                raise ValueError(
                    f"options.reset_mask: expected shape ({self.num_envs},), got {mask.shape}"
                )
            if (first or seed is not None) and not mask.all():
                raise ValueError(
                    "options.reset_mask: the first reset and a seeded one reset every row"
                )
        index = opts.get("scenario_index")
        rows = np.flatnonzero(mask)
        if rows.size:
            self.core.reset_rows(
                rows, self.np_random, None if index is None else int(index)
            )
        self._autoreset[rows] = False
        info = {
            "scenario_class": self.core.scenarios.cls.copy(),
            "t": self.core.k * self.core.cfg.dt,
        }
        return self.core.observe(), _with_masks(info, mask)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every row with its action (B, 2); see the module doc for autoreset."""
        core = self.core
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 2):
            raise ValueError(
                f"actions: expected shape ({self.num_envs}, 2), got {a.shape}"
            )
        mode = self.metadata["autoreset_mode"]
        pending = self._autoreset.copy()
        if pending.any():
            a = a.copy()
            a[pending] = 0.0  # ignored rows: any finite action
        r = core.step(_to_physical(core, a, self.normalize_actions))
        obs = r.obs
        reward = r.reward
        term, trunc = r.terminated.copy(), r.truncated.copy()
        info: dict[str, Any] = _with_masks(r.info, ~pending)
        done = term | trunc
        if mode == AutoresetMode.NEXT_STEP:
            if pending.any():
                rows = np.flatnonzero(pending)
                core.reset_rows(rows, self.np_random)
                obs = core.observe()
                reward = np.where(pending, 0.0, reward)
                term[pending] = False
                trunc[pending] = False
                info["scenario_class"] = core.scenarios.cls.copy()
                info["t"] = core.k * core.cfg.dt
                info["_scenario_class"] = np.ones(self.num_envs, dtype=bool)
                info["_t"] = np.ones(self.num_envs, dtype=bool)
            self._autoreset = done & ~pending
        elif mode == AutoresetMode.SAME_STEP:
            if done.any():
                rows = np.flatnonzero(done)
                final_obs = np.full(self.num_envs, None, dtype=object)
                final_info = np.full(self.num_envs, None, dtype=object)
                for i in rows:
                    final_obs[i] = obs[i].copy()
                    final_info[i] = info_row(r.info, int(i))
                core.reset_rows(rows, self.np_random)
                obs = core.observe()
                info["scenario_class"] = core.scenarios.cls.copy()
                info["t"] = core.k * core.cfg.dt
                info["final_obs"], info["_final_obs"] = final_obs, done.copy()
                info["final_info"], info["_final_info"] = final_info, done.copy()
        else:  # DISABLED: finished rows keep stepping until reset by the caller
            self._autoreset[:] = False
        return obs, reward.astype(np.float64), term, trunc, info

    def close_extras(self, **kwargs: Any) -> None:
        """Nothing to release."""
