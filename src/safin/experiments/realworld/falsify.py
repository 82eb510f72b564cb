"""Real-world-seeded falsification: CMA-ES over perturbations of the recorded L and F.

``safin falsify --realworld DIR`` runs the search of :mod:`safin.experiments.falsify`
around every recorded lane change instead of over a Table 1 class: the traffic is
the recording (every other vehicle replays its log), and the search space is a
bounded perturbation of L's and F's recorded accelerations, piecewise constant on
``segments`` equal parts of the window, each in [−δ, δ] (``perturbation`` δ, default
2 m/s²), the sum clipped to the paper's [−a_{x,d}, a_{x,a}] = [−6, 4] m/s²
(:func:`safin.experiments.realworld.modes.perturbed_world`). The objective is the
smallest oriented-box separation margin between E and any vehicle over the run
(:func:`safin.experiments.realworld.sim.obb_margin`; negative: collision). The budget
is split equally over the events; each event's search restarts CMA-ES with a
doubled population (IPOP) when it stalls. The worst run of every event is exported
as a CommonRoad file, and so is its deepest at-fault run (nuPlan's rule,
:func:`safin.experiments.realworld.sim.at_fault`) where the search found one: the
run to replay when a collision is the planner's doing. Each event's result is written as it finishes
(``out/events/NAME.json``), so an interrupted search resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safin.experiments.falsify import penalized_objective
from safin.experiments.realworld.events import extract_events
from safin.experiments.realworld.export import write_run
from safin.experiments.realworld.modes import (
    FOLLOWER_CHOICES,
    EventSetup,
    event_setup,
    perturbed_world,
)
from safin.experiments.realworld.sim import (
    COLLISION_TYPES,
    RunTrace,
    World,
    at_fault,
    collision_type,
    ego_in_one_lane,
    simulate,
)
from safin.io import run_metadata, write_json
from safin.planners.registry import make_planner

__all__ = ["RealworldFalsifyConfig", "falsify_realworld"]


@dataclass(frozen=True, slots=True)
class RealworldFalsifyConfig:
    """Settings of ``safin falsify --realworld``.

    Attributes:
        planner: Planner under test.
        assess: F assessment for ``safin``.
        budget: Total simulations, split over the events.
        segments: Piecewise-constant segments of each perturbation.
        perturbation: Bound δ of the perturbations [m/s²].
        population: Initial CMA-ES population.
        sigma: Initial CMA-ES step size in the unit box.
        seed: Seed of the optimizer.
        others: How the vehicles other than L and F drive: ``replay`` (their
            recordings, non-reactive) or ``reactive`` (their fitted IDM, nuPlan's
            reactive agents).
        follower: How F drives: ``recorded`` (its recorded acceleration plus the
            perturbation, never reacting to E) or ``reactive`` (its fitted IDM,
            E included once E is ahead in its lane, plus the perturbation:
            :func:`~safin.experiments.realworld.modes.perturbed_world`).
    """

    planner: str = "safin"
    assess: str = "aggressive"
    budget: int = 100_000
    segments: int = 5
    perturbation: float = 2.0
    population: int = 128
    sigma: float = 0.3
    seed: int = 0
    others: str = "replay"
    follower: str = "recorded"

    def __post_init__(self) -> None:
        if self.follower not in FOLLOWER_CHOICES:
            raise ValueError(
                f"--follower: expected one of {', '.join(FOLLOWER_CHOICES)}, "
                f"got {self.follower!r}"
            )
        if self.others not in ("replay", "reactive"):
            raise ValueError(
                f"--others: expected replay or reactive, got {self.others!r}"
            )
        if self.budget <= 0:
            raise ValueError(f"--budget: must be positive, got {self.budget}")
        if not 1 <= self.segments <= 100:
            raise ValueError(f"--segments: expected 1..100, got {self.segments}")
        if not (math.isfinite(self.perturbation) and 0 < self.perturbation <= 10):
            raise ValueError(
                f"--perturbation: expected (0, 10] m/s^2, got {self.perturbation}"
            )
        if self.population < 4:
            raise ValueError(f"--population: must be >= 4, got {self.population}")
        if not 0 < self.sigma <= 1:
            raise ValueError(f"--sigma: expected (0, 1], got {self.sigma}")


def _run(
    s: EventSetup, planner: Any, cfg: RealworldFalsifyConfig, zs: np.ndarray
) -> tuple[np.ndarray, World, RunTrace]:
    """Simulate the unit-box points ``zs`` (P, 2K); returns each run's margin [m]."""
    d = (2.0 * np.clip(zs, 0.0, 1.0) - 1.0) * cfg.perturbation
    w = perturbed_world(
        s, d.reshape(zs.shape[0], 2, cfg.segments), cfg.others, cfg.follower
    )
    tr = simulate(planner, w, record_info=False)
    # Steps up to and including the collision (alive before the step).
    was_alive = np.vstack([np.ones((1, w.batch), dtype=bool), tr.alive[:-1]])
    m = np.where(was_alive, tr.margin.min(axis=2), np.inf).min(axis=0)
    return m, w, tr


def _perturbation(cfg: RealworldFalsifyConfig, z: np.ndarray) -> list[list[float]]:
    """The (2, segments) accelerations [m/s²] that the unit-box point ``z`` adds.

    Unrounded (JSON keeps a float exactly): a run on the edge of a collision can end
    otherwise when its perturbation moves by 1e-4 m/s².
    """
    d = (2.0 * z - 1.0) * cfg.perturbation
    rows: list[list[float]] = d.reshape(2, cfg.segments).tolist()
    return rows


@dataclass
class _Tally:
    """What one event's search has found so far (mutable, one per event).

    ``best_*``: the run of the smallest margin; ``fault_*``: the at-fault run of the
    smallest margin (``fault_z`` None while there is none). ``z`` are unit-box points.
    """

    roles: Sequence[str]
    dim: int
    collisions: int = 0
    at_fault: int = 0
    whom: dict[str, int] = field(default_factory=dict)
    kinds: dict[str, int] = field(default_factory=dict)
    fault_kinds: dict[str, int] = field(default_factory=dict)
    fault_in_lane: int = 0
    best_v: float = math.inf
    best_z: np.ndarray = field(init=False)
    fault_v: float = math.inf
    fault_z: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.best_z = np.full(self.dim, 0.5)

    def add(self, zs: np.ndarray, m: np.ndarray, w: World, tr: RunTrace) -> None:
        """Count the runs ``zs`` (their margins ``m``) by whom and type (nuPlan's)."""
        self.collisions += int(tr.collided.sum())
        types = collision_type(w, tr)
        for c in types[tr.collided]:
            name = COLLISION_TYPES[int(c)]
            self.kinds[name] = self.kinds.get(name, 0) + 1
        for r in tr.collided_row[tr.collided]:
            role = self.roles[int(r)]
            self.whom[role] = self.whom.get(role, 0) + 1
        fault = at_fault(w, tr, types)
        self.at_fault += int(fault.sum())
        for c in types[fault]:
            name = COLLISION_TYPES[int(c)]
            self.fault_kinds[name] = self.fault_kinds.get(name, 0) + 1
        self.fault_in_lane += int((fault & ego_in_one_lane(w, tr)).sum())
        i = int(np.argmin(m))
        if m[i] < self.best_v:
            self.best_v, self.best_z = float(m[i]), zs[i].copy()
        if fault.any():
            j = int(np.argmin(np.where(fault, m, np.inf)))
            if m[j] < self.fault_v:
                self.fault_v, self.fault_z = float(m[j]), zs[j].copy()


def falsify_realworld(
    data: Path, cfg: RealworldFalsifyConfig, out: Path | None, progress: bool = True
) -> dict[str, Any]:
    """Run the search on every event of ``data``; write ``summary.json`` and files."""
    from cmaes import CMA

    if not data.is_dir():
        raise ValueError(f"--realworld: {data} is not a directory")
    events = extract_events(data)
    if not events:
        raise ValueError(f"--realworld: no lane-change events found in {data}")
    rng = np.random.default_rng(cfg.seed)
    per_event = [cfg.budget // len(events)] * len(events)
    per_event[-1] += cfg.budget - sum(per_event)
    dim = 2 * cfg.segments
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=cfg.budget,
            desc=f"falsify {cfg.planner} (real world)",
            unit="sim",
            dynamic_ncols=True,
        )
    t0 = time.perf_counter()
    results = []
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    done_dir = out / "events" if out is not None else None
    if done_dir is not None:
        done_dir.mkdir(parents=True, exist_ok=True)
    key = dataclasses.asdict(cfg)
    try:
        for ev, budget in zip(events, per_event, strict=True):
            part = done_dir / f"{ev.name}.json" if done_dir is not None else None
            if part is not None and part.is_file():
                prev = json.loads(part.read_text())
                if prev.get("config") == key and prev.get("simulations") == budget:
                    results.append(prev)  # resumed: this event was searched already
                    if bar is not None:
                        bar.update(budget)
                    continue
            s = event_setup(ev)
            planner = make_planner(cfg.planner, s.phys, assess=cfg.assess, dt=s.dt)

            run = functools.partial(_run, s, planner, cfg)
            spent, gens = 0, 0
            tally = _Tally(s.traffic.roles, dim)
            first: int | None = None
            pop = cfg.population
            # The unperturbed recording first (z = 0.5: no perturbation).
            z0 = np.full((1, dim), 0.5)
            m0, w0, tr0 = run(z0)
            spent += 1
            tally.add(z0, m0, w0, tr0)
            while spent < budget:
                opt = CMA(
                    mean=rng.uniform(0.3, 0.7, dim),
                    sigma=cfg.sigma,
                    seed=int(rng.integers(2**31)),
                    population_size=pop,
                )
                while spent < budget and not opt.should_stop():
                    # unbounded samples, evaluated clipped into the box (penalized_objective)
                    zu = np.stack([opt.ask() for _ in range(opt.population_size)])
                    zs = np.clip(zu, 0.0, 1.0)
                    n = min(zs.shape[0], budget - spent)
                    m, w_, tr = run(zs[:n])
                    if first is None and tr.collided.any():
                        first = spent + int(np.argmax(tr.collided)) + 1
                    spent += n
                    gens += 1
                    tally.add(zs[:n], m, w_, tr)
                    if bar is not None:
                        bar.update(n)
                        bar.set_postfix(
                            event=ev.name[-12:],
                            closest=f"{tally.best_v:.3f}",
                            collisions=tally.collisions,
                        )
                    if n < zs.shape[0]:
                        break
                    pen = penalized_objective(zu[:n], m)
                    opt.tell([(zu[j], float(pen[j])) for j in range(n)])
                pop = min(2 * pop, 4096)
            entry: dict[str, Any] = {
                "event": ev.name,
                "simulations": spent,
                "generations": gens,
                "collisions_found": tally.collisions,
                "at_fault_collisions": tally.at_fault,
                "collided_with": tally.whom,
                "collision_types": tally.kinds,
                "at_fault_types": tally.fault_kinds,
                "at_fault_ego_in_lane": tally.fault_in_lane,
                "recorded_collides": bool(tr0.collided[0]),
                "simulations_to_first_collision": first,
                "closest_margin_m": tally.best_v,
                "recorded_margin_m": float(m0[0]),
                "worst_perturbation": _perturbation(cfg, tally.best_z),
                "at_fault_margin_m": tally.fault_v
                if tally.fault_z is not None
                else None,
                "at_fault_perturbation": (
                    _perturbation(cfg, tally.fault_z)
                    if tally.fault_z is not None
                    else None
                ),
            }
            if out is not None:
                _, w, tr = run(tally.best_z[None, :])
                write_run(out, w, tr, 0, f"worst-{ev.name}")
                entry["worst_file"] = f"worst-{ev.name}.xml"
                entry["worst_collided"] = bool(tr.collided[0])
                if tally.fault_z is not None:
                    _, w, tr = run(tally.fault_z[None, :])
                    write_run(out, w, tr, 0, f"at-fault-{ev.name}")
                    entry["at_fault_file"] = f"at-fault-{ev.name}.xml"
                    # run alone, not in the search's batch: a network's float32
                    # products can round differently with the batch size
                    entry["at_fault_replayed"] = bool(at_fault(w, tr)[0])
            entry["config"] = key
            if part is not None:
                write_json(part, entry)
            results.append(entry)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    summary: dict[str, Any] = {
        "planner": cfg.planner,
        "others": cfg.others,
        "follower": cfg.follower,
        "assess": cfg.assess if cfg.planner.startswith("safin") else None,
        "budget": cfg.budget,
        "simulations": sum(r["simulations"] for r in results),
        "collisions_found": sum(r["collisions_found"] for r in results),
        "at_fault_collisions": sum(r["at_fault_collisions"] for r in results),
        "collided_with": {
            k: sum(r["collided_with"].get(k, 0) for r in results)
            for k in sorted({k for r in results for k in r["collided_with"]})
        },
        "collision_types": {
            k: sum(r.get("collision_types", {}).get(k, 0) for r in results)
            for k in COLLISION_TYPES
            if any(k in r.get("collision_types", {}) for r in results)
        },
        "at_fault_types": {
            k: sum(r.get("at_fault_types", {}).get(k, 0) for r in results)
            for k in COLLISION_TYPES
            if any(k in r.get("at_fault_types", {}) for r in results)
        },
        "at_fault_ego_in_lane": sum(r.get("at_fault_ego_in_lane", 0) for r in results),
        "events_with_collisions": sum(r["collisions_found"] > 0 for r in results),
        "closest_margin_m": min(r["closest_margin_m"] for r in results),
        "wall_s": round(wall, 1),
        "events": results,
    }
    if out is not None:
        summary["run"] = run_metadata(
            "falsify --realworld", {"data": str(data), **dataclasses.asdict(cfg)}
        )
        write_json(out / "summary.json", summary)
    return summary
