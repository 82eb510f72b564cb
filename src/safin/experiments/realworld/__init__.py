"""Real-world lane changes: NGSIM US-101 recordings turned into safin scenarios.

This module is the *extraction* half of the real-world experiment (the paper's
section 4.2 replays 48 non-public Pony.ai scenarios; safin replays
available logged L/F trajectories instead, docs/method.md §8.4). It reads recordings, finds vehicles that
change lanes into a gap between a leader and a follower, and expresses each event in
the paper's frame (docs/method.md §1) so that the logged L and F can be replayed against a planner.

Modules: :mod:`~safin.experiments.realworld.recording` (lanes, map registration),
:mod:`~safin.experiments.realworld.crossings` (rules), :mod:`~safin.experiments.realworld.events`
(the paper frame, de-duplication, scenario files), :mod:`~safin.experiments.realworld.traffic`
(every vehicle around E, with P), :mod:`~safin.experiments.realworld.agents` (IDM agents
fitted to the log), :mod:`~safin.experiments.realworld.sim` (the all-vehicle closed
loop), :mod:`~safin.experiments.realworld.modes` (replay, reactive, challenging),
:mod:`~safin.experiments.realworld.criticality`, :mod:`~safin.experiments.realworld.export`
(CommonRoad files), :mod:`~safin.experiments.realworld.checker` (the drivability
checker, in the CommonRoad venv), :mod:`~safin.experiments.realworld.evaluate`
(``safin reproduce realworld``), :mod:`~safin.experiments.realworld.falsify`
(``safin falsify --realworld``) and :mod:`~safin.experiments.realworld.figures`.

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

from safin.experiments.realworld.crossings import (
    Crossing,
    ExtractionRules,
    scan_crossings,
)
from safin.experiments.realworld.events import (
    LaneChangeEvent,
    deduplicate,
    event_to_scenario_dict,
    extract_events,
    extract_events_from_recordings,
    find_events,
)
from safin.experiments.realworld.recording import (
    OFF_ROAD,
    LaneMap,
    Recording,
    assign_lanelets,
    map_offset,
    points_in_polygon,
    project_onto_polyline,
    recording_from_commonroad,
    recording_from_ngsim,
    recording_from_tracks,
)

__all__ = [
    "OFF_ROAD",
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
