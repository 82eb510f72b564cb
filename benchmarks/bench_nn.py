"""Throughput of numpy inference: both planners + the assessor on a batch of states.

Usage: python benchmarks/bench_nn.py [--n 200000] [--repeat 7] [--threads 2]

Uses the shipped weights where present and random weights of the shapes of docs/method.md §3
otherwise (speed does not depend on the values). Prints observations per second for
(a) the full path from an Observation (feature extraction, float64 -> float32, three
networks, float64 outputs) and (b) the networks alone on prepared float32 features.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time

import numpy as np

from safin.planners.neural import (
    MLP,
    AssessorNet,
    NNPlanner,
    assessor_features,
    shipped_assessor,
    shipped_planner,
)
from safin.sim.state import Observation, TrafficState


def random_mlp(rng: np.random.Generator, sizes: tuple[int, ...]) -> MLP:
    ws = [
        rng.standard_normal((o, i)) / np.sqrt(i) for i, o in itertools.pairwise(sizes)
    ]
    bs = [0.1 * rng.standard_normal(o) for o in sizes[1:]]
    n_in, n_out = sizes[0], sizes[-1]
    return MLP(ws, bs, np.zeros(n_in), np.ones(n_in), np.zeros(n_out), np.ones(n_out))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads is not None:  # the Observation path reads the default from here
        os.environ["SAFIN_NN_THREADS"] = str(args.threads)
    rng = np.random.default_rng(0)
    try:
        planner = shipped_planner()
        src_p = "shipped"
    except ValueError:
        planner = NNPlanner(
            random_mlp(rng, (7, 64, 64, 64, 1)), random_mlp(rng, (7, 64, 64, 64, 1))
        )  # the paper's seven inputs
        src_p = "random (not shipped yet)"
    try:
        assessor = shipped_assessor()
        src_a = "shipped"
    except ValueError:
        assessor = AssessorNet(random_mlp(rng, (5, 64, 64, 2)))
        src_a = "random"
    n = args.n
    s = TrafficState.from_arrays(
        x=np.zeros(n),
        y=rng.uniform(0, 3.5, n),
        vx=rng.uniform(20, 40, n),
        vy=rng.uniform(-1, 1, n),
        xl=rng.uniform(5, 40, n),
        vxl=rng.uniform(20, 40, n),
        xf=-rng.uniform(5, 40, n),
        vxf=rng.uniform(20, 40, n),
    )
    al = rng.uniform(-6, 4, n)
    obs = Observation(s, 0.0, np.zeros(n), al, np.zeros(n, np.int8))
    f_in = np.ascontiguousarray(planner.features(obs), dtype=np.float32)
    f5 = np.ascontiguousarray(assessor_features(s), dtype=np.float32)
    th = args.threads

    def full() -> None:
        planner(obs)
        assessor(assessor_features(obs.state))

    def nets_only() -> None:
        planner.nn_x(f_in, threads=th)
        planner.nn_y(f_in, threads=th)
        assessor.mlp(f5, threads=th)

    print(
        f"n = {n}, planners: {src_p} ({len(planner.inputs)} inputs), assessor: {src_a}, "
        f"threads = {th or 'default'}"
    )
    for name, fn in (
        ("Observation -> (ax, ay, a1, a0)", full),
        ("networks only (float32 in)", nets_only),
    ):
        fn()  # warm up (thread pool, BLAS)
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        best, med = min(times), float(np.median(times))
        print(
            f"{name:34s} best {n / best / 1e6:5.2f} M obs/s ({best * 1e3:6.1f} ms), median {n / med / 1e6:5.2f} M obs/s"
        )


if __name__ == "__main__":
    main()
