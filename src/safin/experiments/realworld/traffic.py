"""Every recorded vehicle around a lane change, in the event's paper frame.

An event (:class:`~safin.experiments.realworld.events.LaneChangeEvent`) names E, L and
F; the traffic it drives through has more vehicles: the own-lane leader P that E
must not hit while it waits or aborts, the vehicles behind it, and the traffic in the
lanes beside. :func:`event_traffic` collects every vehicle of the recording that,
at some sample of the event's window, is on E's original lane, the target lane, or a
lane adjacent to either of them, and within ``reach`` metres of E along the road.

Each vehicle keeps its recorded lateral motion (y, v_y), its heading relative to the
reference line, its length and width, and a *role*:

- ``leader`` / ``follower``: the event's L and F (target lane, nearest to E at the
  window start);
- ``own_leader`` (P) / ``own_follower``: the nearest vehicles ahead of and behind E in
  E's original lane at the window start (by recorded lane);
- ``other``: everything else.

Samples where a vehicle is not recorded (it enters or leaves the file during the
window) are marked absent (``present`` false, NaN positions); an absent vehicle
cannot be hit.

Lane codes (``lane``): 0 E's original lane, 1 the target lane, -1 the lane beside
the original lane away from the target, 2 the lane beyond the target; 9 any other
recorded lane, -9 off road or absent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from safin.experiments.realworld.recording import (
    OFF_ROAD,
    FloatN,
    IntN,
    Recording,
    _wrap,
    project_onto_polyline,
)

__all__ = [
    "ROLES",
    "EventTraffic",
    "event_traffic",
]

ROLES = ("leader", "follower", "own_leader", "own_follower", "other")
"""Role names of the vehicles of an event's traffic (also ``collided_with`` values)."""

LANE_OTHER = 9
"""Lane code of a recorded lane that is none of the four near E."""
LANE_NONE = -9
"""Lane code of an absent or off-road sample."""


@dataclass(frozen=True, eq=False)
class EventTraffic:
    """The vehicles around E over an event's window; arrays are ``(V,)`` or ``(V, N)``.

    Positions are vehicle centres in the event's paper frame (x along E's original
    lane from E's start, y toward the target lane) [m]; speeds [m/s].

    Attributes:
        ids: (V,) recorded vehicle ids.
        roles: Role of each vehicle (:data:`ROLES`).
        length: (V,) vehicle lengths [m].
        width: (V,) vehicle widths [m].
        present: (V, N) whether the vehicle is recorded at each time of the window.
        x: (V, N) longitudinal positions [m] (NaN where absent).
        y: (V, N) lateral positions [m] (NaN where absent).
        vx: (V, N) speeds along the reference line [m/s] (NaN where absent).
        vy: (V, N) speeds across it, positive toward the target lane [m/s].
        heading: (V, N) heading relative to the reference line, positive toward
            the target lane [rad].
        lane: (V, N) lane codes (module docstring).
    """

    ids: IntN
    roles: tuple[str, ...]
    length: FloatN
    width: FloatN
    present: np.ndarray
    x: FloatN
    y: FloatN
    vx: FloatN
    vy: FloatN
    heading: FloatN
    lane: IntN

    @property
    def n(self) -> int:
        """Number of vehicles V."""
        return int(self.ids.shape[0])

    def index(self, role: str) -> int | None:
        """Row of the first vehicle with ``role``, or None."""
        return self.roles.index(role) if role in self.roles else None

    def role_of(self, vehicle_id: int) -> str:
        """Role of the vehicle with the recorded id ``vehicle_id``."""
        hit = np.flatnonzero(self.ids == vehicle_id)
        if hit.shape[0] == 0:
            raise KeyError(vehicle_id)
        return self.roles[int(hit[0])]


def _lane_codes(rec: Recording, original: int, target: int) -> dict[int, int]:
    codes = {original: 0, target: 1}
    for lane in rec.lanes.neighbours.get(original, frozenset()):
        codes.setdefault(lane, -1)
    for lane in rec.lanes.neighbours.get(target, frozenset()):
        codes.setdefault(lane, 2)
    return codes


def event_traffic(
    rec: Recording,
    *,
    ego: int,
    leader: int,
    follower: int,
    original: int,
    target: int,
    global_steps: IntN,
    sign: float,
    x0: float,
    ego_s: FloatN,
    reach: float = 100.0,
) -> EventTraffic:
    """Collect the vehicles around E over a window (module docstring).

    Args:
        rec: The recording.
        ego: Index of E's track in ``rec.tracks``.
        leader: Index of L's track.
        follower: Index of F's track.
        original: E's original lane id.
        target: Target lane id.
        global_steps: (N,) global time steps (``round(t / dt)``) of the window.
        sign: +1 when the target lane is left of the reference line, else -1.
        x0: Arc length of E's start on the reference line [m].
        ego_s: (N,) E's arc length on the reference line over the window [m].
        reach: Longitudinal distance from E within which a vehicle counts [m].

    Returns:
        The traffic, L first, then F, then the others in track order.
    """
    dt = rec.dt
    ref = rec.lanes.centers[original]
    codes = _lane_codes(rec, original, target)
    n = global_steps.shape[0]
    rows: list[_Row] = []
    for j, tr in enumerate(rec.tracks):
        if j == ego:
            continue
        assert tr.lane is not None
        st = np.asarray(np.round(tr.t / dt), dtype=np.int64)
        idx = global_steps - st[0]
        ok = (idx >= 0) & (idx < st.shape[0])
        ok[ok] &= st[idx[ok]] == global_steps[ok]
        if not ok.any():
            continue
        ii = idx[ok]
        pts = np.stack([tr.x[ii], tr.y[ii]], axis=1)
        s, d, psi = project_onto_polyline(ref, pts)
        lane_ids = np.asarray(tr.lane)[ii]
        code = np.asarray(
            [
                LANE_NONE if lid == OFF_ROAD else codes.get(int(lid), LANE_OTHER)
                for lid in lane_ids
            ],
            dtype=np.int64,
        )
        near = (np.abs(code) <= 2) & (np.abs(s - ego_s[ok]) <= reach)
        if j not in (leader, follower) and not near.any():
            continue
        rel = _wrap(tr.heading[ii] - psi)
        row = _Row(j, tr.id, tr.length, tr.width, ok, n)
        row.x[ok] = s - x0
        row.y[ok] = sign * d
        row.vx[ok] = tr.v[ii] * np.cos(rel)
        row.vy[ok] = sign * tr.v[ii] * np.sin(rel)
        row.heading[ok] = sign * rel
        row.lane[ok] = code
        rows.append(row)
    # Roles: L, F by the event; P and the own-lane follower at the window start.
    roles: dict[int, str] = {leader: "leader", follower: "follower"}
    own = [r for r in rows if r.ok[0] and r.j not in roles and r.lane[0] == 0]
    ahead = [r for r in own if r.x[0] > 0.0]
    behind = [r for r in own if r.x[0] <= 0.0]
    if ahead:
        roles[min(ahead, key=lambda r: float(r.x[0])).j] = "own_leader"
    if behind:
        roles[max(behind, key=lambda r: float(r.x[0])).j] = "own_follower"
    order = {"leader": 0, "follower": 1}
    rows.sort(key=lambda r: (order.get(roles.get(r.j, ""), 2), r.j))
    v = len(rows)

    def stack(key: str) -> FloatN:
        return np.asarray([getattr(r, key) for r in rows], dtype=np.float64).reshape(
            v, n
        )

    return EventTraffic(
        ids=np.asarray([r.id for r in rows], dtype=np.int64),
        roles=tuple(roles.get(r.j, "other") for r in rows),
        length=np.asarray([r.length for r in rows], dtype=np.float64),
        width=np.asarray([r.width for r in rows], dtype=np.float64),
        present=np.asarray([r.ok for r in rows], dtype=bool).reshape(v, n),
        x=stack("x"),
        y=stack("y"),
        vx=stack("vx"),
        vy=stack("vy"),
        heading=stack("heading"),
        lane=np.asarray([r.lane for r in rows], dtype=np.int64).reshape(v, n),
    )


class _Row:
    """One vehicle's samples while its traffic is collected."""

    def __init__(
        self, j: int, vid: int, length: float, width: float, ok: np.ndarray, n: int
    ) -> None:
        self.j, self.id, self.length, self.width, self.ok = j, vid, length, width, ok
        self.x, self.y = np.full(n, np.nan), np.full(n, np.nan)
        self.vx, self.vy = np.full(n, np.nan), np.full(n, np.nan)
        self.heading = np.full(n, np.nan)
        self.lane = np.full(n, LANE_NONE, dtype=np.int64)


def roles_table(traffic: EventTraffic) -> Sequence[tuple[int, str]]:
    """(recorded id, role) of every vehicle, in row order."""
    return [(int(i), r) for i, r in zip(traffic.ids, traffic.roles, strict=True)]
