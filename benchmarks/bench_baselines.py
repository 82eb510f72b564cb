"""Cost of the comparison methods and of the clairvoyant ceiling.

python benchmarks/bench_baselines.py [--n 200000] [--classes 4] [--ceiling-n 2000]

Times one Table 1 class per method (rss, mobil, cbf; the ``safin`` planner for
reference) on one core, with the rollout Table 1 uses (chunks of 10,000), the numpy RSS
formulas against ad-rss per constellation, and the ceiling search on a subsample.
Targets: <= 5 min per 200,000-scenario class and method, <= 30 min for the ceiling's
subsample of a class.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from safin.config import Physics
from safin.experiments.ceiling import CeilingConfig, search
from safin.planners.registry import make_planner
from safin.safety.rss import rss_params, safe_longitudinal_distance
from safin.sim.rollout import rollout
from safin.sim.scenario import sample_class


def bench_method(name: str, cls: int, n: int) -> tuple[float, float]:
    sc = sample_class(cls, n, 0)
    pl = make_planner(name, sc.cfg.physics)
    t = time.perf_counter()
    res = rollout(pl, sc, record=False, chunk_size=10_000)
    return time.perf_counter() - t, float(res.outcome.success.mean())


def bench_rss_formulas(n: int = 20_000) -> tuple[float, float]:
    """Seconds per constellation: numpy formulas, and ad-rss (if installed)."""
    rng = np.random.default_rng(0)
    vf, vl = rng.uniform(0, 40, n), rng.uniform(0, 40, n)
    p = rss_params(Physics(), 0.1)
    t = time.perf_counter()
    for _ in range(20):
        safe_longitudinal_distance(vf, vl, p)
    t_np = (time.perf_counter() - t) / (20 * n)
    try:
        from safin.safety.rss import adrss_safe_distances

        m = 2000
        t = time.perf_counter()
        adrss_safe_distances(vf[:m], vl[:m], np.zeros(m), np.zeros(m), p)
        t_lib = (time.perf_counter() - t) / m
    except ImportError:
        t_lib = float("nan")
    return t_np, t_lib


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200_000)
    ap.add_argument("--classes", default="4", help="comma-separated, e.g. 1,2,3,4,5")
    ap.add_argument("--ceiling-n", type=int, default=2000, help="0: skip the ceiling")
    ap.add_argument("--methods", default="rss,mobil,cbf,safin")
    a = ap.parse_args()
    t_np, t_lib = bench_rss_formulas()
    print(
        f"RSS safe distance: numpy {1e9 * t_np:.1f} ns, ad-rss {1e6 * t_lib:.1f} us "
        "per constellation"
    )
    for cls in (int(c) for c in a.classes.split(",")):
        for m in a.methods.split(","):
            dt, succ = bench_method(m, cls, a.n)
            print(
                f"{m}: class {cls}, {a.n} scenarios in {dt:.1f} s "
                f"({a.n / dt:,.0f} scenarios/s), success {100 * succ:.2f} %",
                flush=True,
            )
        if a.ceiling_n <= 0:
            continue
        sc = sample_class(cls, a.ceiling_n, 0)
        t = time.perf_counter()
        solved, *_ = search(sc, CeilingConfig(n=a.ceiling_n))
        dt = time.perf_counter() - t
        print(
            f"ceiling: class {cls}, {a.ceiling_n} scenarios in {dt:.1f} s, "
            f"solved {100 * solved.mean():.2f} %"
        )


if __name__ == "__main__":
    main()
