"""Soundness of the robust verdict (latency, perception error) against brute force.

:func:`verify_robust` draws measured states (the distribution of
:func:`~safin.safety.verify.sample_states`, with a share moved next to the robust
verdict's own boundary) and, where τ > 0, random committed commands
(a_x ~ U[−a_x_d, a_x_a], a_y ~ U[−a_y_plan, a_y_plan] per step). It judges each state
for both F modes with :func:`~safin.safety.robust.robust_safe_evasion`, and with the
brute force of :func:`~safin.safety.oracle.oracle_safe_delayed` at every one of a set
of *true* states in the perception box: its 16 corners (of p_l, v_l, p_f, v_f) and
``interior`` uniform points. With ``with_p`` every state also has an own-lane leader P
(:func:`~safin.safety.verify.sample_states`), a share of the near-boundary states is
moved next to the robust boundary in P's gap, and P's position and speed join the
box: its 64 corners (of p_l, v_l, p_f, v_f, p_P, v_P) and the interior points in
all six coordinates; the brute force then models P too (braking at D through the
committed steps and the evasion). The brute force calls a measured state safe only
if every sampled true state is safe, so

* false-safe (the verdict says safe, some sampled truth is unsafe) is a real
  soundness failure;
* false-unsafe (the verdict says unsafe, every sampled truth is safe) is an upper
  bound on the conservatism (more samples can only lower it).
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterable, Sequence

import numpy as np

from safin.config import Physics
from safin.safety.oracle import oracle_safe_delayed
from safin.safety.robust import robust_safe_evasion
from safin.safety.verify import MODES, VerifyRow, VerifyTable, sample_states
from safin.sim.state import TrafficState

__all__ = ["verify_robust"]


def _bisect_robust(
    s: TrafficState,
    cax: np.ndarray,
    cay: np.ndarray,
    field: str,
    lo: np.ndarray,
    hi: np.ndarray,
    aggressive: np.ndarray,
    phys: Physics,
    dt: float,
    iters: int = 40,
) -> tuple[np.ndarray, np.ndarray]:
    """``field`` moved to where the robust verdict flips (safe at ``hi``)."""

    def safe_at(val: np.ndarray) -> np.ndarray:
        return robust_safe_evasion(
            s.replace(**{field: val}), aggressive, phys,
            committed_ax=cax, committed_ay=cay, dt=dt,
        ).safe  # fmt: skip

    ok = safe_at(hi) & ~safe_at(lo)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        sm = safe_at(mid)
        hi = np.where(sm, mid, hi)
        lo = np.where(sm, lo, mid)
    return 0.5 * (lo + hi), ok


def _truths(
    s: TrafficState, phys: Physics, interior: int, rng: np.random.Generator
) -> list[TrafficState]:
    """The sampled true states of each row's perception box.

    Without P: the 16 corners of (p_l, v_l, p_f, v_f) and ``interior`` uniform
    points. With P (the state has ``xp``): the 64 corners of (p_l, v_l, p_f, v_f,
    p_P, v_P) and uniform points in all six; speeds clipped at 0.
    """
    ex, ev = phys.err_x, phys.err_v
    fields = ("xl", "vxl", "xf", "vxf") + (() if s.xp is None else ("xp", "vxp"))
    bound = {f: (ev if f.startswith("v") else ex) for f in fields}

    def moved(u: Sequence[np.ndarray | float]) -> TrafficState:
        new = {}
        for f, uf in zip(fields, u, strict=True):
            v = getattr(s, f) + uf * bound[f]
            new[f] = np.maximum(v, 0.0) if f.startswith("v") else v
        return s.replace(**new)

    k = len(fields)
    out = [moved(c) for c in itertools.product((-1.0, 1.0), repeat=k)]
    for _ in range(interior):
        out.append(moved(list(rng.uniform(-1.0, 1.0, (k, s.batch)))))
    return out


BLOCK = 512
"""Rows per unit of brute-force work."""


def _judge_block(
    truths: list[TrafficState],
    cax: np.ndarray,
    cay: np.ndarray,
    extra: np.ndarray,
    phys: Physics,
    dt: float,
    dt_max: float,
    n_t2: int,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per mode, (safe at every truth, smallest margin) of one block of rows.

    Rows already unsafe in both modes are not judged at the later truths.
    """
    n = truths[0].batch
    o_safe = {m: np.ones(n, dtype=bool) for m in MODES}
    worst = {m: np.full(n, np.inf) for m in MODES}
    for truth in truths:
        rows = np.flatnonzero(o_safe["aggressive"] | o_safe["cautious"])
        if rows.size == 0:
            break
        orc = oracle_safe_delayed(
            truth.take(rows), phys, cax[rows], cay[rows], dt,
            dt_max=dt_max, n_t2=n_t2, extra_t2=[extra[rows]],
        )  # fmt: skip
        for m in MODES:
            agg = m == "aggressive"
            o_safe[m][rows] &= orc.safe(agg)
            worst[m][rows] = np.minimum(worst[m][rows], orc.margin(agg))
    return {m: (o_safe[m], worst[m]) for m in MODES}


def verify_robust(
    n: int,
    seed: int,
    phys: Physics,
    *,
    dt: float = 0.1,
    interior: int = 4,
    near_fraction: float = 0.3,
    band: float = 0.05,
    dt_max: float = 0.002,
    n_t2: int = 25,
    with_p: bool = False,
    jobs: int = 1,
    progress: bool = False,
) -> VerifyTable:
    """The robust verdict against the brute force over the perception box.

    Args:
        n: Measured states (the same for both F modes).
        seed: Seed of the states, commands and interior samples.
        phys: Constants, with the latency and error bounds to verify.
        dt: Step [s] (τ must be a multiple of it).
        interior: Uniform interior samples of each box, besides its 16 corners.
        near_fraction: Share of states moved to within ±``band`` of the robust
            boundary (of the L gap or the F gap, alternately, for either mode).
        band: Half-width of that band [m].
        dt_max: Brute-force time-grid spacing [s].
        n_t2: Brute-force t_2 grid size.
        with_p: Every state has an own-lane leader P, measured with the same error
            bounds as L (module docstring); the near-boundary states then cycle
            through the L gap, the F gap and the P gap.
        jobs: Worker processes for the brute force (the result does not depend
            on it).
        progress: Show a progress bar.

    Returns:
        A :class:`~safin.safety.verify.VerifyTable` with rows ``robust`` per mode.
    """
    if n <= 0:
        raise ValueError(f"n: must be a positive number of states, got {n}")
    k = phys.latency_steps(dt)
    rng = np.random.default_rng(seed)
    s, _ = sample_states(n, rng, phys, near_fraction=0.0, with_p=with_p)
    cax = rng.uniform(-phys.a_x_d, phys.a_x_a, (n, k))
    cay = rng.uniform(-phys.a_y_plan, phys.a_y_plan, (n, k))
    near = np.zeros(n, dtype=bool)
    n_near = round(near_fraction * n)
    if n_near:
        idx = rng.choice(n, size=n_near, replace=False)
        sub = s.take(idx)
        aggr = np.arange(n_near) % 2 == 0
        which = (np.arange(n_near) // 2) % (3 if with_p else 2)  # 0 L, 1 F, 2 P
        by_leader, by_follower = which == 0, which == 1
        c_x, c_y = cax[idx], cay[idx]
        xl_b, ok_l = _bisect_robust(
            sub, c_x, c_y, "xl", sub.x - 10.0, sub.x + 200.0, aggr, phys, dt
        )
        xf_b, ok_f = _bisect_robust(
            sub, c_x, c_y, "xf", sub.x + 10.0, sub.x - 200.0, aggr, phys, dt
        )
        off = rng.uniform(-band, band, n_near)
        xl = s.xl.copy()
        xf = s.xf.copy()
        xl[idx] = np.where(by_leader & ok_l, xl_b + off, sub.xl)
        xf[idx] = np.where(by_follower & ok_f, xf_b - off, sub.xf)
        s = s.replace(xl=xl, xf=xf)
        moved = (by_leader & ok_l) | (by_follower & ok_f)
        if with_p:
            assert sub.xp is not None
            assert s.xp is not None
            by_p = which == 2
            xp_b, ok_p = _bisect_robust(
                sub, c_x, c_y, "xp", sub.x - 10.0, sub.x + 300.0, aggr, phys, dt
            )
            xp = s.xp.copy()
            xp[idx] = np.where(by_p & ok_p, xp_b + off, sub.xp)
            s = s.replace(xp=xp)
            moved |= by_p & ok_p
        near[idx[moved]] = True
    verdict = {
        m: robust_safe_evasion(
            s, m == "aggressive", phys, committed_ax=cax, committed_ay=cay, dt=dt
        )
        for m in MODES
    }
    # The brute force: safe only if safe at every sampled true state, judged in
    # fixed blocks of rows (the same blocks whatever ``jobs``, so the result does
    # not depend on it), over ``jobs`` processes.
    extra = verdict["aggressive"].evasion.t2_best  # t_2 depends on L (and P) only
    truths = _truths(s, phys, interior, rng)
    blocks = [np.arange(i, min(i + BLOCK, n)) for i in range(0, n, BLOCK)]
    args = (
        ([t.take(r) for t in truths], cax[r], cay[r], extra[r], phys, dt, dt_max, n_t2)
        for r in blocks
    )
    o_safe = {m: np.ones(n, dtype=bool) for m in MODES}
    worst = {m: np.full(n, np.inf) for m in MODES}
    bar = None
    if progress:
        from safin.progress import progress_bar

        bar = progress_bar(total=n, desc="verify (brute force)", unit="state")
    from safin.experiments.backends import make_executor

    # No pool for one job or one block: the blocks run here, one after another.
    pool = make_executor("local", jobs) if jobs > 1 and len(blocks) > 1 else None
    try:
        with pool or contextlib.nullcontext():
            results: Iterable[dict[str, tuple[np.ndarray, np.ndarray]]] = (
                (f.result() for f in [pool.submit(_judge_block, *a) for a in args])
                if pool is not None
                else (_judge_block(*a) for a in args)
            )
            for r, res in zip(blocks, results, strict=True):
                for m in MODES:
                    o_safe[m][r], worst[m][r] = res[m]
                if bar is not None:
                    bar.update(r.size)
    finally:
        if bar is not None:
            bar.close()
    out = []
    for m in MODES:
        says = verdict[m].safe
        fs = says & ~o_safe[m]
        fu = ~says & o_safe[m]
        out.append(
            VerifyRow(
                analysis="robust",
                mode=m,
                n=n,
                oracle_safe=int(o_safe[m].sum()),
                analysis_safe=int(says.sum()),
                false_safe=int(fs.sum()),
                false_unsafe=int(fu.sum()),
                worst_violation=float(np.min(worst[m][fs])) if fs.any() else np.nan,
            )
        )
    return VerifyTable(tuple(out), n, seed, phys, int(near.sum()), band, with_p)
