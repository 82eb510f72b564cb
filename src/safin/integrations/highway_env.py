"""A SafIn shield for highway-env lane changes (needs ``pip install highway-env``).

:class:`SafinHighwayShield` wraps a highway-env environment as its users configure
it: with the default ``DiscreteMetaAction`` each meta-action is vetted over the
control period (:mod:`safin.integrations.highway_meta`); with a ``ContinuousAction``
(acceleration and steering) the wrapper, at every step:

1. reads the ego, and its leader L and follower F in the *target lane* (the lane the
   ego moves towards, or the adjacent lane chosen at reset in the ``lane-change``
   task), from highway-env's road (``Road.neighbour_vehicles``);
2. maps them to safin's frame (docs/method.md §1): x along the road (the original lane's
   longitudinal coordinate of the vehicle centres), y lateral from the original lane's
   centre towards the target lane, v_x = v·cos ψ, v_y = v·sin ψ with ψ the heading
   relative to the lane (``to_safin_state``);
3. filters the agent's (a_x, a_y) through the SafIn supervisor (docs/method.md §6) built for the
   constants of highway-env's vehicles plus margins (``highway_physics``);
4. converts the result back to highway-env's action (``to_highway_action``).

Bridging highway-env's kinematic bicycle and safin's point mass
----------------------------------------------------------------
highway-env moves the vehicle centre with velocity v·(cos(ψ+β), sin(ψ+β)),
ψ' = v·sin β / (l/2), v' = a, with slip angle β = atan(tan(δ)/2) from the steering
δ (held over the step). Its rear axle point p_r = p − (l/2)(cos ψ, sin ψ) has no slip:
p_r' = v cos β (cos ψ, sin ψ). So in the road frame the rear axle is a double
integrator laterally, with

    a_y = d/dt (v cos β sin ψ) = (v² / l) sin 2β cos ψ + a cos β sin ψ,

and a_x ≈ a cos ψ longitudinally. The wrapper inverts this at the current speed and
heading (a kinematic-bicycle inversion):

    a    = a_x / cos ψ,
    β    = ½ asin(clip(l (a_y − a sin ψ) / (v² cos ψ), −1, 1)),
    δ    = atan(2 tan β),    clipped to the action's steering range,

and the agent's native actions are mapped forward with the same model. What differs
from the point mass, and how the wrapper covers it:

* the centre leads the slip-free rear axle laterally by (l/2)(sin ψ − sin ψ₀) within a
  manoeuvre (≤ (l/2)·|v_y|/v ≈ 0.2 m at v = 25 m/s, |v_y| = 2 m/s), and the heading
  turns the rectangle (lateral half-extent (w/2) cos ψ + (l/2)|sin ψ|): both are
  covered by inflating the vehicle width the supervisor assumes
  (``lateral_margin`` per side; the continuous shield's default derives it from the
  measured largest heading and lateral one-step error:
  :func:`~safin.integrations.highway_frame.lateral_margin`, 0.62 m);
* speed and the a cos ψ coupling, step-mean (not exact in-step) execution of the
  abort profile and the centre leading the rear axle: measured, not tuned
  (``examples/highway_mismatch.py``: one step after an action the ego is at most
  0.060 m and 0.042 m/s from safin's point mass, over 2,696 shielded steps), and
  covered by the robust supervisor (docs/method.md §5.9) with the error bounds
  :data:`MODEL_MISMATCH` err_x = err_v = 0.1 (an error of the ego's own prediction
  is, in the gaps, an error of L's and F's relative state; the latency is 0 because
  highway-env applies a continuous action at once and holds it for the step);
  highway-env's collision check on rotated rectangles: p_m = l + w·sin(ψ_max) with
  the measured largest heading (:func:`shield_physics`). The discrete vetting
  predicts the ego with highway-env's own vehicle and controller (no mismatch,
  measured), so only the rotated box's margins remain, from the heading measured
  under highway-env's meta-actions (:data:`~safin.integrations.highway_frame.DISCRETE_MISMATCH`:
  p_m = l + 0.91 m and 0.51 m a side, where it had the hand-tuned 1 m and 0.5 m);
* the worst cases: highway-env's IDM brakes at most at ``IDMVehicle.ACC_MAX`` = 6
  m/s² (= a_x_d) and accelerates at most at its COMFORT_ACC_MAX = 3 m/s² (≤ a_x_f_a =
  4), so the worst-case bounds hold for L and F as long as they are not crashed;
* F's mode: highway-env's F ignores the ego until the ego's centre is in its lane, so
  the default assessment is ``aggressive`` (the learned assessor is trained on docs/method.md §2.3's IDM, not on highway-env's).

What this does to the guarantee: it is no longer a proof. It holds up to the bounds
and margins above (measured on the example's agents, not proven for every agent) and only for the situations SafIn models: it does not cover vehicles that
change lanes into the gap (MOBIL cut-ins become a new, closer L with no history),
crashed vehicles (which stop at rates beyond a_x_d), traffic in the original lane
(SafIn assumes it empty: ``own_lane_guard`` adds a separate IDM cap on a_x towards
the ego's own leader, not part of SafIn), or a follower in the original lane that
hits an aborting ego.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safin.config import IDMConfig, Physics
from safin.integrations.highway_frame import (
    MODEL_MISMATCH,
    HighwayBridge,
    LanePair,
    discrete_shield_physics,
    highway_physics,
    lane_pair,
    shield_physics,
)
from safin.integrations.highway_meta import (
    nearest_safe,
    own_lane_safe,
    period_safe,
    predict_meta,
)
from safin.sim.idm import NOT_IDM, idm_accel
from safin.sim.state import Observation, TrafficState

__all__ = [
    "BRAKING_TARGET_SPEEDS",
    "MODEL_MISMATCH",
    "TASKS",
    "HighwayBridge",
    "LanePair",
    "SafinHighwayShield",
    "highway_physics",
    "lane_pair",
    "make_highway_env",
    "shield_physics",
]

SAFIN_DT = 0.1
"""[s] The step safin's analysis and networks are built for (the paper's δt)."""

_FAR = 1000.0  # [m] position of a phantom L / F when the target lane is empty there


BRAKING_TARGET_SPEEDS = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)
"""``DiscreteMetaAction`` target speeds [m/s] with which SLOWER can brake the ego to a
stop (highway-env's default 20, 25, 30 m/s cannot slow it below 20 m/s)."""


def make_highway_env(
    *,
    vehicles_count: int = 16,
    density: float = 1.5,
    duration: float = 8.0,
    policy_frequency: int = 10,
    simulation_frequency: int = 10,
    render_mode: str | None = None,
    action: str = "continuous",
    target_speeds: Sequence[float] | None = None,
    **config: Any,
) -> gym.Env[Any, Any]:
    """A two-lane ``highway-v0`` for the ``lane-change`` task of the shield.

    ``action="continuous"``: (acceleration, steering) with the acceleration range
    (−6, 4) m/s² (safin's −a_x_d, a_x_a); ``"discrete"``: highway-env's
    ``DiscreteMetaAction``, with ``target_speeds`` [m/s] for its FASTER / SLOWER
    (None: highway-env's default 20, 25, 30 m/s, which cannot slow the ego below
    20 m/s; see :class:`SafinHighwayShield`). Policy step 1 / ``policy_frequency`` s
    (0.1 s: safin's δt). ``config`` overrides any highway-env setting.
    """
    if action not in ("continuous", "discrete"):
        raise ValueError(f"action: expected 'continuous' or 'discrete', got {action!r}")
    if target_speeds is not None and action != "discrete":
        raise ValueError("target_speeds: only for action='discrete'")
    import highway_env  # noqa: F401  (registers highway-v0)

    cfg = {
        "lanes_count": 2,
        "vehicles_count": vehicles_count,
        "vehicles_density": density,
        "duration": duration,
        "policy_frequency": policy_frequency,
        "simulation_frequency": simulation_frequency,
        "action": {
            "type": "ContinuousAction",
            "acceleration_range": (-6.0, 4.0),
            "steering_range": (-math.pi / 4, math.pi / 4),
        }
        if action == "continuous"
        else {"type": "DiscreteMetaAction"}
        | ({} if target_speeds is None else {"target_speeds": list(target_speeds)}),
    }
    cfg.update(config)
    return gym.make("highway-v0", config=cfg, render_mode=render_mode)


TASKS = ("highway", "lane-change")
"""Values of ``SafinHighwayShield(task=...)``."""


class SafinHighwayShield(
    gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs
):
    """Filter a highway-env agent's lane changes through the SafIn supervisor.

    It accepts highway-env as its users configure it:

    * ``DiscreteMetaAction`` (highway-env's default): LANE_LEFT / LANE_RIGHT and the
      speed meta-actions are vetted over the whole control period and an unsafe one
      is replaced by the safe action nearest to it
      (:mod:`safin.integrations.highway_meta`);
    * ``ContinuousAction`` with acceleration and steering: the agent's action is
      mapped to safin's (a_x, a_y) through the kinematic bicycle (module
      docstring), filtered by the supervisor (proceed / hesitate / abort), and
      mapped back.

    ``policy_frequency`` sets the control period T: the discrete vetting predicts
    the whole period; the continuous shield runs the supervisor with step T (the
    action is held for T), and warns when T exceeds safin's analysis step of 0.1 s,
    because highway-env then holds the *steering* for T, which turns the heading
    further than a held a_y would.

    With ``task="highway"`` (the default) highway-env's task is kept as it is: its
    observation, action space, reward, termination and vehicle placement; the
    lane change SafIn checks is whichever the ego is making (the lane it moves
    towards from the lane it last drove inside). ``task="lane-change"`` is safin's
    experiment instead: at reset the ego is moved into the middle of the traffic
    (``insert_ego``), the target lane is the adjacent lane towards ``side``, the
    episode ends once the ego is entirely in it (``terminate_on_success``), and an
    own-lane guard caps a_x towards the ego's leader in its original lane.

    Args:
        env: The highway-env environment.
        shield: Filter actions through the supervisor (False: only convert/observe).
        assess: F's assessment (``aggressive``: the default here, see module doc).
        task: ``"highway"`` or ``"lane-change"`` (above).
        action_mode: Continuous actions only. ``"highway"`` (default): highway-env's
            own normalised (acceleration, steering). ``"safin"``: the agent acts with
            (a_x, a_y) [m/s^2] in the road frame, y towards the target lane (the
            action space becomes that box; ``lane-change`` task only).
        phys: Constants for the supervisor; :func:`highway_physics` of the env when
            None.
        own_lane_guard: Cap a_x, before and after the supervisor, by an IDM (h_s = 5
            m, t_g = 1.5 s, as highway-env's) towards the ego's leader in the
            original lane while the ego's centre is there (not SafIn, which assumes
            that lane empty). Continuous actions; default: on for ``lane-change``.
        insert_ego: At reset, move the ego into the middle of the traffic (highway-env
            spawns it behind every other vehicle, where a target-lane follower never
            exists). Default: on for ``lane-change``.
        side: +1 / −1: which adjacent lane is the target when both exist
            (``lane-change``).
        terminate_on_success: End the episode once the ego is entirely in the target
            lane. Default: on for ``lane-change``.

    ``info`` adds ``decision`` (0 the agent's action is applied, 1 hesitate or
    replaced by a safe action, 2 abort or no safe action: the largest margin),
    ``mode`` (F treated as aggressive 1 / cautious 0, −1 when no lane change was
    checked), ``agent_action`` and ``applied_action`` (the action indices, or (a_x,
    a_y) [m/s^2] for continuous actions), ``safe_actions`` (discrete), and with
    ``lane-change`` ``safin_state`` (8,), ``safin_features`` (7,), ``success``,
    ``crash_kind`` (``""``, ``"target"``: with the tracked L or F, ``"other"``).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        *,
        shield: bool = True,
        assess: str = "aggressive",
        task: str = "highway",
        action_mode: str = "highway",
        phys: Physics | None = None,
        own_lane_guard: bool | None = None,
        insert_ego: bool | None = None,
        side: int = 1,
        terminate_on_success: bool | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, shield=shield, assess=assess, task=task, action_mode=action_mode,
            phys=phys, own_lane_guard=own_lane_guard, insert_ego=insert_ego,
            side=side, terminate_on_success=terminate_on_success,
        )  # fmt: skip
        gym.Wrapper.__init__(self, env)
        from highway_env.envs.common.action import (
            ContinuousAction,
            DiscreteAction,
            DiscreteMetaAction,
        )
        from highway_env.vehicle.kinematics import Vehicle

        u: Any = env.unwrapped
        at = getattr(u, "action_type", None)
        if isinstance(at, DiscreteMetaAction):
            self.discrete = True
        elif (
            isinstance(at, ContinuousAction)
            and not isinstance(at, DiscreteAction)  # a quantised ContinuousAction
            and at.lateral
            and at.longitudinal
        ):
            self.discrete = False
        else:
            raise ValueError(
                "env: the highway-env action must be DiscreteMetaAction or "
                "ContinuousAction with acceleration and steering, got "
                f"{type(at).__name__}"
            )
        if task not in TASKS:
            raise ValueError(f"task: expected one of {', '.join(TASKS)}, got {task!r}")
        if action_mode not in ("safin", "highway"):
            raise ValueError(
                f"action_mode: expected 'safin' or 'highway', got {action_mode!r}"
            )
        if action_mode == "safin" and (self.discrete or task != "lane-change"):
            raise ValueError(
                "action_mode: 'safin' needs ContinuousAction and task='lane-change'"
            )
        if side not in (1, -1):
            raise ValueError(f"side: expected 1 or -1, got {side!r}")
        lc = task == "lane-change"
        self.task = task
        self.sim_frequency = int(u.config["simulation_frequency"])
        self.policy_frequency = int(u.config["policy_frequency"])
        self.dt = 1.0 / float(self.policy_frequency)
        self.substeps = max(1, self.sim_frequency // self.policy_frequency)
        if not self.discrete and self.dt > SAFIN_DT + 1e-9:
            warnings.warn(
                f"policy_frequency = {self.policy_frequency} Hz: highway-env holds "
                f"each (acceleration, steering) for {self.dt:g} s, longer than the "
                f"0.1 s step of safin's analysis; the supervisor checks a held "
                "(a_x, a_y) over that period, but a held steering angle keeps turning "
                "the heading: use policy_frequency >= 10 for the shield's model",
                UserWarning,
                stacklevel=2,
            )
        if self.discrete:
            ts = np.asarray(getattr(at, "target_speeds", [0.0]), dtype=np.float64)
            if ts.size and float(ts.min()) > 0.0:
                warnings.warn(
                    f"DiscreteMetaAction: the lowest target speed is {ts.min():g} m/s "
                    "(highway-env's default target speeds are 20, 25, 30 m/s), so no "
                    "meta-action slows the ego below it: behind a slower vehicle in "
                    "its lane the shield may find no safe action (it then applies the "
                    "one with the largest margin, decision 2). Give the action "
                    "target speeds down to 0, e.g. make_highway_env(action='discrete', "
                    "target_speeds=BRAKING_TARGET_SPEEDS) "
                    f"({', '.join(f'{v:g}' for v in BRAKING_TARGET_SPEEDS)} m/s)",
                    UserWarning,
                    stacklevel=2,
                )
        if not self.discrete:
            self.bridge = HighwayBridge(
                length=float(Vehicle.LENGTH),
                accel_range=tuple(at.acceleration_range),
                steer_range=tuple(at.steering_range),
            )
        self._veh_w = float(Vehicle.WIDTH)
        self._phys_given = phys
        # Continuous actions: the measured model mismatch as error bounds (robust
        # supervisor); the discrete vetting predicts with highway-env's own vehicle,
        # so only the rotated box's margins remain (both measured, highway_frame).
        self.phys = phys or (
            discrete_shield_physics(Vehicle.LENGTH, Vehicle.WIDTH)
            if self.discrete
            else shield_physics(Vehicle.LENGTH, Vehicle.WIDTH)
        )
        self.shield_on = shield
        self.assess = assess
        self.action_mode = action_mode
        self.own_lane_guard = lc if own_lane_guard is None else own_lane_guard
        self.insert_ego = lc if insert_ego is None else insert_ego
        self.terminate_on_success = (
            lc if terminate_on_success is None else terminate_on_success
        )
        self.side = side
        self._shields: dict[float, Any] = {}
        self._assessors: dict[float, Any] = {}
        if action_mode == "safin":
            p = self.phys
            self.action_space = spaces.Box(
                np.array([-p.a_x_d, -p.a_y_evasion], dtype=np.float32),
                np.array([p.a_x_a, p.a_y_evasion], dtype=np.float32),
                dtype=np.float32,
            )
        self._idm = IDMConfig()
        self.guard_h_s = (
            5.0  # [m] standstill gap of the own-lane cap (highway-env's d0 − l)
        )
        self.guard_t_g = (
            1.5  # [s] time gap of the own-lane cap (highway-env's TIME_WANTED)
        )
        self._t = 0.0
        self._home: tuple[Any, Any, int] | None = None
        self._pair: LanePair | None = None
        self._cache: dict[Any, Any] = {}
        self._ids: dict[tuple[Any, ...], int] = {}  # slot identities (_slot_ids)

    @property
    def lane_pair(self) -> LanePair | None:
        """The lane change of the ``lane-change`` task (None for ``highway``)."""
        return self._pair

    # ------------------------------------------------------------------ helpers

    def _phys_for(self, w_l: float) -> Physics:
        if abs(w_l - self.phys.w_l) > 1e-6 and self._phys_given is None:
            return dataclasses.replace(self.phys, w_l=w_l)
        return self.phys

    def _shield_for(self, phys: Physics) -> Any:
        sh = self._shields.get(phys.w_l)
        if sh is None:
            from safin.envs.shield import Shield

            sh = self._shields[phys.w_l] = Shield(phys, self.assess, dt=self.dt)
        return sh

    def _aggressive(self, obs: Observation, phys: Physics) -> bool:
        a = self._assessors.get(phys.w_l)
        if a is None:
            from safin.envs.shield import make_assessment

            a = self._assessors[phys.w_l] = make_assessment(self.assess, phys)
        return bool(np.asarray(a(obs)).reshape(-1)[0] != 0)

    def _neighbours(
        self, pair: LanePair, x: float, vx: float
    ) -> tuple[float, float, float, float, float, float, Any, Any]:
        """L's and F's (x, v_x, a) in the pair's target lane, phantoms when absent."""
        u: Any = self.env.unwrapped
        front, rear = u.road.neighbour_vehicles(u.vehicle, pair.target)
        if front is not None:
            xl, _, vxl, _ = pair.coords(front.position, front.heading, front.speed)
            al = float(front.action.get("acceleration", 0.0))
        else:
            xl, vxl, al = x + _FAR, vx, 0.0
        if rear is not None:
            xf, _, vxf, _ = pair.coords(rear.position, rear.heading, rear.speed)
            af = float(rear.action.get("acceleration", 0.0))
        else:
            xf, vxf, af = x - _FAR, vx, 0.0
        return xl, max(vxl, 0.0), al, xf, max(vxf, 0.0), af, front, rear

    def _measure_now(
        self, pair: LanePair
    ) -> tuple[TrafficState, float, float, Any, Any]:
        """:meth:`_measure`, once per pair and step (the road does not move between)."""
        key = (pair.origin, pair.target)
        got = self._cache.get(key)
        if got is None:
            got = self._cache[key] = self._measure(pair)
        return got

    def _measure(self, pair: LanePair) -> tuple[TrafficState, float, float, Any, Any]:
        """Safin state (B = 1) in ``pair``'s frame, a_l, a_f, and the L and F vehicles."""
        ego: Any = self.env.unwrapped.vehicle  # type: ignore[attr-defined]
        x, y, vx, vy = pair.coords(ego.position, ego.heading, ego.speed)
        xl, vxl, al, xf, vxf, af, front, rear = self._neighbours(pair, x, vx)
        state = TrafficState.from_arrays(
            x=x, y=y, vx=max(vx, 0.0), vy=vy, xl=xl, vxl=vxl, xf=xf, vxf=vxf
        )
        return state, al, af, front, rear

    def _own_lane_leader(self, lane: Any) -> tuple[tuple[float, float] | None]:
        """The ego's leader in its home lane as (p_x, v_x) on that lane, or None."""
        u: Any = self.env.unwrapped
        assert self._home is not None
        front, _ = u.road.neighbour_vehicles(u.vehicle, self._home)
        if front is None:
            return (None,)
        fr = LanePair(self._home, self._home, lane, 1.0, 0.0)
        x, _, vx, _ = fr.coords(front.position, front.heading, front.speed)
        return ((x, max(vx, 0.0)),)

    def _observation(
        self, state: TrafficState, al: float, af: float, ids: np.ndarray | None = None
    ) -> Observation:
        return Observation(
            state=state, t=self._t, af=np.array([af]), al=np.array([al]),
            f_mode=np.array([NOT_IDM], dtype=np.int8), ids=ids,
        )  # fmt: skip

    def _side_lane(
        self, origin: tuple[Any, Any, int], direction: float
    ) -> tuple[Any, Any, int] | None:
        """The lane next to ``origin`` on the side of the lateral ``direction``."""
        u: Any = self.env.unwrapped
        net = u.road.network
        lo = net.get_lane(origin)
        for cand in net.side_lanes(origin):
            r = float(lo.local_coordinates(net.get_lane(cand).position(0.0, 0.0))[1])
            if r * direction > 0:
                return tuple(cand)
        return None

    def _update_home(self) -> None:
        """The original lane: the lane the ego last drove entirely inside."""
        if self.task == "lane-change":
            return
        ego: Any = self.env.unwrapped.vehicle  # type: ignore[attr-defined]
        lane = ego.road.network.get_lane(ego.lane_index)
        r = float(lane.local_coordinates(ego.position)[1])
        if abs(r) <= (lane.width_at(0.0) - self._veh_w) / 2:
            self._home = tuple(ego.lane_index)

    def _pair_towards(
        self, target: tuple[Any, Any, int] | None, direction: float
    ) -> LanePair | None:
        """The lane change the ego makes: towards ``target`` or laterally ``direction``."""
        if self.task == "lane-change":
            return self._pair
        assert self._home is not None
        u: Any = self.env.unwrapped
        net = u.road.network
        home = self._home
        if target is not None and tuple(target) != home and target[:2] == home[:2]:
            if abs(target[2] - home[2]) > 1:  # two lanes over: from the lane before it
                step = 1 if target[2] > home[2] else -1
                home = (home[0], home[1], target[2] - step)
            return lane_pair(net, home, (target[0], target[1], int(target[2])))
        ego = u.vehicle
        r = float(net.get_lane(home).local_coordinates(ego.position)[1])
        if abs(r) > (net.get_lane(home).width_at(0.0) - self._veh_w) / 2:
            direction = r  # still (partly) over the neighbour lane: returning
        elif target is not None and tuple(target) == home:
            return None
        if direction == 0:
            return None
        side = self._side_lane(home, direction)
        return None if side is None else lane_pair(net, home, side)

    # ------------------------------------------------------------------ reset

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset highway-env, place the ego (``insert_ego``), and pick the lanes."""
        obs, info = self.env.reset(**kwargs)
        u: Any = self.env.unwrapped
        if self.insert_ego:
            self._insert_ego(u)
            obs = u.observation_type.observe()
        ego = u.vehicle
        net = u.road.network
        self._home = tuple(ego.lane_index)
        self._t = 0.0
        info = dict(info)
        if self.task == "lane-change":
            orig = tuple(ego.lane_index)
            lanes = net.all_side_lanes(orig)
            i = orig[2]
            j = i + self.side if 0 <= i + self.side < len(lanes) else i - self.side
            if not 0 <= j < len(lanes):
                raise ValueError("env: the road needs at least two lanes")
            self._pair = lane_pair(net, orig, (orig[0], orig[1], j))
            state, *_ = self._measure(self._pair)
            info["safin_state"] = state.to_matrix()[0]
        for sh in self._shields.values():
            sh.reset_rows(np.arange(1), 1)
        self._ids.clear()
        return obs, info

    def _insert_ego(self, u: Any) -> None:
        """Move the ego to the place of a vehicle in the middle of the traffic."""
        ego = u.vehicle
        others = [v for v in u.road.vehicles if v is not ego]
        if len(others) < 4:
            return
        others.sort(key=lambda v: v.position[0])
        n = len(others)
        k = int(u.np_random.integers(n // 4, max(n // 4 + 1, (3 * n) // 4)))
        victim = others[k]
        ego.position = victim.position.copy()
        ego.heading = victim.heading
        ego.speed = float(victim.speed)
        if hasattr(ego, "target_lane_index"):
            ego.target_lane_index = victim.lane_index
            ego.target_speed = float(victim.speed)
        u.road.vehicles.remove(victim)
        ego.on_state_update()

    def _own_lane_cap(self, pair: LanePair, vx: float, x: float) -> float:
        """IDM acceleration towards the ego's leader in the original lane [m/s^2]."""
        u: Any = self.env.unwrapped
        front, _ = u.road.neighbour_vehicles(u.vehicle, pair.origin)
        if front is None:
            return math.inf
        xo, _, vo, _ = pair.coords(front.position, front.heading, front.speed)
        gap = np.array([xo - x - self.phys.l_v])
        a = idm_accel(
            gap, np.array([vx]), np.array([vo]), np.array([max(vx, vo) + 5.0]),
            np.array([self.guard_h_s]), np.array([self.guard_t_g]), self._idm,
        )  # fmt: skip
        return float(a[0])

    # ------------------------------------------------------------------- step

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Vet the action (module docstring) and step highway-env with the result."""
        if self._home is None:
            raise RuntimeError("reset() must be called before step()")
        native: Any
        self._cache = {}
        if self.discrete:
            native, extra = self._vet_discrete(action)
        else:
            native, extra = self._filter_continuous(action)
        pair = self._pair
        before = self._measure_now(pair) if pair is not None else None
        obs, reward, terminated, truncated, info = self.env.step(native)
        self._t += self.dt
        self._update_home()
        info = dict(info)
        info.update(extra)
        if pair is not None and before is not None:
            ego: Any = self.env.unwrapped.vehicle  # type: ignore[attr-defined]
            new, *_ = self._measure(pair)
            crashed = bool(ego.crashed)
            kind = ""
            if crashed:
                hit = [w for w in before[3:] if w is not None and w.crashed]
                kind = "target" if hit else "other"
            y = float(new.y[0])
            success = not crashed and y >= pair.w_l - (pair.w_l - self._veh_w) / 2
            if success and self.terminate_on_success:
                terminated = True
            info.update(
                safin_state=new.to_matrix()[0],
                safin_features=np.array([y, new.vx[0], new.vy[0], new.xl[0] - new.x[0],
                                         new.vxl[0], new.x[0] - new.xf[0], new.vxf[0]]),
                success=success,
                crash_kind=kind,
            )  # fmt: skip
        return obs, float(reward), bool(terminated), bool(truncated), info

    def _vet_discrete(self, action: Any) -> tuple[int, dict[str, Any]]:
        """Vet a meta-action over the control period (:mod:`highway_meta`)."""
        u: Any = self.env.unwrapped
        a = np.asarray(action).reshape(-1)
        n_act = int(getattr(self.action_space, "n", 0))
        if a.size != 1 or not self.action_space.contains(int(a[0])):
            raise ValueError(f"action: expected one of 0..{n_act - 1}, got {action!r}")
        proposed = int(a[0])
        extra: dict[str, Any] = {"agent_action": proposed, "applied_action": proposed}
        if not self.shield_on:
            return proposed, extra
        ego = u.vehicle
        h = 1.0 / self.sim_frequency
        labels: dict[int, str] = dict(u.action_type.actions)
        home_lane = u.road.network.get_lane(self._home)
        safe: dict[int, bool] = {}
        margin: dict[int, float] = {}
        end: dict[int, tuple[float, float]] = {}
        modes: dict[int, int] = {}
        own: tuple[tuple[float, float] | None] | None = None
        assert self._home is not None
        own_frame = LanePair(self._home, self._home, home_lane, 1.0, 0.0)
        r_now = float(home_lane.local_coordinates(ego.position)[1])
        in_home = abs(r_now) < home_lane.width_at(0.0) / 2
        for idx, label in labels.items():
            pred = predict_meta(ego, label, self.substeps, h)
            s_end, r_end = home_lane.local_coordinates(pred.position[-1])
            psi = pred.heading[-1] - home_lane.heading_at(s_end)
            end[idx] = (float(r_end), float(pred.speed[-1] * math.cos(psi)))
            ok, m, modes[idx] = True, math.inf, -1
            if in_home:  # centre in its own lane: its leader there (highway_meta)
                if own is None:
                    own = self._own_lane_leader(home_lane)
                ex = np.array([own_frame.coords(p, hd, sp)[::2] for p, hd, sp in
                               zip(pred.position, pred.heading, pred.speed, strict=True)])  # fmt: skip
                ok, m = own_lane_safe(ex, own[0], h, self.phys)
            pair = self._pair_towards(pred.target_lane, float(r_end) - r_now)
            if pair is not None:  # the lane change: SafIn over the period
                phys = self._phys_for(pair.w_l)
                e = np.array([pair.coords(p, hd, sp) for p, hd, sp in
                              zip(pred.position, pred.heading, pred.speed, strict=True)])  # fmt: skip
                state, al, af, *_ = self._measure_now(pair)
                aggr = self._aggressive(self._observation(state, al, af), phys)
                ok2, m2 = period_safe(
                    e, (float(state.xl[0]), float(state.vxl[0])),
                    (float(state.xf[0]), float(state.vxf[0])), aggr, h, phys,
                )  # fmt: skip
                ok, m, modes[idx] = ok and ok2, min(m, m2), int(aggr)
            safe[idx], margin[idx] = ok, m
        # ties (e.g. LANE_LEFT on the left edge, which highway-env runs as IDLE) go
        # to the action that changes least
        pref = ("IDLE", "SLOWER", "FASTER", "LANE_LEFT", "LANE_RIGHT")
        order = sorted(labels, key=lambda i: pref.index(labels[i]))
        chosen = nearest_safe(
            proposed, safe, end, margin, home_lane.width_at(0.0), order
        )
        # 2: no meta-action is safe (the chosen one, the proposed one included, has
        # the largest margin); 1: a safe one replaced the proposed one
        decision = 2 if not safe[chosen] else (0 if chosen == proposed else 1)
        extra.update(
            applied_action=chosen,
            decision=decision,
            mode=modes[chosen],
            safe_actions=sorted(i for i in order if safe[i]),
        )
        return chosen, extra

    def _filter_continuous(self, action: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """The supervisor over a continuous action (module docstring)."""
        u: Any = self.env.unwrapped
        ego = u.vehicle
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action: expected 2 finite values, got {action!r}")
        v = float(ego.speed)
        # The lateral direction the agent asks for, in the home lane's frame.
        assert self._home is not None
        net = u.road.network
        home = self._pair
        if home is None:  # highway task: the home lane's own frame
            home = LanePair(self._home, self._home, net.get_lane(self._home), 1.0, 0.0)
        _, _, hvx, hvy = home.coords(ego.position, ego.heading, v)
        psi_h = math.atan2(hvy, max(hvx, 1e-9))
        if self.action_mode == "highway":
            acc, delta = self.bridge.denormalize(a)
            ax_h, ay_h = self.bridge.from_highway(acc, home.sign * delta, v, psi_h)
        else:
            ax_h, ay_h = float(a[0]), float(a[1])
        pair = self._pair_towards(None, ay_h if self.task == "highway" else 1.0)
        if pair is None:  # no lane change under way: nothing for SafIn to check
            return a.astype(np.float32), {
                "decision": 0, "mode": -1, "agent_action": np.array([ax_h, ay_h]),
                "applied_action": np.array([ax_h, ay_h]),
            }  # fmt: skip
        phys = self._phys_for(pair.w_l)
        state, al, af, front, rear = self._measure_now(pair)
        psi = float(math.atan2(state.vy[0], max(state.vx[0], 1e-9)))
        ids = self._slot_ids(pair, front, rear)
        if self.action_mode == "highway":
            acc, delta = self.bridge.denormalize(a)
            ax, ay = self.bridge.from_highway(acc, pair.sign * delta, v, psi)
        else:
            ax = float(np.clip(a[0], -phys.a_x_d, phys.a_x_a))
            ay = float(np.clip(a[1], -phys.a_y_evasion, phys.a_y_evasion))
        agent = (ax, ay)
        cap = math.inf
        if self.own_lane_guard and float(state.y[0]) < pair.w_l / 2:
            cap = self._own_lane_cap(pair, float(state.vx[0]), float(state.x[0]))
        ax = min(ax, cap)
        extra: dict[str, Any] = {"decision": 0, "mode": -1}
        if self.shield_on:
            plan = self._shield_for(phys)(
                self._observation(state, al, af, ids), np.array([ax]), np.array([ay])
            )
            ax, ay = float(plan.ax[0]), float(plan.ay[0])
            extra["decision"] = int(plan.info["decision"][0])
            extra["mode"] = int(plan.info["mode"][0])
            # The abort's "+A until t_2" assumes an empty original lane (docs/method.md §1):
            # the own-lane cap keeps priority there.
            ax = min(ax, cap)
        extra.update(agent_action=np.array(agent), applied_action=np.array([ax, ay]))
        if self.action_mode == "highway" and (ax, ay) == agent:
            return a.astype(np.float32), extra  # unchanged: the agent's own action
        return self._native(ax, ay, v, psi, pair.sign), extra

    def _slot_ids(self, pair: LanePair, front: Any, rear: Any) -> np.ndarray:
        """(1, 3) identities of L, F (and no P) for the robust observer.

        The observer carries a vehicle's bounds from step to step only while its slot
        holds the same vehicle (:attr:`~safin.sim.state.Observation.ids`); on
        highway-env the target lane's leader and follower change (a cut-in, an
        overtaking F), and so does the lane pair whose frame the coordinates are in,
        so an identity is the vehicle *and* the pair: a small integer per
        (origin, target, vehicle) seen since the last reset. The key holds the
        vehicle object itself (highway-env's vehicles hash by identity), so a
        vehicle removed from the road cannot hand its ``id()`` on to a new one.
        """
        out = np.full((1, 3), -1, dtype=np.int64)
        for j, veh in enumerate((front, rear)):
            key = (pair.origin, pair.target, veh)
            out[0, j] = self._ids.setdefault(key, len(self._ids))
        return out

    def _native(
        self, ax: float, ay: float, v: float, psi: float, sign: float
    ) -> np.ndarray:
        acc, delta = self.bridge.to_highway(ax, ay, v, psi)
        return self.bridge.normalize(acc, sign * delta)
