"""Simulator throughput: the batched rollout against a per-scenario Python loop.

Simulates one full Table 1 class (200,000 scenarios x 100 steps) with the lane-keep
planner and IDM followers, and in the same run the plain scalar reference
(safin.sim.reference) on a subset; prints scenario-steps/s of both and their ratio
(medians of repeats).

    python benchmarks/bench_sim.py [--n 200000] [--ref-n 300] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from safin.planners.basic import LaneKeep
from safin.sim.reference import simulate_scalar
from safin.sim.rollout import rollout
from safin.sim.scenario import sample_class
from safin.sim.state import STATE_FIELDS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200_000)
    ap.add_argument("--ref-n", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=32_768)
    a = ap.parse_args()
    sc = sample_class(1, a.n, seed=0)
    steps = sc.cfg.n_steps
    times = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        rollout(LaneKeep(), sc, record=False, chunk_size=a.chunk)
        times.append(time.perf_counter() - t0)
    t_batch = statistics.median(times)
    lk = LaneKeep()

    def policy(s: tuple[float, ...]) -> tuple[float, float]:
        ay = min(max(-lk.k_p * s[1] - lk.k_d * s[3], -lk.a_y_max), lk.a_y_max)
        return 0.0, ay

    ref_times = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        for i in range(a.ref_n):
            st = tuple(float(getattr(sc.state0, f)[i]) for f in STATE_FIELDS)
            simulate_scalar(
                st,
                float(sc.leader.sched_a[i, 0]),
                int(sc.follower.mode[i]),  # type: ignore[arg-type]
                float(sc.follower.h_s[i]),
                float(sc.follower.t_g[i]),
                policy,
                sc.cfg,
            )
        ref_times.append(time.perf_counter() - t0)
    t_ref = statistics.median(ref_times)
    batch_rate = a.n * steps / t_batch
    ref_rate = a.ref_n * steps / t_ref
    print(
        f"batched rollout : {a.n} scenarios x {steps} steps in {t_batch:.2f} s "
        f"(median of {a.repeats}) = {batch_rate / 1e6:.2f} M scenario-steps/s"
    )
    print(
        f"python loop     : {a.ref_n} scenarios x {steps} steps in {t_ref:.2f} s "
        f"= {ref_rate / 1e6:.3f} M scenario-steps/s"
    )
    print(f"ratio           : {batch_rate / ref_rate:.0f}x")
    print(
        f"numpy {np.__version__}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}"
    )


if __name__ == "__main__":
    main()
