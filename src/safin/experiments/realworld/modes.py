"""The closed-loop modes of the real-world evaluation, as :class:`World` batches.

- ``replay`` (non-reactive log replay, nuPlan's "open-loop agents"): every other
  vehicle follows its recording.
- ``reactive`` (nuPlan's reactive agents, Waymax's IDM initialised from the log):
  every other vehicle starts from its recorded state and drives by IDM behind
  whatever is ahead of it in its lane, E included once E is ahead and overlaps the
  lane. Each vehicle's IDM parameters are fitted to its own recorded car following
  (:func:`~safin.experiments.realworld.agents.fit_idm`); F's fit is reported.
- ``challenging``: ``variants`` seeded variants of every event within the paper's
  physical bounds, each on top of the reactive traffic:

  * L follows its log until a random moment t_b ~ U[0.5, T − 2] s, then brakes at
    a_b ~ U[2, 6] m/s² (the paper's a_{x,d} = 6) for d ~ U[1, 3] s, then holds its
    speed;
  * F is an aggressive driver in the paper's sense: it follows L and ignores E
    (its fitted IDM with a_max = 4 m/s² (a_{x,a}), T halved and s_0 at most 1 m,
    so it closes the gap);
  * E starts later (even variants: moved ahead toward L) or earlier (odd variants:
    moved back toward F) along its lane by u ~ U[0.3, 0.7] of its bumper gap to that
    vehicle, never closer than max(2 m, 1 s at its speed) to any vehicle in its own
    lane, so the gap it
    merges into is tighter.

- falsifier perturbations (:func:`perturbed_world`): L and F drive their recorded
  accelerations plus a bounded piecewise-constant perturbation; the others replay
  (or, with ``others="reactive"``, drive by their fitted IDM).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from safin.config import Physics
from safin.experiments.realworld.agents import A_MAX, IdmFit, fit_idm
from safin.experiments.realworld.events import LaneChangeEvent, event_to_scenario_dict
from safin.experiments.realworld.recording import FloatN
from safin.experiments.realworld.sim import (
    IDM,
    IDM_IGNORE_EGO,
    IDM_KEYS,
    IDM_PERTURBED,
    REPLAY,
    SCHEDULE,
    World,
    _lane_of,
    _slope,
)
from safin.experiments.realworld.traffic import EventTraffic
from safin.sim.scenario import parse_scenario

__all__ = [
    "FOLLOWER_CHOICES",
    "MODES",
    "EventSetup",
    "challenging_world",
    "event_setup",
    "perturbed_world",
    "reactive_world",
    "replay_world",
]

MODES = ("replay", "reactive", "challenging")
"""The closed-loop modes of ``safin reproduce realworld --modes``."""
FOLLOWER_CHOICES = ("recorded", "reactive")
"""How the falsifier's F drives (``perturbed_world``, ``safin falsify --follower``)."""


@dataclass(frozen=True, eq=False)
class EventSetup:
    """What every mode of one event shares.

    Attributes:
        event: The lane change.
        traffic: Its traffic (V vehicles).
        phys: Physics of its scenario (measured lane width, recorded sizes; p_m
            and l_v cover L, F and every vehicle recorded in E's own lane).
        dt: Step [s].
        n_steps: Steps simulated (the window).
        fits: IDM fit of every vehicle of the traffic.
    """

    event: LaneChangeEvent
    traffic: EventTraffic
    phys: Physics
    dt: float
    n_steps: int
    fits: tuple[IdmFit, ...] = field(repr=False)

    @property
    def leader(self) -> int:
        """Row of L in the traffic."""
        i = self.traffic.index("leader")
        assert i is not None
        return i

    @property
    def follower(self) -> int:
        """Row of F in the traffic."""
        i = self.traffic.index("follower")
        assert i is not None
        return i


def _recorded_leaders(
    ev: LaneChangeEvent, tr: EventTraffic, w_l: float
) -> list[tuple[FloatN, FloatN, FloatN]]:
    """Per vehicle, the recorded (x, v, length) of the vehicle ahead in its lane (NaN: none)."""
    n = tr.x.shape[1]
    xs = np.concatenate([tr.x, ev.ego_x[None, :n]])  # E as the last row
    vs = np.concatenate([tr.vx, ev.ego_vx[None, :n]])
    ys = np.concatenate([tr.y, ev.ego_y[None, :n]])
    lens = np.concatenate([tr.length, [ev.ego_size[0]]])
    lane = _lane_of(ys, w_l)
    out = []
    for i in range(tr.n):
        dx = xs - xs[i][None, :]
        ok = (lane == lane[i][None, :]) & (dx > 0) & np.isfinite(dx)
        ok[i] = False
        d = np.where(ok, dx, np.inf)
        j = np.argmin(d, axis=0)
        has = np.isfinite(d[j, np.arange(n)])
        cols = np.arange(n)
        out.append(
            (
                np.where(has, xs[j, cols], np.nan),
                np.where(has, vs[j, cols], np.nan),
                np.where(has, lens[j], np.nan),
            )
        )
    return out


def event_setup(ev: LaneChangeEvent) -> EventSetup:
    """Scenario physics and IDM fits of an event (``ev.traffic`` must be set)."""
    if ev.traffic is None:
        raise ValueError(f"event {ev.name}: no traffic (extract it with the events)")
    sc = parse_scenario(event_to_scenario_dict(ev))
    tr = ev.traffic
    phys = sc.cfg.physics
    # The supervisor's p_m and l_v must also cover every vehicle that can be P (any
    # vehicle recorded in E's original lane), not only L and F.
    own = (tr.lane == 0).any(axis=1)
    if own.any():
        reach = 0.5 * (ev.ego_size[0] + float(tr.length[own].max()))
        reach = math.ceil(reach * 100.0 - 1e-9) / 100.0
        if reach > phys.p_m:
            phys = dataclasses.replace(phys, p_m=reach, l_v=max(phys.l_v, reach))
    leaders = _recorded_leaders(ev, tr, phys.w_l)
    fits = []
    for i in range(tr.n):
        ok = tr.present[i]
        first = int(np.argmax(ok))
        last = (
            first + int(np.argmin(ok[first:])) if not ok[first:].all() else ok.shape[0]
        )
        sl = slice(first, last)
        lx, lv, ll = (a[sl] for a in leaders[i])
        fits.append(
            fit_idm(
                tr.x[i, sl], tr.vx[i, sl], lx, lv, ll, float(tr.length[i]), sc.cfg.dt
            )
        )
    return EventSetup(ev, tr, phys, sc.cfg.dt, sc.cfg.n_steps, tuple(fits))


def _base(
    s: EventSetup, b: int, kind: int, labels: tuple[str, ...], f_mode: int
) -> dict[str, Any]:
    v = s.traffic.n
    idm = {
        k: np.broadcast_to(
            np.asarray([getattr(f.params, k) for f in s.fits], dtype=np.float64), (b, v)
        ).copy()
        for k in IDM_KEYS
    }
    return {
        "traffic": s.traffic,
        "phys": s.phys,
        "dt": s.dt,
        "n_steps": s.n_steps,
        "ego_x0": np.full(b, float(s.event.ego_x[0])),
        "ego_vx0": np.full(b, max(float(s.event.ego_vx[0]), 0.0)),
        "ego_size": s.event.ego_size,
        "kind": np.full((b, v), kind, dtype=np.int64),
        "switch": np.zeros((b, v), dtype=np.int64),
        "idm": idm,
        "plan": np.zeros((b, v, s.n_steps)),
        "f_mode": np.full(b, f_mode, dtype=np.int8),
        "leader": s.leader,
        "follower": s.follower,
        "labels": labels,
    }


def replay_world(s: EventSetup) -> World:
    """One run: every other vehicle follows its recording."""
    return World(**_base(s, 1, REPLAY, ("log",), -1))


def reactive_world(s: EventSetup) -> World:
    """One run: every other vehicle drives by its fitted IDM from the recorded start."""
    return World(**_base(s, 1, IDM, ("idm",), 0))


def _ego_shift(s: EventSetup, toward_leader: bool, u: float) -> float:
    """E's start shift along its lane [m] (module docstring)."""
    ev, tr = s.event, s.traffic
    le = ev.ego_size[0]
    x0 = float(ev.ego_x[0])
    row = s.leader if toward_leader else s.follower
    gap = abs(float(tr.x[row, 0]) - x0) - 0.5 * (le + float(tr.length[row]))
    shift = u * max(gap, 0.0) * (1.0 if toward_leader else -1.0)
    # Keep max(2 m, 1 s at E's speed) from every vehicle in E's own lane.
    own = tr.present[:, 0] & (_lane_of(tr.y[:, 0], s.phys.w_l) == 0)
    keep = max(2.0, float(ev.ego_vx[0]) * 1.0)
    for i in np.flatnonzero(own):
        dx = float(tr.x[i, 0]) - x0
        room = abs(dx) - 0.5 * (le + float(tr.length[i])) - keep
        if (dx > 0) == toward_leader:
            shift = math.copysign(min(abs(shift), max(room, 0.0)), shift)
    return shift


def challenging_world(
    s: EventSetup, variants: int, seed: int, event_index: int
) -> tuple[World, list[dict[str, float]]]:
    """``variants`` seeded challenging runs of one event, and their parameters."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, event_index, 15]))
    labels = tuple(f"c{i}" for i in range(variants))
    base = _base(s, variants, IDM, labels, 1)
    dt, n = s.dt, s.n_steps
    horizon = n * dt
    l_row, f_row = s.leader, s.follower
    params: list[dict[str, float]] = []
    for i in range(variants):
        t_b = float(rng.uniform(0.5, max(0.5, horizon - 2.0)))
        a_b = float(rng.uniform(2.0, 6.0))
        dur = float(rng.uniform(1.0, 3.0))
        u = float(rng.uniform(0.3, 0.7))
        kb = min(round(t_b / dt), n - 1)
        kd = max(1, round(dur / dt))
        base["kind"][i, l_row] = SCHEDULE
        base["switch"][i, l_row] = kb
        base["plan"][i, l_row, kb : kb + kd] = -a_b
        base["kind"][i, f_row] = IDM_IGNORE_EGO
        base["idm"]["a"][i, f_row] = A_MAX
        base["idm"]["t_gap"][i, f_row] *= 0.5
        base["idm"]["s0"][i, f_row] = min(base["idm"]["s0"][i, f_row], 1.0)
        shift = _ego_shift(s, toward_leader=i % 2 == 0, u=u)
        base["ego_x0"][i] += shift
        params.append(
            {
                "brake_time": round(kb * dt, 3),
                "brake_decel": round(a_b, 3),
                "brake_duration": round(kd * dt, 3),
                "ego_shift": round(shift, 3),
            }
        )
    return World(**base), params


def perturbed_world(
    s: EventSetup, dacc: FloatN, others: str = "replay", follower: str = "recorded"
) -> World:
    """Falsifier runs: L and F at their recorded accelerations plus ``dacc``.

    Args:
        s: The event.
        dacc: (P, 2, K) piecewise-constant perturbations of L's and F's
            accelerations on K equal segments of the window [m/s²]; the sum is
            clipped to [−a_{x,d}, a_{x,a}].
        others: How every other vehicle drives: ``replay`` (its recording) or
            ``reactive`` (its fitted IDM from the recorded start, as in the
            ``reactive`` mode).
        follower: How F drives: ``recorded`` (its recorded acceleration plus the
            perturbation, as L) or ``reactive`` (its fitted IDM from the recorded
            start, behind whatever is ahead in its lane, E included once E is
            ahead of it in its lane, plus the perturbation; the sum clipped to
            [−a_{x,f,d}, a_{x,f,a}]: a driver who reacts to E, imperfectly).
    """
    if others not in ("replay", "reactive"):
        raise ValueError(f"others: expected replay or reactive, got {others!r}")
    if follower not in FOLLOWER_CHOICES:
        raise ValueError(f"follower: expected recorded or reactive, got {follower!r}")
    p, _, k = dacc.shape
    kind = REPLAY if others == "replay" else IDM
    base = _base(s, p, kind, tuple(f"z{i}" for i in range(p)), -1)
    n = s.n_steps
    seg = np.minimum((np.arange(n) * k) // n, k - 1)  # (T,) segment of each step
    slope = _slope(s.traffic.vx, s.dt)[:, :n]
    phys = s.phys
    for j, row in enumerate((s.leader, s.follower)):
        if j == 1 and follower == "reactive":
            base["kind"][:, row] = IDM_PERTURBED
            base["plan"][:, row, :] = dacc[:, j, seg]
            continue
        base["kind"][:, row] = SCHEDULE
        base["plan"][:, row, :] = np.clip(
            slope[row][None, :] + dacc[:, j, seg], -phys.a_x_d, phys.a_x_a
        )
    return World(**base)
