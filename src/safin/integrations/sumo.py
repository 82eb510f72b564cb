"""Co-simulation with Eclipse SUMO: a safin planner drives one ego car in SUMO traffic.

SUMO (the PyPI packages ``eclipse-sumo`` and ``traci``; optionally ``libsumo``) runs a
two-lane straight road that safin writes itself, or an edge of the user's own network
or ``.sumocfg`` (:mod:`safin.integrations.sumo_network`), filled with SUMO drivers of
different ``tau``, ``sigma``, ``speedFactor``, ``lcAssertive``, ``lcCooperative``, ...
drawn into a ``vTypeDistribution`` (:mod:`safin.integrations.sumo_traffic`). Lane 0
is the ego's original lane, lane 1 the target lane; both are ``Physics.w_l`` wide.
The pieces: settings (:mod:`~safin.integrations.sumo_config`), starting SUMO
(:mod:`~safin.integrations.sumo_connection`), the episode record
(:mod:`~safin.integrations.sumo_record`); this module drives the ego.

How the ego is driven [CHOICE]. The sub-lane model is on (``--lateral-resolution``),
so SUMO's drivers see the ego as soon as its body overlaps their lane, and SUMO checks
collisions of partially overlapping vehicles. At every 0.1 s step:

1. SUMO's state is read (one context subscription around the ego). The ego's p_x, p_y
   are SUMO's (centre, in the safin frame below); its v_x, v_y are safin's own
   integrated speeds. L and F are the nearest vehicles ahead and behind the ego (by
   centre) whose centre is in the target lane (:func:`target_lane_neighbours`); their
   accelerations ``al``, ``af`` are SUMO's ``getAcceleration``.
2. The planner returns (a_x, a_y) or a :class:`~safin.types.PlanStep`; safin integrates
   the ego exactly over the step (:func:`integrate_ego`, docs/method.md §2.1).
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

Frame (docs/method.md §1): x along the road, measured from the ego's centre at the start of the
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
import subprocess
import tempfile
import time
import types
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self, cast

import numpy as np

from safin.integrations.sumo_config import (
    DriverRanges,
    SumoCosimConfig,
    TrafficConfig,
)
from safin.integrations.sumo_connection import (
    BACKENDS,
    SumoError,
    sumo_available,
    sumo_binary,
    sumo_connection,
    sumo_version,
)
from safin.integrations.sumo_network import (
    EDGE_ID,
    EGO_VCLASS,
    NetworkEdge,
    network_edge,
    network_xml,
    read_sumocfg,
    write_network,
)
from safin.integrations.sumo_record import EpisodeMetrics, append_series
from safin.integrations.sumo_traffic import (
    EGO_ID,
    ORIGINAL_LANE,
    TARGET_LANE,
    EpisodeLayout,
    routes_xml,
    sample_layout,
)
from safin.sim.dynamics import integrate, integrate_clipped, integrate_command
from safin.sim.idm import NOT_IDM
from safin.sim.perception import make_perception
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
    """Integrate the ego exactly over one step from a planner's output (docs/method.md §2.1).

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
        m = EpisodeMetrics(phys)
        for _ in range(c.n_warmup):
            veh.setSpeed(EGO_ID, layout.ego_v)
            api.simulationStep()
            if m.collisions(_collision_list(api)) is not None:
                m.warmup_collision = True
                break

        reset = getattr(planner, "reset", None)
        if callable(reset):
            reset(1)
        # The world's perception errors and reaction latency (as in safin.sim.rollout):
        # the planner sees measured L and F; its command acts n_lat steps later, and
        # until then the commands already sent, (0, 0) at the start, hold.
        perception = make_perception(c.noise, phys, np.random.SeedSequence([seed, 15]))
        if perception is not None:
            perception.reset(1)
        n_lat = phys.latency_steps(dt)
        queue: deque[object] = deque((0.0, 0.0) for _ in range(n_lat))
        idmap: dict[str, int] = {}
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
            al_k, af_k = np.array([nb.al]), np.array([nb.af])
            seen = state
            if perception is not None:
                seen, al_k, af_k = perception(k, k * dt, state, al_k, af_k)
            # the L and F slots' identities: the robust supervisor's observer must not
            # carry one vehicle's bounds over to the next (a cut-in, an overtaking F)
            codes = [_id_code(idmap, lid), _id_code(idmap, fid), -1]
            obs = Observation(
                state=seen,
                t=k * dt,
                af=af_k,
                al=al_k,
                f_mode=f_mode,
                ids=np.array([codes], dtype=np.int64),
            )
            out = planner(obs)
            queue.append(out)
            x1, vx1, y1, vy1, ax, ay, _ = integrate_ego(state, queue.popleft(), dt)
            info: Mapping[str, np.ndarray] = (
                out.info if isinstance(out, PlanStep) else {}
            )
            m.count_info(info)
            if record:
                append_series(series, k * dt, state, nb, ax, ay, lid, fid, info)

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


def _id_code(idmap: dict[str, int], vid: str) -> int:
    """A stable integer for SUMO vehicle ``vid`` within an episode (−1: virtual)."""
    if not vid:
        return -1
    return idmap.setdefault(vid, len(idmap))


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
