"""The MPC lane-change planner: the paper's 'MPC' baseline and data generator (docs/method.md §4).

At every step the planner solves, for the whole batch at once, quadratic programs over
the next N accelerations of the ego, applies the first, and warm-starts the next step
from the shifted plan (receding horizon, closed loop).

Model ("perfect", docs/method.md §4): the ego double integrator of :mod:`safin.sim.dynamics` with
zero-order hold, p_{k+1} = p_0 + (k+1)·δt·v_0 + Σ_{j≤k} δt²·(k − j + ½)·a_j and
v_{k+1} = v_0 + δt·Σ_{j≤k} a_j, per axis (:func:`horizon_matrices`). L is predicted
with its true constant acceleration (stopping at v = 0), F at constant speed; the MPC
does not model F's reaction, which is why it collides in some scenarios (paper: 7-28 %).

The problem is split into a lateral and a longitudinal QP, coupled through the lane
occupancy (what makes the full problem mixed-integer):

1. **Lateral QP** over a_y (N variables):
   min Σ_k w_y·(p_{y,k+1} − w_l)² + w_u·a_{y,k}²  s.t. |a_y| ≤ a_y_plan and
   |a_{y,k} − a_{y,k−1}| ≤ jerk (k = 0 against the previously applied a_y). The
   "lane-changing time" half of the objective (docs/method.md §4). Its plan says at which steps
   the ego would occupy the target lane (p_{y,k+1} > y_s).
2. **Longitudinal QP** over a_x (N variables):
   min Σ_k w_f·δt·[c(v_0)·max(a_{x,k}, 0) + b'(v_0)·(v_{x,k} − v_0)]
       + w_v·(v_{x,k+1} − v_ref,k+1)² + w_u·a_{x,k}²
   s.t. −a_x_d ≤ a_x ≤ a_x_a, |Δa_x| ≤ jerk, v_{x,k+1} ≥ 0, and at every step of
   step 1's occupancy p_{x,f,k+1} + p_m ≤ p_{x,k+1} ≤ p_{x,l,k+1} − p_m, softened by
   the slack penalty w_slack·d + ½·w_slack2·d² (d the shortfall). The fuel term is
   Kamal's polynomial with max(a, 0) (docs/method.md §4 trap 1: the epigraph variable z ≥ a,
   z ≥ 0 of the standard form, which the exact OSQP reference keeps, is folded into
   the batched solver's proximal step), c and b linearised at the current speed v_0;
   the speed tracking is the travel-time half of the objective (docs/method.md §4 trap 2).
3. **Lane decision** (``lane_decision="feasible"``): if no admissible plan reaches the
   gap window (a closed-form envelope test, :meth:`MPCPlanner.reachable_shortfall`),
   or the plan of step 2 still falls short by more than ``viol_tol``, the ego does not
   enter: the lateral QP is solved again towards y_s − abort_margin with
   p_{y,k+1} ≤ y_s at every k, so the ego waits at the edge of its own lane (an ego
   that cannot stay below y_s brakes laterally as hard as it may, back towards its
   lane: :meth:`MPCPlanner.must_abort`). ``"always"`` keeps step 1's lateral plan, like
   the paper's MPC, whose success and collision rates add up to 100 % (with it this
   MPC crosses at 1.90 s in every class, as the paper's does). In both modes a window
   that fails the envelope test is not posed as safety rows (an infeasible
   soft-constrained QP is LP-like and very slow for ADMM); a speed reference towards
   the window centre replaces them, which keeps positioning the ego for the gap.

Because P and A of each QP are the same for every scenario (the state enters only q,
the bounds l, u and the fuel slope; inactive rows get infinite bounds), one
factorisation serves the whole batch (:class:`~safin.planners.qp.BatchADMM`).

Fallback: a problem that neither the ADMM nor the exact OSQP re-solve could solve gets
the safe action a_x = max(a_x,prev − jerk, −a_x_d) (the hardest braking the jerk limit
allows) and the a_y that stops the lateral motion as fast as jerk and a_y_plan allow.
Such steps are counted (``MPCPlanner.stats["fallback"]``, ``info["mpc_status"] == 2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from safin.config import Physics
from safin.planners.qp import (
    STATUS_ADMM,
    STATUS_FAILED,
    STATUS_OSQP,
    ADMMSettings,
    BatchADMM,
    QPResult,
    QPStructure,
    shift_blocks,
)
from safin.sim.state import Observation
from safin.types import BoolB, FloatB, PlanStep

__all__ = [
    "KAMAL_B",
    "KAMAL_C",
    "MPCConfig",
    "MPCPlanner",
    "MPCProblems",
    "accel_envelope",
    "fuel_rate",
    "horizon_matrices",
]

KAMAL_B = (0.1569, 2.450e-2, -7.415e-4, 5.975e-5)
"""Kamal et al. (2011) idle fuel coefficients b0..b3 [ml/s per (m/s)^i] (docs/method.md §4)."""
KAMAL_C = (0.07224, 9.681e-2, 1.075e-3)
"""Kamal et al. (2011) acceleration fuel coefficients c0..c2 (docs/method.md §4)."""


def fuel_rate(v: FloatB, a: FloatB) -> FloatB:
    """Kamal's fuel rate f(v, a) = Σ b_i v^i + max(a, 0)·Σ c_i v^i [ml/s] (docs/method.md §4).

    Args:
        v: (B,) speed [m/s].
        a: (B,) acceleration [m/s^2].
    """
    b0, b1, b2, b3 = KAMAL_B
    c0, c1, c2 = KAMAL_C
    idle = b0 + v * (b1 + v * (b2 + v * b3))
    return np.asarray(idle + np.maximum(a, 0.0) * (c0 + v * (c1 + v * c2)), np.float64)


def _lat_solver() -> ADMMSettings:
    return ADMMSettings(rho=1.0, eps_abs=1e-3, eps_rel=1e-3)


def _lon_solver() -> ADMMSettings:
    return ADMMSettings(rho=0.1, eps_abs=1e-3, eps_rel=1e-3)


@dataclass(frozen=True, slots=True)
class MPCConfig:
    """Settings of the MPC (docs/method.md §4; every value but the fuel model is a CHOICE).

    Attributes:
        horizon: N, steps of the planner's δt in the horizon (30 × 0.1 s = 3 s).
        w_f: Weight of the fuel term (docs/method.md §4: 1) [1/ml].
        w_y: Weight of the lateral tracking (p_y − w_l)² (docs/method.md §4: 10) [1/m²].
        w_u: Weight of a_x² and a_y² (docs/method.md §4: 0.1) [s⁴/m²].
        w_v: Weight of the speed tracking (v_x − v_ref)², the travel-time half of the
            objective [s²/m²].
        speed_ref: ``"leader"``: v_ref is L's predicted speed (the flow of the target
            lane; observable, so an NN can learn the policy); ``"initial"``: the ego's
            speed at its first step after ``reset``.
        fuel_idle: Include the idle term b(v) linearised at v_0.
        jerk: Largest change of a_x and of a_y per step (docs/method.md §4: 1.0) [m/s^2].
        w_slack: Linear (exact) penalty of a gap shortfall, per step [1/m].
        w_slack2: Quadratic penalty of a gap shortfall, per step [1/m²].
        viol_tol: Largest predicted gap shortfall with which the ego still enters the
            target lane (``lane_decision="feasible"``) [m].
        tau_position: Time constant of the positioning speed reference used while the
            gap window cannot be reached [s].
        abort_margin: A waiting ego that cannot stay below y_s − abort_margin brakes
            laterally as hard as it may instead of solving the waiting QP [m].
        lane_decision: ``"feasible"`` (wait when the gaps cannot be kept) or
            ``"always"`` (always follow the lateral plan of step 1).
        solver_lat: ADMM settings of the two lateral QPs.
        solver_lon: ADMM settings of the longitudinal QP.
    """

    horizon: int = 30
    w_f: float = 1.0
    w_y: float = 10.0
    w_u: float = 0.1
    w_v: float = 0.5
    speed_ref: str = "leader"
    fuel_idle: bool = True
    jerk: float = 1.0  # [m/s^2 per step]
    w_slack: float = 1e3
    w_slack2: float = 1e2
    viol_tol: float = 0.05  # [m]
    tau_position: float = 3.0  # [s]
    abort_margin: float = 0.05  # [m]
    lane_decision: str = "feasible"
    solver_lat: ADMMSettings = field(default_factory=_lat_solver)
    solver_lon: ADMMSettings = field(default_factory=_lon_solver)

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and 2 <= self.horizon <= 200):
            raise ValueError(
                f"mpc.horizon: expected an int in [2, 200], got {self.horizon!r}"
            )
        for name in ("w_f", "w_y", "w_v", "w_slack", "w_slack2", "viol_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"mpc.{name}: must be a number >= 0, got {v!r}")
        for name in ("w_u", "jerk", "tau_position", "abort_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"mpc.{name}: must be a number > 0, got {v!r}")
        if self.speed_ref not in ("leader", "initial"):
            raise ValueError(
                f"mpc.speed_ref: expected 'leader' or 'initial', got {self.speed_ref!r}"
            )
        if self.lane_decision not in ("feasible", "always"):
            raise ValueError(
                "mpc.lane_decision: expected 'feasible' or 'always', "
                f"got {self.lane_decision!r}"
            )


def horizon_matrices(n: int, dt: float) -> tuple[FloatB, FloatB, FloatB]:
    """Condensed double-integrator maps of an N-step zero-order-hold horizon (docs/method.md §2.1).

    Args:
        n: Horizon N.
        dt: Step δt [s].

    Returns:
        (Gv, Gp, Dj), each (N, N): v_{k+1} − v_0 = (Gv a)_k,
        p_{k+1} − p_0 − (k+1)·δt·v_0 = (Gp a)_k with Gp[k, j] = δt²·(k − j + ½) for
        j ≤ k, and the differences (Dj a)_k = a_k − a_{k−1} (row 0: a_0).
    """
    k = np.arange(n)
    lower = k[:, None] >= k[None, :]
    Gv = np.where(lower, dt, 0.0)
    Gp = np.where(lower, dt * dt * (k[:, None] - k[None, :] + 0.5), 0.0)
    Dj = np.eye(n) - np.eye(n, k=-1)
    return Gv, Gp, Dj


def accel_envelope(
    a_prev: FloatB, jerk: float, a_lo: float, a_hi: float, n: int
) -> tuple[FloatB, FloatB]:
    """Pointwise extreme accelerations of every jerk- and box-admissible plan.

    a_min,k = max(a_prev − (k+1)·jerk, a_lo) and a_max,k = min(a_prev + (k+1)·jerk,
    a_hi). Each is itself admissible, and since positions and speeds grow with every
    a_j (Gp, Gv >= 0) it reaches the lowest (highest) p and v at every k at once.

    Args:
        a_prev: (B,) previously applied acceleration [m/s^2].
        jerk: Largest change per step [m/s^2].
        a_lo: Lower acceleration bound [m/s^2].
        a_hi: Upper acceleration bound [m/s^2].
        n: Horizon N.

    Returns:
        (a_min, a_max), each (B, N) [m/s^2].
    """
    ramp = jerk * np.arange(1, n + 1)[None, :]
    ap = a_prev[:, None]
    return np.maximum(ap - ramp, a_lo), np.minimum(ap + ramp, a_hi)


@dataclass(frozen=True, slots=True)
class MPCProblems:
    """The vectors of one step's QPs for a batch (what differs between scenarios).

    Attributes:
        q: (B, N) linear cost.
        l: (B, m) lower row bounds.
        u: (B, m) upper row bounds.
        h: (B, 1) hinge slope (the longitudinal fuel term), or None.
    """

    q: FloatB
    l: FloatB
    u: FloatB
    h: FloatB | None = None


def _take_obs(obs: Observation, sel: npt.NDArray[np.intp]) -> Observation:
    return Observation(
        state=obs.state.take(sel),
        t=obs.t,
        af=obs.af[sel],
        al=obs.al[sel],
        f_mode=obs.f_mode[sel],
    )


class MPCPlanner:
    """Batched receding-horizon MPC lane-change planner (a :class:`~safin.types.Planner`).

    Args:
        phys: Physical constants (bounds, lane geometry, p_m).
        cfg: MPC settings.
        dt: Planner step, also the step of the horizon [s].

    Attributes:
        stats: Counters since construction: ``steps`` (scenario-steps planned),
            ``qp`` (QPs solved), ``admm`` (converged in the batched ADMM), ``osqp``
            (re-solved exactly by OSQP), ``failed`` (unsolved QPs), ``fallback``
            (scenario-steps that got the safe fallback action), ``wait``
            (scenario-steps where the lane decision was not to enter), ``unreachable``
            (scenario-steps whose gap window failed the envelope test), ``iters``
            (ADMM iterations summed over problems).
    """

    def __init__(self, phys: Physics, cfg: MPCConfig | None = None, dt: float = 0.1):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a positive number, got {dt!r}")
        self.phys = phys
        self.cfg = cfg or MPCConfig()
        self.dt = dt
        c, N = self.cfg, self.cfg.horizon
        Gv, Gp, Dj = horizon_matrices(N, dt)
        self.Gv, self.Gp, self.Dj = Gv, Gp, Dj
        eye = np.eye(N)
        P_lat = 2.0 * (c.w_y * Gp.T @ Gp + c.w_u * eye)
        P_lon = 2.0 * (c.w_v * Gv.T @ Gv + c.w_u * eye)
        #: Lateral QP rows: a_y box, jerk.
        self.s_lat = QPStructure(P_lat, np.vstack([eye, Dj]), m_hinge=0, m_box=2 * N)
        #: Waiting lateral QP rows: a_y box, jerk, p_y upper bound.
        self.s_wait = QPStructure(
            P_lat, np.vstack([eye, Dj, Gp]), m_hinge=0, m_box=3 * N
        )
        #: Longitudinal QP rows: a_x box + fuel hinge, jerk, v >= 0, soft gap window.
        self.s_lon = QPStructure(
            P_lon,
            np.vstack([eye, Dj, Gv, Gp]),
            m_hinge=N,
            m_box=2 * N,
            w1=np.full(N, c.w_slack),
            w2=np.full(N, c.w_slack2),
        )
        self.solver_lat = BatchADMM(self.s_lat, c.solver_lat)
        self.solver_wait = BatchADMM(self.s_wait, c.solver_lat)
        self.solver_lon = BatchADMM(self.s_lon, c.solver_lon)
        # Idle-fuel gradient: Σ_{k=1}^{N−1} (v_k − v_0) = Σ_{k=0}^{N−2} (Gv a)_k.
        self._idle_grad = Gv[: N - 1].sum(axis=0)  # (N,)
        self._k1 = dt * np.arange(1, N + 1)[None, :]  # (1, N) times t + (k+1)δt [s]
        self.stats: dict[str, int] = dict.fromkeys(
            (
                "steps",
                "qp",
                "admm",
                "osqp",
                "failed",
                "fallback",
                "wait",
                "unreachable",
                "iters",
            ),
            0,
        )
        self.reset(0)

    # ------------------------------------------------------------------ state
    def reset(self, batch: int) -> None:
        """Forget warm starts and previous actions; prepare for ``batch`` scenarios."""
        N = self.cfg.horizon
        self._batch = batch
        self._a_prev = np.zeros((batch, 2))  # previously applied (a_x, a_y) [m/s^2]
        self._v_init = np.full(batch, np.nan)
        self._warm = {
            "lat": (np.zeros((batch, N)), np.zeros((batch, 2 * N))),
            "wait": (np.zeros((batch, N)), np.zeros((batch, 3 * N))),
            "lon": (np.zeros((batch, N)), np.zeros((batch, 4 * N))),
        }
        self._have_warm = {k: np.zeros(batch, bool) for k in self._warm}

    # ------------------------------------------------------------- predictions
    def predict_traffic(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """Predicted L and F positions at t + (k+1)·δt, k = 0..N−1 (docs/method.md §4).

        L keeps its current (true, constant) acceleration ``obs.al`` until it stops;
        F keeps its speed.

        Returns:
            (x_l (B, N), x_f (B, N)) [m].
        """
        s, t = obs.state, self._k1
        al = np.asarray(obs.al, dtype=np.float64)[:, None]
        vl = s.vxl[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_stop = np.where(al < 0, -vl / np.where(al < 0, al, -1.0), np.inf)
        te = np.minimum(t, t_stop)  # (B, N) time L keeps moving [s]
        x_l = s.xl[:, None] + vl * te + 0.5 * al * te * te
        x_f = s.xf[:, None] + s.vxf[:, None] * t
        return x_l, x_f

    def leader_speed(self, obs: Observation) -> FloatB:
        """L's predicted speed max(v_l + a_l·t, 0) at t + (k+1)·δt, (B, N) [m/s]."""
        return np.maximum(obs.state.vxl[:, None] + obs.al[:, None] * self._k1, 0.0)

    # ------------------------------------------------------------ the problems
    def _jerk_bounds(self, a_prev: FloatB) -> tuple[FloatB, FloatB]:
        N, J = self.cfg.horizon, self.cfg.jerk
        B = a_prev.shape[0]
        lo = np.full((B, N), -J)
        hi = np.full((B, N), J)
        lo[:, 0] += a_prev
        hi[:, 0] += a_prev
        return lo, hi

    def lateral_problems(
        self, obs: Observation, a_prev: FloatB, wait: bool = False
    ) -> MPCProblems:
        """q, l, u of the lateral QP.

        Args:
            obs: Observation.
            a_prev: (B,) previously applied a_y [m/s^2].
            wait: Track y_wait = y_s − ``abort_margin`` instead of w_l and add
                p_{y,k+1} ≤ y_s for every k (for problems that can stay below y_wait
                at every step, see :meth:`must_abort`). Tracking w_l against the
                constraint would park the plan on it, with a dense chain of active
                position constraints whose multipliers oscillate (slow for ADMM).

        Returns:
            Problems for :attr:`s_lat` (or :attr:`s_wait` if ``wait``).
        """
        c, p, N = self.cfg, self.phys, self.cfg.horizon
        s = obs.state
        B = s.batch
        y_free = s.y[:, None] + s.vy[:, None] * self._k1  # (B, N) [m]
        y_ref = p.y_s - c.abort_margin if wait else p.w_l
        q = 2.0 * c.w_y * (y_free - y_ref) @ self.Gp
        jl, ju = self._jerk_bounds(a_prev)
        box = np.full((B, N), p.a_y_plan)
        lo = [-box, jl]
        hi = [box, ju]
        if wait:
            lo.append(np.full((B, N), -np.inf))
            hi.append(p.y_s - y_free)
        return MPCProblems(q, np.concatenate(lo, axis=1), np.concatenate(hi, axis=1))

    def must_abort(self, obs: Observation, a_prev: FloatB) -> tuple[BoolB, FloatB]:
        """Whether the ego cannot stay below y_s − ``abort_margin`` at every step.

        The lowest reachable lateral positions y_min,k come from the hardest lateral
        braking the jerk and a_y_plan limits allow (:func:`accel_envelope`), which is
        also the one plan that reaches all of them. If some y_min,k exceeds
        y_s − margin, the waiting constraint p_y ≤ y_s leaves (almost) no freedom and
        its optimum starts with that braking, which is applied directly.

        Returns:
            (abort (B,), a_brake (B,) the first acceleration of that braking [m/s^2]).
        """
        c, p, N = self.cfg, self.phys, self.cfg.horizon
        s = obs.state
        a_min, _ = accel_envelope(a_prev, c.jerk, -p.a_y_plan, p.a_y_plan, N)
        y_min = s.y[:, None] + s.vy[:, None] * self._k1 + a_min @ self.Gp.T
        abort = np.max(y_min, axis=1) > p.y_s - c.abort_margin
        return abort, a_min[:, 0]

    def longitudinal_problems(
        self,
        obs: Observation,
        a_prev: FloatB,
        occupied: npt.NDArray[np.bool_],
        position: BoolB | None = None,
    ) -> tuple[MPCProblems, FloatB, FloatB]:
        """q, l, u, h of the longitudinal QP.

        Args:
            obs: Observation.
            a_prev: (B,) previously applied a_x [m/s^2].
            occupied: (B, N) whether the ego is planned to occupy the target lane at
                t + (k+1)·δt; the gap-window rows are active there.
            position: (B,) problems whose window cannot be reached: their window rows
                are dropped and the speed reference becomes v_c,k + (c_0 − p_x)/τ
                (c = (p_{x,l} + p_{x,f})/2 the window centre, v_c its speed), which
                steers the ego towards the gap while it waits.

        Returns:
            (problems, lo, hi): the problems for :attr:`s_lon` and the (B, N) window
            lo = p_{x,f} + p_m ≤ p_x ≤ hi = p_{x,l} − p_m in absolute coordinates [m].
        """
        c, p, N, dt = self.cfg, self.phys, self.cfg.horizon, self.dt
        s = obs.state
        B = s.batch
        v0 = s.vx
        v_l = self.leader_speed(obs)
        if c.speed_ref == "leader":
            v_ref = v_l
        else:
            v_ref = np.broadcast_to(self._v_init[:, None], (B, N))
        if position is not None and np.any(position):
            v_c = 0.5 * (v_l + s.vxf[:, None])  # (B, N) [m/s]
            pull = (0.5 * (s.xl + s.xf) - s.x) / c.tau_position  # (B,) [m/s]
            v_pos = np.maximum(v_c + pull[:, None], 0.0)
            v_ref = np.where(position[:, None], v_pos, v_ref)
            occupied = occupied & ~position[:, None]
        q = 2.0 * c.w_v * (v0[:, None] - v_ref) @ self.Gv
        _, b1, b2, b3 = KAMAL_B
        if c.fuel_idle:
            db = b1 + v0 * (2 * b2 + 3 * b3 * v0)  # (B,) b'(v0) [ml/s per m/s]
            q = q + (c.w_f * dt * db)[:, None] * self._idle_grad[None, :]
        c0, c1, c2 = KAMAL_C
        h = (c.w_f * dt * (c0 + v0 * (c1 + c2 * v0)))[:, None]  # (B, 1) fuel slope
        x_l, x_f = self.predict_traffic(obs)
        lo, hi = x_f + p.p_m, x_l - p.p_m
        # An empty window: the L1 penalty of the two one-sided rows is constant
        # between the bounds, i.e. the distance to the swapped interval (plus const).
        lo_s, hi_s = np.minimum(lo, hi), np.maximum(lo, hi)
        x_free = s.x[:, None] + v0[:, None] * self._k1
        jl, ju = self._jerk_bounds(a_prev)
        # v_{k+1} >= 0, relaxed to the highest reachable speed where even that is < 0
        _, a_max = accel_envelope(a_prev, c.jerk, -p.a_x_d, p.a_x_a, N)
        dv_max = a_max @ self.Gv.T  # (B, N) highest reachable v_{k+1} − v_0
        v_lo = np.minimum(-v0[:, None], dv_max - 1e-6)
        l = np.concatenate(
            [
                np.full((B, N), -p.a_x_d),
                jl,
                v_lo,
                np.where(occupied, lo_s - x_free, -np.inf),
            ],
            axis=1,
        )
        u = np.concatenate(
            [
                np.full((B, N), p.a_x_a),
                ju,
                np.full((B, N), np.inf),
                np.where(occupied, hi_s - x_free, np.inf),
            ],
            axis=1,
        )
        return MPCProblems(q, l, u, h), lo, hi

    def reachable_shortfall(
        self,
        obs: Observation,
        a_prev: FloatB,
        occupied: npt.NDArray[np.bool_],
        lo: FloatB,
        hi: FloatB,
    ) -> FloatB:
        """A lower bound on the gap shortfall of every admissible plan (envelope test).

        Every plan with |Δa_x| ≤ jerk, −a_x_d ≤ a_x ≤ a_x_a and v_x ≥ 0 has speeds
        between max(0, v_0 + δt·Σ a_min) and v_0 + δt·Σ a_max (:func:`accel_envelope`)
        and so (trapezoid rule, exact for piecewise-constant a) positions between
        x_min,k and x_max,k. Its shortfall max(lo_k − x_k, x_k − hi_k) at an occupied
        step is then at least max(lo_k − x_max,k, x_min,k − hi_k, (lo_k − hi_k)/2).

        Args:
            obs: Observation.
            a_prev: (B,) previously applied a_x [m/s^2].
            occupied: (B, N) occupied steps.
            lo: (B, N) lower end of the window [m].
            hi: (B, N) upper end of the window [m].

        Returns:
            (B,) lower bound of the largest shortfall over the occupied steps [m]
            (0 when no step is occupied).
        """
        c, p, N, dt = self.cfg, self.phys, self.cfg.horizon, self.dt
        s = obs.state
        a_min, a_max = accel_envelope(a_prev, c.jerk, -p.a_x_d, p.a_x_a, N)
        v0 = s.vx[:, None]
        v_lo = np.maximum(v0 + dt * np.cumsum(a_min, axis=1), 0.0)
        v_hi = v0 + dt * np.cumsum(a_max, axis=1)
        v_lo_prev = np.concatenate([v0, v_lo[:, :-1]], axis=1)
        v_hi_prev = np.concatenate([v0, v_hi[:, :-1]], axis=1)
        x_min = s.x[:, None] + np.cumsum(0.5 * dt * (v_lo_prev + v_lo), axis=1)
        x_max = s.x[:, None] + np.cumsum(0.5 * dt * (v_hi_prev + v_hi), axis=1)
        short = np.maximum.reduce([lo - x_max, x_min - hi, 0.5 * (lo - hi)])
        return np.asarray(np.where(occupied, short, 0.0).max(axis=1, initial=0.0))

    # ------------------------------------------------------------------- step
    def _solve(
        self,
        key: str,
        solver: BatchADMM,
        pr: MPCProblems,
        sel: npt.NDArray[np.intp] | None = None,
        x_alt: FloatB | None = None,
    ) -> QPResult:
        """Solve warm-started from the shifted previous solution; store this one.

        ``x_alt`` (rows of ``sel``) is the primal warm start of problems without one.
        """
        N = self.cfg.horizon
        xw, yw = self._warm[key]
        have = self._have_warm[key]
        if sel is not None:
            xw, yw, have = xw[sel], yw[sel], have[sel]
        if x_alt is not None:
            xw = np.where(have[:, None], xw, x_alt)
        yw = np.where(have[:, None], yw, 0.0)
        res = solver.solve(pr.q, pr.l, pr.u, pr.h, x0=xw, y0=yw)
        st = self.stats
        st["qp"] += res.status.size
        st["admm"] += int(np.sum(res.status == STATUS_ADMM))
        st["osqp"] += int(np.sum(res.status == STATUS_OSQP))
        st["failed"] += int(np.sum(res.status == STATUS_FAILED))
        st["iters"] += int(res.iters.sum())
        xs, ys = shift_blocks(res.x, N), shift_blocks(res.y, N)
        ok = res.status != STATUS_FAILED
        if sel is None:
            self._warm[key] = (xs, ys)
            self._have_warm[key] = ok
        else:
            self._warm[key][0][sel] = xs
            self._warm[key][1][sel] = ys
            self._have_warm[key][sel] = ok
        return res

    def lateral_action(
        self,
        obs: Observation,
        a_prev: FloatB,
        rows: npt.NDArray[np.intp] | None = None,
    ) -> FloatB:
        """The first a_y of the entering lateral QP (step 1), jerk- and box-clipped.

        The lateral motion of the MPC on its own, for planners that borrow it (the
        ``mobil`` planner); warm-started like :meth:`__call__`'s.

        Args:
            obs: Observation of the whole batch.
            a_prev: (B,) previously applied a_y [m/s^2].
            rows: Rows to plan for (all when None).

        Returns:
            (len(rows),) lateral accelerations [m/s^2].
        """
        if self._batch != obs.state.batch:
            self.reset(obs.state.batch)
        sub = obs if rows is None else _take_obs(obs, rows)
        ayp = a_prev if rows is None else a_prev[rows]
        r = self._solve("lat", self.solver_lat, self.lateral_problems(sub, ayp), rows)
        J, lim = self.cfg.jerk, self.phys.a_y_plan
        ay = np.clip(r.x[:, 0], np.maximum(ayp - J, -lim), np.minimum(ayp + J, lim))
        return np.asarray(np.where(np.isfinite(ay), ay, 0.0), dtype=np.float64)

    def __call__(self, obs: Observation) -> PlanStep:
        """Plan one step for every scenario of the batch.

        Returns:
            A :class:`PlanStep` with (a_x, a_y) held over the step and ``info``:
            ``mpc_status`` (int8: 0 ADMM, 1 OSQP re-solve, 2 safe fallback action),
            ``mpc_wait`` (int8: 1 if the lane decision was not to enter),
            ``mpc_gap_short`` (predicted gap shortfall of the entering plan [m]; a
            decision aid computed from the plan, not a measured gap), and
            ``mpc_iters`` (int32 ADMM iterations of all QPs of the step).
        """
        s = obs.state
        B = s.batch
        if self._batch != B:
            self.reset(B)
        c, p = self.cfg, self.phys
        k1 = self._k1
        self._v_init = np.where(np.isnan(self._v_init), s.vx, self._v_init)
        axp, ayp = self._a_prev[:, 0].copy(), self._a_prev[:, 1].copy()

        # 1. lateral plan for entering the target lane
        r_lat = self._solve("lat", self.solver_lat, self.lateral_problems(obs, ayp))
        y_plan = s.y[:, None] + s.vy[:, None] * k1 + r_lat.x @ self.Gp.T
        occupied = y_plan > p.y_s  # (B, N)

        # 2. longitudinal plan that keeps the gaps wherever that plan occupies the
        # target lane; a window that no admissible plan reaches is not solved for
        # (an infeasible soft-constrained QP is LP-like and slow for ADMM).
        x_l, x_f = self.predict_traffic(obs)
        short_env = self.reachable_shortfall(
            obs, axp, occupied, x_f + p.p_m, x_l - p.p_m
        )
        unreachable = short_env > c.viol_tol
        pr_lon, lo, hi = self.longitudinal_problems(obs, axp, occupied, unreachable)
        r_lon = self._solve("lon", self.solver_lon, pr_lon)
        x_plan = s.x[:, None] + s.vx[:, None] * k1 + r_lon.x @ self.Gp.T
        short = np.where(occupied, np.maximum(lo - x_plan, x_plan - hi), 0.0)
        short = np.maximum(short.max(axis=1, initial=0.0), short_env)  # (B,) [m]

        # 3. lane decision
        ay = r_lat.x[:, 0].copy()
        status = np.maximum(r_lat.status, r_lon.status)
        iters = r_lat.iters + r_lon.iters
        wait = np.zeros(B, bool)
        if c.lane_decision == "feasible":
            wait = short > c.viol_tol
            abort, a_brake = self.must_abort(obs, ayp)
            ay = np.where(wait & abort, a_brake, ay)
            sel = np.flatnonzero(wait & ~abort)
            if sel.size:
                pr_w = self.lateral_problems(_take_obs(obs, sel), ayp[sel], wait=True)
                r_w = self._solve("wait", self.solver_wait, pr_w, sel, r_lat.x[sel])
                ay[sel] = r_w.x[:, 0]
                status[sel] = np.maximum(status[sel], r_w.status)
                iters[sel] += r_w.iters
            self._have_warm["wait"] &= wait  # a waiting plan is stale once entered

        # 4. the applied action, exactly within the hard limits (solver tolerance)
        J = c.jerk
        ax = np.clip(
            r_lon.x[:, 0], np.maximum(axp - J, -p.a_x_d), np.minimum(axp + J, p.a_x_a)
        )
        ay = np.clip(
            ay, np.maximum(ayp - J, -p.a_y_plan), np.minimum(ayp + J, p.a_y_plan)
        )
        failed = (status == STATUS_FAILED) | ~np.isfinite(ax) | ~np.isfinite(ay)
        if np.any(failed):
            ax_fb = np.maximum(axp - J, -p.a_x_d)
            ay_fb = np.clip(
                -s.vy / self.dt,
                np.maximum(ayp - J, -p.a_y_plan),
                np.minimum(ayp + J, p.a_y_plan),
            )
            ax = np.where(failed, ax_fb, ax)
            ay = np.where(failed, ay_fb, ay)
            status = np.where(failed, STATUS_FAILED, status)
        self._a_prev = np.stack([ax, ay], axis=1)
        st = self.stats
        st["steps"] += B
        st["fallback"] += int(failed.sum())
        st["wait"] += int(wait.sum())
        st["unreachable"] += int(unreachable.sum())
        info = {
            "mpc_status": status.astype(np.int8),
            "mpc_wait": wait.astype(np.int8),
            "mpc_gap_short": short,
            "mpc_iters": iters.astype(np.int32),
        }
        return PlanStep(ax=ax, ay=ay, info=info)
