"""Closed-loop simulation of a planner in recorded traffic: every vehicle, any mode.

The three-vehicle rollout of :mod:`safin.sim.rollout` knows E, L and F only. Here E
drives among *every* vehicle of an event's traffic
(:mod:`safin.experiments.realworld.traffic`); the planner still observes the
paper's state (E, L and F, with L's and F's current accelerations), as the paper's
planner and supervisor are defined on it.

**Other vehicles.** Each vehicle of a run has a *kind* and a *switch step*: before the
switch step it follows its recording (position and speed at every step); from it on
its model drives its longitudinal motion from wherever it is:

- :data:`REPLAY`: the recording throughout (non-reactive log replay);
- :data:`IDM`: IDM (:func:`~safin.experiments.realworld.agents.idm_accel_params`)
  behind the nearest vehicle ahead in its lane, E included once E is ahead and E's
  body overlaps the lane (|y_E − j·w_l| < (w_l + w_E)/2 for lane j);
- :data:`IDM_IGNORE_EGO`: the same but never behind E (the paper's aggressive F,
  which follows L and ignores E);
- :data:`SCHEDULE`: a given acceleration per step (L's braking manoeuvre, the
  falsifier's perturbed accelerations);
- :data:`IDM_PERTURBED`: as :data:`IDM` plus a given acceleration per step, the sum
  clipped to F's limits [−a_{x,f,d}, a_{x,f,a}] (the falsifier's reacting F).

A vehicle's lane is the nearest lane centre j·w_l to its lateral position. Lateral
motion, and when a vehicle enters or leaves the recording, always follow the log.
Integration is exact under a zero-order hold with the speed clipped at 0
(:func:`safin.sim.dynamics.integrate_clipped`), the same for E.

**Collisions** are overlaps of oriented rectangles (each vehicle's recorded length
and width, E's heading atan2(v_y, max(v_x, 1 m/s)) of
:func:`safin.safety.tilt.ego_heading`, the others' recorded headings) at the
sampled times t_k, decided by the separating-axis theorem: two convex polygons are
disjoint iff their projections on some edge normal are disjoint (Gottschalk, Lin
and Manocha 1996). :func:`obb_margin` returns the largest separation over the four
axes; a negative margin is an overlap. A collision with any present vehicle counts;
the run is frozen from then on, as in the three-vehicle rollout.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from safin.config import Physics
from safin.experiments.realworld.agents import idm_accel_params
from safin.experiments.realworld.recording import FloatN
from safin.experiments.realworld.traffic import EventTraffic
from safin.safety.tilt import ego_heading
from safin.sim.dynamics import integrate, integrate_clipped, integrate_command
from safin.sim.state import Observation, TrafficState
from safin.types import PlanStep

__all__ = [
    "ACTIVE_FRONT",
    "ACTIVE_LATERAL",
    "ACTIVE_REAR",
    "COLLISION_TYPES",
    "IDM",
    "IDM_IGNORE_EGO",
    "IDM_PERTURBED",
    "REPLAY",
    "SCHEDULE",
    "STOPPED_EGO",
    "STOPPED_TRACK",
    "RunTrace",
    "World",
    "at_fault",
    "collision_type",
    "ego_in_one_lane",
    "obb_margin",
    "obb_margin_reference",
    "own_leader_rows",
    "side_bound",
    "side_floor_bound",
    "simulate",
    "target_lane_rows",
]

SIDE_HORIZON = 3.0
"""Look-ahead [s] of :func:`side_bound`: a vehicle beyond the target lane counts when
its body could overlap E's longitudinally within it at the current speeds."""
SIDE_DRIFT_TIME = 1.0
"""Time [s] over which :func:`side_bound` extrapolates that vehicle's drift towards E."""
SIDE_CLEARANCE = 0.2
"""Lateral clearance [m] :func:`side_bound` keeps between the bodies."""

REPLAY = 0
"""Kind: follows its recording."""
IDM = 1
"""Kind: IDM behind whatever is ahead in its lane, E included."""
IDM_IGNORE_EGO = 2
"""Kind: IDM behind the vehicles ahead in its lane, never E (aggressive)."""
SCHEDULE = 3
"""Kind: a given acceleration per step."""
IDM_PERTURBED = 4
"""Kind: :data:`IDM` plus a given acceleration per step, clipped to F's limits."""

IDM_KEYS = ("s0", "t_gap", "a", "b", "v0")


@dataclass(frozen=True, eq=False)
class World:
    """B runs of one event that share its traffic and physics.

    Arrays are ``(B,)``, ``(B, V)`` or ``(B, V, T)`` for B runs, V other vehicles and
    T steps.

    Attributes:
        traffic: The recorded vehicles (V of them).
        phys: Physical constants the planner is built for (w_l, E's size, ...).
        dt: Step [s].
        n_steps: Steps T to simulate (at most the window length).
        ego_x0: (B,) E's initial position [m] (y = v_y = 0 at the start).
        ego_vx0: (B,) E's initial speed [m/s].
        ego_size: E's (length, width) [m].
        kind: (B, V) kind of each vehicle (module docstring).
        switch: (B, V) first step at which the vehicle's model drives it.
        idm: IDM parameters, each (B, V): s0, t_gap, a, b, v0.
        plan: (B, V, T) accelerations of :data:`SCHEDULE` vehicles, and what
            :data:`IDM_PERTURBED` vehicles add to their IDM [m/s²].
        f_mode: (B,) F's mode as the oracle assessment would read it
            (1 aggressive, 0 cautious, -1 not an IDM driver).
        leader: Row of L in the traffic.
        follower: Row of F in the traffic.
        labels: (B,) a name per run (the variant).
    """

    traffic: EventTraffic
    phys: Physics
    dt: float
    n_steps: int
    ego_x0: FloatN
    ego_vx0: FloatN
    ego_size: tuple[float, float]
    kind: np.ndarray
    switch: np.ndarray
    idm: dict[str, FloatN]
    plan: FloatN
    f_mode: np.ndarray
    leader: int
    follower: int
    labels: tuple[str, ...] = field(default=())

    @property
    def batch(self) -> int:
        """Number of runs B."""
        return int(self.ego_x0.shape[0])


@dataclass(frozen=True, eq=False)
class RunTrace:
    """Recorded motion and outcome of the B runs of a :class:`World`.

    Attributes:
        t: (T+1,) times [s].
        ego: E's ``x``, ``y``, ``vx``, ``vy`` and ``heading``, each (T+1, B).
        x: (T+1, B, V) other vehicles' positions [m] (NaN where absent).
        vx: (T+1, B, V) their speeds [m/s].
        y: (T+1, V) their (recorded) lateral positions [m].
        heading: (T+1, V) their (recorded) headings [rad].
        present: (T+1, V) whether each is on the road.
        accel: (T, B, V) their accelerations [m/s²].
        margin: (T+1, B, V) oriented-box separation margin to E [m] (+inf absent).
        collided: (B,) E overlapped some vehicle.
        collision_step: (B,) first step of overlap (-1 if none).
        collided_row: (B,) row of the vehicle hit first (-1 if none).
        alive: (T+1, B) the run was not yet frozen.
        info: Planner diagnostics, each (T, B).
    """

    t: FloatN
    ego: dict[str, FloatN]
    x: FloatN
    vx: FloatN
    y: FloatN
    heading: FloatN
    present: np.ndarray
    accel: FloatN
    margin: FloatN
    collided: np.ndarray
    collision_step: np.ndarray
    collided_row: np.ndarray
    alive: np.ndarray
    info: dict[str, np.ndarray]


def obb_margin(
    xa: FloatN,
    ya: FloatN,
    ha: FloatN,
    la: FloatN | float,
    wa: FloatN | float,
    xb: FloatN,
    yb: FloatN,
    hb: FloatN,
    lb: FloatN | float,
    wb: FloatN | float,
) -> FloatN:
    """Separating-axis margin of two oriented rectangles, broadcast over any shape [m].

    For each of the four edge normals n of the two rectangles (centres (x, y),
    headings h, lengths l, widths w) the separation along n is
    |d·n| − Σ (l/2·|u·n| + w/2·|v·n|) over both rectangles (u, v their axes, d the
    centre difference); the margin is the largest of the four. The (closed)
    rectangles intersect iff the margin is at most 0 (module docstring).
    """
    dx, dy = xb - xa, yb - ya
    ca, sa, cb, sb = np.cos(ha), np.sin(ha), np.cos(hb), np.sin(hb)
    out = None
    for nx, ny in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ra = 0.5 * la * np.abs(ca * nx + sa * ny) + 0.5 * wa * np.abs(
            -sa * nx + ca * ny
        )
        rb = 0.5 * lb * np.abs(cb * nx + sb * ny) + 0.5 * wb * np.abs(
            -sb * nx + cb * ny
        )
        sep = np.abs(dx * nx + dy * ny) - ra - rb
        out = sep if out is None else np.maximum(out, sep)
    assert out is not None
    return np.asarray(out, dtype=np.float64)


def obb_margin_reference(
    a: tuple[float, float, float, float, float],
    b: tuple[float, float, float, float, float],
) -> float:
    """Scalar reference of :func:`obb_margin` for two (x, y, heading, l, w) boxes."""
    import math

    def corners(
        r: tuple[float, float, float, float, float],
    ) -> list[tuple[float, float]]:
        x, y, h, ln, w = r
        c, s = math.cos(h), math.sin(h)
        return [
            (x + c * u * ln / 2 - s * v * w / 2, y + s * u * ln / 2 + c * v * w / 2)
            for u, v in ((1, 1), (1, -1), (-1, -1), (-1, 1))
        ]

    ca, cb = corners(a), corners(b)
    best = -math.inf
    for h in (a[2], b[2]):
        for nx, ny in ((math.cos(h), math.sin(h)), (-math.sin(h), math.cos(h))):
            pa = [px * nx + py * ny for px, py in ca]
            pb = [px * nx + py * ny for px, py in cb]
            best = max(best, max(min(pb) - max(pa), min(pa) - max(pb)))
    return best


def _slope(v: FloatN, dt: float) -> FloatN:
    """(V, N) recorded accelerations as the forward difference of the speeds."""
    a = np.zeros_like(v)
    a[:, :-1] = np.diff(v, axis=1) / dt
    return np.asarray(np.where(np.isfinite(a), a, 0.0))


def _lane_of(y: FloatN, w_l: float) -> FloatN:
    return np.asarray(np.floor(y / w_l + 0.5))


def _idm_accels(
    w: World,
    xs: FloatN,
    vs: FloatN,
    y: FloatN,
    present: np.ndarray,
    ego_x: FloatN,
    ego_vx: FloatN,
    ego_y: FloatN,
) -> FloatN:
    """(B, V) IDM accelerations behind the nearest vehicle ahead in each lane."""
    w_l = w.phys.w_l
    le, we = w.ego_size
    lane = _lane_of(y, w_l)  # (V,)
    length = w.traffic.length
    same = (lane[:, None] == lane[None, :]) & present[:, None] & present[None, :]
    np.fill_diagonal(same, False)
    dx = xs[:, None, :] - xs[:, :, None]  # (B, V_self, V_other) other ahead of self
    gap = dx - 0.5 * (length[:, None] + length[None, :])[None]
    gap = np.where(same[None] & (dx > 0), gap, np.inf)
    j = np.argmin(gap, axis=2)  # (B, V)
    g = np.take_along_axis(gap, j[..., None], axis=2)[..., 0]
    v_lead = np.take_along_axis(vs, j, axis=1)
    # E as the vehicle ahead when its body overlaps the lane and it is ahead.
    ego_in = np.abs(ego_y[:, None] - lane[None, :] * w_l) < 0.5 * (w_l + we)  # (B, V)
    ego_gap = ego_x[:, None] - xs - 0.5 * (le + length[None, :])
    reacts = (w.kind == IDM) | (w.kind == IDM_PERTURBED)
    ego_ahead = ego_in & (ego_x[:, None] > xs) & reacts
    use_e = ego_ahead & (ego_gap < g)
    g = np.where(use_e, ego_gap, g)
    v_lead = np.where(use_e, ego_vx[:, None], v_lead)
    v_lead = np.where(np.isfinite(v_lead), v_lead, 0.0)
    p = w.idm
    return idm_accel_params(
        g, np.nan_to_num(vs), v_lead, p["v0"], p["s0"], p["t_gap"], p["a"], p["b"]
    )


def _lateral_edges(w: World, k: int) -> tuple[FloatN, FloatN]:
    """(V,) lower and upper body edges [m] of the vehicles at step k (NaN: absent).

    Edge = y ∓ ((w/2)|cos ψ| + (l/2)|sin ψ|) at the recorded heading ψ.
    """
    tr = w.traffic
    h = np.nan_to_num(tr.heading[:, k])
    across = 0.5 * tr.width * np.abs(np.cos(h))
    along = 0.5 * tr.length * np.abs(np.sin(h))
    y = tr.y[:, k]
    return np.asarray(y - across - along), np.asarray(y + (across + along))


def _alongside(w: World, xs: FloatN, vs: FloatN, ex: FloatN, evx: FloatN) -> np.ndarray:
    """(B, V) vehicles that could overlap E longitudinally within :data:`SIDE_HORIZON`.

    Centre distance below the half lengths + |Δv|·horizon + 2 m (present ones only).
    """
    le, _ = w.ego_size
    reach = (
        0.5 * (w.traffic.length[None, :] + le)
        + np.abs(np.nan_to_num(vs) - evx[:, None]) * SIDE_HORIZON
        + 2.0
    )
    return np.asarray(np.isfinite(xs) & (np.abs(xs - ex[:, None]) < reach))


def _nearest(
    lane: np.ndarray, xs: FloatN, ego_x: FloatN, ahead: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(B,) row of the nearest vehicle of the (V,) or (B, V) mask ``lane``, and whether one exists.

    Ahead of E with ``ahead``, else behind or level with it.
    """
    d = xs - ego_x[:, None]
    ok = (
        np.broadcast_to(lane, xs.shape)
        & np.isfinite(xs)
        & ((d > 0.0) if ahead else (d <= 0.0))
    )
    dist = np.where(ok, d if ahead else -d, np.inf)
    return np.argmin(dist, axis=1), np.asarray(ok.any(axis=1))


def own_leader_rows(
    w: World, xs: FloatN, k: int, ego_x: FloatN
) -> tuple[np.ndarray, np.ndarray]:
    """(B,) row of P, the nearest vehicle ahead of E in E's original lane, and a mask.

    P is looked up at every step: the nearest vehicle ahead whose centre is nearest
    lane 0's, or whose lower body edge, drifting at its recorded lateral speed for
    :data:`SIDE_DRIFT_TIME`, reaches below the lane border w_l/2 (a vehicle cutting
    in from the target lane counts before its centre crosses), so a vehicle that
    cuts in becomes P.
    """
    tr = w.traffic
    lane = _lane_of(np.nan_to_num(tr.y[:, k], nan=1e9), w.phys.w_l)
    lower, _ = _lateral_edges(w, k)
    reach = (
        np.nan_to_num(lower, nan=np.inf)
        + np.minimum(np.nan_to_num(tr.vy[:, k]), 0.0) * SIDE_DRIFT_TIME
    )
    lane0 = lane == 0
    cutting = (lane == 1) & (reach < 0.5 * w.phys.w_l)
    return _nearest(tr.present[:, k] & (lane0 | cutting), xs, ego_x, ahead=True)


def own_follower_rows(
    w: World, xs: FloatN, k: int, ego_x: FloatN
) -> tuple[np.ndarray, np.ndarray]:
    """(B,) row of B, the nearest original-lane vehicle behind E, and a mask.

    B is behind or level with E (its centre), in E's original lane, wherever E is
    laterally. Looked up at every step like P (:func:`own_leader_rows`); the
    supervisor keeps the evasion clear of it (:mod:`safin.safety.own_follower`).
    Once E's lower edge is above B's upper edge and B is no longer wholly behind E
    (beside it), B also sets the lateral floor (:func:`side_floor_bound`).
    """
    tr = w.traffic
    y = tr.y[:, k]
    lane0 = tr.present[:, k] & (_lane_of(np.nan_to_num(y, nan=1e9), w.phys.w_l) == 0)
    return _nearest(lane0, xs, ego_x, ahead=False)


def target_lane_rows(
    w: World, xs: FloatN, y: FloatN, present: np.ndarray, ego_x: FloatN
) -> tuple[np.ndarray, np.ndarray]:
    """(B,) rows of L and F as E sees them now: the nearest vehicles ahead and behind.

    L (F) is the nearest vehicle ahead of (behind, or level with) E whose centre is
    nearest the target lane's centre w_l, looked up at every step: a vehicle that cuts
    in between E and L becomes L, an F that overtakes E becomes L and the vehicle
    behind it F. Where the target lane holds none, the event's recorded L (F) row
    is returned (-1 if it is absent too).
    """
    lane1 = present & (_lane_of(np.nan_to_num(y, nan=1e9), w.phys.w_l) == 1)  # (V,)
    rows = []
    for ahead, recorded in ((True, w.leader), (False, w.follower)):
        r, found = _nearest(lane1, xs, ego_x, ahead)
        rows.append(np.where(found, r, recorded if present[recorded] else -1))
    return rows[0], rows[1]


def side_floor_bound(
    w: World,
    xs: FloatN,
    vs: FloatN,
    k: int,
    ex: FloatN,
    ey: FloatN,
    evx: FloatN,
    evy: FloatN,
    b_row: np.ndarray | None = None,
) -> FloatN:
    """(B,) the floor Y_min on E's p_y for the supervisor (docs/method.md §6.8).

    The mirror image of :func:`side_bound` for the traffic *below* E: over the
    vehicles whose upper body edge lies below p_y − w_E/2 (E has left their lateral
    extent: a vehicle in the original lane once E has moved out, or in the lane
    beyond it; E's width without its heading's tilt, which at low speed would
    otherwise lift the floor off a vehicle right below E) and that could overlap E
    longitudinally within :data:`SIDE_HORIZON` (as in :func:`side_bound`), the
    largest of

        upper edge + drift + E's lateral half extent + :data:`SIDE_CLEARANCE`,

    with the drift max(0, v_y)·:data:`SIDE_DRIFT_TIME` at its recorded lateral
    speed. −inf where no vehicle counts. A vehicle E still overlaps laterally (the
    follower behind E in its lane, before E moves out) sets no floor, and neither
    does the original lane's follower B (``b_row``, -1: none) while it is wholly
    behind E (E's rear ahead of its front): the evasion analysis keeps the return
    clear of it (:mod:`safin.safety.own_follower`), so it does not bar a return
    that is safe. Beside E it sets the floor like any other vehicle. (RSS's safe
    longitudinal distance in place of the horizon was tried: it lets E return in
    front of a replayed follower that cannot brake, and gave more at-fault
    collisions on the US-101 events.)
    """
    tr = w.traffic
    _, we = w.ego_size
    _, upper = _lateral_edges(w, k)
    half_e = _ego_half_extent(w, evx, evy)
    below = tr.present[:, k][None, :] & (
        np.nan_to_num(upper, nan=np.inf)[None, :] <= (ey - 0.5 * we)[:, None]
    )
    near = below & _alongside(w, xs, vs, ex, evx)
    if b_row is not None:
        # B wholly behind E is in the evasion analysis (own_follower); beside E
        # (bodies overlapping along the road) it sets the floor
        le, _ = w.ego_size
        i = np.arange(ex.shape[0])
        r = np.maximum(b_row, 0)
        behind = (b_row >= 0) & (ex - xs[i, r] > 0.5 * (le + tr.length[r]))
        near[i[behind], r[behind]] = False
    if not near.any():
        return np.full(ex.shape[0], -np.inf)
    top = upper + np.maximum(np.nan_to_num(tr.vy[:, k]), 0.0) * SIDE_DRIFT_TIME
    bound = np.where(near, np.nan_to_num(top, nan=-np.inf)[None, :], -np.inf)
    return np.asarray(bound.max(axis=1) + half_e + SIDE_CLEARANCE)


def _ego_half_extent(w: World, evx: FloatN, evy: FloatN) -> FloatN:
    """(B,) E's lateral half extent (w_E/2) + (l_E/2)|sin ψ_E| [m]."""
    le, we = w.ego_size
    return np.asarray(0.5 * we + 0.5 * le * np.abs(np.sin(ego_heading(evx, evy))))


def side_bound(
    w: World,
    xs: FloatN,
    vs: FloatN,
    k: int,
    ex: FloatN,
    evx: FloatN,
    evy: FloatN,
) -> FloatN:
    """(B,) the bound Y on E's p_y for the supervisor's lateral cap (docs/method.md §6.7).

    Over the vehicles beyond the target lane (other than L and F, centre at least a
    quarter lane above the target lane's centre, y >= 1.25 w_l) that could overlap E
    longitudinally within :data:`SIDE_HORIZON` (centre distance below the half
    lengths + |Δv|·horizon + 2 m), the smallest of

        lower edge − drift − E's lateral half extent − :data:`SIDE_CLEARANCE`,

    with the lower edge y − (w/2)|cos ψ| − (l/2)|sin ψ| at the recorded heading ψ, the
    drift max(0, −v_y)·:data:`SIDE_DRIFT_TIME` at its recorded lateral speed, and
    E's half extent (w_E/2) + (l_E/2)|sin ψ_E|. +inf where no vehicle counts.
    """
    tr = w.traffic
    y = tr.y[:, k]
    beyond = tr.present[:, k] & (np.nan_to_num(y, nan=-1e9) >= 1.25 * w.phys.w_l)
    beyond[[w.leader, w.follower]] = False
    if not beyond.any():
        return np.full(ex.shape[0], np.inf)
    near = beyond[None, :] & _alongside(w, xs, vs, ex, evx)
    lower, _ = _lateral_edges(w, k)
    edge = lower - np.maximum(-np.nan_to_num(tr.vy[:, k]), 0.0) * SIDE_DRIFT_TIME
    half_e = _ego_half_extent(w, evx, evy)
    bound = np.where(near, np.nan_to_num(edge, nan=np.inf)[None, :], np.inf).min(axis=1)
    return np.asarray(bound - half_e - SIDE_CLEARANCE)


def _ego_step(
    x: FloatN, y: FloatN, vx: FloatN, vy: FloatN, out: object, dt: float
) -> tuple[FloatN, FloatN, FloatN, FloatN, dict[str, np.ndarray]]:
    """E's state after one step of the planner's output (as the three-vehicle rollout)."""
    b = x.shape[0]
    if isinstance(out, PlanStep):
        if out.command is not None:
            x2, vx2, y2, vy2 = integrate_command(x, vx, y, vy, out.command)
        else:
            ax = np.asarray(out.ax, dtype=np.float64)
            ay = np.asarray(out.ay, dtype=np.float64)
            x2, vx2 = integrate_clipped(x, vx, ax, dt)
            y2, vy2 = integrate(y, vy, ay, dt)
        return x2, y2, vx2, vy2, dict(out.info)
    ax_, ay_ = cast("tuple[Any, Any]", out)
    ax = np.broadcast_to(np.asarray(ax_, dtype=np.float64), (b,))
    ay = np.broadcast_to(np.asarray(ay_, dtype=np.float64), (b,))
    if not (np.all(np.isfinite(ax)) and np.all(np.isfinite(ay))):
        raise ValueError("planner returned a non-finite action")
    x2, vx2 = integrate_clipped(x, vx, ax, dt)
    y2, vy2 = integrate(y, vy, ay, dt)
    return x2, y2, vx2, vy2, {}


def _pick(
    xs: FloatN,
    vs: FloatN,
    acc: FloatN,
    rows: np.ndarray,
    x_none: FloatN,
    v_none: FloatN,
) -> tuple[FloatN, FloatN, FloatN]:
    """(B,) position, speed (>= 0) and acceleration of each run's vehicle ``rows``.

    Rows -1 (no such vehicle) give a virtual vehicle at ``x_none`` driving at
    ``v_none`` with no acceleration.
    """
    cols = np.arange(xs.shape[0])
    r = np.maximum(rows, 0)
    have = (rows >= 0) & np.isfinite(xs[cols, r])
    x = np.where(have, xs[cols, r], x_none)
    v = np.where(have, np.maximum(np.nan_to_num(vs[cols, r]), 0.0), v_none)
    a = np.where(have, acc[cols, r], 0.0)
    return np.asarray(x), np.asarray(v), np.asarray(a)


def simulate(
    planner: Callable[[Observation], object], w: World, *, record_info: bool = True
) -> RunTrace:
    """Run ``planner`` as E in every run of ``w`` (module docstring)."""
    tr = w.traffic
    dt, n = w.dt, w.n_steps
    b, v = w.batch, tr.n
    le, we = w.ego_size
    slope = _slope(tr.vx, dt)  # (V, N)
    xs = np.broadcast_to(tr.x[:, 0], (b, v)).copy()
    vs = np.broadcast_to(tr.vx[:, 0], (b, v)).copy()
    ex, ey = w.ego_x0.astype(np.float64).copy(), np.zeros(b)
    evx, evy = np.maximum(w.ego_vx0.astype(np.float64), 0.0), np.zeros(b)
    rec_x = np.full((n + 1, b, v), np.nan)
    rec_vx = np.full((n + 1, b, v), np.nan)
    rec_acc = np.zeros((n, b, v))
    margin = np.full((n + 1, b, v), np.inf)
    ego = {k: np.zeros((n + 1, b)) for k in ("x", "y", "vx", "vy", "heading")}
    alive_rec = np.ones((n + 1, b), dtype=bool)
    info_rec: dict[str, np.ndarray] = {}
    collided = np.zeros(b, dtype=bool)
    c_step = np.full(b, -1, dtype=np.int64)
    c_row = np.full(b, -1, dtype=np.int64)
    reset = getattr(planner, "reset", None)
    if callable(reset):
        reset(b)

    def check(k: int, alive: np.ndarray) -> np.ndarray:
        pres = tr.present[:, k]
        m = obb_margin(
            ex[:, None],
            ey[:, None],
            ego_heading(evx, evy)[:, None],
            le,
            we,
            xs,
            np.broadcast_to(tr.y[:, k], (b, v)),
            np.broadcast_to(np.nan_to_num(tr.heading[:, k]), (b, v)),
            tr.length[None, :],
            tr.width[None, :],
        )
        m = np.where(pres[None, :] & np.isfinite(xs), m, np.inf)
        margin[k] = m
        hit = alive & (m.min(axis=1) <= 0.0)
        if hit.any():
            collided[hit] = True
            c_step[hit] = k
            c_row[hit] = np.argmin(m, axis=1)[hit]
        return np.asarray(alive & ~hit)

    def store(k: int) -> None:
        rec_x[k], rec_vx[k] = xs, vs
        ego["x"][k], ego["y"][k], ego["vx"][k], ego["vy"][k] = ex, ey, evx, evy
        ego["heading"][k] = ego_heading(evx, evy)

    store(0)
    alive = check(0, np.ones(b, dtype=bool))
    alive_rec[0] = alive
    zero, none = np.zeros(b), np.full(b, np.nan)
    for k in range(n):
        pres = tr.present[:, k]
        model = k >= w.switch  # (B, V)
        acc = np.broadcast_to(slope[:, k], (b, v)).copy()
        idm_rows = model & (
            (w.kind == IDM) | (w.kind == IDM_IGNORE_EGO) | (w.kind == IDM_PERTURBED)
        )
        if idm_rows.any():
            a_idm = _idm_accels(w, xs, vs, tr.y[:, k], pres, ex, evx, ey)
            acc = np.where(idm_rows, a_idm, acc)
            pert = model & (w.kind == IDM_PERTURBED)
            if pert.any():
                ph = w.phys
                a_p = np.clip(a_idm + w.plan[:, :, k], -ph.a_x_f_d, ph.a_x_f_a)
                acc = np.where(pert, a_p, acc)
        sched = model & (w.kind == SCHEDULE)
        if sched.any():
            acc = np.where(sched, w.plan[:, :, k], acc)
        l_rows, f_rows = target_lane_rows(w, xs, tr.y[:, k], pres, ex)
        xl, vl, al = _pick(xs, vs, acc, l_rows, ex + 1e3, evx)
        xf, vf, af = _pick(xs, vs, acc, f_rows, ex - 1e3, zero)
        state = TrafficState(ex, ey, evx, evy, xl, vl, xf, vf)
        p_row, has_p = own_leader_rows(w, xs, k, ex)
        xp, vxp, ap = _pick(xs, vs, acc, np.where(has_p, p_row, -1), ex + 1e3, zero)
        state = state.with_own_leader(xp, vxp, has_p)
        b_row, has_b = own_follower_rows(w, xs, k, ex)
        b_row = np.where(has_b, b_row, -1)
        xb, vxb, _ = _pick(xs, vs, acc, b_row, none, none)
        obs = Observation(
            state=state,
            t=k * dt,
            af=af,
            al=al,
            f_mode=w.f_mode,
            ap=ap,
            side_ymax=side_bound(w, xs, vs, k, ex, evx, evy),
            side_ymin=side_floor_bound(w, xs, vs, k, ex, ey, evx, evy, b_row),
            ids=np.stack([l_rows, f_rows, np.where(has_p, p_row, -1)], axis=1),
            own_follower=np.stack([xb, vxb], axis=1),
            ego_length=w.ego_size[0],
        )
        nx, ny, nvx, nvy, info = _ego_step(ex, ey, evx, evy, planner(obs), dt)
        ex, ey = np.where(alive, nx, ex), np.where(alive, ny, ey)
        evx, evy = np.where(alive, nvx, evx), np.where(alive, nvy, evy)
        mx, mv = integrate_clipped(xs, vs, acc, dt)
        driven = model & (w.kind != REPLAY) & np.isfinite(xs)
        nxt = tr.present[:, k + 1][None, :]
        xs = np.where(driven, mx, tr.x[:, k + 1][None, :])
        vs = np.where(driven, mv, tr.vx[:, k + 1][None, :])
        xs = np.where(nxt, xs, np.nan)
        vs = np.where(nxt, vs, np.nan)
        rec_acc[k] = np.where(pres[None, :], acc, np.nan)
        if record_info:
            for key, val in info.items():
                arr = np.asarray(val)
                if arr.shape == (b,):
                    if key not in info_rec:
                        info_rec[key] = np.zeros((n, b), dtype=arr.dtype)
                    info_rec[key][k] = arr
        store(k + 1)
        alive = check(k + 1, alive)
        alive_rec[k + 1] = alive
    return RunTrace(
        t=np.round(np.arange(n + 1) * dt, 10),
        ego=ego,
        x=rec_x,
        vx=rec_vx,
        y=tr.y[:, : n + 1].T.copy(),
        heading=tr.heading[:, : n + 1].T.copy(),
        present=tr.present[:, : n + 1].T.copy(),
        accel=rec_acc,
        margin=margin,
        collided=collided,
        collision_step=c_step,
        collided_row=c_row,
        alive=alive_rec,
        info=info_rec,
    )


STOPPED_EGO, STOPPED_TRACK, ACTIVE_FRONT, ACTIVE_REAR, ACTIVE_LATERAL = range(5)
"""Collision types of :func:`collision_type` (nuPlan's ``CollisionType`` names)."""

COLLISION_TYPES = ("stopped_ego", "stopped_track", "front", "rear", "lateral")
"""Names of the collision types, by code."""

STOPPED_SPEED = 0.05
"""Speed at or below which a vehicle counts as stopped [m/s] (nuPlan's threshold)."""

REAR_AXLE = 0.28
"""E's rear axle behind its centre, as a fraction of its length (nuPlan's 5.18 m
reference car has it 1.46 m behind the centre)."""


def _segment_hits_box(
    ax: FloatN, ay: FloatN, bx: FloatN, by: FloatN, hl: FloatN, hw: FloatN
) -> np.ndarray:
    """Whether segments a-b meet the boxes [−hl, hl] × [−hw, hw] (Liang-Barsky)."""
    dx, dy = bx - ax, by - ay
    t0 = np.zeros(np.shape(ax))
    t1 = np.ones(np.shape(ax))
    ok = np.ones(np.shape(ax), dtype=bool)
    for pk, qk in ((-dx, ax + hl), (dx, hl - ax), (-dy, ay + hw), (dy, hw - ay)):
        par = pk == 0.0
        ok &= ~(par & (qk < 0.0))  # parallel to this edge and outside it
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(par, 0.0, qk / np.where(par, 1.0, pk))
        t0 = np.where(~par & (pk < 0.0), np.maximum(t0, r), t0)
        t1 = np.where(~par & (pk > 0.0), np.minimum(t1, r), t1)
    return np.asarray(ok & (t0 <= t1))


def collision_type(w: World, tr: RunTrace) -> np.ndarray:
    """(B,) type of each run's first collision, nuPlan's classification (-1: none).

    nuPlan's ``no_ego_at_fault_collisions`` metric decides, in this order: E
    stopped (speed <= 0.05 m/s): ``stopped_ego``; the other vehicle stopped:
    ``stopped_track``; the other's centre seen from E's rear axle more than 150°
    from E's heading: ``rear``; E's front bumper (the segment between its front
    corners) meets the other's box: ``front``; else ``lateral``. E's rear axle is
    :data:`REAR_AXLE` of its length behind its centre. This is a re-implementation
    of the rule, not nuPlan's code.
    """
    b = np.arange(w.batch)
    k = np.maximum(tr.collision_step, 0)
    row = np.maximum(tr.collided_row, 0)
    le, we = w.ego_size
    xe, ye = tr.ego["x"][k, b], tr.ego["y"][k, b]
    he = tr.ego["heading"][k, b]
    ve = np.hypot(tr.ego["vx"][k, b], tr.ego["vy"][k, b])
    xo, yo = tr.x[k, b, row], tr.y[k, row]
    ho = np.nan_to_num(tr.heading[k, row])
    vo = tr.vx[k, b, row]
    ce, se = np.cos(he), np.sin(he)
    # rear: the angle between E's heading and (rear axle -> other's centre) > 150°
    rx, ry = xe - REAR_AXLE * le * ce, ye - REAR_AXLE * le * se
    ux, uy = xo - rx, yo - ry
    norm = np.hypot(ux, uy)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_ang = np.where(norm > 0, (ux * ce + uy * se) / norm, 1.0)
    rear = cos_ang < math.cos(math.radians(150.0))
    # front: E's front bumper segment against the other's box, in the box's frame
    fx, fy = xe + 0.5 * le * ce, ye + 0.5 * le * se
    px, py = -0.5 * we * se, 0.5 * we * ce  # half the bumper, across E
    co, so = np.cos(ho), np.sin(ho)

    def local(x: FloatN, y: FloatN) -> tuple[FloatN, FloatN]:
        dx, dy = x - xo, y - yo
        return dx * co + dy * so, -dx * so + dy * co

    (ax, ay), (bx, by) = local(fx + px, fy + py), local(fx - px, fy - py)
    lo, wo = w.traffic.length[row], w.traffic.width[row]
    front = _segment_hits_box(ax, ay, bx, by, 0.5 * lo, 0.5 * wo)
    out = np.full(w.batch, ACTIVE_LATERAL, dtype=np.int64)
    out[front] = ACTIVE_FRONT
    out[rear] = ACTIVE_REAR
    out[vo <= STOPPED_SPEED] = STOPPED_TRACK
    out[ve <= STOPPED_SPEED] = STOPPED_EGO
    out[~tr.collided] = -1
    return out


def ego_in_one_lane(w: World, tr: RunTrace) -> np.ndarray:
    """(B,) whether E's body lay inside one lane at its first collision (step 0 if none).

    E's lateral half-extent at heading ψ is (w/2)|cos ψ| + (l/2)|sin ψ|; its body is
    inside lane j iff |y − j·w_l| plus that half-extent is at most w_l/2.
    """
    b = np.arange(w.batch)
    k = np.maximum(tr.collision_step, 0)
    le, we = w.ego_size
    ye, he = tr.ego["y"][k, b], tr.ego["heading"][k, b]
    half = 0.5 * we * np.abs(np.cos(he)) + 0.5 * le * np.abs(np.sin(he))
    w_l = w.phys.w_l
    j = np.floor(ye / w_l + 0.5)
    return np.asarray(np.abs(ye - j * w_l) + half <= 0.5 * w_l)


def at_fault(w: World, tr: RunTrace, types: np.ndarray | None = None) -> np.ndarray:
    """(B,) whether each run's first collision is E's fault (nuPlan's convention).

    nuPlan counts a collision against the ego when it is ``front`` or
    ``stopped_track`` (:func:`collision_type`), or ``lateral`` while the ego is in
    more than one lane (:func:`ego_in_one_lane` false: changing lanes). Rear
    collisions, collisions with a stopped E, and side collisions with E inside its
    lane are the other vehicle's doing: a replayed (non-reactive) vehicle cannot
    brake or steer for E, so in the ``replay`` mode and the falsifier many of them
    are artefacts of the log replay. Runs without a collision give False.
    ``types``: the runs' :func:`collision_type`, where the caller has them.
    """
    ct = collision_type(w, tr) if types is None else types
    lateral_fault = (ct == ACTIVE_LATERAL) & ~ego_in_one_lane(w, tr)
    return np.asarray((ct == ACTIVE_FRONT) | (ct == STOPPED_TRACK) | lateral_fault)
