"""Soundness check of the safe-evasion analysis against brute force (docs/method.md §9).

:func:`verify` draws random states (the distribution of docs/method.md §9, plus entering, slow
and near-boundary states), judges each for both F modes with the exact analysis
(:func:`~safin.safety.evasion.safe_evasion`), the paper-faithful variant
(:func:`~safin.safety.reference.paper_safe_evasion`) and the brute-force oracle
(:func:`~safin.safety.oracle.oracle_safe`), and counts

* false-safe: the analysis says safe, brute force finds no safe evasion (unsound);
* false-unsafe: the analysis says unsafe, brute force finds one (conservative).

:func:`check_states` is the library side of ``safin check``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safin.config import Physics
from safin.safety.evasion import robust_margin, safe_evasion, safe_evasion_vectorized
from safin.safety.frame import POSITION_FIELDS, check_positions
from safin.safety.oracle import oracle_safe
from safin.safety.reference import paper_safe_evasion
from safin.sim.state import TrafficState

__all__ = [
    "VerifyRow",
    "VerifyTable",
    "check_states",
    "format_table",
    "sample_states",
    "verify",
]

MODES = ("aggressive", "cautious")
"""The F modes, as named on the command line."""


@dataclass(frozen=True, slots=True)
class VerifyRow:
    """One line of the soundness table.

    Attributes:
        analysis: "exact" or "paper-faithful".
        mode: "aggressive" or "cautious".
        n: States judged.
        oracle_safe: States the brute force finds safe.
        analysis_safe: States the analysis finds safe.
        false_safe: Analysis safe, brute force unsafe.
        false_unsafe: Analysis unsafe, brute force safe.
        worst_violation: Smallest brute-force margin (best gap − p_m, < 0) among the
            false-safe states [m]; nan if there are none.
    """

    analysis: str
    mode: str
    n: int
    oracle_safe: int
    analysis_safe: int
    false_safe: int
    false_unsafe: int
    worst_violation: float


@dataclass(frozen=True, slots=True)
class VerifyTable:
    """Result of :func:`verify`.

    Attributes:
        rows: Exact and paper-faithful, for both modes.
        n: States per mode.
        seed: Seed of the state sample.
        physics: Constants used.
        near_boundary: States placed within ±``band`` of the exact boundary.
        band: Half-width of the near-boundary band [m].
        with_p: The states had an own-lane leader P.
    """

    rows: tuple[VerifyRow, ...]
    n: int
    seed: int
    physics: Physics
    near_boundary: int
    band: float
    with_p: bool = False

    def row(self, analysis: str, mode: str) -> VerifyRow:
        """The row of one analysis and mode."""
        for r in self.rows:
            if r.analysis == analysis and r.mode == mode:
                return r
        raise KeyError((analysis, mode))


def _bisect_to_boundary(
    s: TrafficState,
    field: str,
    lo: np.ndarray,
    hi: np.ndarray,
    aggressive: np.ndarray,
    phys: Physics,
    iters: int = 48,
) -> tuple[np.ndarray, np.ndarray]:
    """Move ``field`` to where the exact verdict flips (safe at ``hi``, not at ``lo``).

    Returns the boundary value per row and whether the row has one in [lo, hi].
    """

    def safe_at(val: np.ndarray) -> np.ndarray:
        return safe_evasion_vectorized(s.replace(**{field: val}), aggressive, phys).safe

    ok = safe_at(hi) & ~safe_at(lo)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        sm = safe_at(mid)
        hi = np.where(sm, mid, hi)
        lo = np.where(sm, lo, mid)
    return 0.5 * (lo + hi), ok


def sample_states(
    n: int,
    rng: np.random.Generator,
    phys: Physics,
    *,
    near_fraction: float = 0.3,
    band: float = 0.05,
    with_p: bool = False,
) -> tuple[TrafficState, np.ndarray]:
    """Random states for the soundness check (docs/method.md §9 and harder cases).

    Mixture: 45 % the docs/method.md §9 distribution (p_y ~ U[y_s, 3.5], v_y ~ U[−1, 1], the
    three speeds ~ U[15, 35] m/s, both gaps ~ U[p_m, 45] m); 15 % entering states
    (p_y ~ U[0, y_s], v_y ~ U[0, 2]); 10 % slow traffic (speeds ~ U[0, 15], gaps
    ~ U[p_m, 30]: stops inside the evasion). Then a fraction ``near_fraction`` of
    the states has its L gap or its F gap (alternately) moved to within ±``band`` of
    the exact analysis' boundary for one of the modes (alternately).

    Args:
        n: Number of states.
        rng: Random generator.
        phys: Constants.
        near_fraction: Fraction of near-boundary states.
        band: Half-width of the near-boundary band [m].
        with_p: Also give every state an own-lane leader P (drawn after all the
            above, which stay the same draws): P's gap ~ U[p_m, 60] m (U[p_m, 30] in
            slow traffic), its speed from the state's speed range, 15 % of the
            states in E's own lane (p_y ~ U[−0.5, y_s], v_y ~ U[−1, 0]: braking
            behind P is their evasion), and a further ``near_fraction``/2 of the
            states moved to within ±``band`` of the exact boundary in P's gap.

    Returns:
        (states, near): the states and a (n,) bool mask of the near-boundary ones.
    """
    if n < 0:
        raise ValueError(f"n: must be >= 0, got {n}")
    ys, pm = phys.y_s, phys.p_m
    kind = rng.choice(3, size=n, p=[0.45 / 0.7, 0.15 / 0.7, 0.10 / 0.7])
    y = np.where(kind == 1, rng.uniform(0.0, ys, n), rng.uniform(ys, 3.5, n))
    vy = np.where(kind == 1, rng.uniform(0.0, 2.0, n), rng.uniform(-1.0, 1.0, n))
    slow = kind == 2
    v = np.where(slow, rng.uniform(0.0, 15.0, (3, n)), rng.uniform(15.0, 35.0, (3, n)))
    gmax = np.where(slow, 30.0, 45.0)
    gl = pm + (gmax - pm) * rng.random(n)
    gf = pm + (gmax - pm) * rng.random(n)
    s = TrafficState.from_arrays(
        x=np.zeros(n), y=y, vx=v[0], vy=vy, xl=gl, vxl=v[1], xf=-gf, vxf=v[2]
    )
    near = np.zeros(n, dtype=bool)
    n_near = round(near_fraction * n)
    if n_near:
        idx = rng.choice(n, size=n_near, replace=False)
        sub = s.take(idx)
        aggr = np.arange(n_near) % 2 == 0
        by_leader = (np.arange(n_near) // 2) % 2 == 0
        xl_b, ok_l = _bisect_to_boundary(
            sub, "xl", sub.x - 10.0, sub.x + 200.0, aggr, phys
        )
        # F further back is safer, so the safe end ("hi") is the far one.
        xf_b, ok_f = _bisect_to_boundary(
            sub, "xf", sub.x + 10.0, sub.x - 200.0, aggr, phys
        )
        off = rng.uniform(-band, band, n_near)
        xl = np.where(by_leader & ok_l, xl_b + off, sub.xl)
        xf = np.where(~by_leader & ok_f, xf_b - off, sub.xf)
        moved = (by_leader & ok_l) | (~by_leader & ok_f)
        s = s.replace(
            xl=_put(s.xl, idx, xl),
            xf=_put(s.xf, idx, xf),
        )
        near[idx[moved]] = True
    if with_p:
        s, near = _add_own_leader(s, near, rng, phys, slow, near_fraction, band)
    return s, near


def _add_own_leader(
    s: TrafficState,
    near: np.ndarray,
    rng: np.random.Generator,
    phys: Physics,
    slow: np.ndarray,
    near_fraction: float,
    band: float,
) -> tuple[TrafficState, np.ndarray]:
    """The own-lane leader P of :func:`sample_states` (``with_p``)."""
    n = s.batch
    pm = phys.p_m
    gmax = np.where(slow, 30.0, 60.0)
    gp = pm + (gmax - pm) * rng.random(n)
    vp = np.where(slow, rng.uniform(0.0, 15.0, n), rng.uniform(15.0, 35.0, n))
    own = rng.random(n) < 0.15
    y = np.where(own, rng.uniform(-0.5, phys.y_s, n), s.y)
    vy = np.where(own, rng.uniform(-1.0, 0.0, n), s.vy)
    s = s.replace(y=y, vy=vy).with_own_leader(s.x + gp, vp)
    near = near & ~own
    n_near = round(near_fraction / 2 * n)
    if n_near:
        idx = rng.choice(n, size=n_near, replace=False)
        sub = s.take(idx)
        aggr = np.arange(n_near) % 2 == 0
        xp_b, ok = _bisect_to_boundary(
            sub, "xp", sub.x - 10.0, sub.x + 300.0, aggr, phys
        )
        off = rng.uniform(-band, band, n_near)
        xp, xp_sub = s.xp, sub.xp
        assert xp is not None
        assert xp_sub is not None
        s = s.replace(xp=_put(xp, idx, np.where(ok, xp_b + off, xp_sub)))
        near[idx[ok]] = True
    return s, near


def _put(a: np.ndarray, idx: np.ndarray, vals: np.ndarray) -> np.ndarray:
    out = a.copy()
    out[idx] = vals
    return out


def verify(
    n: int,
    seed: int,
    phys: Physics | None = None,
    *,
    dt_max: float = 0.002,
    n_t2: int = 25,
    near_fraction: float = 0.3,
    band: float = 0.05,
    progress: bool = False,
    with_p: bool = False,
) -> VerifyTable:
    """Soundness of the exact and paper-faithful analyses against brute force (docs/method.md §9).

    The same n states are judged for both F modes. The oracle searches a uniform
    grid of ``n_t2`` values of t_2 plus the t_2 of both analyses, on a time grid of
    spacing <= ``dt_max``.

    Args:
        n: States (per mode; the same states serve both).
        seed: Seed of the state sample.
        phys: Constants; the defaults (docs/method.md §1) when None.
        dt_max: Oracle time-grid spacing [s].
        n_t2: Oracle t_2 grid size.
        near_fraction: Fraction of near-boundary states (see :func:`sample_states`).
        band: Half-width of the near-boundary band [m].
        progress: Show a progress bar over the oracle's states.
        with_p: Every state has an own-lane leader P (:func:`sample_states`); the
            oracle then models P too. The paper-faithful analysis ignores P (the
            paper has none), so its rows show what leaving P out costs.

    Returns:
        The :class:`VerifyTable`.
    """
    if n <= 0:
        raise ValueError(f"n: must be a positive number of states, got {n}")
    phys = phys or Physics()
    rng = np.random.default_rng(seed)
    s, near = sample_states(
        n, rng, phys, near_fraction=near_fraction, band=band, with_p=with_p
    )
    results = {
        ("exact", m): safe_evasion_vectorized(s, m == "aggressive", phys) for m in MODES
    }
    results.update(
        {
            ("paper-faithful", m): paper_safe_evasion(
                s.without_own_leader(), m == "aggressive", phys
            )
            for m in MODES
        }
    )
    # t_2 depends on L only, so the two modes share their candidates.
    extras = [
        results[("exact", "aggressive")].t2_best,
        results[("paper-faithful", "aggressive")].t2_best,
    ]
    from safin.progress import progress_bar

    with progress_bar(
        total=n, desc="brute-force oracle", unit="state", disable=not progress
    ) as bar:
        orc = oracle_safe(
            s, phys, dt_max=dt_max, n_t2=n_t2, extra_t2=extras, progress=bar.update
        )
    rows = []
    for analysis in ("exact", "paper-faithful"):
        for mode in MODES:
            res = results[(analysis, mode)]
            o_safe = orc.safe(mode == "aggressive")
            fs = res.safe & ~o_safe
            fu = ~res.safe & o_safe
            worst = (
                float(np.min(orc.margin(mode == "aggressive")[fs]))
                if fs.any()
                else np.nan
            )
            rows.append(
                VerifyRow(
                    analysis=analysis,
                    mode=mode,
                    n=n,
                    oracle_safe=int(o_safe.sum()),
                    analysis_safe=int(res.safe.sum()),
                    false_safe=int(fs.sum()),
                    false_unsafe=int(fu.sum()),
                    worst_violation=worst,
                )
            )
    return VerifyTable(tuple(rows), n, seed, phys, int(near.sum()), band, with_p)


def format_table(table: VerifyTable) -> str:
    """The table of :func:`verify` as aligned text (the layout of docs/method.md §9)."""
    p = table.physics
    head = (
        f"Safe-evasion soundness: {table.n} random states per mode (seed {table.seed}; "
        f"{table.near_boundary} within ±{table.band:g} m of the exact boundary); "
        f"a_y_evasion = {p.a_y_evasion:g}, p_m = {p.p_m:g}, w_v = {p.w_v:g}, "
        f"tol = {p.tol:g}"
        + (
            "; with an own-lane leader P"
            + (
                " (the paper-faithful analysis ignores it)"
                if any(r.analysis == "paper-faithful" for r in table.rows)
                else ""
            )
            if table.with_p
            else ""
        )
    )
    if not p.exact_world:
        head = head.replace("the exact boundary", "the robust verdict's boundary")
        head += (
            f"; latency = {p.latency:g} s, err_x = {p.err_x:g} m, "
            f"err_v = {p.err_v:g} m/s (brute force over the perception box"
            + (", P's position and speed included)" if table.with_p else ")")
        )
    cols = (
        "analysis",
        "mode",
        "oracle safe",
        "says safe, brute force unsafe",
        "says unsafe, brute force safe",
        "worst violation",
    )
    lines = [head, ""]
    data = []
    for r in table.rows:
        data.append(
            (
                r.analysis,
                r.mode,
                f"{r.oracle_safe / r.n:.1%}",
                f"{r.false_safe} ({r.false_safe / r.n:.2%})",
                f"{r.false_unsafe} ({r.false_unsafe / r.n:.2%})",
                "-" if np.isnan(r.worst_violation) else f"{-r.worst_violation:.3f} m",
            )
        )
    widths = [max(len(c), *(len(d[i]) for d in data)) for i, c in enumerate(cols)]
    fmt = " | ".join(f"{{:{w}}}" for w in widths)
    lines.append(fmt.format(*cols))
    lines.append("-+-".join("-" * w for w in widths))
    lines.extend(fmt.format(*d) for d in data)
    return "\n".join(lines)


def check_states(
    matrix: np.ndarray,
    mode: str,
    phys: Physics | None = None,
    *,
    own_leader: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Safe-evasion verdicts for logged states (``safin check``, docs/formats.md §2).

    Args:
        matrix: (B, 8) states, columns x, y, vx, vy, xl, vxl, xf, vxf.
        mode: "aggressive" or "cautious".
        phys: Constants; the defaults (docs/method.md §1) when None.
        own_leader: (xp, vxp, has_p) of an own-lane leader P, each (B,), or None.

    Returns:
        Columns ``safe`` (bool), ``t_yf`` [s], ``t2`` [s] (nan where unsafe),
        ``margin`` [m] (smallest gap − p_m along the evasion with the largest safe
        t_2, +inf where t_yf = 0) and ``robust_margin`` [m] (the same for the t_2
        that balances the two gaps: how far the state is from unsafe, see
        :func:`~safin.safety.evasion.robust_margin`), each (B,).

    Raises:
        ValueError: On a bad mode, shape, non-finite value, negative speed or a
            position too far from the origin for float64 to hold to tol/4
            (:func:`~safin.safety.frame.max_position`); the message names the field.
    """
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    arr = np.asarray(matrix, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == 8:
        arr = arr[None, :]
    state = TrafficState.from_matrix(arr)
    if own_leader is not None:
        state = state.with_own_leader(*own_leader)
    state.validate()
    phys = phys or Physics()
    for f in POSITION_FIELDS:
        check_positions(getattr(state, f), phys, f"column {f}")
    if state.xp is not None:
        check_positions(state.xp[state.p_mask()], phys, "column xp")
    aggressive = mode == "aggressive"
    res = safe_evasion(state, aggressive, phys)
    return {
        "safe": res.safe,
        "t_yf": res.t_yf,
        "t2": res.t2,
        "margin": res.margin,
        "robust_margin": robust_margin(state, aggressive, phys),
    }
