"""Lane crossings of a recording and the rules that make events of them.

See :mod:`safin.experiments.realworld` for the rules and the counts behind them.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from safin.experiments.realworld.recording import (
    OFF_ROAD,
    FloatN,
    IntN,
    Recording,
    project_onto_polyline,
)
from safin.integrations.commonroad import Track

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
