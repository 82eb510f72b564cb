"""Benchmarks of the safety layer (docs/method.md §5, 6): throughput at scale and single-state latency.

Run: ``python benchmarks/bench_safety.py [--n 200000] [--steps 100] [--chunk 200000]``.

1. Closed loop: ``rollout`` of Table-1 class-3 scenarios with the feedback lane-change
   planner, bare and wrapped in the supervisor (AlwaysAggressive and the oracle
   assessment); the supervisor's cost is the difference.
2. The supervisor's per-step cost on a fixed batch of B states, times the step count.
3. ``safe_evasion`` and one supervisor step on a single state: median latency.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from safin.config import Physics, SimConfig
from safin.planners.basic import FeedbackLaneChange
from safin.safety.assessment import AlwaysAggressive, Oracle
from safin.safety.evasion import safe_evasion, safe_evasion_vectorized
from safin.safety.supervisor import Supervisor
from safin.sim.rollout import rollout
from safin.sim.scenario import sample_class
from safin.sim.state import Observation, TrafficState


def _timed(fn, repeat: int = 1) -> float:
    """Best-of-``repeat`` process CPU time [s] (robust on a shared machine)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


class _Timed:
    """Wraps a planner and accumulates the CPU time spent inside its calls."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.cpu = 0.0

    def reset(self, batch: int) -> None:
        self.inner.reset(batch)

    def __call__(self, obs):
        t0 = time.process_time()
        out = self.inner(obs)
        self.cpu += time.process_time() - t0
        return out


def closed_loop(n: int, steps: int, chunk: int) -> None:
    cfg = SimConfig(horizon=steps * 0.1)
    phys = cfg.physics
    sc = sample_class(3, n, seed=0, cfg=cfg)
    planner = FeedbackLaneChange(phys)
    bare = _timed(lambda: rollout(planner, sc, record=False, chunk_size=chunk))
    print(
        f"[closed loop] {n} scenarios x {steps} steps, chunks of {chunk} (CPU seconds)"
    )
    print(f"  rollout, bare planner:               {bare:7.2f} s")
    for name, assess in (
        ("AlwaysAggressive", AlwaysAggressive()),
        ("Oracle", Oracle()),
    ):
        sup = _Timed(Supervisor(planner, phys, assess))
        res: dict[str, object] = {}

        def run(sup: _Timed = sup, res: dict[str, object] = res) -> None:
            res["r"] = rollout(sup, sc, record=False, chunk_size=chunk)

        t = _timed(run)
        o = res["r"].outcome  # type: ignore[attr-defined]
        print(
            f"  rollout + supervisor ({name}): {t:7.2f} s (difference {t - bare:5.2f} s);"
            f" inside the supervisor {sup.cpu:5.2f} s"
            f" = {sup.cpu / (n * steps) * 1e6:.3f} us/state-step;"
            f" collisions {int(o.collided.sum())},"
            f" occupancy {int(o.occupancy_violation.sum())},"
            f" success {o.success.mean():.3f}"
        )


def fixed_batch(n: int, steps: int) -> None:
    rng = np.random.default_rng(0)
    phys = Physics()
    s = TrafficState.from_arrays(
        x=np.zeros(n),
        y=rng.uniform(0, 3.5, n),
        vx=rng.uniform(25, 35, n),
        vy=rng.uniform(-1, 1, n),
        xl=rng.uniform(7, 37, n),
        vxl=rng.uniform(25, 35, n),
        xf=-rng.uniform(7, 37, n),
        vxf=rng.uniform(25, 35, n),
    )
    obs = Observation(s, 0.0, np.zeros(n), np.zeros(n), np.ones(n, dtype=np.int8))
    sup = Supervisor(FeedbackLaneChange(phys), phys)
    sup.reset(n)
    out = {}

    def step() -> None:
        out["o"] = sup(obs)

    t = _timed(step, repeat=3)
    dec = np.bincount(out["o"].info["decision"], minlength=3) / n
    t_se = _timed(lambda: safe_evasion_vectorized(s, True, phys), repeat=3)
    print(
        f"[fixed batch] B = {n} random states (decisions proceed/hesitate/abort = "
        f"{dec[0]:.2f}/{dec[1]:.2f}/{dec[2]:.2f})"
    )
    print(f"  safe_evasion:     {t_se * 1e3:7.1f} ms per call")
    print(
        f"  supervisor step:  {t * 1e3:7.1f} ms per step -> x{steps} steps = {t * steps:6.2f} s"
    )


def latency(reps: int = 2000) -> None:
    phys = Physics()
    s = TrafficState.from_arrays(
        x=0.0, y=1.2, vx=30.0, vy=0.5, xl=20.0, vxl=28.0, xf=-15.0, vxf=31.0
    )
    obs = Observation(s, 0.0, np.zeros(1), np.zeros(1), np.ones(1, dtype=np.int8))
    sup = Supervisor(FeedbackLaneChange(phys), phys)
    sup.reset(1)

    def med(fn) -> float:
        for _ in range(50):
            fn()
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts) * 1e6  # wall clock: a median resists contention

    print("[latency] one state (B = 1), median over", reps)
    print(
        f"  safe_evasion (scalar path):        {med(lambda: safe_evasion(s, True, phys)):7.1f} us"
    )
    print(
        f"  safe_evasion_vectorized (numpy):   {med(lambda: safe_evasion_vectorized(s, True, phys)):7.1f} us"
    )
    print(f"  supervisor step (planner + check): {med(lambda: sup(obs)):7.1f} us")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=200_000)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--chunk", type=int, default=200_000)
    ap.add_argument("--skip-closed-loop", action="store_true")
    args = ap.parse_args()
    latency()
    fixed_batch(args.n, args.steps)
    if not args.skip_closed_loop:
        closed_loop(args.n, args.steps, args.chunk)


if __name__ == "__main__":
    main()
