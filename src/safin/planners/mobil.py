"""The ``mobil`` planner: IDM + MOBIL, the rule-based lane changer of highway-env and SUMO.

MOBIL ("Minimizing Overall Braking Induced by Lane changes", Kesting, Treiber and
Helbing 2007) decides *whether* to change lanes from IDM accelerations:

- safety criterion: the new follower's predicted acceleration behind the ego,
  ã_n = IDM(new follower → ego), must be ≥ −b_safe; for a lane change that the route
  requires (here: the task is to change lanes), also the ego's own predicted
  acceleration behind its new leader, ã_c = IDM(ego → new leader) ≥ −b_safe;
- incentive criterion, for discretionary changes only: ã_c − a_c + p·(ã_n − a_n +
  ã_o − a_o) > Δa_th. The lane change here is mandatory (highway-env's route
  branch), so only the safety criterion decides; politeness p and Δa_th are kept
  for reference.

Parameters are highway-env's defaults (``highway_env.vehicle.behavior.IDMVehicle``,
v1.10): p = 0, b_safe = 2 m/s², Δa_th = 0.2 m/s², a decision every
LANE_CHANGE_DELAY = 1 s, and its IDM for the ego and for the predictions: a = 3 m/s²,
b = 5 m/s², desired centre distance s_0 = 5 m + the vehicle length, T = 1.5 s, δ = 4,
|a| ≤ 6 m/s², the desired speed = the ego's initial speed. Once decided, the change is
not aborted (highway-env aborts only when another vehicle changes into the same lane).

Longitudinally the ego follows, by that IDM, the own-lane leader P (where the state
has one) while its centre is in the original lane (y < w_l/2, highway-env's lane
assignment by the nearest lane centre), and while changing also the target lane's
nearest vehicle ahead (the smaller of the two accelerations).

Lateral motion: exactly the MPC's (:class:`~safin.planners.mpc.MPCPlanner`'s lateral
QP, closed loop). That QP depends on the lateral state only, so from lane-keeping rest
(y = 0, v_y = 0, previous a_y = 0) its closed-loop profile is computed once and
replayed from the decision step; a change that starts from another lateral state
solves the MPC's lateral QP for those rows.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from safin.config import Physics
from safin.sim.dynamics import integrate
from safin.sim.state import Observation, TrafficState
from safin.types import FloatB, PlanStep

__all__ = ["MobilConfig", "MobilPlanner", "highway_idm", "mpc_lateral_profile"]


@dataclass(frozen=True, slots=True)
class MobilConfig:
    """highway-env's IDM and MOBIL defaults (module docstring).

    Attributes:
        politeness: p [-] (unused by a mandatory change).
        b_safe: Maximum braking imposed on the new follower (and, mandatory, on the
            ego) [m/s^2].
        a_gain: Acceleration-gain threshold Δa_th [m/s^2] (discretionary only).
        decision_period: LANE_CHANGE_DELAY [s].
        acc: IDM maximum acceleration a (COMFORT_ACC_MAX) [m/s^2].
        dec: IDM comfortable deceleration b (−COMFORT_ACC_MIN) [m/s^2].
        s0: Desired centre distance at standstill (DISTANCE_WANTED) [m].
        t_gap: Time gap T (TIME_WANTED) [s].
        delta: Free-road exponent δ [-].
        acc_max: Bound on |a| (ACC_MAX) [m/s^2].
    """

    politeness: float = 0.0
    b_safe: float = 2.0  # [m/s^2]
    a_gain: float = 0.2  # [m/s^2]
    decision_period: float = 1.0  # [s]
    acc: float = 3.0  # [m/s^2]
    dec: float = 5.0  # [m/s^2]
    s0: float = 10.0  # [m] (5 m + the 5 m vehicle length: a centre distance)
    t_gap: float = 1.5  # [s]
    delta: float = 4.0  # [-]
    acc_max: float = 6.0  # [m/s^2]


def highway_idm(
    v: FloatB, v0: FloatB, d: FloatB, v_lead: FloatB, c: MobilConfig
) -> FloatB:
    """highway-env's IDM: a·[1 − (v/v_0)^δ] − a·(d*/d)², d* = s_0 + v·T + v·Δv/(2√(ab)).

    Args:
        v: (B,) speed [m/s].
        v0: (B,) desired speed [m/s].
        d: (B,) centre distance to the front vehicle [m]; +inf for none.
        v_lead: (B,) its speed [m/s].
        c: Parameters.

    Returns:
        (B,) acceleration, clipped to ±acc_max [m/s^2].
    """
    free = c.acc * (
        1.0 - (np.maximum(v, 0.0) / np.maximum(np.abs(v0), 1e-2)) ** c.delta
    )
    d_star = c.s0 + v * c.t_gap + v * (v - v_lead) / (2.0 * np.sqrt(c.acc * c.dec))
    with np.errstate(divide="ignore", invalid="ignore"):
        d_safe = np.where(np.abs(d) < 1e-2, 1e-2, d)
        inter = np.where(np.isfinite(d), c.acc * (d_star / d_safe) ** 2, 0.0)
    return np.asarray(np.clip(free - inter, -c.acc_max, c.acc_max), dtype=np.float64)


@functools.lru_cache(maxsize=16)
def mpc_lateral_profile(phys: Physics, dt: float, n: int) -> FloatB:
    """The MPC's closed-loop lateral accelerations from lane-keeping rest, (n,).

    Runs :class:`~safin.planners.mpc.MPCPlanner`'s lateral QP (and its jerk and box
    clip) on one row from y = 0, v_y = 0, previous a_y = 0 for n steps (cached; the
    returned array is read-only).
    """
    from safin.planners.mpc import MPCPlanner

    mpc = MPCPlanner(phys, dt=dt)
    mpc.reset(1)
    y, vy, ayp = np.zeros(1), np.zeros(1), np.zeros(1)
    out = np.empty(n)
    z = np.zeros(1)
    for k in range(n):
        obs = Observation(TrafficState(z, y, z, vy, z, z, z, z), k * dt, z, z, z)
        out[k] = mpc.lateral_action(obs, ayp)[0]
        ayp = out[k : k + 1].copy()
        y, vy = integrate(y, vy, ayp, dt)
    out.flags.writeable = False
    return out


class MobilPlanner:
    """IDM + MOBIL with the MPC's lateral motion (module docstring).

    ``info["mobil_changing"]`` (int8) is 1 from the decision step on.
    """

    def __init__(
        self, phys: Physics, cfg: MobilConfig | None = None, dt: float = 0.1
    ) -> None:
        self.phys = phys
        self.cfg = cfg or MobilConfig()
        self.dt = dt
        self._profile = mpc_lateral_profile(phys, dt, 128)
        self._mpc: object | None = None
        self.reset(0)

    def reset(self, batch: int) -> None:
        """Forget decisions and desired speeds."""
        self._batch = batch
        self._start = np.full(batch, -1, np.int64)  # decision step, -1: none
        self._rest = np.ones(batch, bool)  # the change started from lateral rest
        self._v0 = np.full(batch, np.nan)
        self._ayp = np.zeros(batch)
        self._k = 0
        self._mpc = None

    def _neighbours(self, s: TrafficState) -> tuple[FloatB, FloatB, FloatB, FloatB]:
        """Centre distances and speeds of the target-lane vehicles ahead and behind."""
        inf = np.full(s.batch, np.inf)
        l_ahead, f_ahead = s.xl > s.x, s.xf > s.x
        # the nearest vehicle ahead (L ahead of F always in these scenarios)
        d_ahead = np.where(f_ahead, s.xf - s.x, np.where(l_ahead, s.xl - s.x, inf))
        v_ahead = np.where(f_ahead, s.vxf, np.where(l_ahead, s.vxl, 0.0))
        d_behind = np.where(~f_ahead, s.x - s.xf, np.where(~l_ahead, s.x - s.xl, inf))
        v_behind = np.where(~f_ahead, s.vxf, np.where(~l_ahead, s.vxl, 0.0))
        return d_ahead, v_ahead, d_behind, v_behind

    def __call__(self, obs: Observation) -> PlanStep:
        """(a_x, a_y): IDM along, MOBIL's decision, the MPC's lateral motion."""
        s, c, p = obs.state, self.cfg, self.phys
        if self._batch != s.batch:
            self.reset(s.batch)
        k = round(obs.t / self.dt)
        self._v0 = np.where(np.isnan(self._v0), s.vx, self._v0)
        d_a, v_a, d_b, v_b = self._neighbours(s)
        changing = self._start >= 0
        period = max(round(c.decision_period / self.dt), 1)
        if k % period == 0:
            # MOBIL's safety criterion (mandatory change): new follower and ego
            a_new_f = highway_idm(v_b, v_b, d_b, s.vx, c)
            a_self = highway_idm(s.vx, self._v0, d_a, v_a, c)
            safe = (a_new_f >= -c.b_safe) & (a_self >= -c.b_safe)
            go = ~changing & safe
            if np.any(go):
                self._start = np.where(go, k, self._start)
                self._rest = np.where(
                    go,
                    (np.abs(s.y) < 1e-9) & (np.abs(s.vy) < 1e-9) & (self._ayp == 0),
                    self._rest,
                )
                changing = self._start >= 0
        # longitudinal: IDM in the own lane (behind the own-lane leader P where there
        # is one and the ego's centre is still in the original lane), min with the
        # target lane's while changing (highway-env's IDMVehicle)
        inf = np.full(s.batch, np.inf)
        d_p, v_p = inf, s.vx
        if s.xp is not None and s.vxp is not None:
            in_own = s.p_mask() & (s.y < 0.5 * p.w_l) & (s.xp > s.x)
            d_p = np.where(in_own, s.xp - s.x, inf)
            v_p = np.where(in_own, s.vxp, s.vx)
        a_free = highway_idm(s.vx, self._v0, d_p, v_p, c)
        a_tgt = highway_idm(s.vx, self._v0, d_a, v_a, c)
        ax = np.where(changing, np.minimum(a_free, a_tgt), a_free)
        ax = np.clip(ax, -p.a_x_d, p.a_x_a)
        # lateral: the MPC's profile from the decision step; lane keeping before
        ay = np.zeros(s.batch)
        if k >= self._profile.size:  # a longer horizon: extend the profile
            self._profile = mpc_lateral_profile(p, self.dt, 2 * k)
        step = np.clip(k - self._start, 0, self._profile.size - 1)
        ay = np.where(changing & self._rest, self._profile[step], ay)
        other = np.flatnonzero(changing & ~self._rest)
        if other.size:
            ay[other] = self._mpc_rows(obs, other)
        self._ayp = ay
        info = {"mobil_changing": changing.astype(np.int8)}
        return PlanStep(ax=ax, ay=ay, info=info)

    def _mpc_rows(self, obs: Observation, rows: np.ndarray) -> FloatB:
        """The MPC's lateral action for changes that did not start from rest."""
        from safin.planners.mpc import MPCPlanner

        if self._mpc is None:
            self._mpc = MPCPlanner(self.phys, dt=self.dt)
            self._mpc.reset(self._batch)
        assert isinstance(self._mpc, MPCPlanner)
        return self._mpc.lateral_action(obs, self._ayp, rows)
