"""Recordings: tracks with a lane per sample, lane geometry and map registration.

See :mod:`safin.experiments.realworld` for the pipeline, the lane rules and the map
registration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from safin.integrations.commonroad import Lanelet, RoadScenario, Track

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
