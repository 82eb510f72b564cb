"""The MPC lane-change planner: the paper's 'MPC' baseline and data generator (SPEC 4).

At every step the planner solves, for the whole batch at once, quadratic programs over
the next N accelerations of the ego, applies the first, and warm-starts the next step
from the shifted plan (receding horizon, closed loop).

Model ("perfect", SPEC 4): the ego double integrator of :mod:`safin.sim.dynamics` with
zero-order hold, x_{k+1} = x_0 + (k+1)·δt·v_0 + Σ_{j≤k} δt²·(k − j + ½)·a_j and
v_{k+1} = v_0 + δt·Σ_{j≤k} a_j, per axis. L is predicted with its true constant
acceleration (stopping at v = 0), F at constant speed; the MPC does not model F's
reaction, which is why it collides in some scenarios (paper: 7-28 %).

The problem is split into a lateral and a longitudinal QP, coupled through the lane
occupancy (which is what makes the full problem mixed-integer):

1. **Lateral QP** over a_y (N variables):
   min Σ_k w_y·(p_{y,k+1} − w_l)² + w_u·a_{y,k}², s.t. |a_y| ≤ a_y_plan and
   |a_{y,k} − a_{y,k−1}| ≤ jerk (k = 0 against the previously applied a_y). Its plan
   says at which steps the ego would occupy the target lane (p_{y,k+1} > y_s).
2. **Longitudinal QP** over a_x (N variables):
   min Σ_k w_f·δt·[c(v_0)·max(a_{x,k}, 0) + b'(v_0)·(v_{x,k} − v_0)]
       + w_v·(v_{x,k+1} − v_ref,k+1)² + w_u·a_{x,k}²
   s.t. −a_x_d ≤ a_x ≤ a_x_a, |Δa_x| ≤ jerk, v_{x,k+1} ≥ 0 (soft), and at every k of
   step 1's target-lane occupancy p_{x,f,k+1} + p_m ≤ p_{x,k+1} ≤ p_{x,l,k+1} − p_m
   (soft: slack penalty w_slack·d + ½·w_slack2·d²). The fuel term is Kamal's
   polynomial with max(a, 0) (SPEC 4 trap 1; the epigraph variable z ≥ a, z ≥ 0 of the
   standard form is folded into the solver's proximal step, see
   :mod:`safin.planners.qp`), c linearised at the current speed v_0; the speed
   tracking term is the travel-time half of the objective (SPEC 4 trap 2).
3. **Lane decision** (``lane_decision="feasible"``): if the longitudinal plan cannot
   keep the gaps (predicted shortfall above ``viol_tol``), the lateral QP is solved
   again with the soft constraint p_{y,k+1} ≤ y_s at every k: the ego waits at the
   edge of its own lane (or returns to it) while the longitudinal plan keeps
   positioning it for the gap. ``"always"`` skips this (always the lateral plan of
   step 1, like the paper's MPC, whose success + collision rates add up to 100 %).

Because P and A of each QP are the same for every scenario (the state enters only q
and the bounds l, u; inactive safety rows get infinite bounds), one factorisation
serves the whole batch (:class:`~safin.planners.qp.BatchADMM`).

Fallback: a problem that neither the ADMM nor the exact OSQP re-solve could solve gets
the safe action a_x = max(a_x,prev − jerk, −a_x_d) (the hardest braking the jerk limit
allows) and a_y that stops the lateral motion as fast as jerk and a_y_plan allow (no
further move towards the target lane). Such steps are counted
(``MPCPlanner.stats["fallback"]``, ``info["mpc_status"] == 2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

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
from safin.types import FloatB, PlanStep

__all__ = [
    "KAMAL_B",
    "KAMAL_C",
    "MPCConfig",
    "MPCPlanner",
    "MPCProblems",
    "fuel_rate",
    "horizon_matrices",
]

KAMAL_B = (0.1569, 2.450e-2, -7.415e-4, 5.975e-5)
"""Kamal et al. (2011) idle fuel coefficients b0..b3 [ml/s per (m/s)^i] (SPEC 4)."""
KAMAL_C = (0.07224, 9.681e-2, 1.075e-3)
"""Kamal et al. (2011) acceleration fuel coefficients c0..c2 (SPEC 4)."""

_DEFAULT_SOLVER = ADMMSettings(
    rho=0.1, alpha=1.6, eps_abs=1e-4, eps_rel=1e-4, max_iter=400, check_every=10
)


def fuel_rate(v: FloatB, a: FloatB) -> FloatB:
    """Kamal's fuel rate f(v, a) = Σ b_i v^i + max(a, 0)·Σ c_i v^i [ml/s] (SPEC 4).

    Args:
        v: (B,) speed [m/s].
        a: (B,) acceleration [m/s^2].
    """
    b0, b1, b2, b3 = KAMAL_B
    c0, c1, c2 = KAMAL_C
    return np.asarray(
        b0
        + v * (b1 + v * (b2 + v * b3))
        + np.maximum(a, 0.0) * (c0 + v * (c1 + v * c2)),
        dtype=np.float64,
    )


@dataclass(frozen=True, slots=True)
class MPCConfig:
    """Settings of the MPC (SPEC 4; every value but the fuel model is a CHOICE).

    Attributes:
        horizon: N, steps of the planner's δt in the horizon (30 × 0.1 s = 3 s).
        w_f: Weight of the fuel term (SPEC 4: 1) [1/ml].
        w_y: Weight of the lateral tracking (p_y − w_l)² (SPEC 4: 10) [1/m²].
        w_u: Weight of a_x² and a_y² (SPEC 4: 0.1) [s⁴/m²].
        w_v: Weight of the speed tracking (v_x − v_ref)², the travel-time half of the
            objective [s²/m²].
        speed_ref: ``"leader"``: v_ref is L's predicted speed (the flow of the target
            lane; observable, so an NN can learn the policy); ``"initial"``: the ego's
            speed at its first step after ``reset``.
        fuel_idle: Include the idle term b(v) linearised at v_0 (it makes slowing down
            slightly cheaper, as in Kamal's model).
        jerk: Largest change of a_x and of a_y per step (SPEC 4: 1.0) [m/s^2].
        w_slack: Linear (exact) penalty of a violated soft row: gap shortfall [1/m],
            negative speed [s/m], lateral excursion while waiting [1/m].
        w_slack2: Quadratic penalty of the same violations [1/m²].
        viol_tol: Largest predicted gap shortfall for which the ego still enters the
            target lane (``lane_decision="feasible"``) [m].
        tau_position: Time constant of the positioning speed reference used while the
            gap cannot be reached [s].
        lane_decision: ``"feasible"`` (wait when the gaps cannot be kept) or
            ``"always"`` (always follow the unconstrained lateral plan).
        solver: Settings of the batched ADMM.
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
    lane_decision: str = "feasible"
    solver: ADMMSettings = field(default_factory=lambda: _DEFAULT_SOLVER)

    def __post_init__(self) -> None:
        if not (isinstance(self.horizon, int) and 2 <= self.horizon <= 200):
            raise ValueError(
                f"mpc.horizon: expected an int in [2, 200], got {self.horizon!r}"
            )
        for name in ("w_f", "w_y", "w_v", "w_slack", "w_slack2", "viol_tol"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"mpc.{name}: must be >= 0, got {v!r}")
        for name in ("w_u", "jerk", "tau_position"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"mpc.{name}: must be > 0, got {v!r}")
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
    """Condensed double-integrator maps of an N-step zero-order-hold horizon (SPEC 2.1).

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


@dataclass(frozen=True, slots=True)
class MPCProblems:
    """The vectors of one step's QPs for a batch (what differs between scenarios).

    Attributes:
        q: (B, N) linear cost.
        l: (B, m) lower row bounds.
        u: (B, m) upper row bounds.
        h: (B, 1) hinge slope (longitudinal fuel), or None.
    """

    q: FloatB
    l: FloatB
    u: FloatB
    h: FloatB | None = None


class MPCPlanner:
    """Batched receding-horizon MPC lane-change planner (a :class:`~safin.types.Planner`).

    Args:
        phys: Physical constants (bounds, lane geometry, p_m).
        cfg: MPC settings.
        dt: Planner step, also the step of the horizon [s].

    Attributes:
        stats: Counters since construction: ``steps`` (scenario-steps planned),
            ``qp`` (QPs solved), ``admm`` (converged in the batched ADMM), ``osqp``
            (re-solved by OSQP), ``failed`` (unsolved QPs), ``fallback``
            (scenario-steps that got the safe fallback action), ``wait``
            (scenario-steps where the lane decision was to wait), ``iters`` (ADMM
            iterations summed over problems).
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
        I = np.eye(N)
        P_lat = 2.0 * (c.w_y * Gp.T @ Gp + c.w_u * I)
        P_lon = 2.0 * (c.w_v * Gv.T @ Gv + c.w_u * I)
        soft = np.full(N, c.w_slack)
        soft2 = np.full(N, c.w_slack2)
        self.s_lat = QPStructure(P_lat, np.vstack([I, Dj]), m_hinge=0, m_box=2 * N)
        self.s_wait = QPStructure(
            P_lat, np.vstack([I, Dj, Gp]), m_hinge=0, m_box=2 * N, w1=soft, w2=soft2
        )
        self.s_lon = QPStructure(
            P_lon,
            np.vstack([I, Dj, Gv, Gp]),
            m_hinge=N,
            m_box=N,
            w1=np.concatenate([soft, soft]),
            w2=np.concatenate([soft2, soft2]),
        )
        self.solver_lat = BatchADMM(self.s_lat, c.solver)
        self.solver_wait = BatchADMM(self.s_wait, c.solver)
        self.solver_lon = BatchADMM(self.s_lon, c.solver)
        # Idle-fuel gradient: Σ_{k=1}^{N−1} (v_k − v_0) = Σ_{k=0}^{N−2} (Gv a)_k.
        self._idle_grad = Gv[: N - 1].sum(axis=0)  # (N,)
        self.stats: dict[str, int] = dict.fromkeys(
            ("steps", "qp", "admm", "osqp", "failed", "fallback", "wait", "iters"), 0
        )
        self._batch = -1
        self.reset(0)

    # ------------------------------------------------------------------ state
    def reset(self, batch: int) -> None:
        """Forget the warm starts and previous actions; prepare for ``batch`` scenarios."""
        N = self.cfg.horizon
        self._batch = batch
        self._a_prev = np.zeros((batch, 2))  # previously applied (a_x, a_y) [m/s^2]
        self._v_init = np.full(batch, np.nan)
        self._warm: dict[str, tuple[FloatB, FloatB] | None] = {
            "lat": None,
            "lon": None,
            "wait": None,
        }
        self._waited = np.zeros(batch, bool)
        del N

    # ------------------------------------------------------------- predictions
    def predict_traffic(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """Predicted L and F positions at t + (k+1)·δt, k = 0..N−1 (SPEC 4).

        L keeps its current (true, constant) acceleration ``obs.al`` until it stops;
        F keeps its speed.

        Returns:
            (x_l (B, N), x_f (B, N)) [m].
        """
        s, N, dt = obs.state, self.cfg.horizon, self.dt
        t = dt * np.arange(1, N + 1)[None, :]  # (1, N) [s]
        al = np.asarray(obs.al, dtype=np.float64)[:, None]
        vl = s.vxl[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_stop = np.where(al < 0, -vl / np.where(al < 0, al, -1.0), np.inf)
        te = np.minimum(t, t_stop)  # (B, N) time L keeps moving
        x_l = s.xl[:, None] + vl * te + 0.5 * al * te * te
        x_f = s.xf[:, None] + s.vxf[:, None] * t
        return x_l, x_f

    def leader_speed(self, obs: Observation) -> FloatB:
        """L's predicted speed max(v_l + a_l·t, 0) at t + (k+1)·δt, (B, N) [m/s]."""
        N, dt = self.cfg.horizon, self.dt
        t = dt * np.arange(1, N + 1)[None, :]
        return np.maximum(obs.state.vxl[:, None] + obs.al[:, None] * t, 0.0)

    # ------------------------------------------------------------ the problems
    def _jerk_bounds(self, a_prev: FloatB) -> tuple[FloatB, FloatB]:
        N, J = self.cfg.horizon, self.cfg.jerk
        B = a_prev.shape[0]
        lo = np.full((B, N), -J)
        hi = np.full((B, N), J)
        lo[:, 0] += a_prev
        hi[:, 0] += a_prev
        return lo, hi

    def lateral_problems(self, obs: Observation, wait: bool = False) -> MPCProblems:
        """q, l, u of the lateral QP (``wait``: with p_y ≤ y_s at every step).

        Returns:
            Problems for :attr:`s_lat` (or :attr:`s_wait`).
        """
        c, p, N, dt = self.cfg, self.phys, self.cfg.horizon, self.dt
        s = obs.state
        B = s.batch
        k1 = dt * np.arange(1, N + 1)[None, :]
        y_free = s.y[:, None] + s.vy[:, None] * k1  # (B, N) [m]
        q = 2.0 * c.w_y * (y_free - p.w_l) @ self.Gp
        jl, ju = self._jerk_bounds(self._a_prev[:, 1])
        box = np.full((B, N), p.a_y_plan)
        l = [-box, jl]
        u = [box, ju]
        if wait:
            l.append(np.full((B, N), -np.inf))
            u.append(p.y_s - y_free)
        return MPCProblems(q, np.concatenate(l, axis=1), np.concatenate(u, axis=1))

    def longitudinal_problems(
        self,
        obs: Observation,
        occupied: npt.NDArray[np.bool_],
        position: npt.NDArray[np.bool_] | None = None,
    ) -> tuple[MPCProblems, FloatB, FloatB]:
        """q, l, u, h of the longitudinal QP.

        Args:
            obs: Observation.
            occupied: (B, N) whether the ego is planned to occupy the target lane at
                t + (k+1)·δt; the safety rows are active there.
            position: (B,) problems whose gap window cannot be reached (see
                :meth:`reachable_shortfall`): their safety rows are dropped and the
                speed reference becomes the positioning reference
                v_c,k + (c_0 − p_x)/τ, c = (p_{x,l} + p_{x,f})/2 the window centre, which
                steers the ego towards the gap while it waits.

        Returns:
            (problems, lo, hi): the problems for :attr:`s_lon` and the (B, N) gap
            window lo = p_{x,f} + p_m ≤ p_x ≤ hi = p_{x,l} − p_m in absolute
            coordinates [m].
        """
        c, p, N, dt = self.cfg, self.phys, self.cfg.horizon, self.dt
        s = obs.state
        B = s.batch
        v0 = s.vx
        k1 = dt * np.arange(1, N + 1)[None, :]
        if c.speed_ref == "leader":
            v_ref = self.leader_speed(obs)
        else:
            v_ref = np.broadcast_to(self._v_init[:, None], (B, N))
        x_l, x_f = self.predict_traffic(obs)
        if position is not None and np.any(position):
            v_c = 0.5 * (self.leader_speed(obs) + s.vxf[:, None])  # (B, N) [m/s]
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
        lo, hi = x_f + p.p_m, x_l - p.p_m
        # An empty window: the L1 penalty of the two one-sided rows is constant
        # between the bounds, i.e. the distance to the swapped interval (plus const).
        lo_s, hi_s = np.minimum(lo, hi), np.maximum(lo, hi)
        x_free = s.x[:, None] + v0[:, None] * k1
        jl, ju = self._jerk_bounds(self._a_prev[:, 0])
        inf = np.full((B, N), np.inf)
        l = np.concatenate(
            [
                np.full((B, N), -p.a_x_d),
                jl,
                -np.repeat(v0[:, None], N, 1),
                np.where(occupied, lo_s - x_free, -np.inf),
            ],
            axis=1,
        )
        u = np.concatenate(
            [
                np.full((B, N), p.a_x_a),
                ju,
                inf,
                np.where(occupied, hi_s - x_free, np.inf),
            ],
            axis=1,
        )
        return MPCProblems(q, l, u, h), lo, hi

    def reachable_shortfall(
        self, obs: Observation, occupied: npt.NDArray[np.bool_], lo: FloatB, hi: FloatB
    ) -> FloatB:
        """A lower bound on the gap shortfall of any plan, from the reachable envelope.

        Every plan that keeps |Δa_x| ≤ jerk, −a_x_d ≤ a_x ≤ a_x_a and v_x ≥ 0 has
        a_{x,k} between a_min,k = max(a_prev − (k+1)·jerk, −a_x_d) and
        a_max,k = min(a_prev + (k+1)·jerk, a_x_a), hence speeds between
        max(0, v_0 + δt·Σ a_min) and v_0 + δt·Σ a_max and (trapezoid rule, exact for
        piecewise-constant a) positions between x_min,k and x_max,k. The shortfall
        max(lo_k − x_k, x_k − hi_k) at an occupied step is then at least
        max(lo_k − x_max,k, x_min,k − hi_k, (lo_k − hi_k)/2).

        Args:
            obs: Observation.
            occupied: (B, N) occupied steps.
            lo: (B, N) lower end of the window [m].
            hi: (B, N) upper end of the window [m].

        Returns:
            (B,) lower bound of the largest shortfall over the occupied steps [m]
            (0 when none is occupied).
        """
        c, p, N, dt = self.cfg, self.phys, self.cfg.horizon, self.dt
        s = obs.state
        ramp = c.jerk * np.arange(1, N + 1)[None, :]
        ap = self._a_prev[:, :1]
        a_min = np.maximum(ap - ramp, -p.a_x_d)
        a_max = np.minimum(ap + ramp, p.a_x_a)
        v0 = s.vx[:, None]
        vlo = np.maximum(v0 + dt * np.cumsum(a_min, axis=1), 0.0)
        vhi = v0 + dt * np.cumsum(a_max, axis=1)
        vlo_prev = np.concatenate([v0, vlo[:, :-1]], axis=1)
        vhi_prev = np.concatenate([v0, vhi[:, :-1]], axis=1)
        x_min = s.x[:, None] + np.cumsum(0.5 * dt * (vlo_prev + vlo), axis=1)
        x_max = s.x[:, None] + np.cumsum(0.5 * dt * (vhi_prev + vhi), axis=1)
        short = np.maximum.reduce([lo - x_max, x_min - hi, 0.5 * (lo - hi)])
        return np.asarray(np.where(occupied, short, 0.0).max(axis=1, initial=0.0))

    # ------------------------------------------------------------------- step
    def _solve(
        self,
        key: str,
        solver: BatchADMM,
        pr: MPCProblems,
        sel: npt.NDArray[np.intp] | None = None,
    ) -> QPResult:
        N = self.cfg.horizon
        warm = self._warm[key]
        x0 = y0 = None
        if warm is not None:
            x0, y0 = warm
            if sel is not None:
                x0, y0 = x0[sel], y0[sel]
        res = solver.solve(pr.q, pr.l, pr.u, pr.h, x0=x0, y0=y0)
        self.stats["qp"] += res.status.size
        self.stats["admm"] += int(np.sum(res.status == STATUS_ADMM))
        self.stats["osqp"] += int(np.sum(res.status == STATUS_OSQP))
        self.stats["failed"] += int(np.sum(res.status == STATUS_FAILED))
        self.stats["iters"] += int(res.iters.sum())
        del N
        return res

    def _store(
        self,
        key: str,
        res: QPResult,
        sel: npt.NDArray[np.intp] | None = None,
        B: int = 0,
    ) -> None:
        N = self.cfg.horizon
        xs = shift_blocks(res.x, N)
        ys = shift_blocks(res.y, N)
        if sel is None:
            self._warm[key] = (xs, ys)
            return
        old = self._warm[key]
        if old is None:
            old = (np.zeros((B, xs.shape[1])), np.zeros((B, ys.shape[1])))
        old[0][sel] = xs
        old[1][sel] = ys
        self._warm[key] = old

    def __call__(self, obs: Observation) -> PlanStep:
        """Plan one step for every scenario of the batch.

        Returns:
            A :class:`PlanStep` with (a_x, a_y) held over the step and ``info``:
            ``mpc_status`` (int8: 0 ADMM, 1 OSQP re-solve, 2 safe fallback action),
            ``mpc_wait`` (int8: 1 if the lane decision was to wait), ``mpc_gap_short``
            (predicted gap shortfall of the entering plan [m], 0 when none), and
            ``mpc_iters`` (int32 ADMM iterations, all QPs of the step).
        """
        s = obs.state
        B = s.batch
        if B != self._batch:
            self.reset(B)
        c, p, N, dt = self.cfg, self.phys, self.cfg.horizon, self.dt
        first = np.isnan(self._v_init)
        self._v_init = np.where(first, s.vx, self._v_init)

        # 1. lateral plan if entering
        pr_lat = self.lateral_problems(obs)
        r_lat = self._solve("lat", self.solver_lat, pr_lat)
        self._store("lat", r_lat)
        k1 = dt * np.arange(1, N + 1)[None, :]
        y_plan = s.y[:, None] + s.vy[:, None] * k1 + r_lat.x @ self.Gp.T
        occupied = y_plan > p.y_s

        # 2. longitudinal plan keeping the gaps where the lateral plan occupies; a
        # window that no admissible plan reaches is not solved for (an infeasible
        # soft-constrained QP is LP-like and slow for ADMM): the ego positions itself.
        x_l, x_f = self.predict_traffic(obs)
        lo, hi = x_f + p.p_m, x_l - p.p_m
        short_pre = self.reachable_shortfall(obs, occupied, lo, hi)
        position = short_pre > c.viol_tol
        pr_lon, lo, hi = self.longitudinal_problems(obs, occupied, position)
        r_lon = self._solve("lon", self.solver_lon, pr_lon)
        self._store("lon", r_lon)
        x_plan = s.x[:, None] + s.vx[:, None] * k1 + r_lon.x @ self.Gp.T
        short = np.where(occupied, np.maximum(lo - x_plan, x_plan - hi), 0.0)
        short = np.maximum(short.max(axis=1), 0.0)  # (B,) [m]
        short = np.where(position, np.maximum(short, short_pre), short)

        ay = r_lat.x[:, 0].copy()
        st_lat = r_lat.status.copy()
        wait = np.zeros(B, bool)
        if c.lane_decision == "feasible":
            wait = short > c.viol_tol
            sel = np.flatnonzero(wait)
            if sel.size:
                obs_w = Observation(
                    state=s.take(sel),
                    t=obs.t,
                    af=obs.af[sel],
                    al=obs.al[sel],
                    f_mode=obs.f_mode[sel],
                )
                a_prev_all = self._a_prev
                self._a_prev = a_prev_all[sel]
                pr_w = self.lateral_problems(obs_w, wait=True)
                self._a_prev = a_prev_all
                # Warm start: the previous waiting plan, else the entering plan.
                warm_w = self._warm["wait"]
                if warm_w is None:
                    warm_w = (np.zeros((B, N)), np.zeros((B, 3 * N)))
                xw = np.where(self._waited[sel, None], warm_w[0][sel], r_lat.x[sel])
                yw = np.where(self._waited[sel, None], warm_w[1][sel], 0.0)
                res = self.solver_wait.solve(pr_w.q, pr_w.l, pr_w.u, x0=xw, y0=yw)
                self.stats["qp"] += sel.size
                self.stats["admm"] += int(np.sum(res.status == STATUS_ADMM))
                self.stats["osqp"] += int(np.sum(res.status == STATUS_OSQP))
                self.stats["failed"] += int(np.sum(res.status == STATUS_FAILED))
                self.stats["iters"] += int(res.iters.sum())
                self._store("wait", res, sel, B)
                ay[sel] = res.x[:, 0]
                st_lat[sel] = np.maximum(st_lat[sel], res.status)
                iters_w = np.zeros(B, np.int32)
                iters_w[sel] = res.iters
            else:
                iters_w = np.zeros(B, np.int32)
            self._waited = wait
        else:
            iters_w = np.zeros(B, np.int32)

        ax = r_lon.x[:, 0].copy()
        status = np.maximum(st_lat, r_lon.status).astype(np.int8)
        # Exact hard constraints on the applied action (removes the solver tolerance).
        J = c.jerk
        axp, ayp = self._a_prev[:, 0], self._a_prev[:, 1]
        ax = np.clip(ax, np.maximum(axp - J, -p.a_x_d), np.minimum(axp + J, p.a_x_a))
        ay = np.clip(
            ay, np.maximum(ayp - J, -p.a_y_plan), np.minimum(ayp + J, p.a_y_plan)
        )
        failed = (status == STATUS_FAILED) | ~np.isfinite(ax) | ~np.isfinite(ay)
        if np.any(failed):
            ax_fb = np.maximum(axp - J, -p.a_x_d)
            ay_fb = np.clip(
                -s.vy / dt,
                np.maximum(ayp - J, -p.a_y_plan),
                np.minimum(ayp + J, p.a_y_plan),
            )
            ax = np.where(failed, ax_fb, ax)
            ay = np.where(failed, ay_fb, ay)
            status = np.where(failed, STATUS_FAILED, status).astype(np.int8)
        self._a_prev = np.stack([ax, ay], axis=1)
        self.stats["steps"] += B
        self.stats["fallback"] += int(failed.sum())
        self.stats["wait"] += int(wait.sum())
        info: dict[str, Any] = {
            "mpc_status": status,
            "mpc_wait": wait.astype(np.int8),
            "mpc_gap_short": short,
            "mpc_iters": (r_lat.iters + r_lon.iters + iters_w).astype(np.int32),
        }
        return PlanStep(ax=ax, ay=ay, info=info)
