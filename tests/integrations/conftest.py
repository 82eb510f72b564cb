"""Fixtures for the real-world data tests: the NGSIM data folder and synthetic roads.

The CommonRoad NGSIM US-101 files are never copied into the repository (their licence
is unconfirmed): tests read them from ``$SAFIN_NGSIM_DIR`` or from the repository's
sibling ``shared/data/commonroad-ngsim-us101`` and skip when neither exists.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from safin.integrations.commonroad import Lanelet, RoadScenario, Track

REPO_ROOT = Path(__file__).resolve().parents[2]
NGSIM_SUBDIR = Path("data") / "commonroad-ngsim-us101"


def ngsim_data_dir() -> Path | None:
    """The folder of CommonRoad US-101 files, or None when absent."""
    env = os.environ.get("SAFIN_NGSIM_DIR")
    candidates = [Path(env)] if env else []
    candidates.append(REPO_ROOT.parent / "shared" / NGSIM_SUBDIR)
    for c in candidates:
        if c.is_dir() and any(c.glob("*.xml")):
            return c
    return None


@pytest.fixture(scope="session")
def ngsim_dir() -> Path:
    d = ngsim_data_dir()
    if d is None:
        pytest.skip("NGSIM US-101 CommonRoad files not found (set SAFIN_NGSIM_DIR)")
    return d


# ----------------------------------------------------------------- synthetic road

DT = 0.1


@dataclass
class Vehicle:
    """A synthetic vehicle in road coordinates: s along the road, y lateral (left +)."""

    id: int
    t: np.ndarray
    s: np.ndarray
    y: np.ndarray
    length: float = 4.5
    width: float = 1.8


@dataclass
class Road:
    """A straight multi-lane road at angle ``theta`` through ``origin``.

    Lane k (0 = rightmost) has its centre at lateral offset k * width. Each lane is
    two lanelets (0-120 m and 120-300 m) joined by a successor link.
    """

    n_lanes: int = 2
    width: float = 3.5
    theta: float = -0.7
    origin: tuple[float, float] = (10.0, 20.0)
    vehicles: list[Vehicle] = field(default_factory=list)

    def add(
        self, vid: int, t: np.ndarray, s: np.ndarray, y: np.ndarray, length: float = 4.5
    ) -> None:
        """Add a vehicle (times [s], road positions [m])."""
        self.vehicles.append(Vehicle(vid, np.round(t, 10), s, y, length))

    def xy(self, s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, sn = math.cos(self.theta), math.sin(self.theta)
        return self.origin[0] + s * c - y * sn, self.origin[1] + s * sn + y * c

    def lanelet_id(self, lane: int, part: int) -> int:
        return 100 + 10 * lane + part

    def lanelets(self) -> tuple[Lanelet, ...]:
        out = []
        for k in range(self.n_lanes):
            for part, (s0, s1) in enumerate([(0.0, 120.0), (120.0, 300.0)]):
                s = np.linspace(s0, s1, 7)
                yl = np.full_like(s, (k + 0.5) * self.width)
                yr = np.full_like(s, (k - 0.5) * self.width)
                left = np.stack(self.xy(s, yl), axis=1)
                right = np.stack(self.xy(s, yr), axis=1)
                out.append(
                    Lanelet(
                        id=self.lanelet_id(k, part),
                        left=left,
                        right=right,
                        center=0.5 * (left + right),
                        adj_left=self.lanelet_id(k + 1, part)
                        if k + 1 < self.n_lanes
                        else None,
                        adj_right=self.lanelet_id(k - 1, part) if k > 0 else None,
                        successors=(self.lanelet_id(k, 1),) if part == 0 else (),
                        predecessors=(self.lanelet_id(k, 0),) if part == 1 else (),
                    )
                )
        return tuple(out)

    def tracks(self) -> tuple[Track, ...]:
        out = []
        for v in self.vehicles:
            x, y = self.xy(v.s, v.y)
            ds, dy = np.gradient(v.s, DT), np.gradient(v.y, DT)
            speed = np.hypot(ds, dy)
            out.append(
                Track(
                    id=v.id,
                    length=v.length,
                    width=v.width,
                    t=np.round(v.t, 10),
                    x=x,
                    y=y,
                    heading=self.theta + np.arctan2(dy, ds),
                    v=speed,
                    a=np.gradient(speed, DT),
                )
            )
        return tuple(out)

    def scenario(self, name: str = "SYN-1", source: str = "SYN-1.xml") -> RoadScenario:
        return RoadScenario(
            name=name,
            source=Path(source),
            dt=DT,
            lanelets=self.lanelets(),
            tracks=self.tracks(),
        )


def lane_change_profile(
    t: np.ndarray, y0: float, y1: float, t_start: float, duration: float
) -> np.ndarray:
    """Cosine lateral move from y0 to y1 over [t_start, t_start + duration]."""
    u = np.clip((t - t_start) / duration, 0.0, 1.0)
    return y0 + (y1 - y0) * 0.5 * (1.0 - np.cos(np.pi * u))


def basic_road(
    *,
    t_end: float = 9.0,
    lc_start: float = 1.95,
    lc_duration: float = 4.0,
    gap_l: float = 20.0,
    gap_f: float = 20.0,
    with_follower: bool = True,
    leader_end: float | None = None,
    right: bool = False,
) -> Road:
    """E changes from lane 0 to lane 1 (or 1 to 0 with ``right``) between L and F.

    E drives 15 m/s from s = 50; its centre crosses the border at
    lc_start + lc_duration / 2 (by default 3.95 s, so that the first sample in the
    target lane, t = 4.0 s, is not on the border). L drives 15 m/s, F 14 m/s, in the target lane. A
    vehicle in the original lane 40 m ahead of E and one in the target lane 30 m
    ahead of L are distractors.
    """
    road = Road()
    w = road.width
    t = np.round(np.arange(0.0, t_end + 1e-9, DT), 10)
    y_orig, y_tgt = (w, 0.0) if right else (0.0, w)
    e = Vehicle(
        1,
        t,
        50.0 + 15.0 * t,
        lane_change_profile(t, y_orig, y_tgt, lc_start, lc_duration),
    )
    road.vehicles.append(e)
    tl = t if leader_end is None else t[t <= leader_end + 1e-9]
    road.vehicles.append(
        Vehicle(2, tl, 50.0 + gap_l + 15.0 * tl, np.full_like(tl, y_tgt))
    )
    if with_follower:
        road.vehicles.append(
            Vehicle(3, t, 50.0 - gap_f + 14.0 * t, np.full_like(t, y_tgt))
        )
    road.vehicles.append(Vehicle(4, t, 90.0 + 15.0 * t, np.full_like(t, y_orig)))
    road.vehicles.append(
        Vehicle(5, t, 50.0 + gap_l + 30.0 + 15.0 * t, np.full_like(t, y_tgt))
    )
    return road


@pytest.fixture
def make_road() -> Callable[..., Road]:
    return basic_road


# --------------------------------------------------------------- CommonRoad writer


def _pts(line: np.ndarray) -> str:
    return "".join(
        f"<point><x>{float(x)!r}</x><y>{float(y)!r}</y></point>" for x, y in line
    )


def _state(
    tag: str, step: int, x: float, y: float, h: float, v: float, a: float
) -> str:
    return (
        f"<{tag}><position><point><x>{x!r}</x><y>{y!r}</y></point></position>"
        f"<orientation><exact>{h!r}</exact></orientation>"
        f"<time><exact>{step}</exact></time>"
        f"<velocity><exact>{v!r}</exact></velocity>"
        f"<acceleration><exact>{a!r}</exact></acceleration></{tag}>"
    )


def write_commonroad_xml(scn: RoadScenario, path: Path) -> None:
    """Write ``scn`` as a minimal CommonRoad 2020a file (lanelets, dynamic obstacles)."""
    parts = [
        '<?xml version="1.0" ?>',
        (
            f'<commonRoad benchmarkID="{scn.name}" commonRoadVersion="2020a" '
            f'timeStepSize="{scn.dt}">'
        ),
    ]
    for ll in scn.lanelets:
        parts.append(f'<lanelet id="{ll.id}">')
        parts.append(f"<leftBound>{_pts(ll.left)}</leftBound>")
        parts.append(f"<rightBound>{_pts(ll.right)}</rightBound>")
        parts += [f'<predecessor ref="{p}"/>' for p in ll.predecessors]
        parts += [f'<successor ref="{s}"/>' for s in ll.successors]
        if ll.adj_left is not None:
            parts.append(f'<adjacentLeft ref="{ll.adj_left}" drivingDir="same"/>')
        if ll.adj_right is not None:
            parts.append(f'<adjacentRight ref="{ll.adj_right}" drivingDir="same"/>')
        parts.append("<laneletType>highway</laneletType></lanelet>")
    for tr in scn.tracks:
        steps = np.round(tr.t / scn.dt).astype(int)
        rows = list(zip(steps, tr.x, tr.y, tr.heading, tr.v, tr.a, strict=True))
        parts.append(f'<dynamicObstacle id="{tr.id}"><type>car</type>')
        parts.append(
            f"<shape><rectangle><length>{tr.length!r}</length>"
            f"<width>{tr.width!r}</width></rectangle></shape>"
        )
        parts.append(_state("initialState", *map(_py, rows[0])))
        parts.append("<trajectory>")
        parts += [_state("state", *map(_py, r)) for r in rows[1:]]
        parts.append("</trajectory></dynamicObstacle>")
    parts.append("</commonRoad>")
    path.write_text("\n".join(parts), encoding="utf-8")


def _py(v: object) -> object:
    return v.item() if isinstance(v, np.generic) else v


@pytest.fixture
def write_xml() -> Callable[[RoadScenario, Path], None]:
    return write_commonroad_xml
