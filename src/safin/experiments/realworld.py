"""Real-world lane changes: NGSIM US-101 recordings turned into safin scenarios.

This module is the *extraction* half of the real-world experiment (the paper's
section 4.2 replays 48 non-public Pony.ai scenarios; safin replays
available logged L/F trajectories instead, docs/method.md §8.4). It reads recordings, finds vehicles that
change lanes into a gap between a leader and a follower, and expresses each event in
the paper's frame (docs/method.md §1) so that the logged L and F can be replayed against a planner.

Pipeline::

    RoadScenario (commonroad.py) / NGSIM tracks (ngsim.py)
        -> Recording: tracks with a lane per sample + a LaneMap (centre lines, adjacency)
        -> scan_crossings(): every lane-to-adjacent-lane crossing, with diagnostics
        -> apply the ExtractionRules -> LaneChangeEvent (paper frame)
        -> deduplicate() across files -> event_to_scenario_dict() (docs/formats.md §1 JSON)

**Lanes.** CommonRoad: each sample's lanelet is found by point-in-polygon (the polygon
is the left bound followed by the reversed right bound); a point outside every polygon
(gaps between lanelets that do not share their bounds exactly) is given the lanelet
whose centre line is nearest, if within half its width plus 0.5 m. Lanelets are chained
along their successors into *lanes* (a lane's id is its first lanelet's id); two lanes
are adjacent when any of their lanelets are same-direction neighbours. NGSIM: the
recorded Lane_ID, with a straight centre line at the lane's median lateral position.

**Map registration.** In every US-101 file the vehicles drive 0.3-0.7 m (median)
right of the OpenStreetMap lanelet centres. Left as it is, that offset makes vehicles
that keep their lane near a marking flicker between lanes (60 "crossings" instead of
33) and shifts crossing times by about half a second. :func:`recording_from_commonroad`
therefore moves all lanelets of a file sideways by the median offset
(:func:`map_offset`) before assigning lanes; ``register=False`` turns this off.

**The paper frame of an event.** The reference line is the centre line of E's
original lane. Every vehicle is projected onto it: x is the arc length of the
projection minus E's at the window start (so E starts at x = 0), y the signed
distance from the line, positive toward the target lane. The target lane's centre
lies at y ≈ ``lane_width``, the mean offset of the target lane's centre line from the
reference line along E's path in the window (about 3.2-3.7 m on US-101, not exactly
the paper's w_l = 3.5 m). Lateral positions are **not** rescaled; the measured width
is recorded and passed to scenarios as ``params.w_l`` (see :func:`event_to_scenario_dict`
for the alternative). vx and vy are the recorded speed resolved along and across the
reference line using the recorded heading.

**Rules** (:class:`ExtractionRules`; the defaults and the counts behind them are in
its docstring): E is in the original lane for a while and then in the adjacent target
lane; L and F are the nearest vehicles ahead of and behind E in the target lane at the
window start, both with positive bumper gaps, both observed and in the target lane
through the whole window, and still E's neighbours at the crossing; the window covers
at least ``min_before`` before and ``min_after`` after the crossing, and starts with E
within ``max_start_offset`` of its lane centre. On the nine files the defaults give 9
events (files 11: 1, 13: 4, 2: 2, 28: 1, 3: 1), none duplicated.

**Duplicates.** The nine CommonRoad files are windows of one NGSIM period and keep
what look like the NGSIM vehicle ids (a shared id has the same size in every file).
Some overlap in time (file 23 starts 1.5 s before file 13 and 5.6 s after file 14;
file 28 continues file 3), and each file has its own shifted coordinate frame, so
positions and times cannot be compared across files. Two events are taken to be the
same lane change when E, L and F have the same sizes and E's speed traces agree
(mean |Δv| below a tolerance) once the two crossings are aligned
(:func:`deduplicate`); the event with the longer window is kept. Two crossings of
files 13 and 23 (vehicles 90 and 118) match exactly this way, but neither becomes an
event in both files (L or F lies outside one of them), so on these files the
de-duplication removes nothing.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from safin.integrations.commonroad import Lanelet, RoadScenario, Track, read_commonroad

__all__ = [
    "Crossing",
    "ExtractionRules",
    "LaneChangeEvent",
    "LaneMap",
    "Recording",
    "assign_lanelets",
    "deduplicate",
    "event_to_scenario_dict",
    "extract_events",
    "extract_events_from_recordings",
    "find_events",
    "map_offset",
    "points_in_polygon",
    "project_onto_polyline",
    "recording_from_commonroad",
    "recording_from_ngsim",
    "recording_from_tracks",
    "scan_crossings",
]

FloatN = npt.NDArray[np.float64]
IntN = npt.NDArray[np.int64]

OFF_ROAD = -1
"""Lane id of a sample that lies on no lane."""


# ---------------------------------------------------------------------- geometry


def points_in_polygon(polygon: FloatN, points: FloatN) -> npt.NDArray[np.bool_]:
    """Even-odd (ray casting) point-in-polygon test.

    Args:
        polygon: (M, 2) vertices of a simple polygon, closed implicitly [m].
        points: (N, 2) query points [m].

    Returns:
        (N,) True where the point lies inside. Points exactly on an edge may go
        either way.
    """
    px = points[:, 0][:, None]  # (N, 1)
    py = points[:, 1][:, None]
    x0, y0 = polygon[:, 0][None, :], polygon[:, 1][None, :]  # (1, M)
    x1, y1 = np.roll(x0, -1, axis=1), np.roll(y0, -1, axis=1)
    straddles = (y0 > py) != (y1 > py)  # (N, M) edge crosses the horizontal ray's line
    dy = np.where(straddles, y1 - y0, 1.0)
    x_cross = x0 + (py - y0) * (x1 - x0) / dy
    hits = straddles & (px < x_cross)
    return np.asarray(np.sum(hits, axis=1) % 2 == 1)


def _cumlen(line: FloatN) -> FloatN:
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def project_onto_polyline(
    line: FloatN, points: FloatN, *, extrapolate: bool = True
) -> tuple[FloatN, FloatN, FloatN]:
    """Frenet coordinates of points relative to a polyline.

    Each point is projected onto the nearest segment. With ``extrapolate`` the first
    and last segments are extended beyond the line's ends, so points before the start
    get s < 0 and points after the end s > length.

    Args:
        line: (P, 2) polyline, P >= 2, in the direction of travel [m].
        points: (N, 2) points [m].
        extrapolate: Extend the end segments.

    Returns:
        s: (N,) arc length of the projection from the line's first vertex [m].
        d: (N,) signed distance, positive to the left of the direction of travel [m].
        psi: (N,) direction of the segment projected on [rad].
    """
    a = line[:-1]  # (S, 2) segment starts
    ab = np.diff(line, axis=0)  # (S, 2)
    seg_len2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)  # (S,)
    ap = points[:, None, :] - a[None, :, :]  # (N, S, 2)
    u = (ap[..., 0] * ab[None, :, 0] + ap[..., 1] * ab[None, :, 1]) / seg_len2[None]
    lo = np.zeros_like(u)
    hi = np.ones_like(u)
    if extrapolate:
        lo[:, 0] = -np.inf
        hi[:, -1] = np.inf
    uc = np.clip(u, lo, hi)
    ex = ap[..., 0] - uc * ab[None, :, 0]  # (N, S) point minus its foot
    ey = ap[..., 1] - uc * ab[None, :, 1]
    k = np.argmin(ex * ex + ey * ey, axis=1)  # (N,) nearest segment
    rows = np.arange(points.shape[0])
    seg_len = np.sqrt(seg_len2)
    s = _cumlen(line)[k] + uc[rows, k] * seg_len[k]
    cross = ab[k, 0] * ap[rows, k, 1] - ab[k, 1] * ap[rows, k, 0]
    d = cross / seg_len[k]
    psi = np.arctan2(ab[k, 1], ab[k, 0])
    return s, d, psi


def _wrap(angle: FloatN) -> FloatN:
    return np.asarray((angle + np.pi) % (2.0 * np.pi) - np.pi)


# --------------------------------------------------------------------- lane maps


@dataclass(frozen=True, eq=False)
class LaneMap:
    """Lanes of one recording.

    Attributes:
        centers: Lane id -> (P, 2) centre line in the recording's frame, in the
            direction of travel [m].
        neighbours: Lane id -> ids of the adjacent same-direction lanes (either side).
    """

    centers: dict[int, FloatN]
    neighbours: dict[int, frozenset[int]]

    def adjacent(self, a: int, b: int) -> bool:
        """Whether lanes ``a`` and ``b`` are neighbours."""
        return b in self.neighbours.get(a, frozenset())


@dataclass(frozen=True, eq=False)
class Recording:
    """Tracks with a lane per sample, and the lanes they refer to.

    Attributes:
        name: Recording name (benchmark id or file stem).
        source: File it came from.
        dt: Sample time [s].
        tracks: Vehicles; each ``track.lane`` is set ((N,) lane ids, -1 off road).
        lanes: Lane geometry and adjacency.
    """

    name: str
    source: Path
    dt: float
    tracks: tuple[Track, ...]
    lanes: LaneMap


def _lanelet_chains(lanelets: Sequence[Lanelet]) -> list[list[int]]:
    """Successor chains of lanelet ids, one per path from a chain start."""
    ids = {ll.id for ll in lanelets}
    by_id = {ll.id: ll for ll in lanelets}
    starts = [ll.id for ll in lanelets if not any(p in ids for p in ll.predecessors)]
    chains: list[list[int]] = []
    for start in starts:
        stack = [[start]]
        while stack:
            path = stack.pop()
            nxt = [s for s in by_id[path[-1]].successors if s in ids and s not in path]
            if not nxt:
                chains.append(path)
            stack.extend([*path, s] for s in reversed(nxt))
    # Lanelets on a cycle (no start) get a chain of their own.
    covered = {i for c in chains for i in c}
    chains.extend([ll.id] for ll in lanelets if ll.id not in covered)
    return chains


def assign_lanelets(
    lanelets: Sequence[Lanelet], points: FloatN, *, margin: float = 0.5
) -> IntN:
    """Lanelet id of each point (-1 when on none).

    A point inside several lanelet polygons (on a shared bound) takes the one whose
    centre line is nearest; a point inside none takes the nearest lanelet whose
    centre line is within half its width plus ``margin``.

    Args:
        lanelets: Lanelets to search.
        points: (N, 2) points [m].
        margin: Tolerance beyond a lanelet's bounds [m].

    Returns:
        (N,) lanelet ids, -1 for points on no lanelet.
    """
    n = points.shape[0]
    inside = np.zeros((n, len(lanelets)), dtype=bool)  # (N, K)
    dist = np.full((n, len(lanelets)), np.inf)  # (N, K) |d| to the centre line
    half = np.zeros((n, len(lanelets)))  # (N, K) half width at the projection
    for j, ll in enumerate(lanelets):
        inside[:, j] = points_in_polygon(ll.polygon, points)
        s, d, _ = project_onto_polyline(ll.center, points, extrapolate=False)
        along = _cumlen(ll.center)
        within = (s > 1e-9) & (s < along[-1] - 1e-9) | inside[:, j]
        dist[:, j] = np.where(within, np.abs(d), np.inf)
        half[:, j] = 0.5 * np.interp(s, along, ll.width)
    ids = np.asarray([ll.id for ll in lanelets], dtype=np.int64)
    out = np.full(n, OFF_ROAD, dtype=np.int64)
    in_any = inside.any(axis=1)
    d_in = np.where(inside, dist, np.inf)
    out[in_any] = ids[np.argmin(d_in[in_any], axis=1)]
    near = dist <= half + margin
    fallback = ~in_any & near.any(axis=1)
    d_near = np.where(near, dist, np.inf)
    out[fallback] = ids[np.argmin(d_near[fallback], axis=1)]
    return out


def _join(lines: Sequence[FloatN]) -> FloatN:
    parts = [lines[0]]
    for ln in lines[1:]:
        same = np.linalg.norm(ln[0] - parts[-1][-1]) < 1e-6
        parts.append(ln[1:] if same else ln)
    return np.concatenate(parts, axis=0)


def _offset_polyline(line: FloatN, delta: float) -> FloatN:
    """``line`` moved ``delta`` to its left (negative: right), vertex by vertex [m]."""
    seg = np.diff(line, axis=0)
    seg = seg / np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-12)
    tangent = np.concatenate([seg[:1], seg[:-1] + seg[1:], seg[-1:]], axis=0)
    tangent = tangent / np.maximum(
        np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12
    )
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)  # (P, 2) left normal
    return np.asarray(line + delta * normal)


def _shift_lanelets(lanelets: Sequence[Lanelet], delta: float) -> tuple[Lanelet, ...]:
    return tuple(
        Lanelet(
            id=ll.id,
            left=_offset_polyline(ll.left, delta),
            right=_offset_polyline(ll.right, delta),
            center=_offset_polyline(ll.center, delta),
            adj_left=ll.adj_left,
            adj_right=ll.adj_right,
            successors=ll.successors,
            predecessors=ll.predecessors,
        )
        for ll in lanelets
    )


def map_offset(scenario: RoadScenario) -> float:
    """Median lateral offset of the recorded vehicles from their lanelets' centres [m].

    Positive when vehicles drive left of the centre lines. On the US-101 files the
    OpenStreetMap lanelets sit 0.3-0.7 m left of the NGSIM trajectories (vehicles
    drive right of centre in every file), enough to shift crossing times by about
    half a second; :func:`recording_from_commonroad` can move the lanelets by it.
    """
    if not scenario.tracks:
        return 0.0
    pts = np.concatenate([np.stack([tr.x, tr.y], axis=1) for tr in scenario.tracks])
    ids = assign_lanelets(scenario.lanelets, pts)
    d_all = [
        project_onto_polyline(ll.center, pts[ids == ll.id])[1]
        for ll in scenario.lanelets
        if np.any(ids == ll.id)
    ]
    return float(np.median(np.concatenate(d_all))) if d_all else 0.0


def recording_from_commonroad(
    scenario: RoadScenario, *, register: bool = True
) -> Recording:
    """Give every sample of every track its lane (a chain of lanelets).

    Args:
        scenario: A scenario read by :func:`safin.integrations.commonroad.read_commonroad`.
        register: First move every lanelet sideways by :func:`map_offset`, so that
            the median vehicle drives on its lane's centre line (corrects a constant
            misregistration between map and trajectories).

    Returns:
        A :class:`Recording` whose lane ids are the first lanelet id of each chain.
    """
    if register:
        delta = map_offset(scenario)
        scenario = RoadScenario(
            name=scenario.name,
            source=scenario.source,
            dt=scenario.dt,
            lanelets=_shift_lanelets(scenario.lanelets, delta),
            tracks=scenario.tracks,
        )
    by_id = {ll.id: ll for ll in scenario.lanelets}
    chains = _lanelet_chains(scenario.lanelets)
    lane_of: dict[int, int] = {}
    for chain in chains:
        for lid in chain:
            lane_of.setdefault(lid, chain[0])
    centers: dict[int, FloatN] = {}
    for chain in chains:
        centers.setdefault(chain[0], _join([by_id[i].center for i in chain]))
    neighbours: dict[int, set[int]] = {c[0]: set() for c in chains}
    for ll in scenario.lanelets:
        for adj in (ll.adj_left, ll.adj_right):
            if adj is not None and adj in lane_of and lane_of[adj] != lane_of[ll.id]:
                neighbours[lane_of[ll.id]].add(lane_of[adj])
                neighbours[lane_of[adj]].add(lane_of[ll.id])
    tracks = []
    if scenario.tracks:
        pts = np.concatenate([np.stack([tr.x, tr.y], axis=1) for tr in scenario.tracks])
        lanelet_ids = assign_lanelets(scenario.lanelets, pts)
        lane_all = np.asarray(
            [lane_of.get(int(i), OFF_ROAD) for i in lanelet_ids], dtype=np.int64
        )
        bounds = np.cumsum([0] + [len(tr) for tr in scenario.tracks])
        for tr, a, b in zip(scenario.tracks, bounds[:-1], bounds[1:], strict=True):
            tracks.append(_with_lane(tr, lane_all[a:b]))
    return Recording(
        name=scenario.name,
        source=scenario.source,
        dt=scenario.dt,
        tracks=tuple(tracks),
        lanes=LaneMap(centers, {k: frozenset(v) for k, v in neighbours.items()}),
    )


def _with_lane(tr: Track, lane: IntN) -> Track:
    return Track(
        id=tr.id,
        length=tr.length,
        width=tr.width,
        t=tr.t,
        x=tr.x,
        y=tr.y,
        heading=tr.heading,
        v=tr.v,
        a=tr.a,
        lane=lane,
        kind=tr.kind,
    )


def recording_from_ngsim(path: str | Path, *, location: str | None = None) -> Recording:
    """Read a raw NGSIM trajectory file into a :class:`Recording` (straight lanes).

    See :func:`safin.integrations.ngsim.read_ngsim` for the frame and units and
    :func:`recording_from_tracks` for the lanes.
    """
    from safin.integrations.ngsim import read_ngsim

    p = Path(path)
    tracks = read_ngsim(p, location=location)
    if not tracks:
        raise ValueError(f"{p}: no vehicles")
    return recording_from_tracks(tracks, name=p.stem, source=p)


def recording_from_tracks(
    tracks: Sequence[Track],
    *,
    name: str,
    source: Path,
    dt: float = 0.1,
    nominal_width: float = 3.66,
) -> Recording:
    """A recording of straight lanes from tracks that carry recorded lane ids (NGSIM).

    Each lane's centre line is the straight line y = median of its vehicles' y along
    the x axis (x longitudinal, y lateral, as :func:`safin.integrations.ngsim.read_ngsim`
    gives them). Two lanes are adjacent when their centres are 0.5-1.5 nominal lane
    widths apart, which also lets ramps that share a lateral position (US-101's lanes
    7 and 8) neighbour the same main lane.

    Args:
        tracks: Tracks whose ``lane`` is set.
        name: Recording name.
        source: File the tracks came from.
        dt: Sample time [s].
        nominal_width: Lane width used for the adjacency test [m] (NGSIM: 12 ft).

    Raises:
        ValueError: A track has no lane ids.
    """
    if any(tr.lane is None for tr in tracks):
        raise ValueError("tracks: every track needs recorded lane ids (track.lane)")
    lane_all = np.concatenate([np.asarray(tr.lane) for tr in tracks])
    x_all = np.concatenate([tr.x for tr in tracks])
    y_all = np.concatenate([tr.y for tr in tracks])
    x_lo, x_hi = float(x_all.min()) - 100.0, float(x_all.max()) + 100.0
    centers: dict[int, FloatN] = {}
    for lane in np.unique(lane_all):
        if lane == OFF_ROAD:
            continue
        c = float(np.median(y_all[lane_all == lane]))
        centers[int(lane)] = np.asarray([[x_lo, c], [x_hi, c]], dtype=np.float64)
    neighbours = {
        a: frozenset(
            b
            for b in centers
            if b != a
            and 0.5 * nominal_width
            <= abs(centers[a][0, 1] - centers[b][0, 1])
            <= 1.5 * nominal_width
        )
        for a in centers
    }
    return Recording(
        name=name,
        source=source,
        dt=dt,
        tracks=tuple(tracks),
        lanes=LaneMap(centers, neighbours),
    )


# -------------------------------------------------------------------- crossings


@dataclass(frozen=True, slots=True)
class ExtractionRules:
    """Which lane changes become events. Times in seconds, gaps in metres.

    The defaults were chosen on the nine US-101 CommonRoad files. They hold 33
    crossings into an adjacent lane (after map registration); 22 have both L and F
    at the window start, 18 of them with positive bumper gaps, 15 of those keep the
    same L and F at the crossing and 12 start with E within 1 m of its lane centre.
    Of these 12, the time observed after the crossing is 0.0, 0.4, 0.6 s or at
    least 3.4 s, so any ``min_after`` from 0.7 to 3.4 s keeps the same 9; 2 s is
    taken. The time before the crossing (capped at ``max_before`` = 3 s) is 1.0,
    1.5, 1.7 s for three of those 9 and at least 2.1 s for the rest: ``min_before``
    = 1 s keeps 9 events, 2 s would keep 6 (the files are 7-14 s windows that all
    start at t = 0, so early lane changes are seen only briefly).

    Attributes:
        min_before: E must be observed in its original lane at least this long before
            the crossing [s].
        max_before: The window starts this long before the crossing when E was
            observed that long in its original lane (else at the start of that
            observation) [s]. 3 s covers the lateral motion of nearly every
            observed lane change (the ego of the paper needs 1.9 s to the border).
        min_after: E, L and F must be observed (E in the target lane, L and F still
            in it) at least this long after the crossing [s].
        max_window: Longest window kept [s] (the paper simulates 10 s).
        min_gap: L's and F's bumper gaps to E at the window start must exceed this [m].
        same_gap: Require L and F to be E's nearest neighbours in the target lane at
            the crossing too (no other vehicle cut into or is inside the gap).
        max_start_offset: E's lateral position at the window start, toward the
            target lane, must not exceed this [m], so that the window starts before
            E is well into its manoeuvre.
        dedup_speed_tol: Two events with E of equal size are the same lane change
            when E's speeds, aligned at the crossings, differ by less than this on
            average [m/s].
    """

    min_before: float = 1.0  # [s]
    max_before: float = 3.0  # [s]
    min_after: float = 2.0  # [s]
    max_window: float = 10.0  # [s]
    min_gap: float = 0.0  # [m]
    same_gap: bool = True
    max_start_offset: float = 1.0  # [m]
    dedup_speed_tol: float = 0.1  # [m/s]

    def __post_init__(self) -> None:
        for name in (
            "min_before",
            "max_before",
            "min_after",
            "max_window",
            "dedup_speed_tol",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"rules.{name}: must be finite and >= 0, got {v!r}")
        for name in ("min_gap", "max_start_offset"):
            v = getattr(self, name)
            if math.isnan(v) or (name == "min_gap" and not math.isfinite(v)):
                raise ValueError(f"rules.{name}: must be a number, got {v!r}")
        if self.max_before < self.min_before:
            raise ValueError(
                f"rules.max_before: must be >= min_before ({self.min_before}), "
                f"got {self.max_before}"
            )
        if self.max_window < self.min_before + self.min_after:
            raise ValueError(
                "rules.max_window: must be >= min_before + min_after, "
                f"got {self.max_window}"
            )


@dataclass(frozen=True, eq=False)
class Crossing:
    """One observed crossing of E from a lane into an adjacent lane, before any rule.

    Steps index E's track. ``leader`` and ``follower`` are indices into the
    recording's tracks (None when no vehicle is there).

    Attributes:
        ego: Index of E's track in the recording.
        k_cross: First step of E in the target lane.
        original: Original lane id.
        target: Target lane id.
        k_first: First step of E's uninterrupted run in the original lane.
        k_last: Last step of E's uninterrupted run in the target lane.
        k_start: Window start step, max(k_first, k_cross - max_before/dt).
        leader: L at the window start (nearest ahead in the target lane).
        follower: F at the window start (nearest behind in the target lane).
        gap_leader: L's bumper gap at the window start [m] (nan without L).
        gap_follower: F's bumper gap at the window start [m] (nan without F).
        k_end: Last step of the window: E in the target lane, L and F observed and in
            it, at most ``max_window`` after the start.
        same_gap: L and F are still E's neighbours in the target lane at the crossing.
        y_start: E's lateral position at the window start in the paper frame
            (from its lane's centre, positive toward the target lane) [m].
    """

    ego: int
    k_cross: int
    original: int
    target: int
    k_first: int
    k_last: int
    k_start: int
    leader: int | None
    follower: int | None
    gap_leader: float
    gap_follower: float
    k_end: int
    same_gap: bool
    y_start: float

    def before(self, dt: float) -> float:
        """Observed time in the original lane within the window, before the crossing [s]."""
        return (self.k_cross - self.k_start) * dt

    def after(self, dt: float) -> float:
        """Window time from the crossing to the window end [s]."""
        return (self.k_end - self.k_cross) * dt


def _runs(lane: IntN) -> list[tuple[int, int, int]]:
    """(lane, first step, last step) of each maximal run of equal lane ids."""
    out = []
    start = 0
    for k in range(1, lane.shape[0] + 1):
        if k == lane.shape[0] or lane[k] != lane[start]:
            out.append((int(lane[start]), start, k - 1))
            start = k
    return out


def _step_index(tr: Track, dt: float) -> IntN:
    return np.asarray(np.round(tr.t / dt), dtype=np.int64)


def _at(tr: Track, steps: IntN, global_step: int) -> int | None:
    """Index into ``tr`` of the sample at global step ``global_step``, if any."""
    i = int(global_step - steps[0])
    if 0 <= i < steps.shape[0] and steps[i] == global_step:
        return i
    return None


@dataclass(frozen=True, eq=False)
class _TimeIndex:
    """All samples of a recording sorted by global step, for lookups by time."""

    step: IntN  # (M,) global step of each sample, sorted
    track: IntN  # (M,) track index
    sample: IntN  # (M,) sample index within the track
    lane: IntN  # (M,) lane id

    @staticmethod
    def build(rec: Recording, steps: Sequence[IntN]) -> _TimeIndex:
        st = np.concatenate(steps) if steps else np.zeros(0, dtype=np.int64)
        tk = np.concatenate(
            [np.full(s.shape[0], j, dtype=np.int64) for j, s in enumerate(steps)]
        )
        sm = np.concatenate([np.arange(s.shape[0], dtype=np.int64) for s in steps])
        ln = np.concatenate([np.asarray(tr.lane, dtype=np.int64) for tr in rec.tracks])
        order = np.argsort(st, kind="stable")
        return _TimeIndex(st[order], tk[order], sm[order], ln[order])

    def at(self, gstep: int) -> slice:
        lo, hi = np.searchsorted(self.step, [gstep, gstep + 1])
        return slice(int(lo), int(hi))


def _neighbours_in_lane(
    rec: Recording,
    index: _TimeIndex,
    steps: Sequence[IntN],
    ego: int,
    lane: int,
    gstep: int,
    ref: FloatN,
) -> tuple[int | None, int | None]:
    """Nearest vehicles ahead of and behind E in ``lane`` at global step ``gstep``.

    "Ahead" compares the arc lengths of the projections onto ``ref``.
    """
    tr_e = rec.tracks[ego]
    ie = _at(tr_e, steps[ego], gstep)
    if ie is None:
        return None, None
    sl = index.at(gstep)
    keep = (index.lane[sl] == lane) & (index.track[sl] != ego)
    cand = index.track[sl][keep]
    samp = index.sample[sl][keep]
    if cand.shape[0] == 0:
        return None, None
    pts = np.asarray(
        [(tr_e.x[ie], tr_e.y[ie])]
        + [
            (rec.tracks[j].x[i], rec.tracks[j].y[i])
            for j, i in zip(cand, samp, strict=True)
        ]
    )
    s, _, _ = project_onto_polyline(ref, pts)
    rel = s[1:] - s[0]  # (C,) centre distance ahead of E
    lead = (
        int(cand[np.argmin(np.where(rel > 0, rel, np.inf))])
        if np.any(rel > 0)
        else None
    )
    foll = (
        int(cand[np.argmax(np.where(rel <= 0, rel, -np.inf))])
        if np.any(rel <= 0)
        else None
    )
    return lead, foll


def _lane_run_end(tr: Track, steps: IntN, lane: int, g_from: int, g_to: int) -> int:
    """Last global step <= g_to from g_from on that ``tr`` is observed in ``lane``.

    Returns g_from - 1 when it is not in the lane at g_from.
    """
    assert tr.lane is not None
    last = g_from - 1
    for g in range(g_from, g_to + 1):
        i = _at(tr, steps, g)
        if i is None or tr.lane[i] != lane:
            break
        last = g
    return last


def scan_crossings(rec: Recording, rules: ExtractionRules) -> list[Crossing]:
    """Every crossing of a track from a lane into an adjacent lane, with diagnostics.

    A crossing is a step at which a track's lane id changes from one lane to an
    adjacent one (off-road samples break runs). Only ``max_before`` and
    ``max_window`` of ``rules`` shape the result (window start and end); the other
    rules are applied by :func:`find_events`.
    """
    dt = rec.dt
    steps = [_step_index(tr, dt) for tr in rec.tracks]
    if any(tr.lane is None for tr in rec.tracks):
        raise ValueError(f"{rec.name}: every track needs lane ids (track.lane)")
    index = _TimeIndex.build(rec, steps)
    n_before = round(rules.max_before / dt)
    n_window = round(rules.max_window / dt)
    out: list[Crossing] = []
    for e, tr in enumerate(rec.tracks):
        assert tr.lane is not None
        runs = _runs(tr.lane)
        for (la, a0, _a1), (lb, b0, b1) in itertools.pairwise(runs):
            if la == OFF_ROAD or lb == OFF_ROAD or not rec.lanes.adjacent(la, lb):
                continue
            g_cross = int(steps[e][b0])
            g_start = max(int(steps[e][a0]), g_cross - n_before)
            ref = rec.lanes.centers[la]
            lead, foll = _neighbours_in_lane(rec, index, steps, e, lb, g_start, ref)
            gaps = [math.nan, math.nan]
            ie = _at(tr, steps[e], g_start)
            assert ie is not None
            g_end = min(int(steps[e][b1]), g_start + n_window)
            for slot, j in enumerate((lead, foll)):
                if j is None:
                    continue
                other = rec.tracks[j]
                io = _at(other, steps[j], g_start)
                assert io is not None
                s, _, _ = project_onto_polyline(
                    ref, np.asarray([[tr.x[ie], tr.y[ie]], [other.x[io], other.y[io]]])
                )
                centre = abs(float(s[1] - s[0]))
                gaps[slot] = centre - 0.5 * (tr.length + other.length)
                g_end = min(g_end, _lane_run_end(other, steps[j], lb, g_start, g_end))
            same = False
            if lead is not None and foll is not None:
                same = _neighbours_in_lane(rec, index, steps, e, lb, g_cross, ref) == (
                    lead,
                    foll,
                )
            k0 = int(steps[e][0])
            xe, ye = tr.x[ie : ie + 1], tr.y[ie : ie + 1]
            y_start = float(_toward_target(rec, la, lb, xe, ye)[0])
            out.append(
                Crossing(
                    ego=e,
                    k_cross=g_cross - k0,
                    original=la,
                    target=lb,
                    k_first=int(steps[e][a0]) - k0,
                    k_last=int(steps[e][b1]) - k0,
                    k_start=g_start - k0,
                    leader=lead,
                    follower=foll,
                    gap_leader=gaps[0],
                    gap_follower=gaps[1],
                    k_end=g_end - k0,
                    same_gap=same,
                    y_start=y_start,
                )
            )
    return out


def _target_offset(rec: Recording, original: int, target: int, s: FloatN) -> FloatN:
    """(N,) signed offset of the target lane's centre from the original's at ``s`` [m].

    Both centre lines are taken in the original lane's Frenet frame; positive when
    the target lane is on the left.
    """
    ref = rec.lanes.centers[original]
    s_t, d_t, _ = project_onto_polyline(ref, rec.lanes.centers[target])
    order = np.argsort(s_t)
    return np.asarray(np.interp(s, s_t[order], d_t[order]))


def _toward_target(
    rec: Recording, original: int, target: int, x: FloatN, y: FloatN
) -> FloatN:
    """(N,) lateral positions from the original lane's centre, positive toward the target."""
    s, d, _ = project_onto_polyline(
        rec.lanes.centers[original], np.stack([x, y], axis=1)
    )
    side = np.sign(np.mean(_target_offset(rec, original, target, s)))
    return np.asarray(d * (side if side != 0 else 1.0))


def _passes(c: Crossing, rules: ExtractionRules, dt: float) -> bool:
    eps = 1e-9
    return (
        c.leader is not None
        and c.follower is not None
        and c.gap_leader > rules.min_gap
        and c.gap_follower > rules.min_gap
        and c.before(dt) >= rules.min_before - eps
        and c.after(dt) >= rules.min_after - eps
        and (c.same_gap or not rules.same_gap)
        and c.y_start <= rules.max_start_offset
    )


# ----------------------------------------------------------------------- events


@dataclass(frozen=True, eq=False)
class LaneChangeEvent:
    """One recorded lane change in the paper's frame (docs/method.md §1); arrays are ``(N,)``.

    x is along the original lane's centre line with E at x = 0 at the window start;
    y is the distance from that centre line, positive toward the target lane, whose
    centre lies at y ≈ ``lane_width``. All three vehicles are observed at every time
    of ``t``.

    Attributes:
        source: File the event came from.
        recording: Recording (benchmark) name.
        ego_id: E's vehicle id in the file.
        leader_id: L's vehicle id.
        follower_id: F's vehicle id.
        direction: ``"left"`` or ``"right"``: the side of the target lane.
        original_lane: Original lane id (recording's numbering).
        target_lane: Target lane id.
        t0: Window start in the recording's time [s].
        t: Times from the window start [s], step dt.
        t_cross: Time E's centre entered the target lane [s] (on ``t``'s clock).
        ego_x: E's longitudinal position [m].
        ego_y: E's lateral position [m].
        ego_vx: E's longitudinal speed [m/s].
        ego_vy: E's lateral speed, positive toward the target lane [m/s].
        leader_x: L's longitudinal position [m].
        leader_vx: L's longitudinal speed [m/s].
        follower_x: F's longitudinal position [m].
        follower_vx: F's longitudinal speed [m/s].
        lane_width: Mean offset of the target lane's centre from the original
            lane's centre along E's path [m].
        ego_size: E's (length, width) [m].
        leader_size: L's (length, width) [m].
        follower_size: F's (length, width) [m].
        ego_kind: E's vehicle type.
    """

    source: str
    recording: str
    ego_id: int
    leader_id: int
    follower_id: int
    direction: Literal["left", "right"]
    original_lane: int
    target_lane: int
    t0: float
    t: FloatN
    t_cross: float
    ego_x: FloatN
    ego_y: FloatN
    ego_vx: FloatN
    ego_vy: FloatN
    leader_x: FloatN
    leader_vx: FloatN
    follower_x: FloatN
    follower_vx: FloatN
    lane_width: float
    ego_size: tuple[float, float]
    leader_size: tuple[float, float]
    follower_size: tuple[float, float]
    ego_kind: str = "car"
    also_in: tuple[str, ...] = field(default=())

    @property
    def name(self) -> str:
        """A stable name: ``<recording>-E<ego>-t<crossing time in the file>``."""
        return f"{self.recording}-E{self.ego_id}-t{self.t0 + self.t_cross:.1f}"

    @property
    def duration(self) -> float:
        """Window length [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def before(self) -> float:
        """Window time before the crossing [s]."""
        return float(self.t_cross)

    @property
    def after(self) -> float:
        """Window time after the crossing [s]."""
        return float(self.t[-1] - self.t_cross)

    def state0(
        self, ego_lateral: Literal["centre", "recorded"] = "centre"
    ) -> dict[str, float]:
        """The docs/method.md §1 state at the window start, keyed like ``TrafficState`` fields.

        ``TrafficState.from_arrays(**event.state0())`` builds a one-row state.

        Args:
            ego_lateral: ``"centre"``: E at y = 0 with v_y = 0 (the paper's start);
                ``"recorded"``: E's recorded y and v_y.
        """
        recorded = ego_lateral == "recorded"
        return {
            "x": float(self.ego_x[0]),
            "y": float(self.ego_y[0]) if recorded else 0.0,
            "vx": max(float(self.ego_vx[0]), 0.0),
            "vy": float(self.ego_vy[0]) if recorded else 0.0,
            "xl": float(self.leader_x[0]),
            "vxl": max(float(self.leader_vx[0]), 0.0),
            "xf": float(self.follower_x[0]),
            "vxf": max(float(self.follower_vx[0]), 0.0),
        }

    def summary(self) -> dict[str, Any]:
        """One row for a table of events: ids, times [s], gaps [m], speeds [m/s]."""
        le = self.ego_size[0]
        return {
            "name": self.name,
            "source": self.source,
            "ego": self.ego_id,
            "leader": self.leader_id,
            "follower": self.follower_id,
            "direction": self.direction,
            "duration": round(self.duration, 3),
            "before": round(self.before, 3),
            "after": round(self.after, 3),
            "lane_width": round(self.lane_width, 3),
            "gap_leader": round(
                float(self.leader_x[0]) - 0.5 * (le + self.leader_size[0]), 3
            ),
            "gap_follower": round(
                -float(self.follower_x[0]) - 0.5 * (le + self.follower_size[0]), 3
            ),
            "v_ego": round(float(self.ego_vx[0]), 3),
            "v_leader": round(float(self.leader_vx[0]), 3),
            "v_follower": round(float(self.follower_vx[0]), 3),
            "y0": round(float(self.ego_y[0]), 3),
            "also_in": list(self.also_in),
        }


def _frame(
    ref: FloatN, tr: Track, idx: IntN, sign: float
) -> tuple[FloatN, FloatN, FloatN, FloatN]:
    """(s, y, vx, vy) of ``tr`` samples ``idx`` relative to the line ``ref``."""
    pts = np.stack([tr.x[idx], tr.y[idx]], axis=1)
    s, d, psi = project_onto_polyline(ref, pts)
    rel = _wrap(tr.heading[idx] - psi)
    v = tr.v[idx]
    return s, sign * d, v * np.cos(rel), sign * v * np.sin(rel)


def _event(rec: Recording, c: Crossing) -> LaneChangeEvent:
    assert c.leader is not None
    assert c.follower is not None
    dt = rec.dt
    ego = rec.tracks[c.ego]
    ks = np.arange(c.k_start, c.k_end + 1)
    g = _step_index(ego, dt)[ks]  # global steps of the window
    ref = rec.lanes.centers[c.original]
    # Side of the target lane: the target centre line's offset along E's path.
    s_e, _, _ = project_onto_polyline(ref, np.stack([ego.x[ks], ego.y[ks]], axis=1))
    offset = _target_offset(rec, c.original, c.target, s_e)
    sign = 1.0 if float(np.mean(offset)) >= 0 else -1.0
    lane_width = float(np.mean(np.abs(offset)))

    def idx_of(j: int) -> IntN:
        st = _step_index(rec.tracks[j], dt)
        return np.asarray(g - st[0], dtype=np.int64)

    se, ye, vxe, vye = _frame(ref, ego, ks, sign)
    sl, _, vxl, _ = _frame(ref, rec.tracks[c.leader], idx_of(c.leader), sign)
    sf, _, vxf, _ = _frame(ref, rec.tracks[c.follower], idx_of(c.follower), sign)
    x0 = se[0]
    lead, foll = rec.tracks[c.leader], rec.tracks[c.follower]
    return LaneChangeEvent(
        source=rec.source.name,
        recording=rec.name,
        ego_id=ego.id,
        leader_id=lead.id,
        follower_id=foll.id,
        direction="left" if sign > 0 else "right",
        original_lane=c.original,
        target_lane=c.target,
        t0=float(ego.t[c.k_start]),
        t=np.round((ks - c.k_start) * dt, 10),
        t_cross=round((c.k_cross - c.k_start) * dt, 10),
        ego_x=se - x0,
        ego_y=ye,
        ego_vx=vxe,
        ego_vy=vye,
        leader_x=sl - x0,
        leader_vx=vxl,
        follower_x=sf - x0,
        follower_vx=vxf,
        lane_width=lane_width,
        ego_size=(ego.length, ego.width),
        leader_size=(lead.length, lead.width),
        follower_size=(foll.length, foll.width),
        ego_kind=ego.kind,
    )


def find_events(rec: Recording, rules: ExtractionRules) -> list[LaneChangeEvent]:
    """The lane changes of one recording that pass ``rules``, in track order."""
    return [
        _event(rec, c) for c in scan_crossings(rec, rules) if _passes(c, rules, rec.dt)
    ]


def _same_event(a: LaneChangeEvent, b: LaneChangeEvent, tol: float, dt: float) -> bool:
    if not (
        np.allclose(a.ego_size, b.ego_size, atol=1e-3)
        and np.allclose(a.leader_size, b.leader_size, atol=1e-3)
        and np.allclose(a.follower_size, b.follower_size, atol=1e-3)
    ):
        return False
    ka, kb = round(a.t_cross / dt), round(b.t_cross / dt)
    # Lane assignment may differ by a step between files: try ±1 step of alignment.
    for shift in (0, -1, 1):
        off = kb - ka + shift  # index in b of a's sample i is i + off
        ia = np.arange(max(0, -off), min(a.t.shape[0], b.t.shape[0] - off))
        if ia.shape[0] < 3:
            continue
        dv = np.abs(a.ego_vx[ia] - b.ego_vx[ia + off])
        if float(np.mean(dv)) < tol:
            return True
    return False


def deduplicate(
    events: Sequence[LaneChangeEvent], *, speed_tol: float = 0.1, dt: float = 0.1
) -> list[LaneChangeEvent]:
    """Drop events that record the same lane change as another (overlapping files).

    Events are compared pairwise, frame-free: the same vehicle sizes for E, L and F
    (1 mm) and E's longitudinal speed traces agreeing to ``speed_tol`` on average once
    the crossings are aligned (±1 step). Of a group of duplicates the one with the
    longest window is kept (ties: the first); it lists the others' sources in
    ``also_in``. The order of the kept events is preserved.

    Args:
        events: Events, possibly from several files.
        speed_tol: Mean speed difference below which two traces match [m/s].
        dt: Sample time [s].
    """
    n = len(events)
    group = list(range(n))  # union-find parents

    def root(i: int) -> int:
        while group[i] != i:
            group[i] = group[group[i]]
            i = group[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            if events[i].source != events[j].source and _same_event(
                events[i], events[j], speed_tol, dt
            ):
                group[root(j)] = root(i)
    members: dict[int, list[int]] = {}
    for i in range(n):
        members.setdefault(root(i), []).append(i)
    keep: list[tuple[int, LaneChangeEvent]] = []
    for idx in members.values():
        best = max(idx, key=lambda i: (events[i].duration, -i))
        others = tuple(events[i].source for i in idx if i != best)
        ev = events[best]
        if others:
            ev = dataclasses.replace(ev, also_in=ev.also_in + others)
        keep.append((best, ev))
    return [ev for _, ev in sorted(keep, key=lambda p: p[0])]


def extract_events_from_recordings(
    recordings: Iterable[Recording], rules: ExtractionRules, *, dedup: bool = True
) -> list[LaneChangeEvent]:
    """Events of several recordings, de-duplicated across them unless ``dedup=False``."""
    recs = list(recordings)
    events = [ev for rec in recs for ev in find_events(rec, rules)]
    if not dedup:
        return events
    dt = recs[0].dt if recs else 0.1
    return deduplicate(events, speed_tol=rules.dedup_speed_tol, dt=dt)


def extract_events(
    data_dir: Path,
    rules: ExtractionRules | None = None,
    *,
    dedup: bool = True,
    backend: Literal["auto", "commonroad-io", "stdlib"] = "stdlib",
) -> list[LaneChangeEvent]:
    """Lane-change events of every CommonRoad ``*.xml`` file in ``data_dir``.

    Files are read in sorted name order, so the result is deterministic.

    Args:
        data_dir: Folder of CommonRoad files (e.g. the NGSIM US-101 conversion).
        rules: Extraction rules; the defaults when None.
        dedup: Drop the same lane change seen in several files.
        backend: CommonRoad reader (see :func:`safin.integrations.commonroad.read_commonroad`).

    Raises:
        ValueError: ``data_dir`` is not a folder or holds no ``.xml`` file.
    """
    rules = rules or ExtractionRules()
    d = Path(data_dir)
    if not d.is_dir():
        raise ValueError(f"data_dir: not a folder: {d}")
    files = sorted(d.glob("*.xml"))
    if not files:
        raise ValueError(f"data_dir: no .xml files in {d}")
    recs = (
        recording_from_commonroad(read_commonroad(f, backend=backend)) for f in files
    )
    return extract_events_from_recordings(recs, rules, dedup=dedup)


# ------------------------------------------------------------------- scenarios


def event_to_scenario_dict(
    event: LaneChangeEvent,
    *,
    lane_width: Literal["measured", "spec"] = "measured",
    sizes: Literal["recorded", "spec"] = "recorded",
    ego_lateral: Literal["centre", "recorded"] = "centre",
    horizon: float | None = None,
) -> dict[str, Any]:
    """A docs/formats.md §1 scenario object that replays L and F of ``event``.

    E starts at x = 0 with its recorded longitudinal speed; L and F start at their
    recorded positions and follow their logs (``"trajectory"`` behaviours, which the
    simulator extrapolates at the last speed after the log ends).

    Args:
        event: The lane change.
        lane_width: ``"measured"`` sets ``params.w_l`` to the event's lane width
            (rounded to 1 cm); ``"spec"`` keeps w_l = 3.5 m and scales a recorded
            lateral state by 3.5 / lane_width.
        sizes: ``"recorded"`` sets ``params.w_v`` to E's width and ``params.l_v`` and
            ``params.p_m`` to the larger of the two centre distances at which E
            touches L or F, (l_E + l_L)/2 and (l_E + l_F)/2 (rounded up to 1 cm), so
            that a long truck is not treated as a 5 m car; ``"spec"`` keeps the default
            constants (l_v = p_m = 5 m, w_v = 2 m).
        ego_lateral: ``"centre"`` starts E in its lane centre with v_y = 0, as the
            paper's scenarios do; ``"recorded"`` uses E's recorded y and v_y at the
            window start.
        horizon: Simulated time [s]; the window length when None (rounded down to
            whole steps), so that no extrapolated L/F motion is simulated.

    Raises:
        ValueError: An unknown option or a horizon that is not positive.
    """
    if lane_width not in ("measured", "spec"):
        raise ValueError(f"lane_width: expected measured or spec, got {lane_width!r}")
    if sizes not in ("recorded", "spec"):
        raise ValueError(f"sizes: expected recorded or spec, got {sizes!r}")
    if ego_lateral not in ("centre", "recorded"):
        raise ValueError(
            f"ego_lateral: expected centre or recorded, got {ego_lateral!r}"
        )
    dt = round(float(event.t[1] - event.t[0]), 10) if event.t.shape[0] > 1 else 0.1
    if horizon is None:
        horizon = math.floor(event.duration / dt + 1e-6) * dt
    if not (math.isfinite(horizon) and horizon > 0):
        raise ValueError(f"horizon: must be positive, got {horizon!r}")
    horizon = round(round(horizon / dt) * dt, 10)
    params: dict[str, float] = {}
    scale = 1.0
    if lane_width == "measured":
        params["w_l"] = round(event.lane_width, 2)
    else:
        scale = 3.5 / event.lane_width
    if sizes == "recorded":
        le = event.ego_size[0]
        reach = max(
            0.5 * (le + event.leader_size[0]), 0.5 * (le + event.follower_size[0])
        )
        reach = math.ceil(reach * 100.0 - 1e-9) / 100.0
        params.update(w_v=round(event.ego_size[1], 2), l_v=reach, p_m=reach)
    st = event.state0(ego_lateral)

    def traj(x: FloatN, vx: FloatN) -> dict[str, Any]:
        return {
            "type": "trajectory",
            "t": [round(float(v), 10) for v in event.t],
            "x": [float(v) for v in x],
            "vx": [max(float(v), 0.0) for v in vx],
        }

    out: dict[str, Any] = {
        "name": event.name,
        "dt": dt,
        "horizon": horizon,
        "ego": {
            "x": st["x"],
            "y": st["y"] * scale,
            "vx": st["vx"],
            "vy": st["vy"] * scale,
        },
        "leader": {
            "x": st["xl"],
            "vx": st["vxl"],
            "behavior": traj(event.leader_x, event.leader_vx),
        },
        "follower": {
            "x": st["xf"],
            "vx": st["vxf"],
            "behavior": traj(event.follower_x, event.follower_vx),
        },
    }
    if params:
        out["params"] = params
    return out
