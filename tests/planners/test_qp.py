"""Tests of the batched ADMM QP solver against exact OSQP solves."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics
from safin.planners.mpc import MPCPlanner
from safin.planners.qp import (
    STATUS_ADMM,
    STATUS_FAILED,
    STATUS_OSQP,
    ADMMSettings,
    BatchADMM,
    OSQPReference,
    QPStructure,
    objective,
    shift_blocks,
)
from safin.sim.state import Observation, TrafficState


def random_obs(rng: np.random.Generator, n: int) -> Observation:
    """Random three-vehicle states around the ego (lane change in any phase)."""
    vx = rng.uniform(0.0, 40.0, n)
    vx[: n // 10] = rng.uniform(0.0, 2.0, n // 10)  # some nearly stopped egos
    s = TrafficState.from_arrays(
        x=rng.uniform(-50, 50, n),
        y=rng.uniform(-0.2, 3.7, n),
        vx=vx,
        vy=rng.uniform(-1.5, 1.5, n),
        xl=0.0,
        vxl=rng.uniform(0.0, 40.0, n),
        xf=0.0,
        vxf=rng.uniform(0.0, 40.0, n),
    )
    s = TrafficState(
        x=s.x,
        y=s.y,
        vx=s.vx,
        vy=s.vy,
        xl=s.x + rng.uniform(-5, 45, n),
        vxl=s.vxl,
        xf=s.x - rng.uniform(-5, 45, n),
        vxf=s.vxf,
    )
    return Observation(
        state=s,
        t=0.0,
        af=np.zeros(n),
        al=rng.uniform(-6.0, 4.0, n),
        f_mode=np.zeros(n, np.int8),
    )


def mpc_problems(seed: int, n: int):
    """Random instances of the MPC's lateral and longitudinal QPs (random states)."""
    rng = np.random.default_rng(seed)
    pl = MPCPlanner(Physics())
    obs = random_obs(rng, n)
    a_prev = np.stack([rng.uniform(-6, 4, n), rng.uniform(-1, 1, n)], axis=1)
    lat = pl.lateral_problems(obs, a_prev[:, 1])
    wait = pl.lateral_problems(obs, a_prev[:, 1], wait=True)
    occupied = rng.random((n, pl.cfg.horizon)) < 0.6
    occupied = np.cumsum(occupied, axis=1) > rng.integers(0, 30, (n, 1))
    # as in the planner: windows that no admissible plan reaches are not posed
    x_l, x_f = pl.predict_traffic(obs)
    p = pl.phys
    short = pl.reachable_shortfall(
        obs, a_prev[:, 0], occupied, x_f + p.p_m, x_l - p.p_m
    )
    lon, _, _ = pl.longitudinal_problems(
        obs, a_prev[:, 0], occupied, short > pl.cfg.viol_tol
    )
    return pl, {"lat": lat, "wait": wait, "lon": lon}


def structure_of(pl: MPCPlanner, kind: str) -> QPStructure:
    return {"lat": pl.s_lat, "wait": pl.s_wait, "lon": pl.s_lon}[kind]


def hard_violation(s: QPStructure, x: np.ndarray, l: np.ndarray, u: np.ndarray):
    r = x @ s.A.T
    k = s.m_hinge + s.m_box
    return np.maximum(np.maximum(l[:, :k] - r[:, :k], r[:, :k] - u[:, :k]), 0).max(1)


@pytest.mark.parametrize("kind", ["lat", "wait", "lon"])
def test_batched_admm_matches_osqp_on_mpc_qps(kind: str) -> None:
    pl, probs = mpc_problems(seed=3, n=200)
    pr = probs[kind]
    s = structure_of(pl, kind)
    if kind == "wait":
        # the waiting QP is only posed where the ego can stay below y_s
        obs = random_obs(np.random.default_rng(3), 200)
        ok = ~pl.must_abort(obs, np.zeros(200))[0]
        pr = type(pr)(pr.q[ok], pr.l[ok], pr.u[ok])
    solver = BatchADMM(
        s,
        ADMMSettings(
            rho=0.1 if kind == "lon" else 1.0, eps_abs=1e-4, eps_rel=1e-4, max_iter=4000
        ),
    )
    res = solver.solve(pr.q, pr.l, pr.u, pr.h)
    ref = OSQPReference(s, eps=1e-8, max_iter=200_000)
    xr = np.array(
        [
            ref.solve_one(pr.q[b], pr.l[b], pr.u[b], None if pr.h is None else pr.h[b])[
                0
            ]
            for b in range(pr.q.shape[0])
        ]
    )
    assert np.all(res.status != STATUS_FAILED)
    dev = np.abs(res.x - xr).max(axis=1)
    assert np.percentile(dev, 99) < 0.05
    assert dev.max() < 0.3
    assert np.abs(res.x[:, 0] - xr[:, 0]).max() < 0.05
    assert hard_violation(s, res.x, pr.l, pr.u).max() < 5e-3
    # objective within tolerance of the optimum (the ADMM point may be infeasible
    # by the tolerance, so it may also be slightly below)
    ob = objective(s, res.x, pr.q, pr.l, pr.u, pr.h)
    obr = objective(s, xr, pr.q, pr.l, pr.u, pr.h)
    rel = (ob - obr) / np.maximum(1.0, np.abs(obr))
    assert np.abs(rel).max() < 5e-3


def random_structure(rng: np.random.Generator, n: int = 8) -> QPStructure:
    g = rng.standard_normal((n, n))
    P = g @ g.T + 0.1 * np.eye(n)
    A = np.vstack(
        [np.eye(n)[:3], rng.standard_normal((4, n)), rng.standard_normal((3, n))]
    )
    return QPStructure(P, A, m_hinge=3, m_box=4, w1=np.full(3, 2.0), w2=np.full(3, 1.0))


def test_generic_qp_with_hinge_and_soft_rows_matches_osqp() -> None:
    rng = np.random.default_rng(0)
    s = random_structure(rng)
    B = 200
    q = rng.standard_normal((B, s.n)) * 3
    l = np.concatenate(
        [
            np.full((B, 3), -1.0),
            -rng.uniform(0.1, 2, (B, 4)),
            rng.uniform(-1, 1, (B, 3)),
        ],
        axis=1,
    )
    u = np.concatenate(
        [
            np.full((B, 3), 1.0),
            rng.uniform(0.1, 2, (B, 4)),
            l[:, 7:] + rng.uniform(0, 1, (B, 3)),
        ],
        axis=1,
    )
    h = rng.uniform(0, 3, (B, 3))
    res = BatchADMM(
        s, ADMMSettings(eps_abs=1e-6, eps_rel=1e-6, dtype="float64", max_iter=20000)
    ).solve(q, l, u, h)
    ref = OSQPReference(s, eps=1e-9, max_iter=200_000)
    xr = np.array([ref.solve_one(q[b], l[b], u[b], h[b])[0] for b in range(B)])
    assert np.all(res.status == STATUS_ADMM)
    np.testing.assert_allclose(res.x, xr, atol=2e-4)
    # the hinge and soft rows really are active in some problems
    r = xr @ s.A.T
    assert np.any(r[:, :3] > 1e-3)
    assert np.any((r[:, 7:] < l[:, 7:] - 1e-3) | (r[:, 7:] > u[:, 7:] + 1e-3))


def test_unconverged_problems_fall_back_to_osqp() -> None:
    pl, probs = mpc_problems(seed=5, n=40)
    pr = probs["lon"]
    res = BatchADMM(pl.s_lon, ADMMSettings(max_iter=2, check_every=1)).solve(
        pr.q, pr.l, pr.u, pr.h
    )
    assert np.all(res.status == STATUS_OSQP)
    ref = OSQPReference(pl.s_lon, eps=1e-8)
    xr = np.array(
        [ref.solve_one(pr.q[b], pr.l[b], pr.u[b], pr.h[b])[0] for b in range(40)]
    )
    np.testing.assert_allclose(res.x, xr, atol=1e-3)
    # without the fallback they are reported as failed
    res2 = BatchADMM(
        pl.s_lon, ADMMSettings(max_iter=2, check_every=1, osqp_fallback=False)
    ).solve(pr.q, pr.l, pr.u, pr.h)
    assert np.all(res2.status == STATUS_FAILED)


def test_warm_start_from_solution_converges_at_first_check() -> None:
    pl, probs = mpc_problems(seed=7, n=200)
    pr = probs["lat"]
    solver = BatchADMM(pl.s_lat, ADMMSettings(rho=1.0, check_every=5))
    cold = solver.solve(pr.q, pr.l, pr.u)
    warm = solver.solve(pr.q, pr.l, pr.u, x0=cold.x, y0=cold.y)
    assert warm.iters.mean() < 0.5 * cold.iters.mean()
    assert np.median(warm.iters) == 5


def test_float32_and_float64_agree() -> None:
    pl, probs = mpc_problems(seed=9, n=200)
    pr = probs["lon"]
    r32 = BatchADMM(pl.s_lon, ADMMSettings(rho=0.1, dtype="float32")).solve(
        pr.q, pr.l, pr.u, pr.h
    )
    r64 = BatchADMM(pl.s_lon, ADMMSettings(rho=0.1, dtype="float64")).solve(
        pr.q, pr.l, pr.u, pr.h
    )
    assert np.percentile(np.abs(r32.x[:, 0] - r64.x[:, 0]), 99) < 0.05


def test_shift_blocks() -> None:
    a = np.arange(12.0).reshape(1, 12)
    np.testing.assert_array_equal(
        shift_blocks(a, 4), [[1, 2, 3, 3, 5, 6, 7, 7, 9, 10, 11, 11]]
    )
    with pytest.raises(ValueError, match="multiple"):
        shift_blocks(a, 5)


def test_bad_input_raises() -> None:
    with pytest.raises(ValueError, match="rho"):
        ADMMSettings(rho=0.0)
    with pytest.raises(ValueError, match="alpha"):
        ADMMSettings(alpha=2.5)
    with pytest.raises(ValueError, match="dtype"):
        ADMMSettings(dtype="float16")
    with pytest.raises(ValueError, match="P"):
        QPStructure(np.ones((2, 3)), np.ones((1, 3)), 0, 1)
    s = random_structure(np.random.default_rng(1))
    with pytest.raises(ValueError, match="q, l, u"):
        BatchADMM(s).solve(np.zeros((2, 3)), np.zeros((2, s.m)), np.zeros((2, s.m)))
    with pytest.raises(ValueError, match="positive definite"):
        BatchADMM(QPStructure(np.zeros((2, 2)), np.zeros((1, 2)), 0, 1))


def _solve_in_pieces(solver: BatchADMM, pr, piece: int):
    parts = [
        solver.solve(
            pr.q[a : a + piece],
            pr.l[a : a + piece],
            pr.u[a : a + piece],
            None if pr.h is None else pr.h[a : a + piece],
        )
        for a in range(0, pr.q.shape[0], piece)
    ]
    return (
        np.concatenate([p.x for p in parts]),
        np.concatenate([p.iters for p in parts]),
    )


def test_own_rho_schedule_makes_a_problem_independent_of_its_batch() -> None:
    """With rho_schedule "own" a problem's iterates do not depend on its batch.

    In float64 the batch changes only OpenBLAS's rounding (1e-12); under the default
    "batch" schedule, ρ also adapts when other problems of the batch finish, and the
    solutions move within the solver tolerance.
    """
    pl, probs = mpc_problems(seed=4, n=240)
    pr = probs["lon"]
    base = dict(rho=0.1, eps_abs=1e-3, eps_rel=1e-3, chunk=64)
    own = BatchADMM(pl.s_lon, ADMMSettings(**base, rho_schedule="own", dtype="float64"))
    x_all, it_all = _solve_in_pieces(own, pr, 240)
    for piece in (7, 50, 120):
        x, it = _solve_in_pieces(own, pr, piece)
        np.testing.assert_array_equal(it, it_all)
        assert np.abs(x - x_all).max() < 1e-9
    # float32 (the MPC's setting): the same up to float32 rounding
    own32 = BatchADMM(pl.s_lon, ADMMSettings(**base, rho_schedule="own"))
    x_all, _ = _solve_in_pieces(own32, pr, 240)
    x, _ = _solve_in_pieces(own32, pr, 7)
    assert np.percentile(np.abs(x - x_all).max(axis=1), 99) < 1e-3
    # the default schedule: iteration counts (and solutions) depend on the batch
    batch = BatchADMM(pl.s_lon, ADMMSettings(**base, dtype="float64"))
    _, it_all = _solve_in_pieces(batch, pr, 240)
    _, it = _solve_in_pieces(batch, pr, 7)
    assert np.any(it != it_all)
    with pytest.raises(ValueError, match="rho_schedule"):
        ADMMSettings(rho_schedule="never")
