"""Falsification: search initial states and L/F behaviours for collisions (CMA-ES).

Random sampling rarely finds the corner that breaks a planner, so the falsifier
*optimizes* for it: CMA-ES (the ``cmaes`` package) over a box of

- the initial state (δp = p_{x,l} − p_x, δp_f = p_x − p_{x,f}, v_x, v_{x,l}, v_{x,f}),
  within a Table 1 class or ranges the user gives, and
- L's and F's behaviours: piecewise-constant accelerations on ``segments`` equal
  intervals of the horizon, each in [−a_{x,d}, a_{x,a}] = [−6, 4] m/s² (speeds are
  clipped at 0 by the simulator),

minimizing a continuous *safety margin*: over all steps, the smaller of

    geometric:  max(|p_o − p_x| − l_v, |p_y − w_l| − w_v),  o ∈ {L, F}     (< 0: collision)
    occupancy:  max(|p_o − p_x| − p_m, y_s − p_y)                           (< 0: the
                stricter violation that the safe-evasion analysis rules out, docs/method.md §7)

With ``with_p`` an own-lane leader P joins the search: its initial speed (in the speed
range), its initial gap above the smallest P-safe one, p_m + max(0, v² − v_P²)/(2 a_x_d)
(+ 2 tol; so that braking at once can keep the guarantee, as in Table 1's class 5), by
up to ``p_gap`` metres (with a latency or error bounds the smallest gap is
:func:`~safin.safety.own_leader.p_safe_gap`: E coasts through the latency, and the
gap covers the error box), and its own ``segments`` accelerations in [−6, 4] m/s²; the
margins add P (in the original lane, y = 0):

    geometric:  max(|p_P − p_x| − l_v, |p_y| − w_v)
    occupancy:  max(|p_P − p_x| − p_m, p_y − (w_l − y_s))

Each generation is one vectorized rollout of the whole population. When a run of
CMA-ES stalls it restarts (IPOP: population doubled) until the simulation budget is
spent. The worst scenarios found are written as docs/formats.md §1 scenario files that
``safin simulate`` replays to the same outcome.

The world's constants come from ``params`` (a scenario file's keys, incl. the
latency and the perception-error bounds; the planner is told them). With
``noise="adversarial"`` and non-zero bounds the perception errors are search
variables too: for each of ``error_segments`` equal intervals, six values in [−1, 1] (the
errors of p_{x,l}, v_{x,l}, p_{x,f}, v_{x,f}, a_{x,l}, a_{x,f} in units of their
bounds, :class:`~safin.sim.perception.ScheduledErrors`), eight with ``with_p`` (P's
p_{x,P}, v_{x,P} last). A scenario file holds no error schedule: the worst scenarios'
schedules are in ``summary.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import SimConfig
from safin.io import run_metadata, write_json
from safin.planners.registry import make_planner
from safin.safety.own_leader import p_safe_gap
from safin.sim.behavior import Behavior
from safin.sim.perception import (
    CHANNELS,
    P_CHANNELS,
    Perception,
    ScheduledErrors,
    make_perception,
)
from safin.sim.rollout import rollout
from safin.sim.scenario import (
    CLASSES,
    ScenarioBatch,
    follower_accel_bounds,
    scenario_to_dict,
)
from safin.sim.state import TrafficState

__all__ = [
    "FalsifyConfig",
    "decode",
    "decode_errors",
    "falsify",
    "margins",
    "penalized_objective",
]


@dataclass(frozen=True, slots=True)
class FalsifyConfig:
    """Settings of ``safin falsify``.

    Attributes:
        planner: Planner under test (``mpc``, ``nn``, ``safin``, ...).
        assess: F assessment for ``safin``.
        budget: Total simulated scenarios.
        cls: Table 1 class whose ranges bound the initial state (1-4).
        dp: Override of the δp range [m].
        dp_f: Override of the δp_f range [m].
        v: Override of the initial-speed range [m/s].
        segments: Piecewise-constant segments of L's and F's accelerations.
        population: Initial CMA-ES population (doubled at each restart).
        sigma: Initial CMA-ES step size in the unit box.
        objective: ``geometric`` (collisions) or ``occupancy`` (the guarantee).
        top_k: Worst scenarios written as files.
        seed: Seed of the optimizer.
        a_y_evasion: Lateral limit of the evasion (docs/method.md §1) [m/s^2].
        with_p: Add an own-lane leader P to the search (module docstring).
        p_gap: Largest initial P gap above the smallest P-safe one [m].
        params: The world's constants by name, as (name, value) pairs.
        noise: Perception errors (:data:`~safin.sim.perception.NOISE_MODES`);
            ``adversarial`` makes them search variables.
        error_segments: Piecewise-constant segments of the adversarial errors.
    """

    planner: str = "safin"
    assess: str = "aggressive"
    budget: int = 100_000
    cls: int = 1
    dp: tuple[float, float] | None = None
    dp_f: tuple[float, float] | None = None
    v: tuple[float, float] | None = None
    segments: int = 10
    population: int = 256
    sigma: float = 0.3
    objective: str = "geometric"
    top_k: int = 5
    seed: int = 0
    a_y_evasion: float = 2.0
    with_p: bool = False
    p_gap: float = 30.0
    params: tuple[tuple[str, float], ...] = ()
    noise: str = "adversarial"
    error_segments: int = 2

    def __post_init__(self) -> None:
        from safin.sim.perception import NOISE_MODES

        if self.noise not in NOISE_MODES:
            raise ValueError(
                f"--noise: expected one of {', '.join(NOISE_MODES)}, got {self.noise!r}"
            )
        self.sim_config()  # validates the params
        if not 1 <= self.error_segments <= 100:
            raise ValueError(
                f"--error-segments: expected 1..100, got {self.error_segments}"
            )
        if self.budget <= 0:
            raise ValueError(f"--budget: must be positive, got {self.budget}")
        if self.cls not in CLASSES:
            raise ValueError(f"--class: expected 1-4, got {self.cls}")
        if self.segments < 1 or self.segments > 100:
            raise ValueError(f"--segments: expected 1..100, got {self.segments}")
        if self.population < 4:
            raise ValueError(f"--population: must be >= 4, got {self.population}")
        if self.objective not in ("geometric", "occupancy"):
            raise ValueError(
                f"--objective: expected geometric or occupancy, got {self.objective!r}"
            )
        if not 0 < self.sigma <= 1:
            raise ValueError(f"--sigma: expected (0, 1], got {self.sigma}")
        for name in ("dp", "dp_f", "v"):
            r = getattr(self, name)
            if r is not None and not (
                len(r) == 2 and all(math.isfinite(x) for x in r) and r[0] <= r[1]
            ):
                raise ValueError(
                    f"--{name.replace('_', '-')}: expected LO,HI with LO <= HI, got {r}"
                )
        if self.v is not None and self.v[0] < 0:
            raise ValueError(f"--v: speeds must be >= 0, got {self.v}")
        if self.top_k < 1:
            raise ValueError(f"--top-k: must be >= 1, got {self.top_k}")
        if not (math.isfinite(self.p_gap) and self.p_gap >= 0):
            raise ValueError(f"--p-gap: must be >= 0, got {self.p_gap}")

    def ranges(
        self,
    ) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """(δp, δp_f, v) ranges of the initial state."""
        spec = CLASSES[self.cls]
        return (self.dp or spec.dp, self.dp_f or spec.dp_f, self.v or spec.v)

    def sim_config(self) -> SimConfig:
        """The world: default settings, ``a_y_evasion``, then ``params``."""
        from safin.config import physics_from_overrides

        phys = dataclasses.replace(SimConfig().physics, a_y_evasion=self.a_y_evasion)
        return SimConfig(physics=physics_from_overrides(dict(self.params), phys))

    @property
    def searches_errors(self) -> bool:
        """Whether the perception errors are search variables."""
        p = self.sim_config().physics
        return self.noise == "adversarial" and (
            p.err_x > 0 or p.err_v > 0 or p.err_a > 0
        )

    @property
    def error_channels(self) -> tuple[str, ...]:
        """The searched error channels of each segment (P's two last with ``with_p``)."""
        return (*CHANNELS, *P_CHANNELS) if self.with_p else CHANNELS

    @property
    def dim(self) -> int:
        """Dimension of the search space."""
        n_ch = len(self.error_channels)
        extra = n_ch * self.error_segments if self.searches_errors else 0
        return 5 + 2 * self.segments + (2 + self.segments if self.with_p else 0) + extra

    @property
    def error_offset(self) -> int:
        """First column of the searched perception errors."""
        return 5 + 2 * self.segments + (2 + self.segments if self.with_p else 0)


def decode(z: np.ndarray, cfg: FalsifyConfig, sim: SimConfig) -> ScenarioBatch:
    """Map points of the unit box, (P, dim), to scenarios."""
    z = np.clip(z, 0.0, 1.0)
    (dp0, dp1), (df0, df1), (v0, v1) = cfg.ranges()
    phys = sim.physics

    def lin(u: np.ndarray, lo: float, hi: float) -> np.ndarray:
        return np.asarray(lo + u * (hi - lo), dtype=np.float64)

    p = z.shape[0]
    state = TrafficState(
        x=np.zeros(p),
        y=np.zeros(p),
        vx=lin(z[:, 2], v0, v1),
        vy=np.zeros(p),
        xl=lin(z[:, 0], dp0, dp1),
        vxl=lin(z[:, 3], v0, v1),
        xf=-lin(z[:, 1], df0, df1),
        vxf=lin(z[:, 4], v0, v1),
    )
    k = cfg.segments
    times = np.arange(k) * (sim.horizon / k)
    acc = lin(z[:, 5:], -phys.a_x_d, phys.a_x_a)  # P's 2 state columns unused here
    acc_f = lin(z[:, 5 + k : 5 + 2 * k], *follower_accel_bounds(phys))
    leader = Behavior.schedule([times] * p, list(acc[:, :k]))
    follower = Behavior.schedule([times] * p, list(acc_f))
    own = None
    if cfg.with_p:
        j = 5 + 2 * k
        vxp = lin(z[:, j], v0, v1)
        g0 = p_safe_gap(state.vx, vxp, phys)  # P-safe under the world's τ, errors
        xp = state.x + g0 + 2.0 * phys.tol + lin(z[:, j + 1], 0.0, cfg.p_gap)
        state = state.with_own_leader(xp, vxp)
        # P's segments end where the searched errors begin (error_offset)
        own = Behavior.schedule([times] * p, list(acc[:, 2 * k + 2 : 3 * k + 2]))
    return ScenarioBatch(
        state, leader, follower, sim, np.full(p, cfg.cls, dtype=np.int8), None, own
    )


def decode_errors(
    z: np.ndarray, cfg: FalsifyConfig, sim: SimConfig
) -> Perception | None:
    """The perception errors of points of the unit box (None: not searched).

    Adversarial: the points' error coordinates as a schedule; other modes: the
    seeded model of :func:`~safin.sim.perception.make_perception`.
    """
    if not cfg.searches_errors:
        return make_perception(cfg.noise, sim.physics, cfg.seed)
    m = cfg.error_segments
    n_ch = len(cfg.error_channels)
    u = (
        2.0 * np.clip(z[:, cfg.error_offset :], 0.0, 1.0) - 1.0
    )  # (P, n_ch m) in [-1, 1]
    return ScheduledErrors(sim.physics, u.reshape(z.shape[0], m, n_ch), sim.horizon)


def margins(
    sc: ScenarioBatch, planner: Any, perception: Perception | None = None
) -> tuple[np.ndarray, np.ndarray, Any]:
    """Smallest geometric and occupancy margins of each scenario over its run [m]."""
    res = rollout(planner, sc, record=True, perception=perception)
    tr = res.traj
    assert tr is not None
    ph = sc.cfg.physics
    st = tr.states
    lat = np.abs(st["y"] - ph.w_l) - ph.w_v  # (T+1, B)
    dl = np.abs(st["xl"] - st["x"])
    df = np.abs(st["x"] - st["xf"])
    geo = np.minimum(np.maximum(dl - ph.l_v, lat), np.maximum(df - ph.l_v, lat))
    occ_lat = ph.y_s - st["y"]
    occ = np.minimum(np.maximum(dl - ph.p_m, occ_lat), np.maximum(df - ph.p_m, occ_lat))
    if "xp" in st:  # the own-lane leader P, in the original lane (y = 0)
        hp = sc.state0.p_mask()[None, :]
        dp = np.abs(st["xp"] - st["x"])
        geo_p = np.maximum(dp - ph.l_v, np.abs(st["y"]) - ph.w_v)
        occ_p = np.maximum(dp - ph.p_m, st["y"] - (ph.w_l - ph.y_s))
        geo = np.where(hp, np.minimum(geo, geo_p), geo)
        occ = np.where(hp, np.minimum(occ, occ_p), occ)
    return geo.min(axis=0), occ.min(axis=0), res


CHECKPOINT = "checkpoint.npz"


def penalized_objective(z: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """CMA-ES objective of unbounded points: clipped margin plus a box penalty.

    The margin is taken at the point clipped into the unit box; the penalty is
    quadratic in the distance to the box (pycma's ``BoundPenalty`` idea). Clipping
    evaluates the box's faces and corners exactly, where an adversary's errors sit (the worst case of a monotone gap is a corner), and the
    penalty keeps the search mean from drifting off the box. Sampling stays
    unconstrained: rejection sampling near a face of a 40-dimensional box
    (``cmaes``'s own bound handling) spent more time than the simulations.
    """
    over = z - np.clip(z, 0.0, 1.0)
    return np.asarray(obj + np.sum(over * over, axis=1), dtype=np.float64)


def falsify(
    cfg: FalsifyConfig, out: Path | None = None, progress: bool = True
) -> dict[str, Any]:
    """Run the search; write the worst scenarios and ``summary.json`` into ``out``.

    Resumable: after every generation the search's whole state (optimizer, random
    generator, counters, worst points) goes to ``out/checkpoint.npz``; a later call
    with the same configuration continues from it, so a stopped million-simulation
    search loses at most one generation. The file is removed when the run ends.
    """
    from cmaes import CMA

    sim = cfg.sim_config()
    planner = make_planner(cfg.planner, sim.physics, assess=cfg.assess, dt=sim.dt)
    st: dict[str, Any] = {
        "config": dataclasses.asdict(cfg),
        "rng": np.random.default_rng(cfg.seed),
        "opt": None,
        "spent": 0,
        "restarts": 0,
        "generations": 0,
        "best": [],  # (objective, z in the box)
        "n_coll": 0,
        "n_occ": 0,
        "first_collision": None,
        "closest_geo": math.inf,
        "closest_occ": math.inf,
        "pop": cfg.population,
        "wall_before": 0.0,
    }
    ckpt = out / CHECKPOINT if out is not None else None
    if ckpt is not None and ckpt.exists():
        saved = _load_checkpoint(ckpt)
        if saved["config"] != _jsonable(st["config"]):
            raise ValueError(
                f"--out: {ckpt} is a checkpoint of another configuration; use "
                "another --out, or delete it"
            )
        st = saved
    t0 = time.perf_counter()
    bar: Any = None
    if progress:
        from safin.progress import progress_bar

        bar = progress_bar(total=cfg.budget, desc=f"falsify {cfg.planner}", unit="sim")
        bar.update(st["spent"])
    try:
        while st["spent"] < cfg.budget:
            if st["opt"] is None:
                rng = st["rng"]
                st["opt"] = CMA(
                    mean=rng.uniform(0.2, 0.8, cfg.dim),
                    sigma=cfg.sigma,
                    seed=int(rng.integers(2**31)),
                    population_size=st["pop"],
                )
            opt = st["opt"]
            while st["spent"] < cfg.budget and not opt.should_stop():
                n = min(opt.population_size, cfg.budget - st["spent"])
                zu = np.stack([opt.ask() for _ in range(opt.population_size)])
                zs = np.clip(zu, 0.0, 1.0)
                geo, occ, _ = margins(
                    decode(zs[:n], cfg, sim), planner, decode_errors(zs[:n], cfg, sim)
                )
                obj = geo if cfg.objective == "geometric" else occ
                st["spent"] += n
                st["generations"] += 1
                if st["first_collision"] is None and np.any(geo < 0):
                    st["first_collision"] = (
                        st["spent"] - n + int(np.argmax(geo < 0)) + 1
                    )
                st["n_coll"] += int(np.sum(geo < 0))
                st["n_occ"] += int(np.sum(occ < 0))
                st["closest_geo"] = min(st["closest_geo"], float(geo.min()))
                st["closest_occ"] = min(st["closest_occ"], float(occ.min()))
                best = st["best"]
                for i in np.argsort(obj)[: cfg.top_k]:
                    best.append((float(obj[i]), zs[i].copy()))
                st["best"] = sorted(best, key=lambda e: e[0])[: 4 * cfg.top_k]
                if bar is not None:
                    bar.update(n)
                    bar.set_postfix(
                        closest=f"{min(st['closest_geo'], st['closest_occ']):.3f}",
                        collisions=st["n_coll"],
                    )
                if n < opt.population_size:
                    break
                # CMA-ES needs the whole population told; values beyond n are not simulated.
                pen = penalized_objective(zu[:n], obj)
                opt.tell([(zu[i], float(pen[i])) for i in range(n)])
                if ckpt is not None:
                    _save_checkpoint(ckpt, st, time.perf_counter() - t0)
            st["restarts"] += 1
            if st["spent"] < cfg.budget:  # IPOP restart: doubled population
                st["pop"] = min(st["pop"] * 2, 8192)
                st["opt"] = None
    finally:
        if bar is not None:
            bar.close()
    wall = st["wall_before"] + time.perf_counter() - t0
    spent, restarts, generations = st["spent"], st["restarts"], st["generations"]
    best = st["best"]
    # Deduplicate the worst points and replay them as files.
    chosen: list[tuple[float, np.ndarray]] = []
    for v, z in best:
        if all(np.max(np.abs(z - c)) > 1e-3 for _, c in chosen):
            chosen.append((v, z))
        if len(chosen) == cfg.top_k:
            break
    z_w = np.stack([z for _, z in chosen])
    worst = decode(z_w, cfg, sim)
    geo_w, occ_w, res_w = margins(worst, planner, decode_errors(z_w, cfg, sim))
    files = []
    summary: dict[str, Any] = {
        "planner": cfg.planner,
        "assess": cfg.assess if cfg.planner == "safin" else None,
        "budget": cfg.budget,
        "with_p": cfg.with_p,
        "simulations": spent,
        "generations": generations,
        "restarts": restarts,
        "collisions_found": st["n_coll"],
        "simulations_to_first_collision": st["first_collision"],
        "occupancy_violations_found": st["n_occ"],
        "closest_geometric_margin_m": st["closest_geo"],
        "closest_occupancy_margin_m": st["closest_occ"],
        "params": dict(cfg.params),
        "noise": cfg.noise,
        "wall_s": round(wall, 1),
        "sims_per_s": round(spent / wall, 1) if wall > 0 else None,
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for i in range(worst.batch):
            name = f"worst-{i + 1}"
            d = scenario_to_dict(worst, i, name=f"falsify-{cfg.planner}-{name}")
            path = out / f"{name}.json"
            write_json(path, d)
            entry: dict[str, Any] = {}
            if cfg.searches_errors:
                m = cfg.error_segments
                u = 2.0 * np.clip(z_w[i, cfg.error_offset :], 0.0, 1.0) - 1.0
                n_ch = len(cfg.error_channels)
                entry["errors_in_bounds_units"] = {
                    "channels": list(cfg.error_channels),
                    "segments": u.reshape(m, n_ch).round(4).tolist(),
                }
            files.append(
                {
                    **entry,
                    "file": path.name,
                    "geometric_margin_m": float(geo_w[i]),
                    "occupancy_margin_m": float(occ_w[i]),
                    "collided": bool(res_w.outcome.collided[i]),
                    "collision_time": float(res_w.outcome.collision_time[i]),
                }
            )
        summary["worst"] = files
        summary["run"] = run_metadata("falsify", dataclasses.asdict(cfg))
        write_json(out / "summary.json", summary)
        if ckpt is not None and ckpt.exists():
            ckpt.unlink()
    return summary


def _jsonable(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples become lists)."""
    return json.loads(json.dumps(obj))


def _save_checkpoint(path: Path, st: dict[str, Any], wall: float) -> None:
    """Write the search state atomically as one ``.npz`` (no pickle).

    Arrays (and numpy scalars, with their dtype) are stored as arrays, everything
    else as JSON, so the state reads back bit for bit. The optimizer is saved
    attribute by attribute, its random generator included: ``cmaes``'s own
    pickling drops the generator and rebuilds the covariance from one triangle, so
    a search resumed from it would not continue the stopped one exactly.
    """
    import os

    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {}
    for key in ("config", "spent", "restarts", "generations", "n_coll", "n_occ",
                "first_collision", "closest_geo", "closest_occ", "pop"):  # fmt: skip
        meta[key] = st[key]
    meta["wall_before"] = st["wall_before"] + wall
    meta["rng"] = st["rng"].bit_generator.state
    arrays["best_obj"] = np.array([b[0] for b in st["best"]], dtype=np.float64)
    arrays["best_z"] = np.array([b[1] for b in st["best"]], dtype=np.float64)
    opt_meta: dict[str, Any] | None = None
    if st["opt"] is not None:
        opt_meta = {}
        for name, value in st["opt"].__dict__.items():
            if isinstance(value, np.random.RandomState):
                kind, keys, pos, has_gauss, gauss = value.get_state()
                arrays["rs_keys"] = np.asarray(keys)
                opt_meta[name] = {"random_state": [kind, pos, has_gauss, gauss]}
            elif isinstance(value, np.ndarray | np.generic):
                arrays[f"opt.{name}"] = np.asarray(value)
            else:
                opt_meta[name] = value
    meta["opt"] = opt_meta
    arrays["meta"] = np.array(json.dumps(meta))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        np.savez(fh, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, path)


def _load_checkpoint(path: Path) -> dict[str, Any]:
    """The search state written by :func:`_save_checkpoint`."""
    from cmaes import CMA

    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(
            f"--out: {path}: unreadable checkpoint ({e}); delete it or use --force"
        ) from e
    st: dict[str, Any] = {k: v for k, v in meta.items() if k not in ("rng", "opt")}
    rng = np.random.default_rng()
    rng.bit_generator.state = meta["rng"]
    st["rng"] = rng
    st["best"] = [
        (float(v), z.copy())
        for v, z in zip(arrays["best_obj"], arrays["best_z"], strict=True)
    ]
    st["opt"] = None
    if meta["opt"] is not None:
        opt = CMA.__new__(CMA)
        for name, value in meta["opt"].items():
            if isinstance(value, dict) and "random_state" in value:
                kind, pos, has_gauss, gauss = value["random_state"]
                rs = np.random.RandomState()
                rs.set_state((kind, arrays["rs_keys"], pos, has_gauss, gauss))
                value = rs
            setattr(opt, name, value)
        for key, arr in arrays.items():
            if key.startswith("opt."):
                setattr(opt, key[4:], arr[()] if arr.ndim == 0 else arr)
        st["opt"] = opt
    return st
