"""Independent collision check of exported runs with the CommonRoad drivability checker.

Runs in the CommonRoad venv (``commonroad-io`` pins protobuf 3.20, which clashes with
the main environment), as

    .venv-commonroad/bin/python -m safin.experiments.realworld.checker DIR

where DIR holds the CommonRoad files and ``manifest.json`` written by
:mod:`safin.experiments.realworld.export`. Each file is read by commonroad-io's
``CommonRoadFileReader``; the ego obstacle and every other obstacle become
time-variant collision objects of oriented boxes (the initial states, which
commonroad-io keeps out of the predictions, as static boxes)
(``commonroad_dc.collision.collision_detection.pycrcc_collision_dispatch.create_collision_object``),
and the ego is checked against each obstacle at every common time step. The result,
``DIR/checker.json``, maps each file to ``collided``, the first ``collision_step``
and the ``collided_with`` obstacle ids at that step. Nothing of safin's own
collision code is used.

With ``--crime GLOB`` the runs whose file names match GLOB also get criticality
measures from ``commonroad-crime`` (the ego's minimum time-to-collision and time
headway) for cross-checking safin's own (about 20 s a file).
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import os
import sys
import warnings
from pathlib import Path
from typing import Any

__all__ = ["check_dir", "check_file", "main"]


def _open(path: Path, *, lanelet_assignment: bool = False) -> Any:
    """The scenario of a file, read by commonroad-io.

    Its warnings are silenced: protobuf deprecations, and the exported runs' names
    are not CommonRoad benchmark ids.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from commonroad.common.file_reader import CommonRoadFileReader

        scenario, _ = CommonRoadFileReader(str(path)).open(
            lanelet_assignment=lanelet_assignment
        )
    return scenario


def check_file(path: Path, ego_id: int) -> dict[str, Any]:
    """Drivability-checker verdict for one exported run."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from commonroad_dc.collision.collision_detection.pycrcc_collision_dispatch import (
            create_collision_object,
        )

    scenario = _open(path)
    ego = scenario.obstacle_by_id(ego_id)
    # commonroad-io keeps the initial state (step 0) out of the prediction, so the
    # time-variant objects start one step after it; that step is checked on the
    # initial shapes.
    ego_co = create_collision_object(ego.prediction)
    ego_0 = create_collision_object(ego.occupancy_at_time(0).shape)
    first: int | None = None
    whom: list[int] = []
    for obs in scenario.dynamic_obstacles:
        if obs.obstacle_id == ego_id:
            continue
        k_hit: int | None = None
        k0 = int(obs.initial_state.time_step)
        ego_k0 = ego_0 if k0 == 0 else ego_co.obstacle_at_time(k0)
        if ego_k0 is not None:
            occ = obs.occupancy_at_time(k0)
            if ego_k0.collide(create_collision_object(occ.shape)):
                k_hit = k0
        if k_hit is None and obs.prediction is not None:
            co = create_collision_object(obs.prediction)
            if ego_co.collide(co):
                lo = max(ego_co.time_start_idx(), co.time_start_idx())
                hi = min(ego_co.time_end_idx(), co.time_end_idx())
                for k in range(lo, hi + 1):
                    a, b = ego_co.obstacle_at_time(k), co.obstacle_at_time(k)
                    if a is not None and b is not None and a.collide(b):
                        k_hit = k
                        break
        if k_hit is None:
            continue
        if first is None or k_hit < first:
            first, whom = k_hit, [obs.obstacle_id]
        elif k_hit == first:
            whom.append(obs.obstacle_id)
    return {
        "collided": first is not None,
        "collision_step": -1 if first is None else first,
        "collided_with": sorted(whom),
    }


def crime_measures(path: Path, ego_id: int) -> dict[str, float]:
    """Minimum TTC and THW of the ego by commonroad-crime (inf when never defined).

    CriMe's TTC is the constant-acceleration time to collision of the ego with a
    vehicle ahead in the ego's lanelet; its THW the time the ego needs to reach the
    position of that vehicle's rear. Both take the ego as the rear vehicle.
    """
    from commonroad_crime.data_structure.configuration import CriMeConfiguration
    from commonroad_crime.measure import THW, TTC

    scenario = _open(path, lanelet_assignment=True)
    cfg = CriMeConfiguration()
    cfg.update(ego_id=ego_id, sce=scenario)
    ego = scenario.obstacle_by_id(ego_id)
    t_end = ego.prediction.final_time_step
    out: dict[str, float] = {"crime_min_ttc": math.inf, "crime_min_thw": math.inf}
    for name, cls in (("crime_min_ttc", TTC), ("crime_min_thw", THW)):
        ev = cls(cfg)
        for other in scenario.dynamic_obstacles:
            if other.obstacle_id == ego_id:
                continue
            for k in range(t_end + 1):
                try:
                    v = float(ev.compute(other.obstacle_id, k, verbose=False))
                except Exception:  # noqa: BLE001, S112 - CriMe raises where undefined
                    continue
                if math.isfinite(v) and v >= 0:
                    out[name] = min(out[name], v)
    return out


def _check_entry(d: Path, entry: dict[str, Any], crime: str | None) -> dict[str, Any]:
    r = check_file(d / entry["file"], int(entry["ego_id"]))
    if crime is not None and fnmatch.fnmatch(entry["file"], crime):
        r.update(crime_measures(d / entry["file"], int(entry["ego_id"])))
    return r


def check_dir(
    d: Path, *, crime: str | None = None, jobs: int | None = None
) -> dict[str, Any]:
    """Check every file of ``d/manifest.json``; writes and returns ``d/checker.json``.

    Args:
        d: Folder of exported runs.
        crime: Also compute commonroad-crime's measures for the files whose names
            match this glob pattern (about 20 s a file); None: for none.
        jobs: Worker processes (default: one per core).
    """
    manifest = json.loads((d / "manifest.json").read_text())
    entries = manifest["runs"]
    jobs = max(1, min(jobs or (os.cpu_count() or 1), len(entries)))
    results: dict[str, Any] = {}
    if jobs == 1:
        for entry in entries:
            results[entry["file"]] = _check_entry(d, entry, crime)
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futs = [pool.submit(_check_entry, d, e, crime) for e in entries]
            for entry, fut in zip(entries, futs, strict=True):
                results[entry["file"]] = fut.result()
    from importlib.metadata import version

    out = {
        "checker": "commonroad-drivability-checker",
        "version": version("commonroad-drivability-checker"),
        "commonroad_io": version("commonroad-io"),
        "runs": results,
    }
    tmp = d / "checker.json.tmp"
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(d / "checker.json")
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m safin.experiments.realworld.checker DIR [--crime]``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir")
    p.add_argument("--jobs", type=int, default=None, help="processes (default: cores)")
    p.add_argument(
        "--crime",
        default=None,
        metavar="GLOB",
        help="also compute commonroad-crime's TTC and THW for the files matching GLOB",
    )
    a = p.parse_args(argv)
    d = Path(a.dir)
    if not (d / "manifest.json").is_file():
        print(f"dir: no manifest.json in {d}", file=sys.stderr)
        return 2
    out = check_dir(d, crime=a.crime, jobs=a.jobs)
    n = sum(r["collided"] for r in out["runs"].values())
    print(f"{len(out['runs'])} runs checked, {n} collided")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
