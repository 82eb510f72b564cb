"""Batched closed-loop simulation of the lane-change scenario (docs/method.md §2, 7).

At every step k (t_k = k·dt) the accelerations of L and F are computed from the state
at t_k, the planner sees an :class:`Observation` of that state and returns the ego's
accelerations, and all three vehicles integrate synchronously over dt (exact
zero-order hold, longitudinal speeds clipped at 0 inside the step). A scenario whose
ego collides is frozen from then on (brax-style masked update), not dropped.

The world's reaction latency τ = ``physics.latency`` (n = τ/dt steps): the planner's
output at step k acts over step k + n; until then the outputs already sent act (a
queue of n committed commands is part of the world's state; at t = 0 it holds n steps
of a_x = a_y = 0). With τ = 0 the output acts at once, bit for bit as without the
queue. Perception errors (:mod:`safin.sim.perception`): with a ``perception`` model
the planner observes measured L and F states and accelerations; the true ones drive
the simulation and the metrics.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from safin.config import Physics, SimConfig
from safin.sim.behavior import Behavior, Kind
from safin.sim.dynamics import integrate, integrate_clipped, integrate_command
from safin.sim.idm import NOT_IDM, follower_idm_accel, idm_accel
from safin.sim.perception import Perception
from safin.sim.scenario import ScenarioBatch
from safin.sim.state import STATE_FIELDS, Observation, TrafficState
from safin.types import BoolB, FloatB, Planner, PlanStep

__all__ = [
    "COLLIDED_FOLLOWER",
    "COLLIDED_LEADER",
    "COLLIDED_OWN_LEADER",
    "COLLIDED_WITH",
    "Outcome",
    "RolloutResult",
    "Trajectory",
    "advance",
    "leader_desired_speed",
    "overlap",
    "overlap_own_leader",
    "own_leader_accel",
    "rollout",
    "traffic_accels",
]

COLLIDED_LEADER = 1
"""``Outcome.collided_with`` code: the ego hit L."""
COLLIDED_FOLLOWER = 2
"""``Outcome.collided_with`` code: the ego hit F."""
COLLIDED_OWN_LEADER = 3
"""``Outcome.collided_with`` code: the ego hit the own-lane leader P."""
COLLIDED_WITH = {0: None, 1: "leader", 2: "follower", 3: "own_leader"}
"""The ``collided_with`` codes by name (as results files write them)."""


@dataclass(frozen=True, slots=True)
class Outcome:
    """Per-scenario metrics of a rollout (docs/method.md §7); every field is ``(B,)``.

    Attributes:
        collided: The ego's rectangle overlapped L's, F's or (where present) the
            own-lane leader P's at some step.
        collision_time: Time of the first overlap [s], nan if none.
        collided_with: 0 none, 1 L, 2 F, 3 P (:data:`COLLIDED_WITH`; the first of
            L, F, P when several at once).
        success: No collision and p_y(T) >= w_l / 2.
        lane_change_time: Last grid time at which p_y crossed w_l / 2 upward [s];
            nan unless successful.
        final_y: p_y at the end (frozen at the collision for collided runs) [m].
        min_gap_leader: Smallest p_{x,l} − p_x while E laterally overlapped the target
            lane [m], +inf if it never did.
        min_gap_follower: Smallest p_x − p_{x,f} while E laterally overlapped the
            target lane [m], +inf if it never did.
        occupancy_violation: At some step p_y > y_s with a centre distance to L or F
            below p_m, or (with P) p_y < w_l − y_s (E overlaps the original lane)
            with a centre distance to P below p_m: the stricter criterion the safety
            analysis guarantees (docs/method.md §7).
        min_gap_own_leader: Smallest p_{x,p} − p_x while E laterally overlapped P
            (p_y < w_v) [m], +inf if it never did or the row has no P; None when the
            batch has no P.
    """

    collided: BoolB
    collision_time: FloatB
    collided_with: np.ndarray
    success: BoolB
    lane_change_time: FloatB
    final_y: FloatB
    min_gap_leader: FloatB
    min_gap_follower: FloatB
    occupancy_violation: BoolB
    min_gap_own_leader: FloatB | None = None

    @staticmethod
    def concat(parts: list[Outcome]) -> Outcome:
        """Stack outcomes of consecutive chunks (P's column where every part has it)."""
        out: dict[str, Any] = {}
        for n in Outcome.__dataclass_fields__:
            cols = [getattr(p, n) for p in parts]
            # None only for P's column (min_gap_own_leader) of P-free batches.
            out[n] = None if any(c is None for c in cols) else np.concatenate(cols)
        return Outcome(**out)

    def take(self, idx: np.ndarray | slice) -> Outcome:
        """The sub-batch at ``idx``."""
        out: dict[str, Any] = {}
        for n in Outcome.__dataclass_fields__:
            v = getattr(self, n)
            out[n] = None if v is None else v[idx]
        return Outcome(**out)


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Recorded time series of a rollout.

    Attributes:
        t: (T+1,) times [s].
        states: Mapping from each state field to a (T+1, B) array.
        ax: (T, B) applied ego longitudinal acceleration (step mean) [m/s^2].
        ay: (T, B) applied ego lateral acceleration (step mean) [m/s^2].
        al: (T, B) L's acceleration [m/s^2].
        af: (T, B) F's acceleration [m/s^2].
        alive: (T+1, B) whether the scenario was still running at each time.
        info: Planner diagnostics, each (T, B) (e.g. ``decision``, ``mode``).
        ap: (T, B) the own-lane leader P's acceleration [m/s^2], None without P
            (``states`` then also holds ``xp`` and ``vxp``).
    """

    t: FloatB
    states: dict[str, FloatB]
    ax: FloatB
    ay: FloatB
    al: FloatB
    af: FloatB
    alive: BoolB
    info: dict[str, np.ndarray] = field(default_factory=dict)
    ap: FloatB | None = None


@dataclass(frozen=True, slots=True)
class RolloutResult:
    """Outcome and (optionally) the recorded trajectory of a rollout.

    Attributes:
        outcome: Per-scenario metrics.
        traj: The recorded time series, or None when not recorded.
        info_counts: For each integer-coded planner diagnostic (e.g. the supervisor's
            ``decision``), a (B, C) count of the steps at which each code 0..C-1 was
            reported while the scenario was running (always kept, recorded or not).
    """

    outcome: Outcome
    traj: Trajectory | None
    info_counts: dict[str, np.ndarray] = field(default_factory=dict)


def traffic_accels(
    s: TrafficState,
    t: float,
    leader: Behavior,
    follower: Behavior,
    cfg: SimConfig,
    v_m_leader: FloatB,
) -> tuple[FloatB, FloatB]:
    """Accelerations of L and F at state ``s`` and time ``t`` (docs/method.md §2.2, 2.3).

    Returns:
        (a_l, a_f), each (B,) [m/s^2]; for replayed rows it is the log's slope.
    """
    al = _role_accel(s, t, leader, cfg, is_leader=True, v_m=v_m_leader)
    af = _role_accel(s, t, follower, cfg, is_leader=False, v_m=None)
    return al, af


def _role_accel(
    s: TrafficState,
    t: float,
    b: Behavior,
    cfg: SimConfig,
    *,
    is_leader: bool,
    v_m: FloatB | None,
) -> FloatB:
    kinds = b.kind
    # Fast paths for homogeneous batches (the common case).
    k0 = int(kinds[0]) if kinds.size else 0
    homogeneous = bool(np.all(kinds == k0)) if kinds.size else True
    if homogeneous and k0 in (Kind.CONSTANT, Kind.SCHEDULE):
        return b.schedule_accel(t)
    if homogeneous and k0 == Kind.IDM:
        return _idm_role(s, b, cfg, is_leader, v_m)
    if homogeneous and k0 == Kind.TRAJECTORY:
        return b.replay(t)[2]
    a = np.zeros(s.batch)
    sched = (kinds == Kind.CONSTANT) | (kinds == Kind.SCHEDULE)
    if np.any(sched):
        a = np.where(sched, b.schedule_accel(t), a)
    if np.any(kinds == Kind.IDM):
        a = np.where(kinds == Kind.IDM, _idm_role(s, b, cfg, is_leader, v_m), a)
    if np.any(kinds == Kind.TRAJECTORY):
        a = np.where(kinds == Kind.TRAJECTORY, b.replay(t)[2], a)
    return a


def _idm_role(
    s: TrafficState, b: Behavior, cfg: SimConfig, is_leader: bool, v_m: FloatB | None
) -> FloatB:
    with np.errstate(invalid="ignore"):
        if is_leader:
            assert v_m is not None
            return idm_accel(
                np.full(s.batch, np.inf),
                s.vxl,
                s.vxl,
                v_m,
                b.h_s,
                b.t_g,
                cfg.idm_leader,
            )
        return follower_idm_accel(
            s.x,
            s.vx,
            s.xl,
            s.vxl,
            s.xf,
            s.vxf,
            b.mode,
            b.h_s,
            b.t_g,
            cfg.physics.l_v,
            cfg.idm_follower,
        )


def own_leader_accel(
    s: TrafficState, t: float, own: Behavior, cfg: SimConfig, v_m: FloatB
) -> FloatB:
    """Acceleration of the own-lane leader P at state ``s`` and time ``t`` [m/s^2].

    The behaviours of L: constant, schedule, a replayed trajectory, or IDM on a free
    road towards ``v_m``. 0 on rows without P.
    """
    assert s.xp is not None
    assert s.vxp is not None
    sp = TrafficState(s.x, s.y, s.vx, s.vy, s.xp, s.vxp, s.xf, s.vxf)  # P in L's place
    a = _role_accel(sp, t, own, cfg, is_leader=True, v_m=v_m)
    return np.asarray(np.where(s.p_mask(), a, 0.0), dtype=np.float64)


def overlap_own_leader(s: TrafficState, phys: Physics) -> BoolB:
    """Rectangle overlap of E with P (in the original lane, y = 0): |Δx| < l_v, |y| < w_v."""
    if s.xp is None:
        return np.zeros(s.batch, dtype=bool)
    return np.asarray(
        s.p_mask() & (np.abs(s.y) < phys.w_v) & (np.abs(s.xp - s.x) < phys.l_v),
        dtype=bool,
    )


def _overlap(
    s: TrafficState, w_l: float, w_v: float, l_v: float
) -> tuple[BoolB, BoolB]:
    """Rectangle overlap of E with L and with F (docs/method.md §7): |Δx| < l_v and |y − w_l| < w_v."""
    lat = np.abs(s.y - w_l) < w_v
    return lat & (np.abs(s.xl - s.x) < l_v), lat & (np.abs(s.x - s.xf) < l_v)


def advance(
    sc: ScenarioBatch,
    s: TrafficState,
    out: object,
    al: FloatB,
    af: FloatB,
    t_next: float,
    ap: FloatB | None = None,
) -> tuple[TrafficState, FloatB, FloatB, Mapping[str, np.ndarray]]:
    """Advance every scenario by one step (docs/method.md §2): the pure step function.

    Args:
        sc: The scenarios (driver models, config).
        s: State at the start of the step.
        out: The planner's output for this step: (a_x, a_y) or a :class:`PlanStep`.
        al: (B,) L's acceleration over the step [m/s^2] (:func:`traffic_accels`).
        af: (B,) F's acceleration over the step [m/s^2].
        t_next: Time at the end of the step [s] (where replayed vehicles are put).
        ap: (B,) the own-lane leader P's acceleration over the step [m/s^2]
            (:func:`own_leader_accel`); required when the state has P.

    Returns:
        The state at t_next (not masked: freezing is the caller's), the applied
        (step-mean) a_x and a_y, and the planner's diagnostics.
    """
    dt = sc.cfg.dt
    b = s.batch
    if isinstance(out, PlanStep):
        ax = np.asarray(out.ax, dtype=np.float64)
        ay = np.asarray(out.ay, dtype=np.float64)
        if out.command is not None:
            x, vx, y, vy = integrate_command(s.x, s.vx, s.y, s.vy, out.command)
        else:
            x, vx = integrate_clipped(s.x, s.vx, ax, dt)
            y, vy = integrate(s.y, s.vy, ay, dt)
        info: Mapping[str, np.ndarray] = out.info
    else:
        ax_, ay_ = cast("tuple[np.typing.ArrayLike, np.typing.ArrayLike]", out)
        ax = np.broadcast_to(np.asarray(ax_, dtype=np.float64), (b,))
        ay = np.broadcast_to(np.asarray(ay_, dtype=np.float64), (b,))
        x, vx = integrate_clipped(s.x, s.vx, ax, dt)
        y, vy = integrate(s.y, s.vy, ay, dt)
        info = {}
    if not (np.all(np.isfinite(ax)) and np.all(np.isfinite(ay))):
        bad = int(np.argmax(~(np.isfinite(ax) & np.isfinite(ay))))
        raise ValueError(
            f"planner returned a non-finite action at t={t_next - dt:g} s (row {bad})"
        )
    xl, vxl = integrate_clipped(s.xl, s.vxl, al, dt)
    xf, vxf = integrate_clipped(s.xf, s.vxf, af, dt)
    for role, b_ in (("l", sc.leader), ("f", sc.follower)):
        replay = b_.kind == Kind.TRAJECTORY
        if replay.any():
            rx, rv, _ = b_.replay(t_next)
            if role == "l":
                xl, vxl = np.where(replay, rx, xl), np.where(replay, rv, vxl)
            else:
                xf, vxf = np.where(replay, rx, xf), np.where(replay, rv, vxf)
    new = TrafficState(x, y, vx, vy, xl, vxl, xf, vxf)
    if s.xp is not None:
        assert s.vxp is not None
        assert sc.own_leader is not None
        if ap is None:
            raise ValueError("advance: ap (P's acceleration) is required with P")
        xp, vxp = integrate_clipped(s.xp, s.vxp, ap, dt)
        replay = sc.own_leader.kind == Kind.TRAJECTORY
        if replay.any():
            rx, rv, _ = sc.own_leader.replay(t_next)
            xp, vxp = np.where(replay, rx, xp), np.where(replay, rv, vxp)
        new = new.with_own_leader(xp, vxp, s.has_p)
    return new, ax, ay, info


def overlap(s: TrafficState, phys: Physics) -> tuple[BoolB, BoolB]:
    """Rectangle overlap of E with L and with F (docs/method.md §7): |Δx| < l_v and |y − w_l| < w_v."""
    return _overlap(s, phys.w_l, phys.w_v, phys.l_v)


def leader_desired_speed(sc: ScenarioBatch) -> FloatB:
    """v_m of IDM leaders: their ``v_m``, or their initial speed where unset."""
    return np.where(np.isnan(sc.leader.v_m), sc.state0.vxl, sc.leader.v_m)


def own_leader_desired_speed(sc: ScenarioBatch) -> FloatB:
    """v_m of an IDM own-lane leader P: its ``v_m``, or its initial speed where unset."""
    assert sc.own_leader is not None
    assert sc.state0.vxp is not None
    return np.where(np.isnan(sc.own_leader.v_m), sc.state0.vxp, sc.own_leader.v_m)


def rollout(
    planner: Planner | Callable[[Observation], object],
    scenarios: ScenarioBatch,
    *,
    record: bool = True,
    chunk_size: int | None = None,
    progress: Callable[[int], None] | None = None,
    perception: Perception | None = None,
) -> RolloutResult:
    """Simulate every scenario of the batch for the config's horizon (docs/method.md §2, 7).

    Args:
        planner: A :class:`~safin.types.Planner`; called once per step on the whole
            (chunk of the) batch. ``planner.reset(B)`` is called first if it exists.
        scenarios: Initial states, driver models and config.
        record: Keep the full time series (memory ~ 100 bytes x T x B).
        chunk_size: Simulate the batch in chunks of this many scenarios (bounded
            memory, cache-friendly); the planner is reset for every chunk. None: one
            chunk.
        progress: Called with the number of scenarios finished after each chunk.
        perception: The world's perception errors (None: exact); reset per chunk.

    Returns:
        The per-scenario :class:`Outcome`, and the :class:`Trajectory` if recorded.
    """
    b = scenarios.batch
    if chunk_size is None or chunk_size >= b:
        res = _rollout_chunk(planner, scenarios, record, perception)
        if progress is not None:
            progress(b)
        return res
    if chunk_size <= 0:
        raise ValueError(f"chunk_size must be positive, got {chunk_size}")
    parts = []
    for start in range(0, b, chunk_size):
        parts.append(
            _rollout_chunk(
                planner,
                scenarios.take(slice(start, start + chunk_size)),
                record,
                perception,
            )
        )
        if progress is not None:
            progress(min(chunk_size, b - start))
    traj = (
        _concat_traj([p.traj for p in parts if p.traj is not None]) if record else None
    )
    counts = {}
    for key in parts[0].info_counts:
        width = max(p.info_counts[key].shape[1] for p in parts)
        counts[key] = np.concatenate(
            [
                np.pad(
                    p.info_counts[key],
                    ((0, 0), (0, width - p.info_counts[key].shape[1])),
                )
                for p in parts
            ]
        )
    return RolloutResult(Outcome.concat([p.outcome for p in parts]), traj, counts)


def _concat_traj(parts: list[Trajectory]) -> Trajectory:
    keys = parts[0].info.keys()
    aps = [p.ap for p in parts]
    return Trajectory(
        t=parts[0].t,
        states={
            f: np.concatenate([p.states[f] for p in parts], axis=1)
            for f in parts[0].states
        },
        ap=None if any(a is None for a in aps) else np.concatenate(aps, axis=1),  # type: ignore[arg-type]
        ax=np.concatenate([p.ax for p in parts], axis=1),
        ay=np.concatenate([p.ay for p in parts], axis=1),
        al=np.concatenate([p.al for p in parts], axis=1),
        af=np.concatenate([p.af for p in parts], axis=1),
        alive=np.concatenate([p.alive for p in parts], axis=1),
        info={k: np.concatenate([p.info[k] for p in parts], axis=1) for k in keys},
    )


def _rollout_chunk(
    planner: Planner | Callable[[Observation], object],
    sc: ScenarioBatch,
    record: bool,
    perception: Perception | None = None,
) -> RolloutResult:
    cfg, phys = sc.cfg, sc.cfg.physics
    dt, n_steps = cfg.dt, cfg.n_steps
    w_l, w_v, l_v, y_s, p_m = phys.w_l, phys.w_v, phys.l_v, phys.y_s, phys.p_m
    border = phys.y_border
    b = sc.batch
    s = sc.state0
    leader, follower = sc.leader, sc.follower
    v_m_leader = leader_desired_speed(sc)
    f_mode = np.where(follower.kind == Kind.IDM, follower.mode, NOT_IDM).astype(np.int8)

    reset = getattr(planner, "reset", None)
    if callable(reset):
        reset(b)
    if perception is not None:
        perception.reset(b)
    # The committed commands of the world's latency: n steps of (0, 0) at t = 0.
    n_lat = phys.latency_steps(dt)
    zero = np.zeros(b)
    queue: deque[object] = deque((zero, zero) for _ in range(n_lat))

    # The own-lane leader P (None: the P-free path, unchanged).
    own = sc.own_leader
    with_p = own is not None and s.xp is not None
    v_m_p = own_leader_desired_speed(sc) if with_p else None
    has_p = s.p_mask()
    y_p = w_l - y_s  # E overlaps the original lane below it (occupancy)
    fields = (*STATE_FIELDS, "xp", "vxp") if with_p else STATE_FIELDS

    # Metrics accumulators, (B,).
    hit_l, hit_f = _overlap(s, w_l, w_v, l_v)
    collided = hit_l | hit_f
    collided_with = np.where(hit_l, 1, np.where(hit_f, 2, 0)).astype(np.int8)
    min_gp: FloatB | None = None
    if with_p:
        assert s.xp is not None
        hit_p = overlap_own_leader(s, phys)
        collided_with = np.where(
            collided, collided_with, np.where(hit_p, COLLIDED_OWN_LEADER, 0)
        ).astype(np.int8)
        collided = collided | hit_p
        min_gp = np.where(has_p & (s.y < w_v), s.xp - s.x, np.inf)
    collision_time = np.where(collided, 0.0, np.nan)
    alive = ~collided
    in_target = s.y > w_l - w_v
    min_gl = np.where(in_target, s.xl - s.x, np.inf)
    min_gf = np.where(in_target, s.x - s.xf, np.inf)
    occ = (s.y > y_s) & ((np.abs(s.xl - s.x) < p_m) | (np.abs(s.x - s.xf) < p_m))
    if with_p:
        assert s.xp is not None
        occ |= has_p & (s.y < y_p) & (np.abs(s.xp - s.x) < p_m)
    lct = np.full(b, np.nan)

    if record:
        rec_states = {f: np.empty((n_steps + 1, b)) for f in fields}
        for f in fields:
            rec_states[f][0] = getattr(s, f)
        rec_ax = np.zeros((n_steps, b))
        rec_ay = np.zeros((n_steps, b))
        rec_al = np.zeros((n_steps, b))
        rec_af = np.zeros((n_steps, b))
        rec_ap = np.zeros((n_steps, b)) if with_p else None
        rec_alive = np.empty((n_steps + 1, b), dtype=bool)
        rec_alive[0] = alive
        rec_info: dict[str, np.ndarray] = {}
    counts: dict[str, np.ndarray] = {}

    for k in range(n_steps):
        t = k * dt
        al, af = traffic_accels(s, t, leader, follower, cfg, v_m_leader)
        ap = None
        if with_p:
            assert own is not None
            assert v_m_p is not None
            ap = own_leader_accel(s, t, own, cfg, v_m_p)
        if perception is None:
            obs = Observation(state=s, t=t, af=af, al=al, f_mode=f_mode, ap=ap)
        else:
            s_m, al_m, af_m = perception(k, t, s, al, af)
            obs = Observation(state=s_m, t=t, af=af_m, al=al_m, f_mode=f_mode, ap=ap)
        t_next = (k + 1) * dt
        out = planner(obs)
        if n_lat:
            queue.append(out)
            new, ax, ay, _ = advance(sc, s, queue.popleft(), al, af, t_next, ap)
            info = out.info if isinstance(out, PlanStep) else {}
        else:
            new, ax, ay, info = advance(sc, s, out, al, af, t_next, ap)
        y_prev = s.y
        s = new.where(alive, s)

        # Metrics at t_{k+1} for the scenarios that were alive during the step.
        hit_l, hit_f = _overlap(s, w_l, w_v, l_v)
        if with_p:
            hit_p = overlap_own_leader(s, phys)
            hit = (hit_l | hit_f | hit_p) & alive
            code = np.where(hit_l, 1, np.where(hit_f, 2, COLLIDED_OWN_LEADER))
        else:
            hit = (hit_l | hit_f) & alive
            code = np.where(hit_l, 1, 2)
        if np.any(hit):
            collision_time = np.where(hit, t_next, collision_time)
            collided_with = np.where(hit, code, collided_with).astype(np.int8)
            collided |= hit
        crossed = alive & (y_prev < border) & (s.y >= border)
        lct = np.where(crossed, t_next, lct)
        in_target = alive & (s.y > w_l - w_v)
        min_gl = np.where(in_target, np.minimum(min_gl, s.xl - s.x), min_gl)
        min_gf = np.where(in_target, np.minimum(min_gf, s.x - s.xf), min_gf)
        occ |= (
            alive
            & (s.y > y_s)
            & ((np.abs(s.xl - s.x) < p_m) | (np.abs(s.x - s.xf) < p_m))
        )
        if with_p:
            assert s.xp is not None
            assert min_gp is not None
            near_p = has_p & (s.y < w_v) & alive
            min_gp = np.where(near_p, np.minimum(min_gp, s.xp - s.x), min_gp)
            occ |= alive & has_p & (s.y < y_p) & (np.abs(s.xp - s.x) < p_m)
        if record:
            for f in fields:
                rec_states[f][k + 1] = getattr(s, f)
            rec_ax[k] = np.where(alive, ax, np.nan)
            rec_ay[k] = np.where(alive, ay, np.nan)
            rec_al[k] = al
            rec_af[k] = af
            if rec_ap is not None:
                rec_ap[k] = ap
            for key, val in info.items():
                if key not in rec_info:
                    arr = np.asarray(val)
                    rec_info[key] = np.zeros((n_steps, b), dtype=arr.dtype)
                rec_info[key][k] = val
        for key, val in info.items():
            arr = np.asarray(val)
            if arr.dtype.kind in "iub" and arr.shape == (b,):
                codes = arr.astype(np.int64)
                width = int(codes.max(initial=0)) + 1
                c = counts.get(key)
                if c is None or c.shape[1] < width:
                    c = (
                        np.pad(c, ((0, 0), (0, width - c.shape[1])))
                        if c is not None
                        else np.zeros((b, width), dtype=np.int32)
                    )
                    counts[key] = c
                ok = alive & (codes >= 0)
                c[np.flatnonzero(ok), codes[ok]] += 1  # each row at most once per step
        alive = alive & ~hit
        if record:
            rec_alive[k + 1] = alive

    success = ~collided & (s.y >= border)
    outcome = Outcome(
        collided=collided,
        collision_time=collision_time,
        collided_with=collided_with,
        success=success,
        lane_change_time=np.where(success, lct, np.nan),
        final_y=s.y.copy(),
        min_gap_leader=min_gl,
        min_gap_follower=min_gf,
        occupancy_violation=occ,
        min_gap_own_leader=min_gp,
    )
    traj = None
    if record:
        traj = Trajectory(
            t=np.arange(n_steps + 1, dtype=np.float64) * dt,
            states=rec_states,
            ax=rec_ax,
            ay=rec_ay,
            al=rec_al,
            af=rec_af,
            alive=rec_alive,
            info=rec_info,
            ap=rec_ap,
        )
    return RolloutResult(outcome, traj, counts)
