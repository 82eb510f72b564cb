"""Settings of the SUMO co-simulation: the drivers, the traffic, the run."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from safin.config import Physics
from safin.integrations.sumo_connection import BACKENDS

__all__ = ["DriverRanges", "SumoCosimConfig", "TrafficConfig"]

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
        accel: Maximum acceleration [m/s^2] (<= a_x_f_a = 4 keeps docs/method.md §5's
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
            lane holds only the cars placed there, as in the paper (docs/method.md §1: "no vehicle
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
        dt: Step of SUMO and of the planner [s] (docs/method.md §1: 0.1 s).
        horizon: Planner-controlled duration of an episode [s] (docs/method.md §1: 10 s).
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
        noise: How the perception errors within the physics' bounds (err_x, err_v,
            err_a) are drawn (:data:`safin.sim.perception.NOISE_MODES`); no effect
            without bounds. The physics' ``latency`` delays the ego's commands.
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
    noise: str = "uniform"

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
