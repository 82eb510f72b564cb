"""A SafIn shield for highway-env lane changes (needs ``pip install highway-env``).

:class:`SafinHighwayShield` wraps a highway-env environment with a ``ContinuousAction``
(acceleration and steering) and, at every step:

1. reads the ego, and its leader L and follower F in the *target lane* (the adjacent
   lane chosen at reset), from highway-env's road (``Road.neighbour_vehicles``);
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
  (``lateral_margin`` per side, default 0.5 m);
* speed and the a cos ψ coupling, step-mean (not exact in-step) execution of the
  abort profile, and highway-env's collision check on rotated rectangles: covered by a
  larger minimum gap p_m = l + ``longitudinal_margin`` (default 1 m);
* the worst cases: highway-env's IDM brakes at most at ``IDMVehicle.ACC_MAX`` = 6
  m/s² (= a_x_d) and accelerates at most at its COMFORT_ACC_MAX = 3 m/s² (≤ a_x_f_a =
  4), so the worst-case bounds hold for L and F as long as they are not crashed;
* F's mode: highway-env's F ignores the ego until the ego's centre is in its lane, so
  the default assessment is ``aggressive`` (the learned assessor is trained on docs/method.md §2.3's IDM, not on highway-env's).

What this does to the guarantee: it is no longer a proof. It holds up to the margins
above and only for the situations SafIn models: it does not cover vehicles that
change lanes into the gap (MOBIL cut-ins become a new, closer L with no history),
crashed vehicles (which stop at rates beyond a_x_d), traffic in the original lane
(SafIn assumes it empty: ``own_lane_guard`` adds a separate IDM cap on a_x towards
the ego's own leader, not part of SafIn), or a follower in the original lane that
hits an aborting ego.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safin.config import IDMConfig, Physics
from safin.sim.idm import NOT_IDM, idm_accel
from safin.sim.state import Observation, TrafficState

__all__ = [
    "HighwayBridge",
    "SafinHighwayShield",
    "highway_physics",
    "make_highway_env",
]

_FAR = 1000.0  # [m] position of a phantom L / F when the target lane is empty there


def highway_physics(
    lane_width: float = 4.0,
    vehicle_length: float = 5.0,
    vehicle_width: float = 2.0,
    *,
    lateral_margin: float = 0.5,
    longitudinal_margin: float = 1.0,
    base: Physics | None = None,
) -> Physics:
    """Constants the supervisor assumes on highway-env (module docstring).

    Args:
        lane_width: highway-env's lane width (``StraightLane.DEFAULT_WIDTH`` = 4 m).
        vehicle_length: ``Vehicle.LENGTH`` [m].
        vehicle_width: ``Vehicle.WIDTH`` [m].
        lateral_margin: Added to each side of the ego's width [m].
        longitudinal_margin: Added to the minimum centre gap p_m = length [m].
        base: The other constants (accelerations, a_y limits); the defaults of docs/method.md §1 if None.

    Raises:
        ValueError: Inflated width not below the lane width, or negative margins.
    """
    if lateral_margin < 0 or longitudinal_margin < 0:
        raise ValueError("margins: must be >= 0")
    w_v = vehicle_width + 2 * lateral_margin
    if w_v >= lane_width:
        raise ValueError(
            f"lateral_margin: inflated width {w_v:g} m must be below the lane width {lane_width:g} m"
        )
    return dataclasses.replace(
        base or Physics(),
        w_l=lane_width,
        w_v=w_v,
        l_v=vehicle_length,
        p_m=vehicle_length + longitudinal_margin,
    )


def make_highway_env(
    *,
    vehicles_count: int = 16,
    density: float = 1.5,
    duration: float = 8.0,
    policy_frequency: int = 10,
    simulation_frequency: int = 10,
    render_mode: str | None = None,
    **config: Any,
) -> gym.Env[Any, Any]:
    """A two-lane ``highway-v0`` with continuous (acceleration, steering) actions.

    Acceleration range (−6, 4) m/s² (safin's −a_x_d, a_x_a); policy step 1 /
    ``policy_frequency`` s (0.1 s: safin's δt).
    """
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
        },
    }
    cfg.update(config)
    return gym.make("highway-v0", config=cfg, render_mode=render_mode)


@dataclass(frozen=True, slots=True)
class HighwayBridge:
    """Frame and action conversions between highway-env and safin (module docstring).

    Attributes:
        length: Vehicle length l [m] (the bicycle's wheelbase, l/2 each side).
        accel_range: highway-env's acceleration range [m/s^2].
        steer_range: highway-env's steering range [rad].
    """

    length: float = 5.0
    accel_range: tuple[float, float] = (-6.0, 4.0)
    steer_range: tuple[float, float] = (-math.pi / 4, math.pi / 4)

    def to_highway(
        self, ax: float, ay: float, v: float, psi: float
    ) -> tuple[float, float]:
        """(a_x, a_y) in the road frame → (acceleration, steering δ), unclipped.

        Args:
            ax: Longitudinal acceleration [m/s^2].
            ay: Lateral acceleration [m/s^2], in the frame ``psi`` is measured in
                (the mirror y → −y flips ψ and δ alike).
            v: Speed [m/s].
            psi: Heading relative to the road [rad].
        """
        c = max(math.cos(psi), 1e-3)
        a = ax / c
        v2 = max(v * v, 1.0)  # at a standstill a_y is not reachable: bounded δ
        arg = self.length * (ay - a * math.sin(psi)) / (v2 * c)
        beta = 0.5 * math.asin(min(1.0, max(-1.0, arg)))
        return a, math.atan(2.0 * math.tan(beta))

    def from_highway(
        self, a: float, delta: float, v: float, psi: float
    ) -> tuple[float, float]:
        """(acceleration, steering δ) → (a_x, a_y) in the road frame (forward model)."""
        beta = math.atan(0.5 * math.tan(delta))
        ay = (v * v / self.length) * math.sin(2 * beta) * math.cos(psi) + a * math.cos(
            beta
        ) * math.sin(psi)
        return a * math.cos(psi), ay

    def normalize(self, a: float, delta: float) -> np.ndarray:
        """(acceleration, steering) → highway-env's [−1, 1]² action (clipped)."""
        lo_a, hi_a = self.accel_range
        lo_d, hi_d = self.steer_range
        na = 2 * (a - lo_a) / (hi_a - lo_a) - 1
        nd = 2 * (delta - lo_d) / (hi_d - lo_d) - 1
        return np.clip(np.array([na, nd], dtype=np.float32), -1.0, 1.0)

    def denormalize(self, action: np.ndarray) -> tuple[float, float]:
        """highway-env's [−1, 1]² action → (acceleration, steering)."""
        u = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        lo_a, hi_a = self.accel_range
        lo_d, hi_d = self.steer_range
        return lo_a + (u[0] + 1) * 0.5 * (hi_a - lo_a), lo_d + (u[1] + 1) * 0.5 * (
            hi_d - lo_d
        )


class SafinHighwayShield(gym.Wrapper[Any, np.ndarray, Any, np.ndarray]):
    """Filter a highway-env agent's lane change through the SafIn supervisor.

    The wrapped environment must use ``ContinuousAction`` with both acceleration and
    steering (``make_highway_env`` builds one). At reset the target lane is the
    adjacent lane (towards ``side``, or the only one); the episode terminates on a
    crash (highway-env's) or, with ``terminate_on_success``, when the ego is entirely
    in the target lane.

    Args:
        env: The highway-env environment.
        shield: Filter actions through the supervisor (False: only convert).
        assess: F's assessment (``aggressive``: the default here, see module doc).
        action_mode: ``"safin"``: the agent acts with (a_x, a_y) [m/s^2] in the
            road frame, y towards the target lane; ``"highway"``: highway-env's own
            normalised (acceleration, steering), mapped through the bicycle model.
        phys: Constants for the supervisor; :func:`highway_physics` of the env when
            None.
        own_lane_guard: Cap a_x, before and after the supervisor, by an IDM (h_s = 5
            m, t_g = 1.5 s, as highway-env's) towards the ego's leader in the
            original lane while the ego's centre is there (not SafIn, which assumes
            that lane empty; keeps the comparison about the lane change).
        insert_ego: At reset, move the ego into the middle of the traffic (highway-env
            spawns it behind every other vehicle, where a target-lane follower never
            exists).
        side: +1 / −1: which adjacent lane is the target when both exist.
        terminate_on_success: End the episode once the ego is entirely in the target
            lane.

    ``info`` adds: ``decision``, ``mode`` (shielded), ``agent_action`` and
    ``applied_action`` ((a_x, a_y) [m/s^2]), ``safin_state`` (8,) and
    ``safin_features`` (7,), ``success``, ``crash_kind`` (``""``, ``"target"``:
    with the tracked L or F, ``"other"``: anything else).
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        *,
        shield: bool = True,
        assess: str = "aggressive",
        action_mode: str = "safin",
        phys: Physics | None = None,
        own_lane_guard: bool = True,
        insert_ego: bool = True,
        side: int = 1,
        terminate_on_success: bool = True,
    ) -> None:
        super().__init__(env)
        from highway_env.envs.common.action import ContinuousAction
        from highway_env.vehicle.kinematics import Vehicle

        u: Any = env.unwrapped
        at = getattr(u, "action_type", None)
        if not isinstance(at, ContinuousAction) or not (at.lateral and at.longitudinal):
            raise ValueError(
                "env: the highway-env action must be ContinuousAction with acceleration and steering"
            )
        if action_mode not in ("safin", "highway"):
            raise ValueError(
                f"action_mode: expected 'safin' or 'highway', got {action_mode!r}"
            )
        if side not in (1, -1):
            raise ValueError(f"side: expected 1 or -1, got {side!r}")
        self.dt = 1.0 / float(u.config["policy_frequency"])
        self.bridge = HighwayBridge(
            length=float(Vehicle.LENGTH),
            accel_range=tuple(at.acceleration_range),
            steer_range=tuple(at.steering_range),
        )
        self._veh_w = float(Vehicle.WIDTH)
        self._phys_given = phys
        self.phys = phys or highway_physics(
            vehicle_length=Vehicle.LENGTH, vehicle_width=Vehicle.WIDTH
        )
        self.shield_on = shield
        self.assess = assess
        self.action_mode = action_mode
        self.own_lane_guard = own_lane_guard
        self.insert_ego = insert_ego
        self.side = side
        self.terminate_on_success = terminate_on_success
        self._shield: Any = None
        if shield:
            from safin.envs.shield import Shield

            self._shield = Shield(self.phys, assess, dt=self.dt)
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
        self._lanes: tuple[Any, Any] | None = None

    # ------------------------------------------------------------------ reset

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset highway-env, place the ego, and pick the target lane."""
        obs, info = self.env.reset(**kwargs)
        u: Any = self.env.unwrapped
        if self.insert_ego:
            self._insert_ego(u)
            obs = u.observation_type.observe()
        ego = u.vehicle
        net = u.road.network
        orig = ego.lane_index
        lanes = net.all_side_lanes(orig)
        i = orig[2]
        j = i + self.side if 0 <= i + self.side < len(lanes) else i - self.side
        if not 0 <= j < len(lanes):
            raise ValueError("env: the road needs at least two lanes")
        self._orig_index, self._target_index = orig, (orig[0], orig[1], j)
        lo, lt = net.get_lane(self._orig_index), net.get_lane(self._target_index)
        self._lanes = (lo, lt)
        r_target = lo.local_coordinates(lt.position(0.0, 0.0))[1]
        self._sign = 1.0 if r_target > 0 else -1.0
        self._w_l = abs(r_target)
        if abs(self._w_l - self.phys.w_l) > 1e-6 and self._phys_given is None:
            self.phys = dataclasses.replace(self.phys, w_l=self._w_l)
            if self.shield_on:
                from safin.envs.shield import Shield

                self._shield = Shield(self.phys, self.assess, dt=self.dt)
        self._t = 0.0
        if self._shield is not None:
            self._shield.reset_rows(np.arange(1), 1)
        state, *_ = self._measure()
        info = dict(info)
        info["safin_state"] = state.to_matrix()[0]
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
        u.road.vehicles.remove(victim)
        ego.on_state_update()

    # ----------------------------------------------------------------- frames

    def _coords(self, v: Any) -> tuple[float, float, float, float]:
        """(x, y, v_x, v_y) of a highway-env vehicle in safin's frame."""
        assert self._lanes is not None
        lo = self._lanes[0]
        s, r = lo.local_coordinates(v.position)
        psi = v.heading - lo.heading_at(s)
        return (
            s,
            self._sign * r,
            v.speed * math.cos(psi),
            self._sign * v.speed * math.sin(psi),
        )

    def _measure(self) -> tuple[TrafficState, float, float, Any, Any]:
        """Safin state (B = 1), a_l, a_f, and the L and F vehicles (or None)."""
        u: Any = self.env.unwrapped
        ego = u.vehicle
        x, y, vx, vy = self._coords(ego)
        front, rear = u.road.neighbour_vehicles(ego, self._target_index)
        if front is not None:
            xl, _, vxl, _ = self._coords(front)
            al = float(front.action.get("acceleration", 0.0))
        else:
            xl, vxl, al = x + _FAR, vx, 0.0
        if rear is not None:
            xf, _, vxf, _ = self._coords(rear)
            af = float(rear.action.get("acceleration", 0.0))
        else:
            xf, vxf, af = x - _FAR, vx, 0.0
        state = TrafficState.from_arrays(
            x=x,
            y=y,
            vx=max(vx, 0.0),
            vy=vy,
            xl=xl,
            vxl=max(vxl, 0.0),
            xf=xf,
            vxf=max(vxf, 0.0),
        )
        return state, al, af, front, rear

    def _own_lane_cap(self, state: TrafficState) -> float:
        """IDM acceleration towards the ego's leader in the original lane [m/s^2]."""
        u: Any = self.env.unwrapped
        front, _ = u.road.neighbour_vehicles(u.vehicle, self._orig_index)
        if front is None:
            return math.inf
        xo, _, vo, _ = self._coords(front)
        v = float(state.vx[0])
        gap = np.array([xo - float(state.x[0]) - self.phys.l_v])
        a = idm_accel(
            gap,
            np.array([v]),
            np.array([vo]),
            np.array([max(v, vo) + 5.0]),
            np.array([self.guard_h_s]),
            np.array([self.guard_t_g]),
            self._idm,
        )
        return float(a[0])

    # ------------------------------------------------------------------- step

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Filter the action through the supervisor and step highway-env."""
        u: Any = self.env.unwrapped
        ego = u.vehicle
        state, al, af, front, rear = self._measure()
        psi = float(math.atan2(state.vy[0], max(state.vx[0], 1e-9)))  # safin frame
        v = float(ego.speed)
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action: expected 2 finite values, got {action!r}")
        if self.action_mode == "highway":
            acc, delta = self.bridge.denormalize(a)
            ax, ay = self.bridge.from_highway(acc, self._sign * delta, v, psi)
        else:
            ax = float(np.clip(a[0], -self.phys.a_x_d, self.phys.a_x_a))
            ay = float(np.clip(a[1], -self.phys.a_y_evasion, self.phys.a_y_evasion))
        agent = (ax, ay)
        in_own_lane = self.own_lane_guard and float(state.y[0]) < self._w_l / 2
        cap = self._own_lane_cap(state) if in_own_lane else math.inf
        ax = min(ax, cap)
        extra: dict[str, Any] = {}
        if self._shield is not None:
            obs = Observation(
                state=state,
                t=self._t,
                af=np.array([af]),
                al=np.array([al]),
                f_mode=np.array([NOT_IDM], dtype=np.int8),
            )
            plan = self._shield(obs, np.array([ax]), np.array([ay]))
            ax, ay = float(plan.ax[0]), float(plan.ay[0])
            extra["decision"] = int(plan.info["decision"][0])
            extra["mode"] = int(plan.info["mode"][0])
            # The abort's "+A until t_2" assumes an empty original lane (docs/method.md §1):
            # the own-lane cap keeps priority there (it only brakes harder, which
            # keeps the gap to L and may cost gap to F: a documented trade-off).
            ax = min(ax, cap)
        acc, delta = self.bridge.to_highway(ax, ay, v, psi)
        native = self.bridge.normalize(acc, self._sign * delta)
        obs_, reward, terminated, truncated, info = self.env.step(native)
        self._t += self.dt
        new, *_ = self._measure()
        crashed = bool(ego.crashed)
        kind = ""
        if crashed:
            hit = [w for w in (front, rear) if w is not None and w.crashed]
            kind = "target" if hit else "other"
        success = (
            not crashed and float(new.y[0]) >= self._w_l - (self._w_l - self._veh_w) / 2
        )
        if success and self.terminate_on_success:
            terminated = True
        info = dict(info)
        info.update(
            extra,
            agent_action=np.array(agent),
            applied_action=np.array([ax, ay]),
            safin_state=new.to_matrix()[0],
            safin_features=np.array(
                [
                    new.y[0],
                    new.vx[0],
                    new.vy[0],
                    new.xl[0] - new.x[0],
                    new.vxl[0],
                    new.x[0] - new.xf[0],
                    new.vxf[0],
                ]
            ),
            success=success,
            crash_kind=kind,
        )
        return obs_, float(reward), bool(terminated), bool(truncated), info
