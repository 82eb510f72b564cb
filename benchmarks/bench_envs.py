"""Throughput of the lane-change environments (env steps per second).

python benchmarks/bench_envs.py
"""

from __future__ import annotations

import time

import numpy as np

from safin.envs import LaneChangeEnv, LaneChangeVectorEnv


def bench_single(shield: bool, steps: int = 2000) -> float:
    env = LaneChangeEnv(shield=shield, assess="learned")
    env.reset(seed=0)
    env.action_space.seed(0)
    acts = [env.action_space.sample() for _ in range(steps)]
    t = time.perf_counter()
    for a in acts:
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    return steps / (time.perf_counter() - t)


def bench_vector(b: int, shield: bool, steps: int = 200) -> float:
    env = LaneChangeVectorEnv(b, shield=shield, assess="learned")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(env.core.low, env.core.high, size=(steps, b, 2)).astype(
        np.float32
    )
    t = time.perf_counter()
    for a in acts:
        env.step(a)
    return steps * b / (time.perf_counter() - t)


def main() -> None:
    print("| env | B | shield | env steps/s |")
    print("|---|---|---|---|")
    for shield in (False, True):
        print(f"| single | 1 | {shield} | {bench_single(shield):,.0f} |")
        for b in (64, 1024, 8192):
            print(f"| vector | {b} | {shield} | {bench_vector(b, shield):,.0f} |")


if __name__ == "__main__":
    main()
