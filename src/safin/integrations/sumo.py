"""Co-simulation with Eclipse SUMO: a safin planner drives one ego car in SUMO traffic.

SUMO (the PyPI packages ``eclipse-sumo`` and ``traci``; optionally ``libsumo``) runs a
two-lane straight road that this module writes itself (plain ``.nod.xml`` /
``.edg.xml`` turned into a ``.net.xml`` by the packaged ``netconvert``), filled with
SUMO drivers of different ``tau``, ``sigma``, ``speedFactor``, ``lcAssertive``,
``lcCooperative``, ... drawn into a ``vTypeDistribution``. Lane 0 (the right lane) is
the ego's original lane, lane 1 the target lane; both are ``Physics.w_l`` wide.

How the ego is driven [CHOICE]. The sub-lane model is on (``--lateral-resolution``),
so SUMO's drivers see the ego as soon as its body overlaps their lane, and SUMO checks
collisions of partially overlapping vehicles. At every 0.1 s step:

1. SUMO's state is read (one context subscription around the ego). The ego's p_x, p_y
   are SUMO's (centre, in the safin frame below); its v_x, v_y are safin's own
   integrated speeds. L and F are the nearest vehicles ahead and behind the ego (by
   centre) whose centre is in the target lane (:func:`target_lane_neighbours`); their
   accelerations ``al``, ``af`` are SUMO's ``getAcceleration``.
2. The planner returns (a_x, a_y) or a :class:`~safin.types.PlanStep`; safin integrates
   the ego exactly over the step (:func:`integrate_ego`, SPEC 2.1).
3. The ego follows that: longitudinally ``vehicle.setSpeed(v_x')`` with all of SUMO's
   speed checks off (``setSpeedMode(0)``) and SUMO's ballistic update
   (``--step-method.ballistic``), which reproduces the exact zero-order-hold position;
   laterally ``vehicle.changeSublane(p_y' − p_y)`` with ``maxSpeedLat`` and
   ``lcAccelLat`` high enough that SUMO executes the whole move within the step, and
   SUMO's own lane changing off (``setLaneChangeMode(0)``). ``changeSublane`` drops
   moves of about 0.1 mm and less, so moves below :data:`SMALL_LATERAL_MOVE` that stay
   inside the current lane use ``vehicle.setLateralLanePosition`` instead.

``moveToXY`` was tried first and rejected: with it SUMO 1.28 does not register the
ego on the lane its body overlaps until its centre crosses, so neither followers nor
the collision check see a half-changed ego. The residual tracking error of the chosen
scheme is measured every step (``max_track_x``, ``max_track_y`` in the episode record;
laterally it is 0 to rounding; longitudinally too, except in steps where the speed is
clipped at 0 or an :class:`~safin.types.EgoCommand` switches inside the step, where
SUMO's ballistic average differs from the exact integral by at most |Δa|·dt²/8, i.e.
1.25 cm for an abort. The error does not accumulate: every step starts from SUMO's
position).

Frame (SPEC 1): x along the road, measured from the ego's centre at the start of the
episode; y the ego centre's lateral offset from the original lane's centre, positive
towards the target lane (SUMO's ``lateral lane position + lane index · w_l``).

Collisions are SUMO's own (``--collision.action warn``, ``--collision.mingap-factor 0``:
a collision is physical contact, not a violated minGap; ``--collision.check-junctions``),
read with ``simulation.getCollisions()``.

Backends: ``traci`` (default) runs ``sumo`` as a subprocess over a local socket, so a
crash of SUMO cannot take Python down and several simulations can run side by side;
``libsumo`` runs SUMO inside the Python process (faster, one simulation per process;
``libsumo`` 1.28 warns when the installed ``pyarrow`` differs from the one it was built
against, which safin also imports, so it is opt-in).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import itertools
import math
import os
import shutil
import subprocess
import tempfile
import time
import types
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self, cast

import numpy as np

from safin.config import Physics
from safin.integrations.sumo_network import (
    EDGE_ID,
    EGO_VCLASS,
    NetworkEdge,
    network_edge,
    network_xml,
    read_sumocfg,
    write_network,
)
from safin.sim.dynamics import integrate, integrate_clipped, integrate_command
from safin.sim.idm import NOT_IDM
from safin.sim.state import Observation, TrafficState
from safin.types import FloatB, Planner, PlanStep

__all__ = [
    "BACKENDS",
    "EGO_ID",
    "EGO_VCLASS",
    "ORIGINAL_LANE",
    "SMALL_LATERAL_MOVE",
    "TARGET_LANE",
    "DriverRanges",
    "EpisodeLayout",
    "Neighbours",
    "SumoCosim",
    "SumoCosimConfig",
    "SumoError",
    "TrafficConfig",
    "integrate_ego",
    "network_xml",
    "routes_xml",
    "sample_layout",
    "sumo_available",
    "sumo_binary",
    "sumo_connection",
    "sumo_version",
    "target_lane_neighbours",
    "write_network",
]

EGO_ID = "ego"
"""SUMO id of the vehicle safin drives."""
ORIGINAL_LANE = 0
"""SUMO lane index of the ego's original lane (the right lane)."""
TARGET_LANE = 1
"""SUMO lane index of the target lane."""
BACKENDS = ("traci", "libsumo")
"""How SUMO is run: a subprocess over TraCI, or in-process via libsumo."""

# Variables of the context subscription around the ego (traci.constants values, kept
# here so that importing this module needs no SUMO package).
_VAR_LANE_INDEX = 0x52
_VAR_LANEPOSITION = 0x56
_VAR_LANEPOSITION_LAT = 0xB8
_VAR_SPEED = 0x40
_VAR_ACCELERATION = 0x72
_CMD_GET_VEHICLE_VARIABLE = 0xA4
_CONTEXT_VARS = (
    _VAR_LANE_INDEX,
    _VAR_LANEPOSITION,
    _VAR_LANEPOSITION_LAT,
    _VAR_SPEED,
    _VAR_ACCELERATION,
)


class SumoError(RuntimeError):
    """SUMO could not be started, or did something the co-simulation cannot use."""


# ------------------------------------------------------------------------ locating


def sumo_available() -> bool:
    """Whether the ``sumo`` binary (package ``eclipse-sumo``) and ``traci`` import."""
    try:
        sumo_binary()
        import traci  # noqa: F401
    except (ImportError, SumoError):
        return False
    return True


def _sumo_home() -> Path:
    try:
        sumo = importlib.import_module("sumo")
    except ImportError:
        env = os.environ.get("SUMO_HOME")
        if env:
            return Path(env)
        raise SumoError(
            "SUMO not found: pip install eclipse-sumo traci (or set SUMO_HOME)"
        ) from None
    return Path(sumo.SUMO_HOME)


def sumo_binary(name: str = "sumo") -> Path:
    """Path of a SUMO executable (``sumo``, ``netconvert``) of the installed SUMO.

    Raises:
        SumoError: SUMO is not installed.
    """
    path = _sumo_home() / "bin" / name
    if not path.is_file():
        found = shutil.which(name)
        if found is None:
            raise SumoError(f"{name}: not found in {path.parent} nor on PATH")
        return Path(found)
    return path


def _sumo_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("SUMO_HOME", str(_sumo_home()))
    return env


def sumo_version() -> str:
    """The ``sumo --version`` banner's first line (e.g. ``Eclipse SUMO sumo 1.28.0``)."""
    out = subprocess.run(
        [str(sumo_binary()), "--version"],
        capture_output=True,
        text=True,
        check=True,
        env=_sumo_env(),
        timeout=30,
    )
    return out.stdout.splitlines()[0].strip()


# ------------------------------------------------------------------ configuration


def _check_range(name: str, r: tuple[float, float], lo: float = 0.0) -> None:
    if len(r) != 2 or not all(math.isfinite(v) for v in r):
        raise ValueError(f"{name}: expected (low, high) finite numbers, got {r!r}")
    if not lo <= r[0] <= r[1]:
        raise ValueError(f"{name}: expected {lo:g} <= low <= high, got {r!r}")


@dataclass(frozen=True, slots=True)
class DriverRanges:
    """Uniform ranges of the SUMO driver parameters drawn for each vehicle type.

    Every episode draws ``n_types`` vehicle types into one ``vTypeDistribution``; SUMO
    then gives each vehicle one of them (with its own RNG, seeded per episode). Car
    following is SUMO's Krauss model, lane changing SL2015 (the sub-lane model).

    Attributes:
        n_types: Number of driver types in the distribution.
        tau: Desired time headway [s].
        sigma: Driver imperfection (Krauss dawdling) [-].
        accel: Maximum acceleration [m/s^2] (<= a_x_f_a = 4 keeps SPEC 5's
            aggressive worst case an upper bound).
        decel: Comfortable deceleration [m/s^2].
        emergency_decel: Physical deceleration limit [m/s^2].
        speed_factor: Desired speed / speed limit [-].
        min_gap: Standstill gap [m].
        lc_assertive: Willingness to accept small gaps when changing lanes [-].
        lc_cooperative: Willingness to cooperate with others' lane changes [-].
        lc_speed_gain: Eagerness to change lanes for speed [-].
        lc_sigma: Lateral positioning imperfection [m].
    """

    n_types: int = 16
    tau: tuple[float, float] = (0.6, 1.6)  # [s]
    sigma: tuple[float, float] = (0.0, 0.5)  # [-]
    accel: tuple[float, float] = (2.0, 4.0)  # [m/s^2]
    decel: tuple[float, float] = (3.5, 6.0)  # [m/s^2]
    emergency_decel: float = 9.0  # [m/s^2]
    speed_factor: tuple[float, float] = (0.85, 1.1)  # [-]
    min_gap: tuple[float, float] = (1.5, 3.0)  # [m]
    lc_assertive: tuple[float, float] = (0.5, 3.0)  # [-]
    lc_cooperative: tuple[float, float] = (0.2, 1.0)  # [-]
    lc_speed_gain: tuple[float, float] = (0.5, 2.0)  # [-]
    lc_sigma: tuple[float, float] = (0.0, 0.1)  # [m]

    def __post_init__(self) -> None:
        if self.n_types < 1:
            raise ValueError(f"drivers.n_types: expected >= 1, got {self.n_types}")
        if not (math.isfinite(self.emergency_decel) and self.emergency_decel > 0):
            raise ValueError(
                f"drivers.emergency_decel: expected > 0, got {self.emergency_decel}"
            )
        for name in _TYPE_FIELDS:
            _check_range(f"drivers.{name}", getattr(self, name))
        if self.sigma[1] > 1.0:
            raise ValueError(f"drivers.sigma: must lie in [0, 1], got {self.sigma!r}")
        if self.tau[0] <= 0 or self.accel[0] <= 0 or self.decel[0] <= 0:
            raise ValueError("drivers: tau, accel and decel must be positive")


@dataclass(frozen=True, slots=True)
class TrafficConfig:
    """The road and the traffic placed on it at the start of every episode.

    Target lane: a platoon from ``span_behind`` behind to ``span_ahead`` ahead of the
    ego, consecutive centre spacings ~ U(``target_spacing``) (the paper's L-F centre
    distance is 14-74 m, so this is denser), speeds a common U(``speed``) plus
    N(0, ``speed_jitter``) each. Original lane: vehicles ahead of the ego from
    U(``clear_ahead``) on and behind it from U(``clear_behind``) back, spacings
    U(``original_spacing``), at their own common speed. Then ``warmup`` seconds of SUMO
    traffic, the ego cruising at its initial speed in its lane centre, before the planner
    takes over.

    Attributes:
        road_length: Length of the straight two-lane edge [m].
        speed_limit: Speed limit of both lanes [m/s].
        ego_start: Ego centre position along the edge at insertion [m].
        span_behind: Traffic is placed from this far behind the ego [m].
        span_ahead: ... to this far ahead of it [m].
        target_spacing: Centre spacing range of the target lane [m].
        original_spacing: Centre spacing range of the original lane [m].
        clear_ahead: Range of the distance to the first original-lane car ahead [m];
            large, because the planners see only L and F (the paper's original lane
            is empty), so a car close ahead in the ego's own lane would be rear-ended
            by any of them.
        clear_behind: Range of the distance to the first original-lane car behind [m].
        speed: Range of the initial speeds (ego, each lane's common speed) [m/s].
        speed_jitter: Standard deviation of each vehicle's speed around its lane's [m/s].
        warmup: SUMO-only time before the episode starts [s].
        keep_target_lane: Forbid SUMO's drivers to change from the target lane into
            the original lane (lane attribute ``changeRight``), so the ego's original
            lane holds only the cars placed there, as in the paper (SPEC 1: "no vehicle
            in the original lane" near the ego). Drivers may still cut into the target
            lane from the original lane.
        drivers: Driver parameter ranges.
    """

    road_length: float = 3000.0  # [m]
    speed_limit: float = 33.0  # [m/s]
    ego_start: float = 400.0  # [m]
    span_behind: float = 150.0  # [m]
    span_ahead: float = 250.0  # [m]
    target_spacing: tuple[float, float] = (14.0, 32.0)  # [m]
    original_spacing: tuple[float, float] = (30.0, 60.0)  # [m]
    clear_ahead: tuple[float, float] = (160.0, 220.0)  # [m]
    clear_behind: tuple[float, float] = (30.0, 50.0)  # [m]
    speed: tuple[float, float] = (24.0, 32.0)  # [m/s]
    speed_jitter: float = 1.0  # [m/s]
    warmup: float = 3.0  # [s]
    keep_target_lane: bool = True
    drivers: DriverRanges = field(default_factory=DriverRanges)

    def __post_init__(self) -> None:
        for name in ("road_length", "speed_limit", "ego_start"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"traffic.{name}: expected > 0, got {v!r}")
        for name in ("span_behind", "span_ahead", "speed_jitter", "warmup"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"traffic.{name}: expected >= 0, got {v!r}")
        for name in (
            "target_spacing",
            "original_spacing",
            "clear_ahead",
            "clear_behind",
            "speed",
        ):
            _check_range(f"traffic.{name}", getattr(self, name))
        if self.target_spacing[0] <= 0 or self.original_spacing[0] <= 0:
            raise ValueError("traffic: spacings must be positive")
        if self.ego_start - self.span_behind < 10.0:
            raise ValueError(
                "traffic.ego_start: must exceed span_behind + 10 m "
                f"(got {self.ego_start:g} and {self.span_behind:g})"
            )
        if self.ego_start + self.span_ahead + 1000.0 > self.road_length:
            raise ValueError(
                "traffic.road_length: must exceed ego_start + span_ahead + 1000 m"
            )


@dataclass(frozen=True, slots=True)
class SumoCosimConfig:
    """Settings of the co-simulation.

    Attributes:
        dt: Step of SUMO and of the planner [s] (SPEC 1: 0.1 s).
        horizon: Planner-controlled duration of an episode [s] (SPEC 1: 10 s).
        lateral_resolution: SUMO sub-lane width (``--lateral-resolution``) [m].
        backend: One of :data:`BACKENDS`.
        context_range: Radius of the ego's context subscription [m].
        far_gap: A missing L (F) is a virtual vehicle this far ahead of (behind) the
            ego at the ego's speed, with zero acceleration [m].
        collision_action: SUMO's ``--collision.action``: ``warn`` (vehicles stay) or
            ``remove``; the episode stops at the ego's first collision either way.
        start_timeout: How long to wait for SUMO to accept the TraCI connection [s].
        physics: Lane width w_l, vehicle size l_v x w_v (all vehicles), and the
            constants the planners use.
        traffic: The road and its traffic.
        net: A user's ``.net.xml`` to drive on instead of safin's straight road
            (:mod:`safin.integrations.sumo_network`); None: safin's road.
        sumocfg: A user's ``.sumocfg``: SUMO runs with it (its network, its route
            files and other options; safin adds its episode routes and overrides
            the options the co-simulation needs).
        edge: The edge of the user's network (default: its longest with 2+ lanes).
        gui: Run ``sumo-gui`` (traci backend; it starts and quits by itself).
    """

    dt: float = 0.1  # [s]
    horizon: float = 10.0  # [s]
    lateral_resolution: float = 0.25  # [m]
    backend: str = "traci"
    context_range: float = 250.0  # [m]
    far_gap: float = 150.0  # [m]
    collision_action: str = "warn"
    start_timeout: float = 20.0  # [s]
    physics: Physics = field(default_factory=Physics)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    net: str | None = None
    sumocfg: str | None = None
    edge: str | None = None
    gui: bool = False

    def __post_init__(self) -> None:
        if self.net is not None and self.sumocfg is not None:
            raise ValueError("cosim.net: give --net or --sumocfg, not both")
        if self.gui and self.backend != "traci":
            raise ValueError("cosim.gui: sumo-gui runs with the traci backend only")
        for name in (
            "dt",
            "horizon",
            "lateral_resolution",
            "context_range",
            "far_gap",
            "start_timeout",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"cosim.{name}: expected a positive number, got {v!r}")
        if self.lateral_resolution >= self.physics.w_l:
            raise ValueError(
                f"cosim.lateral_resolution: must be below the lane width "
                f"{self.physics.w_l:g} m, got {self.lateral_resolution:g}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(
                f"cosim.backend: expected one of {', '.join(BACKENDS)}, "
                f"got {self.backend!r}"
            )
        if self.collision_action not in ("warn", "remove"):
            raise ValueError(
                "cosim.collision_action: expected 'warn' or 'remove', "
                f"got {self.collision_action!r}"
            )
        if abs(round(self.horizon / self.dt) * self.dt - self.horizon) > 1e-9:
            raise ValueError("cosim.horizon: must be a multiple of dt")

    @property
    def n_steps(self) -> int:
        """Planner steps per episode."""
        return round(self.horizon / self.dt)

    @property
    def n_warmup(self) -> int:
        """SUMO-only steps before the episode."""
        return round(self.traffic.warmup / self.dt)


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


_TYPE_FIELDS = (
    "tau",
    "sigma",
    "accel",
    "decel",
    "speed_factor",
    "min_gap",
    "lc_assertive",
    "lc_cooperative",
    "lc_speed_gain",
    "lc_sigma",
)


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

    Every vehicle is l_v x w_v (SPEC 1) and departs at t = 0 at its layout position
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


# -------------------------------------------------------------------- connection


_LABELS = itertools.count()


@contextlib.contextmanager
def _stderr_to(sink: Any) -> Iterator[None]:
    """Point file descriptor 2 at ``sink`` while SUMO is launched (it inherits it).

    ``traci.start`` redirects only SUMO's stdout; its errors (bad options) and
    warnings go to stderr, which should land in the log as well.
    """
    if sink is subprocess.DEVNULL or not hasattr(sink, "fileno"):
        yield
        return
    saved = os.dup(2)
    try:
        os.dup2(sink.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _import_libsumo() -> Any:
    # libsumo 1.28 prints a pyarrow ABI warning on import; keep stdout clean.
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo
    return libsumo


@contextlib.contextmanager
def sumo_connection(
    args: Sequence[str],
    *,
    backend: str = "traci",
    timeout: float = 20.0,
    log: Path | None = None,
    binary: str = "sumo",
) -> Iterator[Any]:
    """Start a headless SUMO with ``args`` and yield its API; always close it.

    Args:
        args: SUMO options (without the binary and ``--remote-port``).
        backend: ``traci`` (subprocess, the yielded object is a
            ``traci.connection.Connection``) or ``libsumo`` (in-process, the module).
        timeout: Seconds to wait for a TraCI connection.
        log: File that receives SUMO's stdout and stderr (traci backend).
        binary: ``sumo`` or ``sumo-gui`` (traci backend).

    Yields:
        The API object: ``.vehicle``, ``.simulation``, ``.simulationStep()``,
        ``.load(args)``. For the traci backend its ``sumo_process`` attribute is the
        ``subprocess.Popen`` of SUMO.

    Raises:
        SumoError: SUMO did not start or did not accept the connection.
    """
    if backend not in BACKENDS:
        raise ValueError(
            f"backend: expected one of {', '.join(BACKENDS)}, got {backend!r}"
        )
    binary_path = str(sumo_binary(binary))
    if backend == "libsumo":
        lib = _import_libsumo()
        os.environ.setdefault("SUMO_HOME", str(_sumo_home()))
        try:
            lib.start([binary_path, *args])
        except Exception as e:
            raise SumoError(f"libsumo could not start SUMO: {e}") from e
        try:
            yield lib
        finally:
            with contextlib.suppress(Exception):
                lib.close()
        return

    import traci
    from traci.exceptions import FatalTraCIError, TraCIException

    label = f"safin-{os.getpid()}-{next(_LABELS)}"
    sink: Any = subprocess.DEVNULL
    with contextlib.ExitStack() as stack:
        if log is not None:
            sink = stack.enter_context(log.open("ab"))
        conn: Any = None
        proc: subprocess.Popen[bytes] | None = None
        try:
            # traci.start picks a free port, launches SUMO and retries the connection
            # (one retry a second); SUMO_HOME must point at the packaged SUMO.
            os.environ.setdefault("SUMO_HOME", str(_sumo_home()))
            try:
                with warnings.catch_warnings(), _stderr_to(sink):
                    warnings.simplefilter("ignore")  # traci warns on each port retry
                    traci.start(
                        [binary_path, *args],
                        numRetries=max(1, math.ceil(timeout)),
                        label=label,
                        stdout=sink,
                        doSwitch=False,
                    )
            except (FatalTraCIError, TraCIException, OSError) as e:
                detail = ""
                if log is not None and log.is_file():
                    tail = log.read_text(errors="replace").strip()
                    detail = f": {tail.splitlines()[-1]}" if tail else ""
                raise SumoError(
                    f"SUMO exited or did not connect ({e}){detail}"
                ) from None
            conn = traci.getConnection(label)
            proc = getattr(conn, "_process", None)
            conn.sumo_process = proc
            yield conn
        finally:
            if conn is not None:
                with contextlib.suppress(Exception):
                    conn.close(wait=False)
            if proc is not None:
                try:
                    proc.wait(timeout=5.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=5.0)


# ------------------------------------------------------------------ pure helpers


@dataclass(frozen=True, slots=True)
class Neighbours:
    """The ego's leader L and follower F in the target lane, in safin's frame.

    Attributes:
        xl, vxl, al: L's centre [m], speed [m/s], acceleration [m/s^2].
        xf, vxf, af: F's centre [m], speed [m/s], acceleration [m/s^2].
        il, if_: Indices of L and F in the input arrays, -1 for a virtual vehicle.
    """

    xl: float
    vxl: float
    al: float
    xf: float
    vxf: float
    af: float
    il: int
    if_: int


def target_lane_neighbours(
    x_ego: float,
    v_ego: float,
    x: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    in_target: np.ndarray,
    far_gap: float,
) -> Neighbours:
    """Pick L (nearest ahead) and F (nearest behind) among the target-lane vehicles.

    "Ahead" means a centre at or in front of the ego's (x >= x_ego), "behind" strictly
    behind. A missing L (F) is a virtual vehicle ``far_gap`` ahead (behind) at the
    ego's speed with zero acceleration, so the planners always get finite inputs.

    Args:
        x_ego: Ego centre [m].
        v_ego: Ego speed [m/s].
        x: (N,) centres of the other vehicles [m].
        v: (N,) their speeds [m/s].
        a: (N,) their accelerations [m/s^2].
        in_target: (N,) whether each one's centre is in the target lane.
        far_gap: Distance of a virtual L or F [m].
    """
    idx = np.flatnonzero(in_target)
    ahead = idx[x[idx] >= x_ego]
    behind = idx[x[idx] < x_ego]
    if ahead.size:
        il = int(ahead[np.argmin(x[ahead])])
        xl, vxl, al = float(x[il]), float(v[il]), float(a[il])
    else:
        il, xl, vxl, al = -1, x_ego + far_gap, v_ego, 0.0
    if behind.size:
        jf = int(behind[np.argmax(x[behind])])
        xf, vxf, af = float(x[jf]), float(v[jf]), float(a[jf])
    else:
        jf, xf, vxf, af = -1, x_ego - far_gap, v_ego, 0.0
    return Neighbours(xl, vxl, al, xf, vxf, af, il, jf)


def integrate_ego(
    state: TrafficState, out: object, dt: float
) -> tuple[FloatB, FloatB, FloatB, FloatB, FloatB, FloatB, Mapping[str, np.ndarray]]:
    """Integrate the ego exactly over one step from a planner's output (SPEC 2.1).

    The same rule as :func:`safin.sim.rollout.advance` for the ego: an
    :class:`~safin.types.EgoCommand` is integrated phase by phase, a plain
    (a_x, a_y) with zero-order hold and v_x clipped at 0.

    Args:
        state: (B,) current state (only the ego fields are used).
        out: The planner's output: (a_x, a_y) or a :class:`PlanStep`.
        dt: Step [s].

    Returns:
        x', v_x', y', v_y' (each (B,)), the applied step-mean a_x and a_y, and the
        planner's diagnostics.

    Raises:
        ValueError: The planner returned a non-finite action.
    """
    b = state.batch
    info: Mapping[str, np.ndarray] = {}
    if isinstance(out, PlanStep):
        ax = np.broadcast_to(np.asarray(out.ax, dtype=np.float64), (b,))
        ay = np.broadcast_to(np.asarray(out.ay, dtype=np.float64), (b,))
        info = out.info
    else:
        ax_, ay_ = cast("tuple[np.typing.ArrayLike, np.typing.ArrayLike]", out)
        ax = np.broadcast_to(np.asarray(ax_, dtype=np.float64), (b,))
        ay = np.broadcast_to(np.asarray(ay_, dtype=np.float64), (b,))
    if not (np.all(np.isfinite(ax)) and np.all(np.isfinite(ay))):
        raise ValueError("planner returned a non-finite action")
    if isinstance(out, PlanStep) and out.command is not None:
        x, vx, y, vy = integrate_command(
            state.x, state.vx, state.y, state.vy, out.command
        )
    else:
        x, vx = integrate_clipped(state.x, state.vx, ax, dt)
        y, vy = integrate(state.y, state.vy, ay, dt)
    return x, vx, y, vy, ax, ay, info


# -------------------------------------------------------------- the co-simulation


@dataclass(slots=True)
class _Snapshot:
    """What is read from SUMO at one step (ego first, then the others)."""

    ids: list[str]
    lane: np.ndarray
    x: np.ndarray  # centres along the road [m]
    lat: np.ndarray  # lateral position in the lane [m]
    v: np.ndarray
    a: np.ndarray

    @property
    def ego_x(self) -> float:
        return float(self.x[0])

    def ego_y(self, w_l: float) -> float:
        return float(self.lat[0] + self.lane[0] * w_l)


def _collision_list(api: Any) -> list[Any]:
    return list(api.simulation.getCollisions())


def _check_fits(road: NetworkEdge, c: SumoCosimConfig) -> None:
    """The user's edge must match w_l and be as long as the traffic config's road."""
    if abs(road.lane_width - c.physics.w_l) > 1e-6:
        raise SumoError(
            f"--net: the lanes of edge {road.edge!r} are {road.lane_width:g} m wide, "
            f"the co-simulation's w_l is {c.physics.w_l:g} m"
        )
    if road.length + 1e-6 < c.traffic.road_length:
        raise SumoError(
            f"--edge: edge {road.edge!r} is {road.length:.0f} m long; the episode "
            f"needs {c.traffic.road_length:.0f} m"
        )


def config_for_network(
    road: NetworkEdge, base: SumoCosimConfig | None = None, **kw: Any
) -> SumoCosimConfig:
    """A config whose w_l and road length are those of a user's edge.

    Raises:
        ValueError: The edge is too short for the traffic placement (it needs
            ego_start + span_ahead + 1000 m).
    """
    b = base or SumoCosimConfig()
    traffic = dataclasses.replace(
        b.traffic, road_length=road.length, speed_limit=road.speed_limit
    )
    phys = dataclasses.replace(b.physics, w_l=road.lane_width)
    return dataclasses.replace(b, physics=phys, traffic=traffic, **kw)


class SumoCosim:
    """A running SUMO co-simulation; a context manager that always closes SUMO.

    One SUMO process serves every episode (``load`` restarts the simulation with each
    episode's routes and seed). All files go to a temporary directory removed on exit.

    Example::

        with SumoCosim(SumoCosimConfig()) as sim:
            rec = sim.run_episode(make_planner("feedback", sim.config.physics), seed=0)

    Args:
        config: Co-simulation settings.
        workdir: Directory for the network, routes and SUMO log; a fresh temporary one
            (removed on exit) when None.
    """

    def __init__(
        self, config: SumoCosimConfig | None = None, *, workdir: Path | None = None
    ) -> None:
        self.config = config if config is not None else SumoCosimConfig()
        self._workdir_arg = workdir
        self._stack: contextlib.ExitStack | None = None
        self._api: Any = None
        self.workdir: Path | None = None
        self.net: Path | None = None
        self.edge = EDGE_ID
        self.road: NetworkEdge | None = None
        self.user_routes: list[Path] = []

    # -- lifecycle

    def __enter__(self) -> Self:
        stack = contextlib.ExitStack()
        try:
            if self._workdir_arg is None:
                self.workdir = Path(
                    stack.enter_context(
                        tempfile.TemporaryDirectory(prefix="safin-sumo-")
                    )
                )
            else:
                self.workdir = self._workdir_arg
                self.workdir.mkdir(parents=True, exist_ok=True)
            c = self.config
            self.user_routes = []
            if c.sumocfg is not None:
                net, self.user_routes = read_sumocfg(Path(c.sumocfg))
                self.road = network_edge(net, c.edge)
            elif c.net is not None:
                self.road = network_edge(Path(c.net), c.edge)
            if self.road is not None:
                _check_fits(self.road, c)
                self.net, self.edge = self.road.net, self.road.edge
            else:
                self.net = write_network(self.workdir, c.physics, c.traffic)
        except BaseException:
            stack.close()
            raise
        self._stack = stack
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: types.TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Close SUMO and remove the temporary files (idempotent)."""
        stack, self._stack = self._stack, None
        self._api = None
        if stack is not None:
            stack.close()

    @property
    def process(self) -> subprocess.Popen[bytes] | None:
        """SUMO's process (traci backend, once started), else None."""
        return getattr(self._api, "sumo_process", None)

    @property
    def log_path(self) -> Path | None:
        """SUMO's message log (warnings such as emergency braking and collisions)."""
        return None if self.workdir is None else self.workdir / "sumo.log"

    def _sumo_args(self, routes: Path, seed: int) -> list[str]:
        c = self.config
        assert self.net is not None
        assert self.workdir is not None
        head = ["-c", str(c.sumocfg)] if c.sumocfg is not None else []
        route_files = ",".join(str(p) for p in [*self.user_routes, routes])
        gui = ["--start", "true", "--quit-on-end", "true"] if c.gui else []
        return [
            *head,
            *gui,
            "--net-file",
            str(self.net),
            "--route-files",
            route_files,
            "--step-length",
            repr(c.dt),
            "--step-method.ballistic",
            "true",
            "--lateral-resolution",
            repr(c.lateral_resolution),
            "--collision.action",
            c.collision_action,
            "--collision.check-junctions",
            "true",
            "--collision.mingap-factor",
            "0",
            "--time-to-teleport",
            "-1",
            "--seed",
            str(seed % 2**31),
            "--no-step-log",
            "true",
            "--duration-log.disable",
            "true",
            "--error-log",
            str(self.workdir / "sumo.log"),
            # In-process SUMO would print its warnings on our console.
            *(["--no-warnings", "true"] if c.backend == "libsumo" else []),
        ]

    def _load(self, args: list[str]) -> Any:
        if self._stack is None:
            raise SumoError("SumoCosim must be used as a context manager")
        if self._api is None:
            self._api = self._stack.enter_context(
                sumo_connection(
                    args,
                    backend=self.config.backend,
                    binary="sumo-gui" if self.config.gui else "sumo",
                    timeout=self.config.start_timeout,
                    log=self.workdir / "sumo.stdout" if self.workdir else None,
                )
            )
        else:
            self._api.load(args)
        return self._api

    # -- reading SUMO

    def _read(self, api: Any) -> _Snapshot:
        res = api.vehicle.getContextSubscriptionResults(EGO_ID)
        if not res or EGO_ID not in res:
            raise SumoError("the ego left the simulation")
        half = self.config.physics.l_v / 2.0
        ids = [EGO_ID, *sorted(k for k in res if k != EGO_ID)]
        rows = [res[k] for k in ids]
        return _Snapshot(
            ids=ids,
            lane=np.array([r[_VAR_LANE_INDEX] for r in rows], dtype=np.int64),
            x=np.array([r[_VAR_LANEPOSITION] for r in rows], dtype=np.float64) - half,
            lat=np.array([r[_VAR_LANEPOSITION_LAT] for r in rows], dtype=np.float64),
            v=np.array([r[_VAR_SPEED] for r in rows], dtype=np.float64),
            a=np.array([r[_VAR_ACCELERATION] for r in rows], dtype=np.float64),
        )

    # -- one episode

    def run_episode(
        self,
        planner: Planner,
        seed: int,
        *,
        record: bool = False,
        layout: EpisodeLayout | None = None,
    ) -> dict[str, Any]:
        """Run one episode: warm-up, then ``horizon`` seconds under the planner.

        Args:
            planner: Any safin planner (B = 1); ``reset(1)`` is called first if present.
            seed: Episode seed: the layout (numpy) and SUMO's ``--seed`` (driver types,
                dawdling). The same seed gives the same traffic for every planner.
            record: Add the time series (``t``, ego ``x y vx vy ax ay``, ``xl vxl al
                xf vxf af``, ``leader``/``follower`` ids, integer planner diagnostics)
                under ``series``.
            layout: Initial traffic to use instead of drawing one from ``seed``
                (constructed cases); ``seed`` still seeds SUMO.

        Returns:
            The episode record, JSON-serialisable (fields in
            :data:`safin.experiments.cosim.RECORD_FIELDS`).

        Raises:
            SumoError: SUMO failed, or the ego was not inserted.
            ValueError: The planner returned a non-finite action.
        """
        c = self.config
        phys = c.physics
        dt = c.dt
        wall0 = time.perf_counter()
        if layout is None:
            layout = sample_layout(np.random.default_rng(seed), c.traffic)
        assert self.workdir is not None
        routes = self.workdir / "episode.rou.xml"
        routes.write_text(
            routes_xml(layout, phys, c.traffic, dt=dt, edge=self.edge), encoding="utf-8"
        )
        api = self._load(self._sumo_args(routes, seed))
        veh = api.vehicle

        api.simulationStep()  # inserts every vehicle at t = 0
        if EGO_ID not in veh.getIDList():
            raise SumoError("the ego was not inserted")
        veh.setLaneChangeMode(EGO_ID, 0)
        veh.setSpeedMode(EGO_ID, 0)
        veh.subscribeContext(
            EGO_ID, _CMD_GET_VEHICLE_VARIABLE, c.context_range, list(_CONTEXT_VARS)
        )
        m = _EpisodeMetrics(phys)
        for _ in range(c.n_warmup):
            veh.setSpeed(EGO_ID, layout.ego_v)
            api.simulationStep()
            if m.collisions(_collision_list(api)) is not None:
                m.warmup_collision = True
                break

        reset = getattr(planner, "reset", None)
        if callable(reset):
            reset(1)
        snap = self._read(api)
        x_origin = snap.ego_x
        vx, vy = float(snap.v[0]), 0.0
        f_mode = np.full(1, NOT_IDM, dtype=np.int8)
        pred: tuple[float, float] | None = None
        series: dict[str, list[Any]] = {}
        hit: Any = None

        for k in range(c.n_steps + 1):
            if m.warmup_collision:
                break
            x, y = snap.ego_x - x_origin, snap.ego_y(phys.w_l)
            if pred is not None:
                m.track(x - pred[0], y - pred[1])
            others = slice(1, None)
            nb = target_lane_neighbours(
                x,
                vx,
                snap.x[others] - x_origin,
                snap.v[others],
                snap.a[others],
                snap.lane[others] == TARGET_LANE,
                c.far_gap,
            )
            lid = snap.ids[1 + nb.il] if nb.il >= 0 else ""
            fid = snap.ids[1 + nb.if_] if nb.if_ >= 0 else ""
            m.observe(k * dt, x, y, nb, lid, fid)
            if hit is not None:
                m.record_hit(hit, snap, k * dt)
                break
            if k == c.n_steps:
                break

            state = TrafficState.from_arrays(
                x=x, y=y, vx=vx, vy=vy, xl=nb.xl, vxl=nb.vxl, xf=nb.xf, vxf=nb.vxf
            )
            obs = Observation(
                state=state,
                t=k * dt,
                af=np.array([nb.af]),
                al=np.array([nb.al]),
                f_mode=f_mode,
            )
            x1, vx1, y1, vy1, ax, ay, info = integrate_ego(state, planner(obs), dt)
            m.count_info(info)
            if record:
                _append_series(series, k * dt, state, nb, ax, ay, lid, fid, info)

            veh.setSpeed(EGO_ID, max(float(vx1[0]), 0.0))
            _move_lateral(veh, snap, float(y1[0]) - y, phys.w_l)
            api.simulationStep()
            m.steps = k + 1
            vx, vy = float(vx1[0]), float(vy1[0])
            pred = (float(x1[0]), float(y1[0]))
            hit = m.collisions(_collision_list(api))
            snap = self._read(api)

        rec = m.record(seed, layout)
        rec["wall_s"] = time.perf_counter() - wall0
        if record:
            rec["series"] = series
        return rec


SMALL_LATERAL_MOVE = 1e-3
"""Below this lateral move [m] the ego is placed with ``setLateralLanePosition``:
SUMO 1.28's ``changeSublane`` silently drops moves of about 1e-4 m and less."""


def _move_lateral(veh: Any, snap: _Snapshot, dy: float, w_l: float) -> None:
    """Move the ego laterally by ``dy`` [m] over the coming step (see module doc)."""
    lat = float(snap.lat[0])
    if abs(dy) < SMALL_LATERAL_MOVE and abs(lat + dy) < w_l / 2 - SMALL_LATERAL_MOVE:
        veh.setLateralLanePosition(EGO_ID, lat + dy)
    else:
        veh.changeSublane(EGO_ID, dy)


def _append_series(
    series: dict[str, list[Any]],
    t: float,
    s: TrafficState,
    nb: Neighbours,
    ax: FloatB,
    ay: FloatB,
    lid: str,
    fid: str,
    info: Mapping[str, np.ndarray],
) -> None:
    values: dict[str, Any] = {
        "t": t,
        "x": float(s.x[0]),
        "y": float(s.y[0]),
        "vx": float(s.vx[0]),
        "vy": float(s.vy[0]),
        "ax": float(ax[0]),
        "ay": float(ay[0]),
        "xl": nb.xl,
        "vxl": nb.vxl,
        "al": nb.al,
        "xf": nb.xf,
        "vxf": nb.vxf,
        "af": nb.af,
        "leader": lid,
        "follower": fid,
    }
    for key, val in info.items():
        arr = np.asarray(val)
        if arr.shape == (1,):
            values[key] = arr[0].item()
    for key, val in values.items():
        series.setdefault(key, []).append(val)


class _EpisodeMetrics:
    """Accumulates one episode's metrics (SPEC 7 where they apply) step by step."""

    def __init__(self, phys: Physics) -> None:
        self.phys = phys
        self.warmup_collision = False
        self.steps = 0
        self.y = 0.0
        self.y_prev: float | None = None
        self.lct: float | None = None
        self.min_gl = math.inf
        self.min_gf = math.inf
        self.min_af = math.inf
        self.overlap_lf = False
        self.occupancy = False
        self.max_tx = 0.0
        self.max_ty = 0.0
        self.virtual_l = 0
        self.virtual_f = 0
        self.leaders: list[str] = []
        self.followers: list[str] = []
        self.lid = ""
        self.fid = ""
        self.info_counts: dict[str, dict[int, int]] = {}
        self.traffic_pairs: set[tuple[str, str]] = set()
        self.hit: dict[str, Any] = {}
        self._prev_ids = ("", "")

    def collisions(self, cols: Sequence[Any]) -> Any:
        """Sort SUMO's collisions of this step; return the ego's first, or None."""
        ego = None
        for col in cols:
            if EGO_ID in (col.collider, col.victim):
                ego = ego if ego is not None else col
            else:
                self.traffic_pairs.add((str(col.collider), str(col.victim)))
        return ego

    def track(self, ex: float, ey: float) -> None:
        self.max_tx = max(self.max_tx, abs(ex))
        self.max_ty = max(self.max_ty, abs(ey))

    def observe(
        self, t: float, x: float, y: float, nb: Neighbours, lid: str, fid: str
    ) -> None:
        """Update the metrics with the state at time t (after the step into it)."""
        p = self.phys
        if self.y_prev is not None and self.y_prev < p.y_border <= y:
            self.lct = t
        self.y_prev = self.y = y
        # The neighbours of the previous step are the ones a collision is charged to.
        if not self.leaders or self.leaders[-1] != lid:
            self.leaders.append(lid)
        if not self.followers or self.followers[-1] != fid:
            self.followers.append(fid)
        self.virtual_l += nb.il < 0
        self.virtual_f += nb.if_ < 0
        if y > p.w_l - p.w_v:
            self.min_gl = min(self.min_gl, nb.xl - x)
            self.min_gf = min(self.min_gf, x - nb.xf)
            self.min_af = min(self.min_af, nb.af)
        near_l, near_f = abs(nb.xl - x), abs(x - nb.xf)
        if abs(y - p.w_l) < p.w_v and min(near_l, near_f) < p.l_v:
            self.overlap_lf = True
        if y > p.y_s and min(near_l, near_f) < p.p_m:
            self.occupancy = True
        self._prev_ids = (self.lid, self.fid)
        self.lid, self.fid = lid, fid

    def record_hit(self, col: Any, snap: _Snapshot, t: float) -> None:
        """Describe the ego's collision (charged to L / F of the step into it)."""
        partner = str(col.victim if col.collider == EGO_ID else col.collider)
        lid, fid = self._prev_ids
        role = "L" if partner == lid else "F" if partner == fid else "other"
        lane = int(snap.lane[snap.ids.index(partner)]) if partner in snap.ids else None
        self.hit = {
            "collision_time": t,
            "collision_type": str(col.type),
            "collision_partner": partner,
            "collision_partner_role": role,
            "collision_partner_lane": lane,
            "ego_was_collider": col.collider == EGO_ID,
        }

    def count_info(self, info: Mapping[str, np.ndarray]) -> None:
        for key, val in info.items():
            arr = np.asarray(val)
            if arr.dtype.kind in "iub" and arr.shape == (1,):
                d = self.info_counts.setdefault(key, {})
                code = int(arr[0])
                d[code] = d.get(code, 0) + 1

    def record(self, seed: int, layout: EpisodeLayout) -> dict[str, Any]:
        collided = self.warmup_collision or bool(self.hit)
        success = (not collided) and self.y >= self.phys.y_border

        def fin(v: float) -> float | None:
            return None if math.isinf(v) else float(v)

        rec: dict[str, Any] = {
            "seed": int(seed),
            "collided": collided,
            "warmup_collision": self.warmup_collision,
            "collision_time": None,
            "collision_type": None,
            "collision_partner": None,
            "collision_partner_role": None,
            "collision_partner_lane": None,
            "ego_was_collider": None,
            "success": success,
            "lane_change_time": self.lct if success else None,
            "final_y": float(self.y),
            "steps": self.steps,
            "overlap_lf": self.overlap_lf,
            "occupancy_violation": self.occupancy,
            "min_gap_leader": fin(self.min_gl),
            "min_gap_follower": fin(self.min_gf),
            "min_af_in_target": fin(self.min_af),
            "leaders": [s for s in self.leaders if s],
            "followers": [s for s in self.followers if s],
            "virtual_leader_steps": int(self.virtual_l),
            "virtual_follower_steps": int(self.virtual_f),
            "traffic_collisions": len(self.traffic_pairs),
            "max_track_x": float(self.max_tx),
            "max_track_y": float(self.max_ty),
            "ego_v0": float(layout.ego_v),
            "n_vehicles": len(layout.ids),
            "info_counts": {
                k: {str(code): n for code, n in sorted(v.items())}
                for k, v in self.info_counts.items()
            },
        }
        rec.update(self.hit)
        return rec
