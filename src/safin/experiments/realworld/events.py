"""Lane-change events in the paper frame: extraction, de-duplication, scenarios.

See :mod:`safin.experiments.realworld` for the frame and the duplicates.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from safin.experiments.realworld.crossings import (
    Crossing,
    ExtractionRules,
    _passes,
    _step_index,
    _target_offset,
    scan_crossings,
)
from safin.experiments.realworld.recording import (
    FloatN,
    IntN,
    Recording,
    _wrap,
    project_onto_polyline,
    recording_from_commonroad,
)
from safin.experiments.realworld.traffic import EventTraffic, event_traffic
from safin.integrations.commonroad import Track, read_commonroad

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
        also_in: Other files that record the same lane change.
        traffic: Every recorded vehicle near E over the window, L, F and P
            included (:mod:`safin.experiments.realworld.traffic`).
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
    traffic: EventTraffic | None = field(default=None, repr=False)

    @property
    def own_leader_id(self) -> int | None:
        """Recorded id of P, E's own-lane leader at the window start (None if none)."""
        if self.traffic is None:
            return None
        i = self.traffic.index("own_leader")
        return None if i is None else int(self.traffic.ids[i])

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
    traffic = event_traffic(
        rec,
        ego=c.ego,
        leader=c.leader,
        follower=c.follower,
        original=c.original,
        target=c.target,
        global_steps=np.asarray(g, dtype=np.int64),
        sign=sign,
        x0=float(x0),
        ego_s=se,
    )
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
        traffic=traffic,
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
