"""Benchmark of ``safin`` in a world with reaction latency and perception errors.

Run: ``python benchmarks/bench_robust.py [--n 200000] [--class 4] [--jobs 2]
[--params JSON] [--noise uniform]``.

1. One Table 1 class of ``--n`` scenarios under ``safin`` (learned assessment) told
   the world's latency and error bounds (default τ = 0.2 s, err_x = err_v = 0.5),
   through the Table 1 machinery (chunks over ``--jobs`` processes): wall time, and
   the CPU time of all workers; the same for the ideal world for comparison.
2. One state on its own (B = 1): the robust verdict
   (:func:`~safin.safety.robust.robust_safe_evasion`) and one full step of the
   robust supervisor (observer, prediction through the committed commands, robust
   assessment, candidates): median latency.

CPU times are process times, robust on a shared machine; wall times are not.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from safin.config import Physics
from safin.experiments.table1 import Table1Config, run_table1
from safin.planners.registry import make_planner
from safin.safety.robust import robust_safe_evasion
from safin.sim.state import Observation, TrafficState


def one_class(
    n: int, cls: int, jobs: int, params: dict[str, float], noise: str
) -> None:
    for label, p in (("ideal world", {}), ("world " + json.dumps(params), params)):
        cfg = Table1Config(
            n=n, classes=(cls,), methods=("safin",), jobs=jobs,
            params=tuple(sorted(p.items())), noise=noise,
        )  # fmt: skip
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            (row,) = run_table1(cfg, Path(d), progress=False)
            wall = time.perf_counter() - t0
        print(
            f"class {cls}, {n:,} scenarios, safin, {label}: wall {wall:.1f} s on "
            f"{jobs} processes (workers' CPU {row['compute_s']:.1f} s); success "
            f"{100 * row['success_rate']:.2f} %, collisions "
            f"{round(row['collision_rate'] * n)}"
        )


def single_state(params: dict[str, float], reps: int = 2000) -> None:
    phys = dataclasses.replace(Physics(), **params)
    s = TrafficState.from_arrays(
        x=0.0, y=1.5, vx=28.0, vy=0.4, xl=22.0, vxl=26.0, xf=-18.0, vxf=29.0
    )
    n = phys.latency_steps(0.1)
    cax, cay = np.full((1, n), 0.5), np.full((1, n), 0.3)

    def verdict() -> None:
        robust_safe_evasion(s, True, phys, committed_ax=cax, committed_ay=cay)

    sup = make_planner("safin", phys, assess="learned")
    sup.reset(1)
    obs = Observation(
        s, 0.0, np.array([0.2]), np.array([0.0]), np.array([1], dtype=np.int8)
    )

    def step() -> None:
        sup(obs)

    from safin.planners.basic import FeedbackLaneChange
    from safin.safety.robust import RobustSupervisor
    from safin.safety.supervisor import Supervisor

    plain = Supervisor(FeedbackLaneChange(Physics()), Physics())
    plain.reset(1)
    rob = RobustSupervisor(FeedbackLaneChange(phys), phys)
    rob.reset(1)

    cases = (
        ("robust verdict (robust_safe_evasion)", verdict),
        ("plain supervisor step, feedback planner, F aggressive", lambda: plain(obs)),
        ("robust supervisor step, feedback planner, F aggressive", lambda: rob(obs)),
        ("robust safin step (NN planner, learned robust assessment)", step),
    )
    for name, fn in cases:
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        print(
            f"one state, {name}: median {1e6 * statistics.median(times):.0f} µs, "
            f"best {1e6 * min(times):.0f} µs ({reps} calls)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200_000)
    ap.add_argument("--class", dest="cls", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--params", default='{"latency": 0.2, "err_x": 0.5, "err_v": 0.5}')
    ap.add_argument("--noise", default="uniform")
    ap.add_argument("--skip-class", action="store_true", help="single state only")
    a = ap.parse_args()
    params = json.loads(a.params)
    single_state(params)
    if not a.skip_class:
        one_class(a.n, a.cls, a.jobs, params, a.noise)


if __name__ == "__main__":
    main()
