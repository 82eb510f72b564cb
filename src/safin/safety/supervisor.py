"""Safety-driven behaviour adjustment: proceed / hesitate / abort (docs/method.md §6, paper 3.3).

:class:`Supervisor` wraps any planner (a callable returning ``(a_x, a_y)`` or a
:class:`~safin.types.PlanStep`) and is itself a planner. At every step:

1. assess F (any :class:`~safin.safety.assessment.Assessment`; uncertain counts as
   aggressive); with ``assessment_use="to-avoid-abort"`` (the ``safin`` planner) the
   candidates below are checked with F aggressive first and under a cautious
   assessment only where that leaves nothing but an abort;
2. ask the wrapped planner for (a_x^NN, a_y^NN);
3. try *proceed* (a_x^NN, a_y^NN), then *hesitate* (a_x^NN, a_y from the paper's
   Eq. 'evasion', a_y = min(max(−v_y/δt, −a_ym), a_ym)): predict the state after δt
   with the ego holding the candidate, L braking at D and F at its mode's worst case,
   and accept the first candidate whose predicted state has a safe evasion
   (:func:`~safin.safety.evasion.safe_evasion`) and, with ``within_step``, whose
   gaps also stay >= p_m + tol *during* the step
   (:func:`~safin.safety.evasion.step_min_gap`);
4. otherwise *abort*: execute the current state's evasion exactly over δt
   (:func:`~safin.safety.evasion.evasion_command`): lateral bang-bang, +A until t_2,
   then −D; where t_yf = 0, lateral braking at a_y_evasion with a_x^NN kept.

With an own-lane leader P in the state (:class:`~safin.sim.state.TrafficState`
``xp``, ``vxp``, ``has_p``) every candidate must also keep the P gap: the predicted
state (P braking at D) must have a P-safe evasion
(:mod:`safin.safety.own_leader`) and, with ``within_step``, the P gap must hold
inside the step while the ego overlaps the original lane; the abort uses the t_2 that
keeps both L and P gaps, and where t_yf = 0 it brakes at D instead of keeping a_x^NN
(braking at once is the P-safe evasion there).

Lateral guards outside the proof (docs/method.md §6.7, §6.8): where the observation
carries a cap ``side_ymax`` (traffic beyond the target lane) the planner's a_y is
capped before vetting; where it carries a floor ``side_ymin`` (original-lane traffic
beside or behind E) the planner's and the hesitation's a_y are raised to it, and an
abort whose return would cut below it keeps E in the target lane instead
(:meth:`Supervisor._keep_lane`; such a row stays kept while no candidate is safe).

Choices: the hesitate limit a_ym is ``phys.a_y_plan`` (it is planned, comfortable
motion; docs/method.md §10.1 keeps a_y_evasion for the evasion and the abort); the abort uses the
largest t_2 that keeps the L gap where one exists (the best one for F as well) and
t_2 = 0 (brake at once) otherwise; and the in-step check (``within_step``, on by
default) is an addition to docs/method.md §6, which checks the predicted state only: with a
planner that exceeds the limits (a_x in [−8, 6] m/s²), checking only the 0.1 s
instants let the gaps fall up to ~0.8 m below p_m between them (tests/safety).
"""

from __future__ import annotations

from collections.abc import Callable
from enum import IntEnum
from typing import Any

import numpy as np

from safin.config import Physics
from safin.safety.assessment import (
    AlwaysAggressive,
    Assessment,
)
from safin.safety.evasion import (
    SCALAR_BATCH_MAX,
    aggressive_mask,
    evasion_command,
    predict_worst,
    safe_evasion,
    safe_evasion_fast_scalar,
    step_check_needed,
    step_min_gap,
)
from safin.safety.frame import ego_frame
from safin.safety.own_follower import own_follower_ok
from safin.safety.own_leader import (
    own_lane_level,
    own_leader_step_check_needed,
    own_leader_step_min_gap,
    p_safe_gap,
)
from safin.safety.side import side_cap, side_floor
from safin.safety.tilt import tilt_reach
from safin.sim.dynamics import integrate_clipped, integrate_command
from safin.sim.state import Observation, TrafficState
from safin.types import BoolB, EgoCommand, FloatB, PlanStep

__all__ = [
    "ASSESSMENT_USES",
    "KEEP_TILT_MARGIN",
    "Decision",
    "Supervisor",
    "candidate_safe",
    "kept_across",
]

KEEP_TILT_MARGIN = 0.5  # [m]
"""How far above y_P a kept row must get before F arrives, for its body's tilt (§6.8)."""

ASSESSMENT_USES = ("always", "to-avoid-abort")
"""Values of ``Supervisor(assessment_use=...)``."""


class Decision(IntEnum):
    """The supervisor's per-step choice (``info["decision"]``)."""

    PROCEED = 0
    HESITATE = 1
    ABORT = 2


def candidate_safe(
    state: TrafficState,
    ax: FloatB,
    ay: FloatB,
    aggressive: BoolB,
    dt: float,
    phys: Physics,
    *,
    within_step: bool = True,
) -> BoolB:
    """Whether holding (a_x, a_y) for dt keeps a safe evasion (docs/method.md §6 step 3).

    The predicted state (:func:`~safin.safety.evasion.predict_worst`) must pass
    :func:`~safin.safety.evasion.safe_evasion`; with ``within_step`` the worst-case
    gaps must also stay >= p_m + tol while the ego overlaps the target lane inside
    the step (checked exactly, on the rows where it can matter:
    :func:`~safin.safety.evasion.step_check_needed`).

    Args:
        state: (B,) current states.
        ax: (B,) candidate longitudinal acceleration [m/s^2].
        ay: (B,) candidate lateral acceleration [m/s^2].
        aggressive: (B,) F treated as aggressive.
        dt: Step [s].
        phys: Constants.
        within_step: Also check the gaps inside the step.

    The prediction and the checks run in E's frame
    (:func:`~safin.safety.frame.ego_frame`): the answer depends on the gaps only.
    """
    if state.xp is not None and not state.p_mask().any():
        state = state.without_own_leader()  # no row has P: the P-free path
    if state.batch <= SCALAR_BATCH_MAX and state.xp is None:
        return _candidate_safe_small(state, ax, ay, aggressive, dt, phys, within_step)
    state = ego_frame(state)
    nxt = predict_worst(state, ax, ay, aggressive, dt, phys)
    ok = np.array(safe_evasion(nxt, aggressive, phys).safe, dtype=bool, copy=True)
    if within_step:
        s0 = state.without_own_leader()
        n0 = nxt.without_own_leader()
        idx = np.flatnonzero(ok & step_check_needed(s0, n0, ay, aggressive, dt, phys))
        if idx.size:
            m = step_min_gap(s0.take(idx), ax[idx], ay[idx], aggressive[idx], dt, phys)
            ok[idx] = m >= phys.tol
        if state.xp is not None:
            # The own-lane leader P inside the step (safin.safety.own_leader).
            idx = np.flatnonzero(
                ok & own_leader_step_check_needed(state, nxt, ay, dt, phys)
            )
            if idx.size:
                m = own_leader_step_min_gap(state.take(idx), ax[idx], dt, phys)
                ok[idx] = m >= phys.tol
    return ok


def _own_follower(obs: Observation, b: int) -> np.ndarray | None:
    """(B, 2) float array of the observation's B (x, v; NaN rows: none), or None."""
    if obs.own_follower is None:
        return None
    a = np.asarray(obs.own_follower, dtype=np.float64)
    if a.shape != (b, 2):
        raise ValueError(f"obs.own_follower: expected shape ({b}, 2), got {a.shape}")
    return a if np.isfinite(a[:, 0]).any() else None


def kept_across(s: TrafficState, phys: Physics, dt: float) -> FloatB:
    """(B,) a_y of a row kept in the target lane while still across the border (§6.8).

    Across time-optimally towards w_l (v_y → √(2 a_y_evasion (w_l − p_y)), clipped
    to ±a_y_evasion) where E gets :data:`KEEP_TILT_MARGIN` above y_P, at full a_y,
    before F at its present closing speed is within p_m of it; otherwise, or while L
    or F is within p_m of E (beside it), hold the lateral position,
    a_y = clip(−v_y/δt, ±a_y_evasion): the corridor between the original lane's
    traffic and the target lane's. The caller raises the result to the floor.
    """
    a_e = phys.a_y_evasion
    h_up = own_lane_level(phys) + KEEP_TILT_MARGIN
    t_up = (
        -s.vy + np.sqrt(s.vy * s.vy + 2.0 * a_e * np.maximum(h_up - s.y, 0.0))
    ) / a_e
    closing = np.maximum(s.vxf - s.vx, 0.0)
    room = np.maximum(s.x - s.xf - phys.p_m, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_f = np.where(closing > 0.0, room / closing, np.inf)
    beside = (s.xl - s.x < phys.p_m) | (s.x - s.xf < phys.p_m)
    hold = beside | ((s.xf < s.x) & (t_up > t_f))
    gap_y = phys.w_l - s.y
    v_des = np.sign(gap_y) * np.sqrt(2.0 * a_e * np.abs(gap_y))
    across = np.clip((v_des - s.vy) / dt, -a_e, a_e)
    return np.asarray(np.where(hold, np.clip(-s.vy / dt, -a_e, a_e), across))


def _clipped_step(p: float, v: float, a: float, dt: float) -> tuple[float, float]:
    """Scalar :func:`~safin.sim.dynamics.integrate_clipped` (same arithmetic)."""
    v_new = v + a * dt
    if v_new < 0.0:
        return p + v * v / (-2.0 * a), 0.0
    return p + v * dt + 0.5 * a * dt * dt, v_new


def _candidate_safe_small(
    state: TrafficState,
    ax: FloatB,
    ay: FloatB,
    aggressive: BoolB,
    dt: float,
    phys: Physics,
    within_step: bool,
) -> BoolB:
    """:func:`candidate_safe` for a few rows on Python floats (latency path).

    The same prediction, :func:`~safin.safety.evasion.safe_evasion_fast_scalar` and
    the in-step criterion of :func:`~safin.safety.evasion.step_check_needed`.
    """
    s = state
    ys, d = phys.y_s, phys.a_x_d
    a_f, d_f = phys.a_x_f_a, phys.a_x_f_d
    out = np.zeros(s.batch, dtype=bool)
    rows = zip(
        s.x.tolist(), s.y.tolist(), s.vx.tolist(), s.vy.tolist(), s.xl.tolist(),
        s.vxl.tolist(), s.xf.tolist(), s.vxf.tolist(), ax.tolist(), ay.tolist(),
        aggressive.tolist(), strict=True,
    )  # fmt: skip
    for i, (x0, y, vx, vy, xl0, vxl, xf0, vxf, a_x, a_y, ag) in enumerate(rows):
        x, xl, xf = 0.0, xl0 - x0, xf0 - x0  # E's frame, as ego_frame
        x1, vx1 = _clipped_step(x, vx, a_x, dt)
        y1, vy1 = y + vy * dt + 0.5 * a_y * dt * dt, vy + a_y * dt
        xl1, vxl1 = _clipped_step(xl, vxl, -d, dt)
        xf1, vxf1 = _clipped_step(xf, vxf, a_f if ag else -d_f, dt)
        ok = safe_evasion_fast_scalar(
            x1, y1, vx1, vy1, xl1, vxl1, xf1, vxf1, bool(ag), phys
        )[0]
        if ok and within_step:
            in0, in1 = y > ys, y1 > ys
            bump = False
            if a_y < 0.0:
                s_top = -vy / a_y
                bump = 0.0 < s_top < dt and y - vy * vy / (2.0 * a_y) > ys
            turn = (vxl - vx < 0.0 and vxl1 - vx1 >= 0.0) or (
                vx - vxf < 0.0 and vx1 - vxf1 >= 0.0
            )
            if (
                (in0 != in1)
                or (not in0 and not in1 and bump)
                or ((in0 or in1) and turn)
            ):
                j = np.array([i])
                m = step_min_gap(s.take(j), ax[j], ay[j], aggressive[j], dt, phys)
                ok = bool(m[0] >= phys.tol)
        out[i] = ok
    return out


class Supervisor:
    """The proceed / hesitate / abort supervisor of docs/method.md §6 around any planner.

    It is a :class:`~safin.types.Planner`: ``reset(batch)`` then ``sup(obs)`` every
    step, returning a :class:`~safin.types.PlanStep` whose ``info`` holds
    ``decision`` (int8 :class:`Decision`: 0 proceed, 1 hesitate, 2 abort) and
    ``mode`` (int8: 1 aggressive, 0 cautious, as assessed). The step's ``command``
    carries the exact in-step profile of the aborting rows (None when no row
    aborts); ``ax``, ``ay`` are step means.

    Args:
        planner: Callable ``planner(obs) -> (a_x, a_y) | PlanStep`` (an inner exact
            command is not used: its step means are held and checked). Its
            ``reset(batch)`` is forwarded and its ``info`` kept under
            ``"planner_<key>"``.
        phys: Constants.
        assess: F's assessment; :class:`AlwaysAggressive` (the unconditional
            guarantee) when None.
        dt: Planner step [s].
        hesitate_a_y: Lateral limit a_ym of the hesitate rule [m/s^2];
            ``phys.a_y_plan`` when None.
        within_step: Also require the gaps to hold inside the step (continuous-time
            safety, not only at the 0.1 s instants).
        ax_search: Longitudinal accelerations [m/s^2] to try, in place of the
            planner's a_x, when a candidate fails with it (an extension of docs/method.md §6: a
            minimally invasive filter). For each rejected row, the safe value closest
            to a_x^NN is taken, first with the planner's a_y (still *proceed*), then
            with the hesitate a_y; only if none is safe does the row abort. Empty:
            the paper's rule (a_x^NN kept). ``info["ax_adjusted"]`` marks the rows.
        assessment_use: How the assessment enters (:data:`ASSESSMENT_USES`).
            ``"always"`` (docs/method.md §6): every candidate is checked under the assessed
            mode. ``"to-avoid-abort"``: candidates are checked with F aggressive
            first, and a cautious assessment is relied on only in the rows where
            that leaves nothing but an abort (an extension: the learned assessment
            is trusted less often, and success rises, README 'Choices').
            ``info["mode"]`` is the mode each row's action was checked under.
    """

    def __init__(
        self,
        planner: Callable[[Observation], Any],
        phys: Physics,
        assess: Assessment | Callable[[Observation], BoolB] | None = None,
        dt: float = 0.1,
        *,
        hesitate_a_y: float | None = None,
        within_step: bool = True,
        ax_search: tuple[float, ...] = (),
        assessment_use: str = "always",
    ) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be a positive finite number, got {dt!r}")
        a_h = phys.a_y_plan if hesitate_a_y is None else float(hesitate_a_y)
        if not (np.isfinite(a_h) and a_h > 0):
            raise ValueError(f"hesitate_a_y: must be > 0, got {hesitate_a_y!r}")
        self.planner = planner
        self.phys = phys
        self.assess: Callable[[Observation], BoolB] = (
            AlwaysAggressive() if assess is None else assess
        )
        self.dt = float(dt)
        self.hesitate_a_y = a_h
        self.within_step = within_step
        for a in ax_search:
            if not (np.isfinite(a) and -phys.a_x_d <= a <= phys.a_x_a):
                raise ValueError(
                    f"ax_search: values must lie in [-a_x_d, a_x_a], got {a!r}"
                )
        self.ax_search = tuple(float(a) for a in ax_search)
        if assessment_use not in ASSESSMENT_USES:
            raise ValueError(
                f"assessment_use: expected one of {', '.join(ASSESSMENT_USES)}, "
                f"got {assessment_use!r}"
            )
        self.assessment_use = assessment_use
        self._kept = np.zeros(0, dtype=bool)  # rows committed to the target lane (§6.8)

    def reset(self, batch: int) -> None:
        """Forward ``reset`` to the wrapped planner (and assessment) if they have one."""
        self._kept = np.zeros(batch, dtype=bool)
        for obj in (self.planner, self.assess):
            reset = getattr(obj, "reset", None)
            if callable(reset):
                reset(batch)

    def _plan(self, obs: Observation) -> tuple[FloatB, FloatB, dict[str, np.ndarray]]:
        b = obs.state.batch
        out = self.planner(obs)
        info: dict[str, np.ndarray] = {}
        if isinstance(out, PlanStep):
            ax, ay = out.ax, out.ay
            info = {f"planner_{k}": np.asarray(v) for k, v in out.info.items()}
        else:
            ax, ay = out
        ax = np.broadcast_to(np.asarray(ax, dtype=np.float64), (b,))
        ay = np.broadcast_to(np.asarray(ay, dtype=np.float64), (b,))
        if not (np.all(np.isfinite(ax)) and np.all(np.isfinite(ay))):
            raise ValueError("planner: returned a non-finite action")
        return ax, ay, info

    def __call__(self, obs: Observation) -> PlanStep:
        """One supervised step (docs/method.md §6) of the wrapped planner's action."""
        ax_nn, ay_nn, info = self._plan(obs)
        return self.filter(obs, ax_nn, ay_nn, info)

    def filter(
        self,
        obs: Observation,
        ax_nn: FloatB,
        ay_nn: FloatB,
        info: dict[str, np.ndarray] | None = None,
    ) -> PlanStep:
        """Filter a given action through the supervisor (the safety layer alone).

        For callers that push actions (an RL agent, another simulator) rather than
        have the supervisor pull them from a planner.

        Args:
            obs: The current observation.
            ax_nn: (B,) proposed longitudinal acceleration [m/s^2].
            ay_nn: (B,) proposed lateral acceleration [m/s^2].
            info: Extra diagnostics to pass through.

        Returns:
            The applied step with ``info["decision"]`` and ``info["mode"]``.
        """
        s, phys = obs.state, self.phys
        b = s.batch
        ax_nn = np.broadcast_to(np.asarray(ax_nn, dtype=np.float64), (b,))
        ay_nn = np.broadcast_to(np.asarray(ay_nn, dtype=np.float64), (b,))
        if not (np.all(np.isfinite(ax_nn)) and np.all(np.isfinite(ay_nn))):
            raise ValueError("filter: the proposed action is not finite")
        info = dict(info or {})
        if obs.side_ymax is not None:
            # Lateral clearance to traffic beyond the target lane (docs/method.md
            # §6.7): cap a_y before vetting, so the guarantees hold for the capped action.
            cap = side_cap(s.y, s.vy, obs.side_ymax, self.hesitate_a_y, self.dt)
            cap = np.maximum(cap, -phys.a_y_evasion)
            capped = ay_nn > cap
            if capped.any():
                ay_nn = np.where(capped, cap, ay_nn)
            info["side_capped"] = capped
        floor: FloatB | None = None
        y_min = obs.side_ymin
        if y_min is not None:
            # Lateral clearance to original-lane traffic beside or behind E
            # (docs/method.md §6.8): raise a_y before vetting; it wins over the cap.
            # never more than stopping the lateral motion: raising E further would
            # tilt its body (heading atan2(v_y, v_x)) at low speed, and with it the floor
            stop = np.clip(-s.vy / self.dt, -phys.a_y_evasion, phys.a_y_evasion)
            floor = side_floor(s.y, s.vy, y_min, self.hesitate_a_y, self.dt)
            floor = np.minimum(floor, stop)
            raised = ay_nn < floor
            if raised.any():
                ay_nn = np.where(raised, floor, ay_nn)
            info["side_raised"] = raised
        own_f = _own_follower(obs, b)
        tilt = obs.ego_length
        assessed = aggressive_mask(self.assess(obs), b)
        worst_first = self.assessment_use == "to-avoid-abort"
        aggr = np.ones(b, dtype=bool) if worst_first else assessed.copy()
        ax, ay, decision, adjusted = self._candidates(
            s, ax_nn, ay_nn, aggr, floor, own_f, tilt
        )
        if worst_first:
            # Rely on a cautious assessment only where the worst case leaves nothing
            # but an abort: re-run the candidates there under the assessed mode.
            redo = np.flatnonzero((decision == Decision.ABORT) & ~assessed)
            if redo.size:
                sub = s.take(redo)
                ax2, ay2, d2, adj2 = self._candidates(
                    sub,
                    ax_nn[redo],
                    ay_nn[redo],
                    assessed[redo],
                    None if floor is None else floor[redo],
                    None if own_f is None else own_f[redo],
                    tilt,
                )
                ax[redo], ay[redo], decision[redo] = ax2, ay2, d2
                adjusted[redo] = adj2
                # an abort that remains evades as if F were aggressive where that
                # evasion exists, else under the assessed (cautious) mode
                still = d2 == Decision.ABORT
                aggr[redo[~still]] = False
                if still.any():
                    rows = redo[still]
                    aggr[rows] = safe_evasion(s.take(rows), True, phys).safe
        command: EgoCommand | None = None
        abort = np.flatnonzero(decision == Decision.ABORT)
        if abort.size:
            ax[abort] = ax_nn[abort]
            adjusted[abort] = False
            command, evasion_ok = self._abort_command(s, ax, ay, abort, aggr, ax_nn)
        if floor is not None and y_min is not None:
            # a row stays committed to the target lane until a candidate is safe again
            # (kept rows are remembered only for the batch the supervisor was reset to)
            sticky = self._kept if self._kept.shape == (b,) else None
            kept = np.zeros(b, dtype=bool)
            if abort.size:
                assert command is not None
                kept = self._keep_lane(
                    s, ax, ay, abort, y_min, floor, command, evasion_ok, sticky
                )
                info["side_kept"] = kept
            if sticky is not None:
                self._kept = kept
        if self.ax_search:
            info["ax_adjusted"] = adjusted
        info["decision"] = decision
        info["mode"] = aggr.astype(np.int8)
        return PlanStep(ax=ax, ay=ay, command=command, info=info)

    def _candidates(
        self,
        s: TrafficState,
        ax_nn: FloatB,
        ay_nn: FloatB,
        aggr: BoolB,
        floor: FloatB | None = None,
        own_f: np.ndarray | None = None,
        tilt: float | None = None,
    ) -> tuple[FloatB, FloatB, np.ndarray, BoolB]:
        """Steps 3 of docs/method.md §6 (with the a_x search) under the F modes ``aggr``.

        ``floor``: the lateral floor of :func:`~safin.safety.side.side_floor` per
        row (None: none); the hesitation is raised to it. ``own_f``: (B, 2) the
        original lane's follower B (x, v; NaN rows: none), or None; every
        candidate must also keep its evasion clear of B
        (:func:`~safin.safety.own_follower.own_follower_ok`). ``tilt``: E's body
        length where the world tilts E's body along its velocity (``obs.ego_length``),
        else None; every candidate must then also be safe for the tilt
        (:meth:`_safe`).

        Returns:
            (a_x, a_y, decision, adjusted), each (B,): the first safe candidate of
            each row (proceed, then hesitate; a_x^NN or the searched a_x), and
            ``Decision.ABORT`` (with a_x^NN, a_y^NN) where none is safe.
        """
        dt = self.dt
        b = s.batch
        ax = ax_nn.copy()
        ay = ay_nn.copy()
        decision = np.zeros(b, dtype=np.int8)
        adjusted = np.zeros(b, dtype=bool)
        ok = self._safe(s, ax_nn, ay_nn, aggr, own_f, tilt)
        rest = np.flatnonzero(~ok)
        if rest.size and self.ax_search:
            got, ax_alt = self._search_ax(
                s, rest, ax_nn, ay_nn[rest], aggr, own_f, tilt
            )
            ax[rest[got]] = ax_alt[got]
            adjusted[rest[got]] = True
            rest = rest[~got]
        if rest.size:
            sub = s.take(rest)
            a_h = self.hesitate_a_y
            ay_h = np.clip(-sub.vy / dt, -a_h, a_h)  # paper Eq. 'evasion'
            if floor is not None:
                ay_h = np.maximum(ay_h, floor[rest])
            ok_h = self._safe(
                sub,
                ax_nn[rest],
                ay_h,
                aggr[rest],
                None if own_f is None else own_f[rest],
                tilt,
            )
            if self.ax_search and not ok_h.all():
                miss = np.flatnonzero(~ok_h)
                got, ax_alt = self._search_ax(
                    s, rest[miss], ax_nn, ay_h[miss], aggr, own_f, tilt
                )
                ax[rest[miss[got]]] = ax_alt[got]
                adjusted[rest[miss[got]]] = True
                ok_h[miss[got]] = True
            hes = rest[ok_h]
            decision[hes] = Decision.HESITATE
            ay[hes] = ay_h[ok_h]
            decision[rest[~ok_h]] = Decision.ABORT
        return ax, ay, decision, adjusted

    def _safe(
        self,
        s: TrafficState,
        ax: FloatB,
        ay: FloatB,
        aggr: BoolB,
        own_f: np.ndarray | None,
        tilt: float | None = None,
    ) -> BoolB:
        """:func:`candidate_safe`, clear of the original lane's follower B and tilted.

        ``tilt``: E's body length l where the world draws E's body along its
        velocity (None: it does not). A candidate must then also pass
        :func:`candidate_safe` from the state lifted by δ, the larger of E's tilt
        reach (:func:`~safin.safety.tilt.tilt_reach`, Eq. 'tilt reach') at the
        start and at the end of the step: the tilted body reaches the target lane
        as the point mass δ higher would (docs/method.md §6.10; a guard, not part
        of the proof).
        """
        phys = self.phys
        ok = candidate_safe(
            s, ax, ay, aggr, self.dt, phys, within_step=self.within_step
        )
        if tilt is not None:
            idx = np.flatnonzero(ok)
            if idx.size:
                sub = s.take(idx)
                _, vx1 = integrate_clipped(sub.x, sub.vx, ax[idx], self.dt)
                vy1 = sub.vy + ay[idx] * self.dt
                lift = np.maximum(
                    tilt_reach(sub.vx, sub.vy, tilt, phys.w_v),
                    tilt_reach(vx1, vy1, tilt, phys.w_v),
                )
                up = np.flatnonzero(lift > 0.0)
                if up.size:
                    rows = idx[up]
                    raised = s.take(rows).replace(y=s.y[rows] + lift[up])
                    ok[rows] = candidate_safe(
                        raised,
                        ax[rows],
                        ay[rows],
                        aggr[rows],
                        self.dt,
                        phys,
                        within_step=self.within_step,
                    )
        if own_f is not None:
            idx = np.flatnonzero(ok & np.isfinite(own_f[:, 0]))
            if idx.size:
                ok[idx] = own_follower_ok(
                    s.take(idx),
                    own_f[idx, 0],
                    own_f[idx, 1],
                    ax[idx],
                    ay[idx],
                    aggr[idx],
                    self.dt,
                    self.phys,
                )
        return ok

    def _search_ax(
        self,
        s: TrafficState,
        rows: np.ndarray,
        ax_nn: FloatB,
        ay: FloatB,
        aggr: BoolB,
        own_f: np.ndarray | None = None,
        tilt: float | None = None,
    ) -> tuple[BoolB, FloatB]:
        """The safe a_x of :attr:`ax_search` closest to a_x^NN, for ``rows`` with ``ay``.

        Returns:
            (found, a_x): per row, whether any candidate is safe, and the chosen one.
        """
        sub = s.take(rows)
        cands = np.asarray(self.ax_search)  # (K,)
        k, n = cands.shape[0], rows.shape[0]
        # Evaluate all K candidates for all rows in one batch: (K * n,).
        big = sub.tile(k)
        ax_c = np.repeat(cands, n)
        ok = self._safe(
            big,
            ax_c,
            np.tile(ay, k),
            np.tile(aggr[rows], k),
            None if own_f is None else np.tile(own_f[rows], (k, 1)),
            tilt,
        ).reshape(k, n)
        dist = np.abs(cands[:, None] - ax_nn[rows][None, :])  # (K, n)
        dist = np.where(ok, dist, np.inf)
        best = np.argmin(dist, axis=0)  # (n,)
        found = np.isfinite(dist[best, np.arange(n)])
        return found, cands[best]

    def _abort_command(
        self,
        s: TrafficState,
        ax: FloatB,
        ay: FloatB,
        abort: np.ndarray,
        aggr: BoolB,
        ax_nn: FloatB,
    ) -> tuple[EgoCommand, BoolB]:
        """Hold (ax, ay) on every row but ``abort``, which executes its evasion.

        Writes the aborting rows' step-mean accelerations into ``ax``, ``ay``.
        Returns the command and, per row of ``abort``, whether its evasion is safe
        under its mode ``aggr`` (:func:`~safin.safety.evasion.safe_evasion`).
        """
        phys, dt = self.phys, self.dt
        b = s.batch
        sub = s.take(abort)
        res = safe_evasion(sub, aggr[abort], phys)
        ax_free = ax_nn[abort]
        if sub.xp is not None:
            # Out of the target lane with P ahead, the evasion brakes at once.
            ax_free = np.where(sub.p_mask(), -phys.a_x_d, ax_free)
        cmd_a = evasion_command(sub, res, dt, phys, ax_free=ax_free)
        x1, vx1, y1, vy1 = integrate_command(sub.x, sub.vx, sub.y, sub.vy, cmd_a)
        ax[abort] = (vx1 - sub.vx) / dt
        ay[abort] = (vy1 - sub.vy) / dt
        del x1, y1
        kx, ky = cmd_a.ax.shape[1], cmd_a.ay.shape[1]
        cax = np.repeat(ax[:, None], kx, axis=1)
        ctx = np.full((b, kx), dt)
        cay = np.repeat(ay[:, None], ky, axis=1)
        cty = np.full((b, ky), dt)
        cax[abort], ctx[abort] = cmd_a.ax, cmd_a.tx
        cay[abort], cty[abort] = cmd_a.ay, cmd_a.ty
        return EgoCommand(ax=cax, tx=ctx, ay=cay, ty=cty), np.asarray(res.safe)

    def _keep_lane(
        self,
        s: TrafficState,
        ax: FloatB,
        ay: FloatB,
        abort: np.ndarray,
        y_min: FloatB,
        floor: FloatB,
        command: EgoCommand,
        evasion_ok: BoolB,
        sticky: BoolB | None = None,
    ) -> BoolB:
        """Stay in the target lane where the abort's return would cut below Y_min (§6.8).

        The evasion ends at p_y = y_s; on the aborting rows whose floor Y_min lies
        above it (traffic beside or behind E in the original lane blocks the return),
        and on the aborting rows of ``sticky`` (kept at the previous step) whose body
        is clear of the original lane (p_y >= y_P = (w_l + w_v)/2: once committed
        and across, E does not swing back into the original lane while no candidate
        is safe, whether or not that traffic has passed) or whose evasion back is not
        safe (``evasion_ok``, per row of ``abort``, false: a kept row leaves the
        target lane only for a proven evasion, not for a return across the path of
        a closing F once the traffic below has passed), E instead commits to the
        target lane. Laterally, above y_P towards its centre w_l,
        a_y = clip(4 (w_l − p_y) − 4 v_y, ±a_y_evasion) (critically damped, 2 rad/s);
        below y_P (still across the border) time-optimally towards w_l
        (v_y → √(2 a_y_evasion (w_l − p_y))) where it gets
        :data:`KEEP_TILT_MARGIN` above y_P before F, at its present closing speed,
        is within p_m of it, and otherwise (or with L or F within p_m, beside E) it
        holds its lateral position, a_y = clip(−v_y/δt, ±a_y_evasion), between the
        original lane's traffic and the target lane's; always at least the floor.
        Longitudinally the abort's a_x if, staying behind L, the
        gap after the step (E at that a_x, L braking at D) is at least
        :func:`~safin.safety.own_leader.p_safe_gap` (braking at D then keeps p_m
        from L for ever), else −D. ``ax``, ``ay`` and ``command`` are updated in
        place. Returns the (B,) rows so kept. A guard, not part of the proof: F
        behind E in the target lane is then its own driver's business, as under
        the responsibility rule of RSS and nuPlan's at-fault convention.
        """
        phys, dt = self.phys, self.dt
        kept = np.zeros(s.batch, dtype=bool)
        block = y_min[abort] > phys.y_s
        if sticky is not None:
            # committed rows stay committed once clear of the original lane, and
            # below it while their return is not a safe evasion
            stay = (s.y[abort] >= own_lane_level(phys)) | ~evasion_ok
            block |= sticky[abort] & stay
        rows = abort[block]
        if rows.size == 0:
            return kept
        sub = s.take(rows)
        a_e = phys.a_y_evasion
        ay_k = np.clip(4.0 * (phys.w_l - sub.y) - 4.0 * sub.vy, -a_e, a_e)
        ax_a = ax[rows]
        x1, vx1 = integrate_clipped(sub.x, sub.vx, ax_a, dt)
        xl1, vl1 = integrate_clipped(
            sub.xl, sub.vxl, np.full(rows.size, -phys.a_x_d), dt
        )
        ahead = sub.xl > sub.x
        ok = ~ahead | (xl1 - x1 >= p_safe_gap(vx1, vl1, phys))
        ax_k = np.where(ok, ax_a, -phys.a_x_d)
        ay_k = np.where(sub.y < own_lane_level(phys), kept_across(sub, phys, dt), ay_k)
        ay_k = np.maximum(ay_k, floor[rows])
        ax[rows], ay[rows] = ax_k, ay_k
        command.ax[rows] = ax_k[:, None]
        command.ay[rows] = ay_k[:, None]
        kept[rows] = True
        return kept
