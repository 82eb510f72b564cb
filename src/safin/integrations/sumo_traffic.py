"""The traffic of one co-simulation episode: its layout and SUMO route file."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safin.config import Physics
from safin.integrations.sumo_config import _TYPE_FIELDS, TrafficConfig
from safin.integrations.sumo_network import EDGE_ID, EGO_VCLASS

__all__ = [
    "EGO_ID",
    "ORIGINAL_LANE",
    "TARGET_LANE",
    "EpisodeLayout",
    "routes_xml",
    "sample_layout",
]

EGO_ID = "ego"
"""SUMO id of the vehicle safin drives."""
ORIGINAL_LANE = 0
"""SUMO lane index of the ego's original lane (the right lane)."""
TARGET_LANE = 1
"""SUMO lane index of the target lane."""

# -------------------------------------------------------------- network and routes


@dataclass(frozen=True, slots=True)
class EpisodeLayout:
    """Initial traffic of one episode, positions as vehicle centres along the road.

    Attributes:
        ego_x: Ego centre [m].
        ego_v: Ego speed [m/s].
        ids: (N,) SUMO ids of the other vehicles.
        lane: (N,) their lane indices (0 original, 1 target).
        x: (N,) their centres [m].
        v: (N,) their speeds [m/s].
        types: (K, P) driver parameters, columns :attr:`TYPE_PARAMS`.
    """

    ego_x: float
    ego_v: float
    ids: tuple[str, ...]
    lane: np.ndarray
    x: np.ndarray
    v: np.ndarray
    types: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.ids)
        for name in ("lane", "x", "v"):
            if np.shape(getattr(self, name)) != (n,):
                raise ValueError(f"layout.{name}: expected shape ({n},)")
        if not np.all(np.isin(self.lane, (ORIGINAL_LANE, TARGET_LANE))):
            raise ValueError("layout.lane: lane indices must be 0 or 1")
        if np.any(self.v < 0) or self.ego_v < 0:
            raise ValueError("layout.v: speeds must be >= 0")
        if self.types.ndim != 2 or self.types.shape[1] != len(self.TYPE_PARAMS):
            raise ValueError(
                f"layout.types: expected shape (K, {len(self.TYPE_PARAMS)}), "
                f"got {self.types.shape}"
            )
        if EGO_ID in self.ids or len(set(self.ids)) != n:
            raise ValueError("layout.ids: must be unique and differ from the ego's")

    TYPE_PARAMS = (
        "tau",
        "sigma",
        "accel",
        "decel",
        "speedFactor",
        "minGap",
        "lcAssertive",
        "lcCooperative",
        "lcSpeedGain",
        "lcSigma",
    )
    """SUMO attribute names of the columns of ``types``."""


def sample_layout(rng: np.random.Generator, traffic: TrafficConfig) -> EpisodeLayout:
    """Draw the initial traffic of one episode (see :class:`TrafficConfig`).

    Args:
        rng: The episode's generator (the same seed gives the same layout).
        traffic: Road and traffic ranges.
    """
    x0 = traffic.ego_start
    v_ego = float(rng.uniform(*traffic.speed))
    v_target = float(rng.uniform(*traffic.speed))
    v_orig = float(rng.uniform(*traffic.speed))

    xs: list[float] = []
    lanes: list[int] = []
    ids: list[str] = []
    # Target lane: a platoon at a random phase relative to the ego.
    pos = x0 - traffic.span_behind + rng.uniform(0.0, traffic.target_spacing[1])
    while pos <= x0 + traffic.span_ahead:
        ids.append(f"t{len(ids):02d}")
        xs.append(pos)
        lanes.append(TARGET_LANE)
        pos += rng.uniform(*traffic.target_spacing)
    n_t = len(xs)
    pos = x0 + rng.uniform(*traffic.clear_ahead)
    while pos <= x0 + traffic.span_ahead:
        ids.append(f"o{len(ids) - n_t:02d}")
        xs.append(pos)
        lanes.append(ORIGINAL_LANE)
        pos += rng.uniform(*traffic.original_spacing)
    pos = x0 - rng.uniform(*traffic.clear_behind)
    while pos >= x0 - traffic.span_behind:
        ids.append(f"o{len(ids) - n_t:02d}")
        xs.append(pos)
        lanes.append(ORIGINAL_LANE)
        pos -= rng.uniform(*traffic.original_spacing)
    lane = np.asarray(lanes, dtype=np.int64)
    base = np.where(lane == TARGET_LANE, v_target, v_orig)
    v = np.maximum(base + rng.normal(0.0, traffic.speed_jitter, lane.shape), 0.0)
    d = traffic.drivers
    lo = np.array([getattr(d, f)[0] for f in _TYPE_FIELDS])
    hi = np.array([getattr(d, f)[1] for f in _TYPE_FIELDS])
    types = lo + (hi - lo) * rng.random((d.n_types, len(_TYPE_FIELDS)))
    return EpisodeLayout(
        ego_x=float(x0),
        ego_v=v_ego,
        ids=tuple(ids),
        lane=lane,
        x=np.asarray(xs, dtype=np.float64),
        v=v,
        types=types,
    )


def routes_xml(
    layout: EpisodeLayout,
    phys: Physics,
    traffic: TrafficConfig,
    *,
    dt: float = 0.1,
    edge: str = EDGE_ID,
) -> str:
    """The ``.rou.xml`` text of an episode: the driver distribution, the ego, the traffic.

    Every vehicle is l_v x w_v (docs/method.md §1) and departs at t = 0 at its layout position
    (SUMO's ``departPos`` is the front bumper) with ``insertionChecks="none"``.
    The ego's ``maxSpeedLat`` / ``lcAccelLat`` are high so that ``changeSublane`` is
    executed in one step.
    """
    d = traffic.drivers
    half = phys.l_v / 2.0
    dims = f'length="{phys.l_v!r}" width="{phys.w_v!r}"'
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    lines.append(
        f'  <vType id="{EGO_ID}" vClass="{EGO_VCLASS}" {dims} minGap="2.5" accel="{phys.a_x_a!r}" '
        f'decel="{phys.a_x_d!r}" emergencyDecel="{max(phys.a_x_d, 9.0)!r}" '
        'maxSpeed="70" sigma="0" latAlignment="center" maxSpeedLat="30" '
        f'lcAccelLat="{30.0 / dt!r}" lcSigma="0" color="1,0,0"/>'
    )
    lines.append('  <vTypeDistribution id="drivers">')
    for k, row in enumerate(layout.types):
        attrs = " ".join(
            f'{name}="{float(val):.4f}"'
            for name, val in zip(EpisodeLayout.TYPE_PARAMS, row, strict=True)
        )
        lines.append(
            f'    <vType id="drv{k:02d}" vClass="passenger" {dims} {attrs} '
            f'emergencyDecel="{d.emergency_decel!r}" lcKeepRight="0" '
            'latAlignment="center" probability="1"/>'
        )
    lines.append("  </vTypeDistribution>")
    lines.append(f'  <route id="safin_r" edges="{edge}"/>')
    vehicles = [(EGO_ID, EGO_ID, ORIGINAL_LANE, layout.ego_x, layout.ego_v)]
    vehicles += [
        (vid, "drivers", int(ln), float(x), float(v))
        for vid, ln, x, v in zip(
            layout.ids, layout.lane, layout.x, layout.v, strict=True
        )
    ]
    for vid, vtype, ln, x, v in vehicles:
        lines.append(
            f'  <vehicle id="{vid}" type="{vtype}" route="safin_r" depart="0" '
            f'departLane="{ln}" departPos="{x + half:.3f}" departSpeed="{v:.3f}" '
            'departPosLat="center" insertionChecks="none"/>'
        )
    lines.append("</routes>")
    return "\n".join(lines) + "\n"
