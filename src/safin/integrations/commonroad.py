"""Read CommonRoad scenario files (XML) into plain arrays.

Two readers give the same output, a :class:`RoadScenario` of :class:`Lanelet` and
:class:`Track` dataclasses:

- :func:`read_commonroad` (``backend="auto"``) uses the field's own reader,
  ``commonroad.common.file_reader.CommonRoadFileReader`` from the optional package
  ``commonroad-io``, when it is installed, and falls back to the stdlib reader
  otherwise;
- :func:`read_commonroad_xml` (``backend="stdlib"``) is a small ``xml.etree`` reader of
  our own, so the core works without ``commonroad-io``.

``commonroad-io`` 2026.1 (PyPI) reads the 2020a files of the NGSIM US-101 conversion
and gives exactly the same lanelets and obstacles as the stdlib reader on all nine
files. It installs in about 20 s and adds about 40 MB beyond numpy/scipy/matplotlib
(shapely, rtree, lxml, protobuf 3.20, omegaconf, PyYAML, iso3166,
commonroad-vehicle-models), and it is about 3x slower here (0.1-0.4 s a file against
0.04-0.16 s), so it is an optional extra that nothing in safin needs. Its API moves
between releases (the rectangle shape class was renamed in 2026.1), so its objects
are read by duck typing.

Only what safin needs is read: lanelets (bounds, centre line, same-direction
adjacency, successors) and dynamic obstacles with a rectangle shape and a trajectory
of exact states (position, orientation, velocity, acceleration). Everything else in
the file (traffic signs, planning problems, static obstacles) is ignored.

Coordinates are CommonRoad's: a right-handed Cartesian frame in metres, orientations
in radians counter-clockwise from the x axis, ``velocity`` the speed along the
orientation [m/s], time ``time_step * dt`` [s].
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

__all__ = [
    "Lanelet",
    "RoadScenario",
    "Track",
    "commonroad_io_available",
    "read_commonroad",
    "read_commonroad_xml",
]

FloatN = npt.NDArray[np.float64]
IntN = npt.NDArray[np.int64]


@dataclass(frozen=True, eq=False)
class Lanelet:
    """One lanelet: a lane section between a left and a right bound.

    Attributes:
        id: Lanelet id.
        left: (P, 2) left bound polyline [m].
        right: (P, 2) right bound polyline [m].
        center: (P, 2) centre line, the mean of the two bounds point by point [m].
        adj_left: Id of the left neighbour driving the same direction, or None.
        adj_right: Id of the right neighbour driving the same direction, or None.
        successors: Ids of the lanelets that continue this one.
        predecessors: Ids of the lanelets this one continues.
    """

    id: int
    left: FloatN
    right: FloatN
    center: FloatN
    adj_left: int | None
    adj_right: int | None
    successors: tuple[int, ...]
    predecessors: tuple[int, ...]

    @property
    def polygon(self) -> FloatN:
        """(2P, 2) closed outline: the left bound, then the right bound reversed [m]."""
        return np.concatenate([self.left, self.right[::-1]], axis=0)

    @property
    def width(self) -> FloatN:
        """(P,) distance between the bounds at each vertex pair [m]."""
        return np.asarray(
            np.linalg.norm(self.left - self.right, axis=1), dtype=np.float64
        )


@dataclass(frozen=True, eq=False)
class Track:
    """One vehicle's recorded trajectory, sampled every ``dt``; every array is ``(N,)``.

    The same structure carries CommonRoad obstacles (global Cartesian frame) and NGSIM
    vehicles (see :mod:`safin.integrations.ngsim` for that frame).

    Attributes:
        id: Obstacle or vehicle id (unique within one file).
        length: Vehicle length [m].
        width: Vehicle width [m].
        t: Times [s], strictly increasing, step dt.
        x: Centre x [m].
        y: Centre y [m].
        heading: Orientation [rad].
        v: Speed along the heading [m/s].
        a: Acceleration along the heading [m/s^2].
        lane: Recorded lane per sample, or None when the source has none
            (CommonRoad: lanes come from the lanelets).
        kind: Vehicle type as the source names it (``car``, ``truck``, ...).
    """

    id: int
    length: float
    width: float
    t: FloatN
    x: FloatN
    y: FloatN
    heading: FloatN
    v: FloatN
    a: FloatN
    lane: IntN | None = None
    kind: str = "car"

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True, eq=False)
class RoadScenario:
    """Lanelets and recorded vehicles of one file.

    Attributes:
        name: Benchmark id (CommonRoad) or file stem.
        source: Path of the file read.
        dt: Sample time [s].
        lanelets: Lanelets, in file order.
        tracks: Recorded vehicles, in file order.
    """

    name: str
    source: Path
    dt: float
    lanelets: tuple[Lanelet, ...]
    tracks: tuple[Track, ...]

    def lanelet(self, lanelet_id: int) -> Lanelet:
        """The lanelet with this id.

        Raises:
            KeyError: No lanelet has that id.
        """
        for ll in self.lanelets:
            if ll.id == lanelet_id:
                return ll
        raise KeyError(lanelet_id)


def commonroad_io_available() -> bool:
    """Whether the optional ``commonroad-io`` package can be imported."""
    try:
        import commonroad.common.file_reader  # noqa: F401
    except ImportError:
        return False
    return True


def read_commonroad(
    path: str | Path, backend: Literal["auto", "commonroad-io", "stdlib"] = "auto"
) -> RoadScenario:
    """Read a CommonRoad XML file.

    Args:
        path: The ``.xml`` file.
        backend: ``"commonroad-io"`` (requires that package), ``"stdlib"`` (our
            ``xml.etree`` reader) or ``"auto"`` (the first if installed).

    Raises:
        ValueError: Unknown backend, or a file that is not a readable CommonRoad file.
        ImportError: ``backend="commonroad-io"`` without the package.
    """
    if backend not in ("auto", "commonroad-io", "stdlib"):
        raise ValueError(
            f"backend: expected auto, commonroad-io or stdlib, got {backend!r}"
        )
    if backend == "stdlib" or (backend == "auto" and not commonroad_io_available()):
        return read_commonroad_xml(path)
    return _read_with_commonroad_io(Path(path))


# ------------------------------------------------------------------ commonroad-io


def _read_with_commonroad_io(path: Path) -> RoadScenario:
    from commonroad.common.file_reader import CommonRoadFileReader

    if not path.is_file():
        raise ValueError(f"path: no such file {path}")
    scenario, _ = CommonRoadFileReader(str(path)).open()
    dt = float(scenario.dt)
    lanelets = []
    for ll in scenario.lanelet_network.lanelets:
        left = np.asarray(ll.left_vertices, dtype=np.float64)
        right = np.asarray(ll.right_vertices, dtype=np.float64)
        lanelets.append(
            Lanelet(
                id=int(ll.lanelet_id),
                left=left,
                right=right,
                center=np.asarray(ll.center_vertices, dtype=np.float64),
                adj_left=_same_dir(ll.adj_left, ll.adj_left_same_direction),
                adj_right=_same_dir(ll.adj_right, ll.adj_right_same_direction),
                successors=tuple(int(s) for s in ll.successor),
                predecessors=tuple(int(p) for p in ll.predecessor),
            )
        )
    tracks = []
    for ob in scenario.dynamic_obstacles:
        shape = ob.obstacle_shape
        # Rectangles only; duck-typed because the class moved between releases
        # (``geometry.shape.Rectangle`` before 2025, ``RectObstacleShape`` in 2026.1).
        if not (hasattr(shape, "length") and hasattr(shape, "width")):
            continue
        states: list[Any] = [ob.initial_state]
        if ob.prediction is not None and hasattr(ob.prediction, "trajectory"):
            states += list(ob.prediction.trajectory.state_list)
        rows = [
            (
                s.time_step,
                s.position[0],
                s.position[1],
                s.orientation,
                getattr(s, "velocity", math.nan),
                getattr(s, "acceleration", math.nan),
            )
            for s in states
        ]
        kind = str(getattr(ob.obstacle_type, "value", ob.obstacle_type))
        tracks.append(
            _make_track(int(ob.obstacle_id), shape.length, shape.width, rows, dt, kind)
        )
    return RoadScenario(
        name=str(scenario.scenario_id),
        source=path,
        dt=dt,
        lanelets=tuple(lanelets),
        tracks=tuple(tracks),
    )


def _same_dir(ref: Any, same: Any) -> int | None:
    return int(ref) if ref is not None and bool(same) else None


def _make_track(
    obs_id: int,
    length: float,
    width: float,
    rows: list[tuple[Any, ...]],
    dt: float,
    kind: str,
) -> Track:
    arr = np.asarray(rows, dtype=np.float64)
    arr = arr[np.argsort(arr[:, 0], kind="stable")]
    steps = arr[:, 0]
    if steps.shape[0] > 1 and np.any(np.diff(steps) <= 0):
        raise ValueError(f"obstacle {obs_id}: repeated time steps")
    return Track(
        id=obs_id,
        length=float(length),
        width=float(width),
        t=np.round(steps) * dt,
        x=arr[:, 1],
        y=arr[:, 2],
        heading=arr[:, 3],
        v=arr[:, 4],
        a=arr[:, 5],
        lane=None,
        kind=kind,
    )


# ------------------------------------------------------------------------ stdlib


def _float(el: ET.Element | None, where: str) -> float:
    if el is None or el.text is None:
        raise ValueError(f"{where}: missing number")
    try:
        return float(el.text)
    except ValueError:
        raise ValueError(f"{where}: not a number: {el.text!r}") from None


def _exact(state: ET.Element, tag: str, where: str, *, required: bool = True) -> float:
    el = state.find(tag)
    if el is None:
        if required:
            raise ValueError(f"{where}.{tag}: missing")
        return math.nan
    ex = el.find("exact")
    if ex is None:
        # An interval state (uncertain value): take its midpoint.
        lo, hi = el.find("intervalStart"), el.find("intervalEnd")
        if lo is None or hi is None:
            raise ValueError(f"{where}.{tag}: neither exact nor interval")
        return 0.5 * (_float(lo, where) + _float(hi, where))
    return _float(ex, f"{where}.{tag}")


def _polyline(bound: ET.Element | None, where: str) -> FloatN:
    if bound is None:
        raise ValueError(f"{where}: missing bound")
    pts = [
        (_float(p.find("x"), where), _float(p.find("y"), where))
        for p in bound.findall("point")
    ]
    if len(pts) < 2:
        raise ValueError(f"{where}: a bound needs at least two points")
    return np.asarray(pts, dtype=np.float64)


def _resample(line: FloatN, n: int) -> FloatN:
    """``line`` resampled to ``n`` points equally spaced in arc length."""
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, line[:, 0]), np.interp(q, s, line[:, 1])], axis=1)


def _ref(el: ET.Element, tag: str) -> tuple[int | None, bool]:
    a = el.find(tag)
    if a is None:
        return None, False
    return int(a.attrib["ref"]), a.attrib.get("drivingDir", "same") == "same"


def read_commonroad_xml(path: str | Path) -> RoadScenario:
    """Read a CommonRoad XML file with the standard library only.

    Handles the 2018b/2020a layout (``<lanelet>`` and ``<dynamicObstacle>`` children
    of ``<commonRoad>``): a dynamic obstacle needs a ``<rectangle>`` shape, an
    ``<initialState>`` and optionally a ``<trajectory>`` of states. Obstacles with
    another shape are skipped. Interval-valued states are read at their midpoint.

    Raises:
        ValueError: The file is missing, not XML, or not a CommonRoad scenario.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"path: no such file {p}")
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as e:
        raise ValueError(f"{p}: not valid XML ({e})") from None
    if root.tag != "commonRoad":
        raise ValueError(f"{p}: root element is <{root.tag}>, expected <commonRoad>")
    try:
        dt = float(root.attrib["timeStepSize"])
    except (KeyError, ValueError):
        raise ValueError(
            f"{p}: commonRoad.timeStepSize missing or not a number"
        ) from None
    name = root.attrib.get("benchmarkID", p.stem)

    lanelets = []
    for el in root.iter("lanelet"):
        lid = int(el.attrib["id"])
        where = f"{p.name}: lanelet {lid}"
        left = _polyline(el.find("leftBound"), f"{where}.leftBound")
        right = _polyline(el.find("rightBound"), f"{where}.rightBound")
        if left.shape[0] != right.shape[0]:
            n = max(left.shape[0], right.shape[0])
            left, right = _resample(left, n), _resample(right, n)
        al, al_same = _ref(el, "adjacentLeft")
        ar, ar_same = _ref(el, "adjacentRight")
        lanelets.append(
            Lanelet(
                id=lid,
                left=left,
                right=right,
                center=0.5 * (left + right),
                adj_left=al if al_same else None,
                adj_right=ar if ar_same else None,
                successors=tuple(int(s.attrib["ref"]) for s in el.findall("successor")),
                predecessors=tuple(
                    int(s.attrib["ref"]) for s in el.findall("predecessor")
                ),
            )
        )

    tracks = []
    for el in root.iter("dynamicObstacle"):
        oid = int(el.attrib["id"])
        where = f"{p.name}: obstacle {oid}"
        rect = el.find("shape/rectangle")
        if rect is None:
            continue
        length = _float(rect.find("length"), f"{where}.length")
        width = _float(rect.find("width"), f"{where}.width")
        init = el.find("initialState")
        if init is None:
            raise ValueError(f"{where}: missing initialState")
        states = [init, *el.findall("trajectory/state")]
        rows = []
        for s in states:
            pt = s.find("position/point")
            if pt is None:
                raise ValueError(f"{where}: a state without an exact position point")
            rows.append(
                (
                    _exact(s, "time", where),
                    _float(pt.find("x"), where),
                    _float(pt.find("y"), where),
                    _exact(s, "orientation", where),
                    _exact(s, "velocity", where, required=False),
                    _exact(s, "acceleration", where, required=False),
                )
            )
        kind_el = el.find("type")
        kind = kind_el.text.strip() if kind_el is not None and kind_el.text else "car"
        tracks.append(_make_track(oid, length, width, rows, dt, kind))
    return RoadScenario(
        name=name, source=p, dt=dt, lanelets=tuple(lanelets), tracks=tuple(tracks)
    )
