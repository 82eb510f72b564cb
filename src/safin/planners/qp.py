"""A batched operator-splitting QP solver for many QPs that share P and A (docs/method.md §4).

Every problem b of a batch is

    minimise  ½ xᵀ P x + q_bᵀ x + Σ_i g_i((A x)_i)        x ∈ R^n, A ∈ R^{m×n}

with the same P and A for the whole batch; only the vectors q_b, l_b, u_b and the
hinge slopes h_b differ. The rows of A come in three contiguous blocks, each with an
elementwise row function g_i whose proximal map is closed-form:

- ``hinge`` rows (the first ``m_hinge``): g_i(r) = I_{[l_i, u_i]}(r) + h_i·max(r, 0), a
  hard box plus a one-sided linear cost (the epigraph of the fuel term max(a, 0)·c(v),
  docs/method.md §4 trap 1, folded into the proximal step);
- ``box`` rows (the next ``m_box``): g_i(r) = I_{[l_i, u_i]}(r), hard bounds;
- ``soft`` rows (the last ``m_soft``): g_i(r) = w1_i·d + ½·w2_i·d², d = dist(r, [l_i, u_i]),
  the exact (L1) plus quadratic penalty of a slack variable, without the variable.

The solver is ADMM in the form of OSQP (Stellato et al., "OSQP: an operator splitting
solver for quadratic programs", Math. Prog. Comp. 2020, Algorithm 1), with Ruiz
equilibration, over-relaxation α and a per-problem convergence test on the primal and
dual residuals. Because P and A are shared, the linear system of every iteration has the
same matrix for all problems: it is inverted once (dense, n is small) and applied to the
whole batch as one matrix product per iteration. Problems that have not converged after
``max_iter`` iterations are re-solved exactly, one by one, with OSQP on the equivalent
standard-form QP (epigraph and slack variables made explicit; :class:`OSQPReference`),
with solution polishing. Non-finite iterates are reported as failures.

Speed (what made it ~4× faster than a direct transcription): ρ adapts per problem along
a small ladder of cached factorisations (OSQP's rule; a change of ρ never refactors);
the work arrays are (rows, problems) so every row block is one contiguous slab;
clipping is maximum-then-minimum; the batch is iterated in cache-sized chunks whose
stragglers are then merged; finished problems are dropped only now and then; the
iterations run in float32 (the residuals are checked, the result returned in float64).
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

__all__ = [
    "STATUS_ADMM",
    "STATUS_FAILED",
    "STATUS_OSQP",
    "ADMMSettings",
    "BatchADMM",
    "OSQPReference",
    "QPResult",
    "QPStructure",
    "blas_threads",
    "objective",
    "shift_blocks",
]

F64 = npt.NDArray[np.float64]
Arr = npt.NDArray[Any]

STATUS_ADMM = 0
"""``QPResult.status``: the batched ADMM converged."""
STATUS_OSQP = 1
"""``QPResult.status``: the ADMM did not converge; OSQP solved the problem exactly."""
STATUS_FAILED = 2
"""``QPResult.status``: neither converged (or an iterate was not finite)."""


# ---------------------------------------------------------------------- structure


@dataclass(frozen=True, slots=True)
class QPStructure:
    """What a batch of QPs shares: P, A, the row blocks and the soft-row weights.

    Attributes:
        P: (n, n) symmetric positive semi-definite cost matrix.
        A: (m, n) constraint matrix, rows ordered hinge, box, soft.
        m_hinge: Number of hinge rows (hard box + h·max(r, 0)).
        m_box: Number of hard box rows.
        w1: (m_soft,) linear (exact) penalty per unit of violation of a soft row.
        w2: (m_soft,) quadratic penalty per unit² of violation of a soft row.
    """

    P: F64
    A: F64
    m_hinge: int
    m_box: int
    w1: F64 = field(default_factory=lambda: np.zeros(0))
    w2: F64 = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        n = self.P.shape[0]
        if self.P.shape != (n, n) or not np.allclose(self.P, self.P.T):
            raise ValueError(
                f"P: expected a symmetric (n, n) matrix, got {self.P.shape}"
            )
        if self.A.ndim != 2 or self.A.shape[1] != n:
            raise ValueError(f"A: expected (m, {n}), got {self.A.shape}")
        if self.m_hinge < 0 or self.m_box < 0 or self.m_hinge + self.m_box > self.m:
            raise ValueError("m_hinge, m_box: blocks must fit in the rows of A")
        if self.w1.shape != (self.m_soft,) or self.w2.shape != (self.m_soft,):
            raise ValueError(f"w1, w2: expected shape ({self.m_soft},)")
        if np.any(self.w1 < 0) or np.any(self.w2 < 0):
            raise ValueError("w1, w2: soft-row weights must be >= 0")

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.P.shape[0])

    @property
    def m(self) -> int:
        """Number of rows of A."""
        return int(self.A.shape[0])

    @property
    def m_soft(self) -> int:
        """Number of soft rows (the last rows of A)."""
        return self.m - self.m_hinge - self.m_box


def objective(
    s: QPStructure, x: F64, q: F64, l: F64, u: F64, h: F64 | None = None
) -> F64:
    """Objective of the compact form at x, with the soft penalties (hard rows ignored).

    Args:
        s: Shared structure.
        x: (B, n) points.
        q: (B, n) linear costs.
        l: (B, m) lower bounds.
        u: (B, m) upper bounds.
        h: (B, m_hinge) or broadcastable hinge slopes; zero when None.

    Returns:
        (B,) ½xᵀPx + qᵀx + Σ h·max(Ax, 0) + Σ (w1·d + ½w2·d²).
    """
    r = x @ s.A.T
    val = 0.5 * np.einsum("bi,ij,bj->b", x, s.P, x) + np.einsum("bi,bi->b", q, x)
    mh, ms = s.m_hinge, s.m_soft
    if mh and h is not None:
        val += np.sum(
            np.broadcast_to(h, (x.shape[0], mh)) * np.maximum(r[:, :mh], 0), 1
        )
    if ms:
        rs, lo, hi = r[:, -ms:], l[:, -ms:], u[:, -ms:]
        d = np.maximum(lo - rs, 0.0) + np.maximum(rs - hi, 0.0)
        val += np.sum(s.w1 * d + 0.5 * s.w2 * d * d, axis=1)
    return np.asarray(val, dtype=np.float64)


def shift_blocks(a: Arr, block: int) -> Arr:
    """Shift every block of ``block`` columns one step earlier, repeating the last.

    The warm start of a receding-horizon problem: the plan (a_1, ..., a_{N-1}, a_{N-1})
    for the next step from the plan (a_0, ..., a_{N-1}) of this one.

    Args:
        a: (B, k·block) array of k consecutive time-indexed blocks.
        block: Block length N.

    Returns:
        (B, k·block) shifted copy.
    """
    b, w = a.shape
    if w % block:
        raise ValueError(f"shift_blocks: width {w} is not a multiple of {block}")
    r = a.reshape(b, w // block, block)
    out = np.empty_like(r)
    out[:, :, :-1] = r[:, :, 1:]
    out[:, :, -1] = r[:, :, -1]
    return out.reshape(b, w)


# ------------------------------------------------------------------ BLAS threads


def _openblas_funcs() -> tuple[Any, Any] | None:
    """The set/get-num-threads functions of the OpenBLAS numpy links, if found."""
    try:
        with open("/proc/self/maps") as fh:
            libs = {
                ln.split()[-1] for ln in fh if "openblas" in ln.lower() and "/" in ln
            }
    except OSError:
        return None
    names = [
        ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
        ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
        ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
        ("openblas_set_num_threads", "openblas_get_num_threads"),
    ]
    for path in sorted(libs):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in names:
            if hasattr(lib, set_name) and hasattr(lib, get_name):
                return getattr(lib, set_name), getattr(lib, get_name)
    return None


_BLAS: list[tuple[Any, Any] | None] = []


@contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence the C library's stdout for the block.

    OSQP prints 'Polishing not needed' even when it is not verbose.
    """
    try:
        sys.stdout.flush()
        fd = os.dup(1)
    except (OSError, ValueError):
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                yield
            finally:
                os.dup2(fd, 1)
    finally:
        os.close(fd)


@contextmanager
def blas_threads(n: int | None) -> Iterator[None]:
    """Run the block with OpenBLAS limited to ``n`` threads (None: leave as is).

    The matrix products of the solver are small ((B, ~100) × (~100, 30)); on a shared
    2-core machine OpenBLAS's threading made them up to 20× slower than one thread, so
    the solver runs single-threaded and the caller parallelises over processes. A no-op
    where the OpenBLAS functions cannot be found.
    """
    if n is None:
        yield
        return
    if not _BLAS:
        _BLAS.append(_openblas_funcs())
    funcs = _BLAS[0]
    if funcs is None:
        yield
        return
    set_n, get_n = funcs
    old = int(get_n())
    set_n(int(n))
    try:
        yield
    finally:
        set_n(old)


# ----------------------------------------------------------------------- settings


@dataclass(frozen=True, slots=True)
class ADMMSettings:
    """Settings of :class:`BatchADMM` (names follow OSQP's where they mean the same).

    Attributes:
        rho: Step size ρ of the augmented Lagrangian, in the scaled problem (the
            starting ρ of every problem).
        rho_soft: ρ of the soft rows relative to the others.
        adaptive_rho: Adapt ρ per problem (OSQP's rule) along a cached ladder.
        rho_levels: Rungs of the ladder on each side of ``rho``.
        rho_step: Ratio between neighbouring rungs.
        adaptive_rho_tolerance: ρ moves only when the estimate is this factor off.
        alpha: Over-relaxation α in (0, 2).
        eps_abs: Absolute tolerance of the residuals (OSQP's definition).
        eps_rel: Relative tolerance of the residuals.
        max_iter: Iterations before a problem is declared unconverged.
        check_every: Residuals are checked (and converged problems retired) every this
            many iterations.
        chunk: Problems iterated together at first (arrays that fit the cache).
        chunk_iters: Iterations of that first phase; the problems still unconverged
            after it continue together, up to ``max_iter``.
        compact_frac: Finished problems are dropped from the arrays once they are
            this fraction of them (until then they iterate on, already recorded).
        straggler_frac: A chunk leaves the first phase early once fewer than this
            fraction of its problems are left (the stragglers of all chunks then
            iterate together).
        adapt_every: ρ is adapted (and problems regrouped) at least every this many
            checks.
        rho_schedule: When ρ adapts. ``"batch"`` (the default, which made the
            shipped data and tables): every ``adapt_every``-th check of a run and
            also whenever finished problems are dropped, so a problem's iterates
            depend on when the *other* problems of its batch finish (an MPC step
            of 400 scenarios solved in batches of 100 moved a_x by up to 0.07 m/s²,
            within the solver tolerance, and rare closed-loop outcomes flip with
            the batch size). ``"own"``: only at the problem's own iteration counts
            that are multiples of ``check_every · adapt_every``, so the iterates
            are those of the problem alone up to float32 rounding: OpenBLAS's
            products round differently for different column counts (the same
            400 scenarios then differ by at most 2e-4 m/s²; with ``dtype`` float64
            by about 1e-12).
        scaling_iters: Ruiz equilibration passes (0: no scaling).
        dtype: ``"float32"`` or ``"float64"`` for the iterations (the result is
            float64 either way).
        osqp_fallback: Re-solve the unconverged problems with OSQP.
        osqp_eps: Tolerance of those OSQP solves (eps_abs = eps_rel).
        osqp_polish: Polish the OSQP solutions.
        osqp_max_iter: Iteration limit of the OSQP solves.
        blas_threads: OpenBLAS threads during a solve (None: leave the setting).
    """

    rho: float = 0.1
    rho_soft: float = 1.0
    adaptive_rho: bool = True
    rho_levels: int = 4
    rho_step: float = 10.0**0.5
    adaptive_rho_tolerance: float = 3.0
    alpha: float = 1.6
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 1000
    check_every: int = 10
    chunk: int = 1024
    chunk_iters: int = 200
    compact_frac: float = 0.2
    straggler_frac: float = 0.05
    adapt_every: int = 3
    rho_schedule: str = "batch"
    scaling_iters: int = 10
    dtype: str = "float32"
    osqp_fallback: bool = True
    osqp_eps: float = 1e-7
    osqp_polish: bool = True
    osqp_max_iter: int = 50_000
    blas_threads: int | None = 1

    def __post_init__(self) -> None:
        for name in ("rho", "rho_soft", "eps_abs", "osqp_eps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a positive number, got {v!r}")
        if not (isinstance(self.rho_levels, int) and 0 <= self.rho_levels <= 10):
            raise ValueError(
                f"rho_levels: expected an int in [0, 10], got {self.rho_levels!r}"
            )
        for name in ("rho_step", "adaptive_rho_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 1):
                raise ValueError(f"{name}: must be > 1, got {v!r}")
        if not (0 < self.alpha < 2):
            raise ValueError(f"alpha: must be in (0, 2), got {self.alpha!r}")
        if not (math.isfinite(self.eps_rel) and self.eps_rel >= 0):
            raise ValueError(f"eps_rel: must be >= 0, got {self.eps_rel!r}")
        for name in (
            "max_iter",
            "check_every",
            "osqp_max_iter",
            "chunk",
            "chunk_iters",
            "adapt_every",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)!r}")
        for name in ("compact_frac", "straggler_frac"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v < 1):
                raise ValueError(f"{name}: must be in [0, 1), got {v!r}")
        if self.scaling_iters < 0:
            raise ValueError(f"scaling_iters: must be >= 0, got {self.scaling_iters!r}")
        if self.rho_schedule not in ("batch", "own"):
            raise ValueError(
                f"rho_schedule: expected 'batch' or 'own', got {self.rho_schedule!r}"
            )
        if self.dtype not in ("float32", "float64"):
            raise ValueError(
                f"dtype: expected 'float32' or 'float64', got {self.dtype!r}"
            )


@dataclass(frozen=True, slots=True)
class QPResult:
    """Solutions of a batch, in the original (unscaled) units.

    Attributes:
        x: (B, n) primal solutions.
        z: (B, m) row values (the ADMM's z; A x at the OSQP solutions).
        y: (B, m) dual variables (OSQP sign convention: y > 0 at an active upper
            bound).
        status: (B,) int8, :data:`STATUS_ADMM`, :data:`STATUS_OSQP` or
            :data:`STATUS_FAILED`.
        iters: (B,) int32 ADMM iterations spent on each problem.
        prim_res: (B,) ∞-norm primal residual ‖Ax − z‖ at exit.
        dual_res: (B,) ∞-norm dual residual ‖Px + q + Aᵀy‖ at exit.
    """

    x: F64
    z: F64
    y: F64
    status: npt.NDArray[np.int8]
    iters: npt.NDArray[np.int32]
    prim_res: F64
    dual_res: F64


# ---------------------------------------------------------------------- scaling


def _ruiz(P: F64, A: F64, iters: int) -> tuple[F64, F64, float]:
    """Ruiz equilibration of the KKT matrix [[P, Aᵀ], [A, 0]] as OSQP does it.

    Returns:
        (D (n,), E (m,), c): P̄ = c·D P D, Ā = E A D.
    """
    n, m = P.shape[0], A.shape[0]
    D, E = np.ones(n), np.ones(m)
    Ps, As = P.copy(), A.copy()
    c = 1.0
    for _ in range(iters):
        col = np.maximum(np.abs(Ps).max(axis=0), np.abs(As).max(axis=0) if m else 0.0)
        col = np.where(col < 1e-4, 1.0, col)
        dd = 1.0 / np.sqrt(col)
        row = np.abs(As).max(axis=1) if m else np.ones(0)
        row = np.where(row < 1e-4, 1.0, row)
        de = 1.0 / np.sqrt(row)
        Ps = dd[:, None] * Ps * dd[None, :]
        As = de[:, None] * As * dd[None, :]
        D *= dd
        E *= de
        mean_col = float(np.mean(np.abs(Ps).max(axis=0)))
        gamma = 1.0 / max(mean_col, 1e-4)
        gamma = min(gamma, 1e4)
        Ps *= gamma
        c *= gamma
    return D, E, c


# ------------------------------------------------------------------------ solver


class BatchADMM:
    """OSQP-style ADMM over a batch of QPs sharing P and A (see the module docstring).

    Construction scales the shared matrices and inverts the linear system of every
    cached step size ρ (a geometric ladder around ``settings.rho``); every
    :meth:`solve` then costs two (B, ·) matrix products per iteration. With
    ``adaptive_rho`` each problem moves along the ladder by OSQP's rule
    ρ ← ρ·sqrt((r_p/‖·‖) / (r_d/‖·‖)) at every residual check, so a change of ρ never
    needs a new factorisation; problems are grouped by ρ for the products.

    The iteration (scaled problem, scaled dual u = y/ρ, σ = 0):
    x̃ = M_ρ(−q̄ + ĀᵀR(z − u)), ζ = Āx̃, t = αζ + (1−α)z + u, z ← prox_{g/ρ}(t),
    u ← t − z. It needs P + ρAᵀA positive definite (true when P is).

    Args:
        structure: The shared P, A, row blocks and soft weights.
        settings: Solver settings.

    Raises:
        ValueError: If P + ρAᵀA is not positive definite.
    """

    def __init__(self, structure: QPStructure, settings: ADMMSettings | None = None):
        self.s = structure
        self.cfg = settings or ADMMSettings()
        cfg, s = self.cfg, structure
        n, m = s.n, s.m
        if cfg.scaling_iters:
            D, E, c = _ruiz(s.P, s.A, cfg.scaling_iters)
        else:
            D, E, c = np.ones(n), np.ones(m), 1.0
        self.D, self.E, self.c = D, E, c
        Pb = c * D[:, None] * s.P * D[None, :]
        Ab = E[:, None] * s.A * D[None, :]
        self.Pb, self.Ab = Pb, Ab
        dt = np.dtype(cfg.dtype)
        self._dt = dt
        base = np.ones(m)
        base[s.m_hinge + s.m_box :] = cfg.rho_soft
        if cfg.adaptive_rho:
            k = cfg.rho_levels
            scales = cfg.rho_step ** np.arange(-k, k + 1)
        else:
            scales = np.ones(1)
        self.n_levels = scales.size
        self.level0 = self.n_levels // 2
        self.rho_scalar = cfg.rho * scales  # (L,)
        rho = self.rho_scalar[:, None] * base[None, :]  # (L, m) per-row ρ of each level
        self.rho = rho
        KT, M = [], []
        for j in range(self.n_levels):
            kkt = Pb + Ab.T @ (rho[j][:, None] * Ab)
            try:
                np.linalg.cholesky(kkt)
            except np.linalg.LinAlgError as err:
                raise ValueError("P: P + rho·AᵀA must be positive definite") from err
            Mj = np.linalg.inv(kkt)  # (n, n) the factorisation of level j
            Mj = 0.5 * (Mj + Mj.T)
            M.append(Mj)
            KT.append(np.ascontiguousarray(Mj @ (Ab.T * rho[j][None, :]), dtype=dt))
        self.M = np.stack(M)  # (L, n, n)
        self._KT = KT  # L × (n, m): x̃ = c0 + K (z − u), K = M Āᵀ R
        self._A = np.ascontiguousarray(Ab, dtype=dt)  # (m, n)
        self._At = np.ascontiguousarray(Ab.T, dtype=dt)  # (n, m)
        self._Pb32 = np.ascontiguousarray(Pb, dtype=dt)
        self._inv_e = (1.0 / E)[:, None].astype(dt)  # unscale rows
        self._inv_dc = (1.0 / (D * c))[:, None].astype(dt)  # unscale the dual residual

        ms0 = s.m_hinge + s.m_box
        es = E[ms0:]
        rs = rho[:, ms0:]  # (L, m_soft)
        # Soft rows in scaled units: ḡ(r̄) = c·(w1·d̄/e + ½·w2·d̄²/e²).
        self._th_soft = (c * s.w1 / es / rs).astype(dt)  # (L, m_soft) threshold w̄1/ρ
        self._kap_soft = (rs / (rs + c * s.w2 / es**2)).astype(dt)  # (L, m_soft)
        self._ref: OSQPReference | None = None

    # ------------------------------------------------------------------ helpers
    def reference(self) -> OSQPReference:
        """The (lazily built) exact OSQP solver of the same structure."""
        if self._ref is None:
            self._ref = OSQPReference(
                self.s,
                eps=self.cfg.osqp_eps,
                polish=self.cfg.osqp_polish,
                max_iter=self.cfg.osqp_max_iter,
            )
        return self._ref

    def _prox(
        self,
        t: Arr,
        lb: Arr,
        ub: Arr,
        th_h: Arr | None,
        th_s: Arr,
        nth_s: Arr,
        kap: Arr,
        out: Arr,
        tmp: Arr,
        tmp2: Arr,
    ) -> None:
        """Z = prox_{g/ρ}(t), row block by row block, into ``out`` (all scaled).

        Arrays are (rows, problems), so each row block is one contiguous slab.
        Clipping is maximum-then-minimum: ``np.clip`` was 3-4× slower here.
        """
        s = self.s
        mh, mb = s.m_hinge, s.m_box
        mx, mn = np.maximum, np.minimum
        if mh:
            th, o = t[:mh], out[:mh]
            if th_h is not None:
                # prox of h·max(r,0): r − clip(r, 0, h/ρ); then the hard box.
                o2 = tmp[:mh]
                mx(th, 0.0, out=o2)
                mn(o2, th_h, out=o2)
                np.subtract(th, o2, out=o)
                mx(o, lb[:mh], out=o)
            else:
                mx(th, lb[:mh], out=o)
            mn(o, ub[:mh], out=o)
        if mb:
            o = out[mh : mh + mb]
            mx(t[mh : mh + mb], lb[mh : mh + mb], out=o)
            mn(o, ub[mh : mh + mb], out=o)
        if s.m_soft:
            k = mh + mb
            ts, o, e, e2 = t[k:], out[k:], tmp[k:], tmp2[k:]
            mx(ts, lb[k:], out=o)
            mn(o, ub[k:], out=o)  # projection p onto [l, u]
            np.subtract(ts, o, out=e)  # signed distance beyond the interval
            mn(e, th_s, out=e2)
            mx(e2, nth_s, out=e2)
            e -= e2  # soft threshold by w̄1/ρ
            e *= kap  # shrink by ρ/(ρ + w̄2)
            o += e

    # -------------------------------------------------------------------- solve
    def solve(
        self,
        q: F64,
        l: F64,
        u: F64,
        h: F64 | None = None,
        *,
        x0: F64 | None = None,
        z0: F64 | None = None,
        y0: F64 | None = None,
    ) -> QPResult:
        """Solve every problem of the batch.

        Args:
            q: (B, n) linear costs.
            l: (B, m) lower row bounds (−inf allowed).
            u: (B, m) upper row bounds (+inf allowed), l <= u on hard rows.
            h: (B, m_hinge) or (B, 1) hinge slopes >= 0; zero when None.
            x0: (B, n) warm-start primal; gives z = A x0 when ``z0`` is None.
            z0: (B, m) warm-start row values.
            y0: (B, m) warm-start duals.

        Returns:
            The :class:`QPResult`.

        Raises:
            ValueError: On inconsistent shapes.
        """
        s = self.s
        B, n, m = q.shape[0], s.n, s.m
        if q.shape != (B, n) or l.shape != (B, m) or u.shape != (B, m):
            raise ValueError(
                f"q, l, u: expected ({B}, {n}), ({B}, {m}), ({B}, {m}); "
                f"got {q.shape}, {l.shape}, {u.shape}"
            )
        with blas_threads(self.cfg.blas_threads):
            return self._solve(q, l, u, h, x0, z0, y0)

    def _solve(
        self,
        q: F64,
        l: F64,
        u: F64,
        h: F64 | None,
        x0: F64 | None,
        z0: F64 | None,
        y0: F64 | None,
    ) -> QPResult:
        s, cfg = self.s, self.cfg
        B, n, m = q.shape[0], s.n, s.m
        out = _Out(
            x=np.zeros((B, n)),
            z=np.zeros((B, m)),
            y=np.zeros((B, m)),
            pr=np.full(B, np.inf),
            dr=np.full(B, np.inf),
            iters=np.zeros(B, np.int32),
            status=np.full(B, STATUS_FAILED, np.int8),
        )
        # Phase 1: cache-sized chunks; phase 2: the stragglers of all chunks together.
        first = min(cfg.max_iter, cfg.chunk_iters)
        rest = []
        for a in range(0, B, cfg.chunk):
            sl = slice(a, min(a + cfg.chunk, B))
            wk = self._init_work(
                np.arange(sl.start, sl.stop),
                q[sl],
                l[sl],
                u[sl],
                None if h is None else np.broadcast_to(h, (B, np.shape(h)[1]))[sl],
                None if x0 is None else x0[sl],
                None if z0 is None else z0[sl],
                None if y0 is None else y0[sl],
            )
            left = self._run(
                wk, 0, first, out, min_active=int(cfg.straggler_frac * len(wk.idx))
            )
            if left is not None:
                rest.append(left)
        while rest:
            # the stragglers of every chunk continue together, from the lowest count
            it0 = min(p.it for p in rest)
            now = [p for p in rest if p.it == it0]
            rest = [p for p in rest if p.it != it0]
            left = self._run(_Work.concat(now), it0, cfg.max_iter, out)
            if left is not None:
                rest.append(left)
        # ---- exact re-solve of the unconverged few
        bad = np.flatnonzero(out.status != STATUS_ADMM)
        if bad.size and cfg.osqp_fallback:
            ref = self.reference()
            hh = None if h is None else np.broadcast_to(h, (B, np.shape(h)[1]))
            for b in bad:
                xb, ok = ref.solve_one(
                    q[b], l[b], u[b], None if hh is None else hh[b], x0=out.x[b]
                )
                if ok:
                    out.x[b] = xb
                    out.z[b] = s.A @ xb
                    out.y[b] = ref.last_y
                    out.status[b] = STATUS_OSQP
        return QPResult(out.x, out.z, out.y, out.status, out.iters, out.pr, out.dr)

    def _init_work(
        self,
        idx: npt.NDArray[np.intp],
        q: F64,
        l: F64,
        u: F64,
        h: F64 | None,
        x0: F64 | None,
        z0: F64 | None,
        y0: F64 | None,
    ) -> _Work:
        """Scaled data and warm start of a set of problems (all at the middle ρ).

        The work arrays are transposed, (rows, problems).
        """
        s, dt = self.s, self._dt
        B, m, mh = q.shape[0], s.m, s.m_hinge
        D, E, c = self.D, self.E, self.c
        hb = None
        if mh and h is not None:
            hh = np.broadcast_to(np.asarray(h, dtype=np.float64), (B, mh))
            hb = np.ascontiguousarray(c * hh.T / E[:mh, None])  # (mh, B) scaled h̄
        lev = np.full(B, self.level0, np.intp)
        if z0 is not None:
            z = (E[:, None] * z0.T).astype(dt)
        elif x0 is not None:
            z = (self.Ab @ (x0 / D).T).astype(dt)
        else:
            z = np.zeros((m, B), dt)
        if y0 is not None:
            uu = ((c / E / self.rho[self.level0])[:, None] * y0.T).astype(dt)
        else:
            uu = np.zeros((m, B), dt)
        return _Work(
            idx=idx,
            z=np.ascontiguousarray(z),
            u=np.ascontiguousarray(uu),
            lev=lev,
            lb=np.ascontiguousarray((E[:, None] * l.T).astype(dt)),
            ub=np.ascontiguousarray((E[:, None] * u.T).astype(dt)),
            qb=np.ascontiguousarray((c * D)[:, None] * q.T),
            hb=hb,
            qb32=np.ascontiguousarray(((c * D)[:, None] * q.T).astype(dt)),
            active=np.ones(B, bool),
        )

    def _run(
        self, wk: _Work, it: int, it_max: int, out: _Out, min_active: int = 0
    ) -> _Work | None:
        """Iterate the problems of ``wk`` from iteration ``it`` to at most ``it_max``.

        Converged problems (and, at ``cfg.max_iter``, all) are written to ``out``.
        Stops early once fewer than ``min_active`` problems are left.

        Returns:
            The problems still iterating (their ``it`` set), or None.
        """
        s, cfg, dt = self.s, self.cfg, self._dt
        n, m, mh = s.n, s.m, s.m_hinge
        D, E, c = self.D[:, None], self.E[:, None], self.c
        alpha, beta = dt.type(cfg.alpha), dt.type(1.0 - cfg.alpha)
        own = cfg.rho_schedule == "own"
        checks = 0
        while wk.idx.size and it < it_max:
            nb = wk.idx.size
            z, uu, lev, lb, ub = wk.z, wk.u, wk.lev, wk.lb, wk.ub
            w = np.empty((m, nb), dt)
            t = np.empty((m, nb), dt)
            tmp = np.empty((m, nb), dt)
            xt = np.empty((n, nb), dt)
            ze = np.empty((m, nb), dt)
            # ρ-dependent data; problems are sorted by level, one product per level
            c0 = np.empty((n, nb), dt)
            groups: list[tuple[slice, int]] = []
            cuts = np.flatnonzero(np.diff(lev)) + 1
            for a_, b_ in zip(np.r_[0, cuts], np.r_[cuts, nb], strict=True):
                j = int(lev[a_])
                groups.append((slice(int(a_), int(b_)), j))
                c0[:, a_:b_] = -(self.M[j] @ wk.qb[:, a_:b_])
            j0 = groups[0][1]
            if len(groups) == 1:
                th_s, kap = self._th_soft[j0][:, None], self._kap_soft[j0][:, None]
                rh = self.rho[j0, :mh, None]
            else:
                th_s = np.ascontiguousarray(self._th_soft[lev].T)
                kap = np.ascontiguousarray(self._kap_soft[lev].T)
                rh = self.rho[lev, :mh].T
            nth_s = -th_s
            th_h = None if wk.hb is None else (wk.hb / rh).astype(dt)
            KT, AT = self._KT, self._A
            for _ in range(min(cfg.check_every, it_max - it)):
                np.subtract(z, uu, out=w)
                if len(groups) == 1:
                    np.matmul(KT[groups[0][1]], w, out=xt)
                else:
                    for sl, j in groups:
                        xt[:, sl] = KT[j] @ w[:, sl]
                xt += c0
                np.matmul(AT, xt, out=ze)
                # relaxation: t = αζ + (1−α)z + u
                np.multiply(ze, alpha, out=t)
                np.multiply(z, beta, out=tmp)
                t += tmp
                t += uu
                self._prox(t, lb, ub, th_h, th_s, nth_s, kap, z, tmp, w)
                np.subtract(t, z, out=uu)
                it += 1
            # ---- residuals (unscaled, OSQP's definitions, ‖Ax‖ ≈ ‖z‖), per column
            rho_w = self.rho[j0][:, None] if len(groups) == 1 else self.rho[lev].T
            np.subtract(ze, z, out=tmp)
            np.abs(tmp, out=tmp)
            tmp *= self._inv_e
            pr = tmp.max(axis=0)
            np.abs(z, out=tmp)
            tmp *= self._inv_e
            n_p = tmp.max(axis=0)
            np.multiply(uu, rho_w, out=w)  # ȳ
            aty = self._At @ w
            px = self._Pb32 @ xt
            qd = wk.qb32
            res = px + qd + aty
            res *= self._inv_dc
            dr = np.abs(res).max(axis=0)
            n_d = (
                np.maximum.reduce(
                    [
                        np.abs(px).max(axis=0),
                        np.abs(aty).max(axis=0),
                        np.abs(qd).max(axis=0),
                    ]
                )
                * self._inv_dc.min()
            )
            finite = np.isfinite(pr) & np.isfinite(dr)
            conv = finite & (pr <= cfg.eps_abs + cfg.eps_rel * n_p)
            conv &= dr <= cfg.eps_abs + cfg.eps_rel * n_d
            done = (conv | ~finite | (it >= cfg.max_iter)) & wk.active
            if np.any(done):
                g = wk.idx[done]
                out.x[g] = (xt[:, done].astype(np.float64) * D).T
                out.z[g] = (z[:, done].astype(np.float64) / E).T
                out.y[g] = ((w[:, done].astype(np.float64) * E) / c).T
                out.pr[g] = pr[done]
                out.dr[g] = dr[done]
                out.iters[g] = it
                out.status[wk.idx[conv & done]] = STATUS_ADMM
                wk.active &= ~done
            # Compact (drop finished problems, regroup by a new ρ) only now and then:
            # the gathers cost about as much as an iteration. With rho_schedule
            # "own", ρ adapts at fixed counts of the problems' own iterations, never
            # because other problems finished; with "batch" also at every
            # compaction, and the count restarts with each run (phase).
            n_act = int(wk.active.sum())
            checks += 1
            if n_act == 0:
                return None
            compact = n_act <= (1.0 - cfg.compact_frac) * nb
            if own:
                adapt_now = (it // cfg.check_every) % cfg.adapt_every == 0
                stop = n_act < min_active
                if not (adapt_now or stop or compact):
                    continue
            else:
                if n_act < min_active:
                    break
                stop = False
                adapt_now = compact or checks % cfg.adapt_every == 0
                if not adapt_now:
                    continue
            adapt_now = adapt_now and cfg.adaptive_rho
            keep = wk.active
            new_lev = lev[keep]
            if adapt_now:
                new_lev = self._adapt(new_lev, pr[keep], n_p[keep], dr[keep], n_d[keep])
            if n_act < nb or not np.array_equal(new_lev, lev[keep]):
                order = np.argsort(new_lev, kind="stable")
                sel = np.flatnonzero(keep)[order]
                new_lev = new_lev[order]
                wk = wk.take(sel)
                # keep y = ρ·u when ρ changes
                wk.u *= (self.rho[lev[sel]] / self.rho[new_lev]).T.astype(dt)
                wk.lev = new_lev
            if stop:
                break
        if wk.idx.size and not np.all(wk.active):
            wk = wk.take(np.flatnonzero(wk.active))
        wk.it = it
        return wk if wk.idx.size else None

    def _adapt(
        self, lev: npt.NDArray[np.intp], pr: F64, n_p: F64, dr: F64, n_d: F64
    ) -> npt.NDArray[np.intp]:
        """OSQP's ρ estimate ρ·sqrt((r_p/n_p) / (r_d/n_d)), snapped to the ladder."""
        cfg = self.cfg
        rho = self.rho_scalar[lev]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            ratio = (pr / np.maximum(n_p, 1e-12)) / np.maximum(
                dr / np.maximum(n_d, 1e-12), 1e-30
            )
            est = rho * np.sqrt(ratio)
        change = (est > cfg.adaptive_rho_tolerance * rho) | (
            est < rho / cfg.adaptive_rho_tolerance
        )
        change &= np.isfinite(est) & (est > 0)
        if not np.any(change):
            return lev
        with np.errstate(divide="ignore", invalid="ignore"):
            j = np.rint(np.log(est / cfg.rho) / np.log(cfg.rho_step)) + self.level0
        j = np.clip(np.nan_to_num(j), 0, self.n_levels - 1).astype(np.intp)
        return np.where(change, j, lev)


@dataclass(slots=True)
class _Work:
    """ADMM state of the problems still iterating.

    Arrays are (rows, problems); problems are sorted by ρ level.
    """

    idx: npt.NDArray[np.intp]
    z: Arr
    u: Arr
    lev: npt.NDArray[np.intp]
    lb: Arr
    ub: Arr
    qb: F64
    hb: F64 | None
    qb32: Arr
    active: npt.NDArray[np.bool_]
    it: int = 0

    def take(self, sel: npt.NDArray[np.intp]) -> _Work:
        return _Work(
            self.idx[sel],
            self.z[:, sel],
            self.u[:, sel],
            self.lev[sel],
            self.lb[:, sel],
            self.ub[:, sel],
            self.qb[:, sel],
            None if self.hb is None else self.hb[:, sel],
            self.qb32[:, sel],
            self.active[sel],
            self.it,
        )

    @staticmethod
    def concat(parts: list[_Work]) -> _Work:
        def cat(a: list[Arr]) -> Arr:
            return np.concatenate(a, axis=1)

        hb = None
        if parts[0].hb is not None:
            hb = cat([p.hb for p in parts if p.hb is not None])
        w = _Work(
            np.concatenate([p.idx for p in parts]),
            cat([p.z for p in parts]),
            cat([p.u for p in parts]),
            np.concatenate([p.lev for p in parts]),
            cat([p.lb for p in parts]),
            cat([p.ub for p in parts]),
            cat([p.qb for p in parts]),
            hb,
            cat([p.qb32 for p in parts]),
            np.concatenate([p.active for p in parts]),
            parts[0].it,
        )
        return w.take(np.argsort(w.lev, kind="stable"))


@dataclass(slots=True)
class _Out:
    """Result arrays of a whole batch, filled as problems finish."""

    x: F64
    z: F64
    y: F64
    pr: F64
    dr: F64
    iters: npt.NDArray[np.int32]
    status: npt.NDArray[np.int8]


# ------------------------------------------------------------ exact OSQP reference


class OSQPReference:
    """Exact per-problem solver: the compact QP in standard OSQP form.

    Variables (x, e, s⁺, s⁻): e_i ≥ max(r_i, 0) is the epigraph of each hinge row
    (cost h_i·e_i), and s⁺_i, s⁻_i ≥ 0 are the slacks of each soft row (cost
    w1·(s⁺ + s⁻) + ½·w2·(s⁺² + s⁻²)), so that

        min ½xᵀPx + qᵀx + hᵀe + w1ᵀ(s⁺+s⁻) + ½(s⁺ᵀW2s⁺ + s⁻ᵀW2s⁻)
        s.t. l_h ≤ A_h x ≤ u_h,  A_h x − e ≤ 0,  e ≥ 0,  l_b ≤ A_b x ≤ u_b,
             A_s x + s⁺ ≥ l_s,  A_s x − s⁻ ≤ u_s,  s⁺, s⁻ ≥ 0.

    One OSQP object is set up once for the structure; every problem only updates the
    vectors (q, l, u), so its factorisation is reused.

    Args:
        structure: The shared data.
        eps: eps_abs = eps_rel of OSQP.
        polish: Solution polishing.
        max_iter: OSQP iteration limit.
        warm_starting: Let OSQP start from the previous solution.
    """

    def __init__(
        self,
        structure: QPStructure,
        *,
        eps: float = 1e-7,
        polish: bool = True,
        max_iter: int = 50_000,
        warm_starting: bool = True,
    ):
        import osqp

        s = structure
        self.s = s
        n, mh, mb, ms = s.n, s.m_hinge, s.m_box, s.m_soft
        Ah, Ab_, As = s.A[:mh], s.A[mh : mh + mb], s.A[mh + mb :]
        self.ne = n + mh + 2 * ms
        Z = sp.csc_matrix
        P = sp.block_diag(
            [sp.csc_matrix(s.P), Z((mh, mh)), sp.diags(s.w2), sp.diags(s.w2)],
            format="csc",
        )
        I_h, I_s = sp.identity(mh), sp.identity(ms)
        rows = [
            sp.hstack([Z(Ah), Z((mh, mh)), Z((mh, ms)), Z((mh, ms))]),
            sp.hstack([Z(-Ah), I_h, Z((mh, ms)), Z((mh, ms))]),
            sp.hstack([Z((mh, n)), I_h, Z((mh, ms)), Z((mh, ms))]),
            sp.hstack([Z(Ab_), Z((mb, mh)), Z((mb, ms)), Z((mb, ms))]),
            sp.hstack([Z(As), Z((ms, mh)), I_s, Z((ms, ms))]),
            sp.hstack([Z(As), Z((ms, mh)), Z((ms, ms)), -I_s]),
            sp.hstack([Z((2 * ms, n + mh)), sp.identity(2 * ms)]),
        ]
        A = sp.vstack(rows, format="csc")
        A.eliminate_zeros()
        self.me = A.shape[0]
        self._inf = float(osqp.constant("OSQP_INFTY"))
        self._solver = osqp.OSQP()
        q0 = np.zeros(self.ne)
        l0, u0 = self._bounds(np.zeros(s.m), np.zeros(s.m))
        self._solver.setup(
            sp.triu(P, format="csc"),
            q0,
            A,
            l0,
            u0,
            eps_abs=eps,
            eps_rel=eps,
            polishing=polish,
            max_iter=max_iter,
            verbose=False,
            warm_starting=warm_starting,
            polish_refine_iter=10,
        )
        self.last_y = np.zeros(s.m)  # compact duals of the last solve_one
        self._warm_starting = warm_starting
        self._ok = {
            int(osqp.SolverStatus.OSQP_SOLVED),
            int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
        }

    def _bounds(self, l: F64, u: F64) -> tuple[F64, F64]:
        s, inf = self.s, self._inf
        mh, mb, ms = s.m_hinge, s.m_box, s.m_soft
        l = np.clip(l, -inf, inf)
        u = np.clip(u, -inf, inf)
        lo = np.concatenate(
            [
                l[:mh],
                np.zeros(mh),
                np.zeros(mh),
                l[mh : mh + mb],
                l[mh + mb :],
                np.full(ms, -inf),
                np.zeros(2 * ms),
            ]
        )
        hi = np.concatenate(
            [
                u[:mh],
                np.full(mh, inf),
                np.full(mh, inf),
                u[mh : mh + mb],
                np.full(ms, inf),
                u[mh + mb :],
                np.full(2 * ms, inf),
            ]
        )
        return lo, hi

    def _q(self, q: F64, h: F64 | None) -> F64:
        s = self.s
        mh = s.m_hinge
        hh = np.zeros(mh) if h is None else np.broadcast_to(np.asarray(h, float), (mh,))
        return np.concatenate([q, hh, s.w1, s.w1])

    def solve_one(
        self, q: F64, l: F64, u: F64, h: F64 | None = None, *, x0: F64 | None = None
    ) -> tuple[F64, bool]:
        """Solve one problem exactly.

        Args:
            q: (n,) linear cost.
            l: (m,) lower row bounds.
            u: (m,) upper row bounds.
            h: (m_hinge,) or (1,) hinge slopes; zero when None.
            x0: Optional (n,) warm start of x.

        Returns:
            (x (n,), solved) where ``solved`` is OSQP's status solved or solved-inaccurate.
        """
        lo, hi = self._bounds(l, u)
        self._solver.update(q=self._q(q, h), l=lo, u=hi)
        if x0 is not None and self._warm_starting:
            self._solver.warm_start(
                x=np.concatenate([x0, np.zeros(self.ne - self.s.n)])
            )
        with _quiet_stdout():
            res = self._solver.solve(raise_error=False)
        ok = int(res.info.status_val) in self._ok and np.all(np.isfinite(res.x))
        self.last_y = self._compact_dual(np.asarray(res.y, dtype=np.float64))
        return np.asarray(res.x[: self.s.n], dtype=np.float64), bool(ok)

    def _compact_dual(self, ye: F64) -> F64:
        """Duals of the compact rows from those of the standard form."""
        s = self.s
        mh, mb, ms = s.m_hinge, s.m_box, s.m_soft
        o = np.cumsum([0, mh, mh, mh, mb, ms, ms])
        return np.concatenate(
            [
                ye[o[0] : o[1]] - ye[o[1] : o[2]],
                ye[o[3] : o[4]],
                ye[o[4] : o[5]] + ye[o[5] : o[6]],
            ]
        )

    def solve_batch(
        self, q: F64, l: F64, u: F64, h: F64 | None = None
    ) -> tuple[F64, npt.NDArray[np.bool_]]:
        """Solve the problems one by one (the per-problem loop baseline).

        Returns:
            (x (B, n), solved (B,)).
        """
        B = q.shape[0]
        x = np.zeros((B, self.s.n))
        ok = np.zeros(B, bool)
        hh = None if h is None else np.broadcast_to(h, (B, np.shape(h)[1]))
        for b in range(B):
            x[b], ok[b] = self.solve_one(
                q[b], l[b], u[b], None if hh is None else hh[b]
            )
        return x, ok
