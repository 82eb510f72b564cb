"""Benchmark of the batched MPC: ADMM vs a per-problem OSQP loop, and closed-loop rate.

Usage::

    python benchmarks/bench_mpc.py                 # defaults below (~5 min)
    python benchmarks/bench_mpc.py --quick         # a smoke run

Part 1 (QP level, side by side in one run): the lateral and longitudinal QPs that the
MPC actually solves, captured from a closed-loop rollout of a Table-1 class with their
warm starts, are solved (a) by the batched ADMM and (b) one by one by OSQP on the
standard form (one setup, vectors updated per problem, warm-started the same way), at
OSQP's default tolerance 1e-3 like the ADMM's. Both are compared with a tight OSQP
solve (eps 1e-8, polished). Times are CPU seconds of this process (the machine is
shared), BLAS single-threaded.

Part 2 (closed loop): the MPC drives ``--scenarios`` scenarios of the class for 100
steps, in one process (rate per core) and in ``--procs`` processes at once.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

import numpy as np

from safin.config import Physics
from safin.planners.mpc import MPCConfig, MPCPlanner
from safin.planners.qp import ADMMSettings, BatchADMM, OSQPReference, blas_threads
from safin.sim.rollout import rollout
from safin.sim.scenario import sample_class


def capture(cls: int, n: int, seed: int) -> tuple[MPCPlanner, dict[str, list[tuple]]]:
    """Closed-loop rollout recording every QP batch the MPC solves (with warm starts)."""
    pl = MPCPlanner(Physics())
    rec: dict[str, list[tuple]] = {"lat": [], "lon": [], "wait": []}
    for key, solver in (
        ("lat", pl.solver_lat),
        ("lon", pl.solver_lon),
        ("wait", pl.solver_wait),
    ):
        orig = solver.solve

        def spy(q, l, u, h=None, *, x0=None, z0=None, y0=None, _o=orig, _k=key):
            rec[_k].append((q, l, u, h, x0, y0))
            return _o(q, l, u, h, x0=x0, z0=z0, y0=y0)

        solver.solve = spy  # type: ignore[method-assign]
    rollout(pl, sample_class(cls, n, seed=seed), record=False)
    return pl, rec


def stack(rec: list[tuple], limit: int, rng: np.random.Generator):
    cat = np.concatenate
    q, l, u = (cat([r[i] for r in rec]) for i in range(3))
    h = cat([r[3] for r in rec]) if rec[0][3] is not None else None
    x0 = cat([r[4] for r in rec])
    y0 = cat([r[5] for r in rec])
    idx = rng.permutation(q.shape[0])[:limit]
    return q[idx], l[idx], u[idx], None if h is None else h[idx], x0[idx], y0[idx]


def qp_bench(
    pl: MPCPlanner, rec, kind: str, n_admm: int, n_osqp: int, seed: int
) -> None:
    s = {"lat": pl.s_lat, "lon": pl.s_lon, "wait": pl.s_wait}[kind]
    cfg = pl.cfg.solver_lon if kind == "lon" else pl.cfg.solver_lat
    rng = np.random.default_rng(seed)
    q, l, u, h, x0, y0 = stack(rec[kind], n_admm, rng)
    B = q.shape[0]
    print(f"\n[{kind}] {B} captured problems (n={s.n}, m={s.m})")
    res = {}
    for dtype in ("float32", "float64"):
        solver = BatchADMM(s, ADMMSettings(**{**_fields(cfg), "dtype": dtype}))
        t = time.process_time()
        r = solver.solve(q, l, u, h, x0=x0, y0=y0)
        dt = time.process_time() - t
        res[dtype] = (r, dt)
        n_fb = int(np.sum(r.status == 1))
        n_fail = int(np.sum(r.status == 2))
        print(
            f"  ADMM {dtype}: {B / dt:9.0f} QPs/s  (mean {r.iters.mean():.1f} it, "
            f"p99 {np.percentile(r.iters, 99):.0f}; OSQP fallback {n_fb}, failed {n_fail})"
        )
    # the per-problem OSQP loop, same problems, same warm starts, eps 1e-3
    m = min(n_osqp, B)
    loop = OSQPReference(s, eps=1e-3, polish=False, max_iter=4000)
    t = time.process_time()
    x_loop = np.empty((m, s.n))
    for b in range(m):
        x_loop[b] = loop.solve_one(
            q[b], l[b], u[b], None if h is None else h[b], x0=x0[b]
        )[0]
    dt_loop = time.process_time() - t
    print(f"  OSQP loop (eps 1e-3, warm): {m / dt_loop:9.0f} QPs/s on {m} of them")
    for dtype in ("float32", "float64"):
        r, dt = res[dtype]
        print(f"  speed-up ADMM {dtype} / OSQP loop: {(B / dt) / (m / dt_loop):.1f}x")
    # accuracy against a tight solve
    ref = OSQPReference(s, eps=1e-8, polish=True, max_iter=200_000)
    xr = np.array(
        [
            ref.solve_one(q[b], l[b], u[b], None if h is None else h[b])[0]
            for b in range(m)
        ]
    )
    k = s.m_hinge + s.m_box

    def report(name: str, x: np.ndarray) -> None:
        d0 = np.abs(x[:, 0] - xr[:, 0])
        dx = np.abs(x - xr).max(axis=1)
        rr = x @ s.A.T
        viol = np.maximum(
            np.maximum(l[:m, :k] - rr[:, :k], rr[:, :k] - u[:m, :k]), 0
        ).max(1)
        print(
            f"  {name:22s} a0 dev p99 {np.percentile(d0, 99):.1e} max {d0.max():.1e} | "
            f"plan dev p99 {np.percentile(dx, 99):.1e} max {dx.max():.1e} | "
            f"hard-row violation p99 {np.percentile(viol, 99):.1e} max {viol.max():.1e}"
        )

    report("ADMM float32 vs tight", res["float32"][0].x[:m])
    report("ADMM float64 vs tight", res["float64"][0].x[:m])
    report("OSQP loop vs tight", x_loop)


def _fields(cfg: ADMMSettings) -> dict:
    return {f: getattr(cfg, f) for f in cfg.__dataclass_fields__}


def _worker(args: tuple[int, int, int, int]) -> tuple[float, float, dict]:
    cls, start, n, seed = args
    with blas_threads(1):
        pl = MPCPlanner(Physics(), MPCConfig())
        sc = sample_class(cls, n, seed=seed, start=start)
        w, c = time.perf_counter(), time.process_time()
        rollout(pl, sc, record=False)
        return time.perf_counter() - w, time.process_time() - c, pl.stats


def closed_loop(cls: int, n: int, procs: int, seed: int) -> None:
    print(f"\n[closed loop] class {cls}, {n} scenarios x 100 steps")
    wall, cpu, st = _worker((cls, 0, n, seed))
    steps = st["steps"]
    print(
        f"  1 process: {steps / cpu:8.0f} MPC steps/s per core (CPU time), "
        f"{steps / wall:8.0f} wall; {st['qp'] / cpu:8.0f} QPs/s per core; "
        f"QPs/step {st['qp'] / steps:.2f}, ADMM it/QP {st['iters'] / st['qp']:.1f}, "
        f"OSQP fallbacks {st['osqp']} ({st['osqp'] / st['qp']:.1e}), "
        f"failed {st['failed']}, safe fallback steps {st['fallback']}"
    )
    if procs > 1:
        per = n // procs
        t = time.perf_counter()
        with mp.get_context("fork").Pool(procs) as pool:
            outs = pool.map(_worker, [(cls, i * per, per, seed) for i in range(procs)])
        wall = time.perf_counter() - t
        steps = sum(o[2]["steps"] for o in outs)
        rate = steps / wall
        print(
            f"  {procs} processes: {rate:8.0f} MPC steps/s (wall, incl. start-up); "
            f"20 M steps (one Table-1 class) in {20e6 / rate / 60:.1f} min"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cls", type=int, default=1)
    ap.add_argument("--capture-scenarios", type=int, default=400)
    ap.add_argument("--admm-problems", type=int, default=20000)
    ap.add_argument("--osqp-problems", type=int, default=2000)
    ap.add_argument("--scenarios", type=int, default=4096)
    ap.add_argument("--procs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    if a.quick:
        a.capture_scenarios, a.admm_problems, a.osqp_problems, a.scenarios = (
            100,
            2000,
            200,
            512,
        )
    with blas_threads(1):
        pl, rec = capture(a.cls, a.capture_scenarios, a.seed)
        for kind in ("lat", "lon"):
            qp_bench(pl, rec, kind, a.admm_problems, a.osqp_problems, a.seed)
    closed_loop(a.cls, a.scenarios, a.procs, a.seed + 1)


if __name__ == "__main__":
    main()
