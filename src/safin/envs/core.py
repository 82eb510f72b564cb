"""The batched lane-change task behind the gymnasium environments (no gymnasium here).

:class:`LaneChangeCore` holds B independent episodes of the docs/method.md §2 simulation and
advances them together through :func:`safin.sim.rollout.advance`; the single
environment (:mod:`safin.envs.lane_change`) is the same core with B = 1, the vector
environment (:mod:`safin.envs.vector`) the core with B = ``num_envs``.

Task (documented choices):

* Observation: the docs/method.md §3.1 planner inputs :meth:`Observation.features`
  (p_y, v_x, v_y, Δp_l, v_{x,l}, Δp_f, v_{x,f}), float32, shape (7,) per episode.
* Action: (a_x, a_y) [m/s^2] in [−a_x_d, a_x_a] × [−a_y_evasion, a_y_evasion] (clipped
  to it). a_y_evasion is the largest lateral acceleration the model admits (the
  evasion's, docs/method.md §1), so the shield's abort manoeuvre is itself a valid action;
  staying under the comfort limit a_y_plan is left to the comfort term. With
  ``normalize_actions`` the agent acts in [−1, 1]^2, mapped affinely onto that box.
* Reward per step (:func:`lane_change_reward`): potential-based progress
  (|w_l − p_y(t)| − |w_l − p_y(t+δt)|) / w_l, so the episode sum is the fraction of
  the lane change done; + ``success_bonus`` on success; − ``collision_penalty`` on a
  collision or leaving the road; − ``comfort`` · ((a_x / a_x_d)^2 + (a_y / a_y_plan)^2)
  on the applied accelerations; − ``intervention`` when the shield overrode the agent.
* Termination: collision (docs/method.md §7 rectangle overlap with L or F), success (the ego
  entirely in the target lane: p_y ≥ w_l − y_s, i.e. p_y − w_v/2 ≥ w_l/2), or leaving
  the road (p_y < −w_l/2 or p_y > 3 w_l/2). Truncation: the SimConfig horizon
  (100 steps of 0.1 s by default).
* Scenarios: drawn from the paper's classes (docs/method.md §8.1, :func:`sample_class`) in the
  order of a stream fixed by the environment's seed, or cycled from a fixed
  :class:`ScenarioBatch` / scenario file (docs/formats.md §1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from safin.config import Physics, SimConfig
from safin.sim.behavior import Kind
from safin.sim.idm import NOT_IDM
from safin.sim.rollout import advance, leader_desired_speed, overlap, traffic_accels
from safin.sim.scenario import (
    CLASSES,
    SAMPLE_BLOCK,
    ScenarioBatch,
    group_by_config,
    load_scenario_file,
    load_scenario_lines,
    sample_class,
)
from safin.sim.state import Observation, TrafficState
from safin.types import BoolB, FloatB, PlanStep

__all__ = [
    "NO_DECISION",
    "LaneChangeCore",
    "RewardConfig",
    "ScenarioSource",
    "StepResult",
    "action_bounds",
    "lane_change_reward",
    "load_scenarios",
]

NO_DECISION = -1
"""``decision`` / ``mode`` reported by an unshielded environment."""


@dataclass(frozen=True, slots=True)
class RewardConfig:
    """Weights of the lane-change reward (:func:`lane_change_reward`).

    Attributes:
        progress: Weight of the potential-based lateral progress (sum ≤ 1 per episode).
        success_bonus: Added at the step the ego gets entirely into the target lane.
        collision_penalty: Subtracted at a collision or when leaving the road.
        comfort: Weight of ((a_x / a_x_d)^2 + (a_y / a_y_plan)^2) per step.
        intervention: Subtracted at each step where the shield did not proceed.
    """

    progress: float = 1.0
    success_bonus: float = 1.0
    collision_penalty: float = 2.0
    comfort: float = 0.005
    intervention: float = 0.0

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(
                    f"reward.{name}: must be a finite number >= 0, got {v!r}"
                )


def action_bounds(phys: Physics) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the (a_x, a_y) action [m/s^2], each (2,) float32."""
    low = np.array([-phys.a_x_d, -phys.a_y_evasion], dtype=np.float32)
    high = np.array([phys.a_x_a, phys.a_y_evasion], dtype=np.float32)
    return low, high


def lane_change_reward(
    y0: FloatB,
    y1: FloatB,
    ax: FloatB,
    ay: FloatB,
    success: BoolB,
    failed: BoolB,
    intervened: BoolB,
    phys: Physics,
    w: RewardConfig,
) -> FloatB:
    """Per-step reward of the lane-change task (module docstring).

    Args:
        y0: (B,) p_y at the start of the step [m].
        y1: (B,) p_y at the end of the step [m].
        ax: (B,) applied longitudinal acceleration [m/s^2].
        ay: (B,) applied lateral acceleration [m/s^2].
        success: (B,) the step ended in success.
        failed: (B,) the step ended in a collision or off the road.
        intervened: (B,) the shield hesitated or aborted.
        phys: Constants (w_l, a_x_d, a_y_plan).
        w: Weights.

    Returns:
        (B,) float64 reward.
    """
    progress = (np.abs(phys.w_l - y0) - np.abs(phys.w_l - y1)) / phys.w_l
    comfort = (ax / phys.a_x_d) ** 2 + (ay / phys.a_y_plan) ** 2
    r: FloatB = (
        w.progress * progress
        + w.success_bonus * success
        - w.collision_penalty * failed
        - w.comfort * comfort
        - w.intervention * intervened
    )
    return r


def load_scenarios(scenarios: ScenarioBatch | str | Path) -> ScenarioBatch:
    """A fixed scenario batch from a batch, a scenario file or a JSON-lines file.

    Raises:
        ValueError: Unreadable or invalid file, or scenarios with different configs.
    """
    if isinstance(scenarios, ScenarioBatch):
        if scenarios.batch == 0:
            raise ValueError("scenarios: the batch is empty")
        return scenarios
    p = Path(scenarios)
    if p.suffix == ".jsonl":
        groups = group_by_config(load_scenario_lines(p))
        if len(groups) != 1:
            raise ValueError(
                f"{p}: scenarios use {len(groups)} different dt/horizon/params; "
                "an environment needs one config"
            )
        return groups[0][1]
    return load_scenario_file(p)


def _time_dependent(sc: ScenarioBatch) -> bool:
    """Whether L's or F's acceleration depends on the time (schedules, logs)."""
    for b in (sc.leader, sc.follower):
        if np.any(b.kind == Kind.TRAJECTORY):
            return True
        sched = (b.kind == Kind.SCHEDULE) | (b.kind == Kind.CONSTANT)
        if np.any(sched) and b.sched_t.shape[1] > 1:
            return True
        if np.any(sched & (b.sched_t[:, 0] > 0)):
            return True
    return False


class ScenarioSource:
    """Where episodes' scenarios come from: the class streams or a fixed batch.

    Sampled mode: scenario j of the source has class ``classes[floor(u_j · C)]``, u_j
    the j-th ``rng.random()``; within class c the scenarios are rows 0, 1, 2, ... of
    ``sample_class(c, ·, stream_seed)``, so a source seeded alike always yields the
    same sequence whether drawn one at a time or many at once.

    Args:
        cfg: Simulation config (sampled mode; a fixed batch brings its own).
        classes: Classes to sample (docs/method.md §8.1), uniformly.
        scenarios: A fixed batch or file; episodes cycle through its rows.
    """

    def __init__(
        self,
        cfg: SimConfig,
        classes: Sequence[int] = (1, 2, 3, 4),
        scenarios: ScenarioBatch | str | Path | None = None,
    ) -> None:
        self.fixed = None if scenarios is None else load_scenarios(scenarios)
        self.cfg = cfg if self.fixed is None else self.fixed.cfg
        cls = tuple(int(c) for c in classes)
        if not cls or any(c not in CLASSES for c in cls):
            raise ValueError(
                f"classes: expected a subset of 1, 2, 3, 4, got {classes!r}"
            )
        self.classes = cls
        self._stream_seed = 0
        self._cursor = dict.fromkeys(cls, 0)
        self._fixed_cursor = 0
        self._blocks: dict[int, tuple[int, ScenarioBatch]] = {}

    def seed(self, rng: np.random.Generator) -> None:
        """Restart the streams from a seed drawn from ``rng``."""
        self._stream_seed = int(rng.integers(0, 2**31 - 1))
        self._cursor = dict.fromkeys(self.classes, 0)
        self._fixed_cursor = 0
        self._blocks = {}

    def _rows(self, cls: int, start: int, n: int) -> ScenarioBatch:
        parts = []
        while n > 0:
            block = start // SAMPLE_BLOCK
            cached = self._blocks.get(cls)
            if cached is None or cached[0] != block:
                cached = (
                    block,
                    sample_class(
                        cls,
                        SAMPLE_BLOCK,
                        self._stream_seed,
                        self.cfg,
                        start=block * SAMPLE_BLOCK,
                    ),
                )
                self._blocks[cls] = cached
            off = start - block * SAMPLE_BLOCK
            m = min(n, SAMPLE_BLOCK - off)
            parts.append(cached[1].take(slice(off, off + m)))
            start, n = start + m, n - m
        return parts[0] if len(parts) == 1 else ScenarioBatch.concat(parts)

    def draw(
        self, rng: np.random.Generator, n: int, index: int | None = None
    ) -> ScenarioBatch:
        """The next ``n`` scenarios (or row ``index`` of a fixed batch, n times)."""
        if self.fixed is not None:
            b = self.fixed.batch
            if index is not None:
                if not 0 <= index < b:
                    raise ValueError(
                        f"options.scenario_index: expected 0..{b - 1}, got {index}"
                    )
                return self.fixed.take(np.full(n, index))
            idx = (self._fixed_cursor + np.arange(n)) % b
            self._fixed_cursor = int((self._fixed_cursor + n) % b)
            return self.fixed.take(idx)
        if index is not None:
            raise ValueError(
                "options.scenario_index: only for an environment built on fixed scenarios"
            )
        u = rng.random(n)
        which = np.minimum(
            (u * len(self.classes)).astype(np.int64), len(self.classes) - 1
        )
        order = np.empty(n, dtype=np.int64)
        parts = []
        pos = 0
        for ci, c in enumerate(self.classes):
            rows = np.flatnonzero(which == ci)
            if rows.size == 0:
                continue
            parts.append(self._rows(c, self._cursor[c], rows.size))
            self._cursor[c] += rows.size
            order[rows] = pos + np.arange(rows.size)
            pos += rows.size
        batch = parts[0] if len(parts) == 1 else ScenarioBatch.concat(parts)
        return batch.take(order)


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one batched step returns; every array is (B,).

    Attributes:
        obs: (B, 7) float32 observations after the step.
        reward: Rewards.
        terminated: Collision, success or off the road.
        truncated: Horizon reached (and not terminated).
        info: Per-row diagnostics (``collided``, ``success``, ``offroad``, ``t``,
            ``ax``, ``ay`` applied, ``decision`` and ``mode`` of the shield).
    """

    obs: np.ndarray
    reward: FloatB
    terminated: BoolB
    truncated: BoolB
    info: dict[str, np.ndarray] = field(default_factory=dict)


def _replace_rows(
    sc: ScenarioBatch, rows: np.ndarray, new: ScenarioBatch
) -> ScenarioBatch:
    """``sc`` with its rows ``rows`` replaced by the rows of ``new`` (same order)."""
    if rows.size == sc.batch:
        return new
    b = sc.batch
    perm = np.arange(b)
    perm[rows] = b + np.arange(rows.size)
    both = ScenarioBatch.concat([sc, new])
    return both.take(perm)


class LaneChangeCore:
    """B lane-change episodes advanced together (the module docstring's task).

    Args:
        batch: Number of episodes B.
        source: Where scenarios come from.
        reward: Reward weights.
        shield: A shield (:class:`safin.envs.shield.Shield`) or None.
    """

    def __init__(
        self,
        batch: int,
        source: ScenarioSource,
        reward: RewardConfig,
        shield: Any = None,
    ) -> None:
        if batch < 1:
            raise ValueError(f"num_envs: must be >= 1, got {batch}")
        self.b = batch
        self.source = source
        self.cfg = source.cfg
        self.phys = self.cfg.physics
        self.reward_cfg = reward
        self.shield = shield
        self.low, self.high = action_bounds(self.phys)
        self.sc: ScenarioBatch | None = None
        self.s: TrafficState | None = None
        self.k = np.zeros(batch, dtype=np.int64)

    # ----------------------------------------------------------------- episodes

    def reset_rows(
        self, rows: np.ndarray, rng: np.random.Generator, index: int | None = None
    ) -> None:
        """Start new episodes in ``rows`` (all rows on the first call)."""
        new = self.source.draw(rng, rows.size, index)
        if self.sc is None or self.s is None:
            if rows.size != self.b:
                raise ValueError("the first reset must start every episode")
            self.sc, self.s = new, new.state0
        else:
            self.sc = _replace_rows(self.sc, rows, new)
            self.s = self._merge_state(self.s, rows, new.state0)
        self.k[rows] = 0
        self._v_m = leader_desired_speed(self.sc)
        f = self.sc.follower
        self._f_mode = np.where(f.kind == Kind.IDM, f.mode, NOT_IDM).astype(np.int8)
        self._time_dep = _time_dependent(self.sc)
        if self.shield is not None:
            self.shield.reset_rows(rows, self.b)

    @staticmethod
    def _merge_state(
        s: TrafficState, rows: np.ndarray, new: TrafficState
    ) -> TrafficState:
        m = s.to_matrix()
        m[rows] = new.to_matrix()
        return TrafficState.from_matrix(m)

    def observe(self) -> np.ndarray:
        """(B, 7) float32 features of the current states (docs/method.md §3.1)."""
        s = self._state()
        return np.stack(
            [s.y, s.vx, s.vy, s.xl - s.x, s.vxl, s.x - s.xf, s.vxf], axis=1
        ).astype(np.float32)

    def _state(self) -> TrafficState:
        if self.s is None:
            raise RuntimeError("reset() must be called before step()")
        return self.s

    @property
    def scenarios(self) -> ScenarioBatch:
        """The scenarios of the current episodes."""
        if self.sc is None:
            raise RuntimeError("reset() must be called first")
        return self.sc

    # -------------------------------------------------------------------- steps

    def _accels(self, t: FloatB) -> tuple[FloatB, FloatB]:
        sc, s = self.scenarios, self._state()
        if not self._time_dep or np.all(t == t[0]):
            return traffic_accels(
                s, float(t[0]), sc.leader, sc.follower, sc.cfg, self._v_m
            )
        al, af = np.empty(self.b), np.empty(self.b)
        for tk in np.unique(t):
            rows = np.flatnonzero(t == tk)
            a, f = traffic_accels(
                s.take(rows),
                float(tk),
                sc.leader.take(rows),
                sc.follower.take(rows),
                sc.cfg,
                self._v_m[rows],
            )
            al[rows], af[rows] = a, f
        return al, af

    def _advance(
        self, out: object, al: FloatB, af: FloatB, t_next: FloatB
    ) -> tuple[TrafficState, FloatB, FloatB]:
        sc, s = self.scenarios, self._state()
        if not self._time_dep or np.all(t_next == t_next[0]):
            new, ax, ay, _ = advance(sc, s, out, al, af, float(t_next[0]))
            return new, ax, ay
        # Rows at different times with time-dependent drivers: advance per time.
        if isinstance(out, PlanStep):
            raise NotImplementedError("unreachable: the shield returns (ax, ay) here")
        ax_, ay_ = cast("tuple[FloatB, FloatB]", out)
        m = np.empty((self.b, 8))
        ax, ay = np.empty(self.b), np.empty(self.b)
        for tk in np.unique(t_next):
            rows = np.flatnonzero(t_next == tk)
            new, a, b, _ = advance(
                sc.take(rows),
                s.take(rows),
                (ax_[rows], ay_[rows]),
                al[rows],
                af[rows],
                float(tk),
            )
            m[rows], ax[rows], ay[rows] = new.to_matrix(), a, b
        return TrafficState.from_matrix(m), ax, ay

    def step(self, action: np.ndarray) -> StepResult:
        """Apply (B, 2) actions (a_x, a_y) [m/s^2] to every episode; see the module doc.

        Raises:
            ValueError: Wrong action shape or non-finite actions.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.b, 2):
            raise ValueError(f"action: expected shape ({self.b}, 2), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action: contains non-finite values")
        a = np.clip(a, self.low.astype(np.float64), self.high.astype(np.float64))
        s, dt, phys = self._state(), self.cfg.dt, self.phys
        t: FloatB = (self.k * dt).astype(np.float64)
        al, af = self._accels(t)
        info: dict[str, np.ndarray] = {}
        out: object = (a[:, 0], a[:, 1])
        if self.shield is not None:
            obs = Observation(state=s, t=float(t[0]), af=af, al=al, f_mode=self._f_mode)
            plan = self.shield(obs, a[:, 0], a[:, 1])
            info["decision"] = np.asarray(plan.info["decision"], dtype=np.int8)
            info["mode"] = np.asarray(plan.info["mode"], dtype=np.int8)
            out = plan
            if self._time_dep and not np.all(t == t[0]):
                out = (plan.ax, plan.ay)  # step means (docs/method.md §2.1 tolerance)
        t_next: FloatB = t + dt
        new, ax, ay = self._advance(out, al, af, t_next)
        hit_l, hit_f = overlap(new, phys)
        collided = hit_l | hit_f
        success = ~collided & (new.y >= phys.w_l - phys.y_s)
        offroad = ~collided & ((new.y < -phys.w_l / 2) | (new.y > 1.5 * phys.w_l))
        terminated = collided | success | offroad
        self.k = self.k + 1
        truncated = ~terminated & (self.k >= self.cfg.n_steps)
        intervened = info.get("decision", np.zeros(self.b, dtype=np.int8)) > 0
        reward = lane_change_reward(
            s.y,
            new.y,
            ax,
            ay,
            success,
            collided | offroad,
            intervened,
            phys,
            self.reward_cfg,
        )
        self.s = new
        info.update(
            collided=collided,
            collided_with=np.where(hit_l, 1, np.where(hit_f, 2, 0)).astype(np.int8),
            success=success,
            offroad=offroad,
            t=self.k * dt,
            ax=ax,
            ay=ay,
            scenario_class=self.scenarios.cls.copy(),
        )
        return StepResult(self.observe(), reward, terminated, truncated, info)


def info_row(info: Mapping[str, np.ndarray], i: int) -> dict[str, Any]:
    """Row ``i`` of a batched info dict as Python scalars (for the single env)."""
    out: dict[str, Any] = {}
    for k, v in info.items():
        x = v[i]
        out[k] = x.item() if isinstance(x, np.generic) else x
    return out
