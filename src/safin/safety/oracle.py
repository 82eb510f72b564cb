"""Brute-force oracle of the safe-evasion question (docs/method.md §9), vectorized numpy.

A state is safe iff some t_2 keeps both centre gaps >= p_m at every time the ego
overlaps the target lane (p_y > y_s) during the evasion, against the same worst cases
as the analysis (docs/method.md §5.2: L brakes at D until it stops; F accelerates at a_{x,f,a},
or brakes at a_{x,f,d} until it stops). The oracle shares no algebra with
:mod:`safin.safety.evasion`:

* lateral: t_1 is found by bisection on the final height of the profile "−a until t_1,
  then +a until v_y = 0 at t_end" (the time-optimal return of docs/method.md §5.1), and the
  ends t_a, t_b of the overlap {p_y(t) > y_s} (one interval: the profile rises, then
  falls) by bisection on p_y(t) − y_s;
* time: a grid over the closed overlap [t_a, t_b] with spacing <= ``dt_max`` (2 ms by
  default) per state (the closure asks the same question, the gaps being
  continuous, and puts the entry and exit instants, where minima often lie, on the
  grid);
* t_2: a uniform grid of ``n_t2`` values over [0, t_end], plus any candidates the
  caller supplies (e.g. the analysis' own t_2, which the oracle then checks
  independently on its time grid).

No tolerance is added: the oracle demands gaps >= p_m, the analysis >= p_m + tol.

With an own-lane leader P (state fields ``xp``, ``vxp``, ``has_p``) the evasion must
also keep p_P − p_E >= p_m, P braking at D until it stops, at every time the ego
overlaps the original lane (p_y <= w_l − y_s) until both have stopped (after that the
gap is constant). The oracle checks it on its own grid over [t_P, T_stop]: t_P = 0
where the ego starts at or below w_l − y_s, else the descending crossing found by
bisection on the lateral profile; T_stop the latest stop of the ego (over every t_2
of the grid) or of P; grid times above w_l − y_s are masked out. Nothing of
:mod:`safin.safety.own_leader` is used.

Latency and perception error (:func:`oracle_safe_delayed`): for one *true* state, the
ego is stepped through the committed commands on a fine time grid (constant
accelerations, speed clipped at 0, integrated sub-step by sub-step), L and F at their
worst case alongside, the gaps checked at every grid point where the ego overlaps the
target lane, and the state reached at t + τ judged by :func:`oracle_safe`. An
own-lane leader P brakes at D alongside, sub-step by sub-step, and its gap must be
>= p_m at every grid point where the ego is at or below w_l − y_s. A measured state
is safe for the brute force only if that holds for every sampled true state of its
perception box (the caller samples them: corners and interior points, P's position
and speed among the box's coordinates).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from safin.config import Physics
from safin.sim.state import TrafficState
from safin.types import BoolB, FloatB

__all__ = [
    "OracleResult",
    "oracle_lateral",
    "oracle_safe",
    "oracle_safe_delayed",
    "overlap_interval",
    "own_lane_window_start",
]


@dataclass(frozen=True, slots=True)
class OracleResult:
    """Brute-force verdicts for both F modes; every field is ``(B,)``.

    Attributes:
        safe_aggressive: Some t_2 keeps both gaps >= p_m (F aggressive).
        safe_cautious: Same with F cautious.
        margin_aggressive: max over t_2 of (smallest gap − p_m) while overlapping,
            F aggressive [m] (+inf if the ego never overlaps the target lane).
        margin_cautious: Same with F cautious [m].
        t2_aggressive: The t_2 achieving ``margin_aggressive`` [s].
        t2_cautious: The t_2 achieving ``margin_cautious`` [s].
    """

    safe_aggressive: BoolB
    safe_cautious: BoolB
    margin_aggressive: FloatB
    margin_cautious: FloatB
    t2_aggressive: FloatB
    t2_cautious: FloatB

    def safe(self, aggressive: bool) -> BoolB:
        """The verdict for one mode."""
        return self.safe_aggressive if aggressive else self.safe_cautious

    def margin(self, aggressive: bool) -> FloatB:
        """The best margin for one mode [m]."""
        return self.margin_aggressive if aggressive else self.margin_cautious


def oracle_lateral(
    y: FloatB, vy: FloatB, phys: Physics, iters: int = 200
) -> tuple[FloatB, FloatB]:
    """(t_1, t_end) of the time-optimal lateral return, by bisection [s].

    The profile is −a on [0, t_1], then +a until v_y = 0 at t_end, with t_1 >=
    max(v_y, 0)/a so that the +a phase only brakes. Its final height
    h(t_1) = y + v_y t_1 − a t_1²/2 − (v_y − a t_1)²/(2a) decreases in t_1; t_1 solves
    h(t_1) = y_s, or is max(v_y, 0)/a if h is already <= y_s there.

    Args:
        y: (B,) lateral position [m].
        vy: (B,) lateral speed [m/s].
        phys: Constants (a_y_evasion, y_s).
        iters: Bisection steps.
    """
    a, ys = phys.a_y_evasion, phys.y_s

    def height(t1: FloatB) -> FloatB:
        w = vy - a * t1
        return np.asarray(y + vy * t1 - 0.5 * a * t1 * t1 - w * w / (2 * a))

    lo = np.maximum(vy, 0.0) / a
    h0 = height(lo)
    hi = lo + np.sqrt(np.maximum(h0 - ys, 0.0) / a) + 1.0
    need = h0 > ys
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        above = height(mid) > ys
        lo = np.where(need & above, mid, lo)
        hi = np.where(need & ~above, mid, hi)
    t1 = np.where(need, hi, lo)
    t_end = t1 + np.maximum(a * t1 - vy, 0.0) / a
    return t1, t_end


def oracle_safe(
    state: TrafficState,
    phys: Physics,
    *,
    dt_max: float = 0.002,
    n_t2: int = 25,
    extra_t2: Sequence[FloatB] = (),
    chunk: int = 128,
    progress: Callable[[int], None] | None = None,
    cautious_f: tuple[FloatB, FloatB] | None = None,
) -> OracleResult:
    """Brute-force safety of each state for both F modes (docs/method.md §9).

    Args:
        state: (B,) states.
        phys: Constants (same worst cases as the analysis).
        dt_max: Largest time-grid spacing [s].
        n_t2: Uniform t_2 grid size over [0, t_end].
        extra_t2: Further (B,) t_2 candidates [s]; nan entries are ignored.
        chunk: Rows per vectorized block (memory ~ chunk x t_end/dt_max x 8 B x 12).
        progress: Called with the number of rows after each block.
        cautious_f: F's (position, speed), each (B,), for the cautious mode where
            it differs from ``state``'s (both modes then share the ego's motion
            and L's: :func:`oracle_safe_delayed`).

    Returns:
        The :class:`OracleResult`.
    """
    b = state.batch
    out = {k: np.empty(b) for k in ("ma", "mc", "ta", "tc")}
    for start in range(0, b, chunk):
        sl = slice(start, min(start + chunk, b))
        extras = [np.asarray(e, dtype=np.float64)[sl] for e in extra_t2]
        fc = None if cautious_f is None else (cautious_f[0][sl], cautious_f[1][sl])
        ma, mc, ta, tc = _oracle_chunk(state.take(sl), phys, dt_max, n_t2, extras, fc)
        out["ma"][sl], out["mc"][sl], out["ta"][sl], out["tc"][sl] = ma, mc, ta, tc
        if progress is not None:
            progress(sl.stop - sl.start)
    return OracleResult(
        safe_aggressive=out["ma"] >= 0.0,
        safe_cautious=out["mc"] >= 0.0,
        margin_aggressive=out["ma"],
        margin_cautious=out["mc"],
        t2_aggressive=out["ta"],
        t2_cautious=out["tc"],
    )


def _bisect_crossing(
    f: Callable[[FloatB], FloatB], lo: FloatB, hi: FloatB, iters: int = 100
) -> FloatB:
    """Bisection for f = 0 on [lo, hi] where f(lo) <= 0 < f(hi) (either order)."""
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        pos = f(mid) > 0.0
        hi = np.where(pos, mid, hi)
        lo = np.where(pos, lo, mid)
    return np.asarray(0.5 * (lo + hi), dtype=np.float64)


def overlap_interval(
    y: FloatB, vy: FloatB, phys: Physics
) -> tuple[FloatB, FloatB, BoolB]:
    """[t_a, t_b], the closure of {t : p_y(t) > y_s} along the lateral return.

    The return (:func:`oracle_lateral`) rises until t_peak = max(v_y, 0)/a and falls
    until t_end, so the overlap is one interval; its ends are found by bisection.

    Returns:
        (t_a, t_b, overlaps): each (B,); t_a = t_b = 0 where it never overlaps.
    """
    a, ys = phys.a_y_evasion, phys.y_s
    t1, t_end = oracle_lateral(y, vy, phys)
    y1 = y + vy * t1 - 0.5 * a * t1 * t1
    vy1 = vy - a * t1

    def height(t: FloatB) -> FloatB:
        h = t - t1
        return np.asarray(
            np.where(
                t <= t1, y + vy * t - 0.5 * a * t * t, y1 + vy1 * h + 0.5 * a * h * h
            )
            - ys
        )

    t_peak = np.minimum(np.maximum(vy, 0.0) / a, t1)
    overlaps = height(t_peak) > 0.0
    zero = np.zeros_like(y)
    t_a = np.where(
        overlaps & (height(zero) <= 0.0), _bisect_crossing(height, zero, t_peak), 0.0
    )
    t_b = np.where(
        overlaps & (height(t_end) <= 0.0),
        _bisect_crossing(height, t_end, t_peak),
        t_end,
    )
    return (
        np.where(overlaps, t_a, 0.0),
        np.where(overlaps, t_b, 0.0),
        np.asarray(overlaps, dtype=bool),
    )


def _lateral_height(y: FloatB, vy: FloatB, phys: Physics) -> Callable[[FloatB], FloatB]:
    """p_y(t) along the lateral return of :func:`oracle_lateral` (at rest after t_end)."""
    a = phys.a_y_evasion
    t1, t_end = oracle_lateral(y, vy, phys)
    y1 = y + vy * t1 - 0.5 * a * t1 * t1
    vy1 = vy - a * t1

    def height(t: FloatB) -> FloatB:
        if t.ndim == 2:
            t1c, t_endc, yc, vyc, y1c, vy1c = (
                _col(v) for v in (t1, t_end, y, vy, y1, vy1)
            )
        else:
            t1c, t_endc, yc, vyc, y1c, vy1c = t1, t_end, y, vy, y1, vy1
        h = np.minimum(t, t_endc) - t1c
        return np.asarray(
            np.where(
                t <= t1c,
                yc + vyc * t - 0.5 * a * t * t,
                y1c + vy1c * h + 0.5 * a * h * h,
            )
        )

    return height


def own_lane_window_start(y: FloatB, vy: FloatB, phys: Physics) -> FloatB:
    """t_P: the first time the lateral return is at or below w_l − y_s, by bisection [s].

    0 where the ego starts there; else the descending crossing (the return rises to
    its apex at max(v_y, 0)/a, then falls to y_s).
    """
    a = phys.a_y_evasion
    level = phys.w_l - phys.y_s
    t1, t_end = oracle_lateral(y, vy, phys)
    height = _lateral_height(y, vy, phys)
    above = y > level
    t_peak = np.minimum(np.maximum(vy, 0.0) / a, t1)

    def f(t: FloatB) -> FloatB:  # > 0 on the side of the apex
        return np.asarray(height(t) - level)

    # f(t_peak) > 0 >= f(t_end) where above; bisection between them.
    lo, hi = t_peak.copy(), t_end.copy()
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        pos = f(mid) > 0.0
        lo = np.where(pos, mid, lo)
        hi = np.where(pos, hi, mid)
    return np.asarray(np.where(above, hi, 0.0), dtype=np.float64)


def _col(v: FloatB) -> FloatB:
    """(B,) -> (B, 1)."""
    return v[:, None]


def _oracle_chunk(
    s: TrafficState,
    phys: Physics,
    dt_max: float,
    n_t2: int,
    extras: list[FloatB],
    cautious_f: tuple[FloatB, FloatB] | None = None,
) -> tuple[FloatB, FloatB, FloatB, FloatB]:
    aa, d = phys.a_x_a, phys.a_x_d
    afa, afd = phys.a_x_f_a, phys.a_x_f_d
    pm = phys.p_m
    nb = s.batch
    _, t_end = oracle_lateral(s.y, s.vy, phys)
    t_a, t_b, overlaps = overlap_interval(s.y, s.vy, phys)
    span = t_b - t_a
    n_t = max(int(np.ceil(float(np.max(span, initial=0.0)) / dt_max)) + 1, 2)
    # (B, N) time grid over the closed overlap [t_a, t_b], spacing <= dt_max [s].
    t = _col(t_a) + _col(span) * np.linspace(0.0, 1.0, n_t)[None, :]
    tt = t * t
    # Worst-case L and F on the grid.
    t_ls = _col(s.vxl / d)
    p_l = np.where(
        t < t_ls,
        _col(s.xl) + _col(s.vxl) * t - 0.5 * d * tt,
        _col(s.xl + s.vxl * s.vxl / (2 * d)),
    )
    p_fa = _col(s.xf) + _col(s.vxf) * t + 0.5 * afa * tt
    xfc, vxfc = (s.xf, s.vxf) if cautious_f is None else cautious_f
    p_fc = np.where(
        t < _col(vxfc / afd),
        _col(xfc) + _col(vxfc) * t - 0.5 * afd * tt,
        _col(xfc + vxfc * vxfc / (2 * afd)),
    )
    p_acc = _col(s.x) + _col(s.vx) * t + 0.5 * aa * tt  # ego while accelerating
    cands = [t_end * f for f in np.linspace(0.0, 1.0, n_t2)]
    cands += [np.where(np.isnan(e), 0.0, np.clip(e, 0.0, t_end)) for e in extras]
    best_a = np.full(nb, -np.inf)
    best_c = np.full(nb, -np.inf)
    arg_a = np.zeros(nb)
    arg_c = np.zeros(nb)

    def ego_on(tg: FloatB, pa: FloatB, t2: FloatB) -> FloatB:
        # +A until t2, then −D, frozen after the stop, on the (B, N) grid tg.
        v2 = s.vx + aa * t2
        p2 = s.x + s.vx * t2 + 0.5 * aa * t2 * t2
        t_es = t2 + v2 / d
        tb = np.minimum(tg, _col(t_es)) - _col(t2)
        p_brake = _col(p2) + _col(v2) * tb - 0.5 * d * tb * tb
        return np.asarray(np.where(tg <= _col(t2), pa, p_brake))

    with_p = s.xp is not None and bool(s.p_mask().any())
    if with_p:
        assert s.xp is not None
        assert s.vxp is not None
        # The own-lane leader: grid over [t_P, T_stop], masked to p_y <= w_l − y_s.
        t_p = own_lane_window_start(s.y, s.vy, phys)
        t_stop = np.maximum(t_end + (s.vx + aa * t_end) / d, s.vxp / d)
        span_p = np.maximum(t_stop - t_p, 0.0)
        n_p = max(int(np.ceil(float(np.max(span_p, initial=0.0)) / dt_max)) + 1, 2)
        tp = _col(t_p) + _col(span_p) * np.linspace(0.0, 1.0, n_p)[None, :]
        in_lane = _lateral_height(s.y, s.vy, phys)(tp) <= phys.w_l - phys.y_s
        p_pp = np.where(
            tp < _col(s.vxp / d),
            _col(s.xp) + _col(s.vxp) * tp - 0.5 * d * tp * tp,
            _col(s.xp + s.vxp * s.vxp / (2 * d)),
        )
        p_acc_p = _col(s.x) + _col(s.vx) * tp + 0.5 * aa * tp * tp
        hp = s.p_mask()
    for t2 in cands:
        p_e = ego_on(t, p_acc, t2)
        g_l = np.min(p_l - p_e, axis=1)
        g_a = np.minimum(g_l, np.min(p_e - p_fa, axis=1)) - pm
        g_c = np.minimum(g_l, np.min(p_e - p_fc, axis=1)) - pm
        if with_p:
            g_a = np.where(overlaps, g_a, np.inf)
            g_c = np.where(overlaps, g_c, np.inf)
            gap_p = np.where(in_lane, p_pp - ego_on(tp, p_acc_p, t2), np.inf)
            g_p = np.where(hp, np.min(gap_p, axis=1) - pm, np.inf)
            g_a = np.minimum(g_a, g_p)
            g_c = np.minimum(g_c, g_p)
        up_a, up_c = g_a > best_a, g_c > best_c
        best_a = np.where(up_a, g_a, best_a)
        best_c = np.where(up_c, g_c, best_c)
        arg_a = np.where(up_a, t2, arg_a)
        arg_c = np.where(up_c, t2, arg_c)
    if not with_p:
        best_a = np.where(overlaps, best_a, np.inf)
        best_c = np.where(overlaps, best_c, np.inf)
    return best_a, best_c, arg_a, arg_c


def _substep(
    p: FloatB, v: FloatB, a: FloatB | float, h: float
) -> tuple[FloatB, FloatB]:
    """One sub-step of constant a; a vehicle that would reverse stops and stays."""
    v_end = v + a * h
    with np.errstate(divide="ignore", invalid="ignore"):
        p_stop = p + np.where(v_end < 0.0, v * v / (-2.0 * np.minimum(a, -1e-300)), 0.0)
    p_end = np.where(v_end < 0.0, p_stop, p + v * h + 0.5 * a * h * h)
    return np.asarray(p_end), np.asarray(np.maximum(v_end, 0.0))


def oracle_safe_delayed(
    state: TrafficState,
    phys: Physics,
    committed_ax: FloatB,
    committed_ay: FloatB,
    dt: float,
    *,
    dt_max: float = 0.002,
    **kwargs: object,
) -> OracleResult:
    """Brute force with the ego's committed commands acting first (latency).

    Over [0, n δt] the ego holds (committed_ax[:, j], committed_ay[:, j]) on step j,
    on a grid of spacing <= ``dt_max``; L brakes at D, F accelerates at a_{x,f,a}
    (aggressive) or brakes at a_{x,f,d} (cautious); at every grid point with
    p_y > y_s both gaps must be >= p_m. With an own-lane leader P (rows with
    ``has_p``), P brakes at D too and p_P − p_E >= p_m must hold at every grid point
    with p_y <= w_l − y_s. The states reached at n δt (one per F mode, with P where
    the state has it) are then judged by :func:`oracle_safe` (its keyword arguments
    pass through). ``state`` is one true state per row (the perception box is the
    caller's).

    Returns:
        The :class:`OracleResult` (margins of the final states, −inf where a gap
        fails during the committed steps).
    """
    cax = np.asarray(committed_ax, dtype=np.float64)
    cay = np.asarray(committed_ay, dtype=np.float64)
    n = cax.shape[1] if cax.ndim == 2 else 0
    if n == 0:
        return oracle_safe(state, phys, dt_max=dt_max, **kwargs)  # type: ignore[arg-type]
    s = state
    m = max(int(np.ceil(dt / dt_max)), 1)
    h = dt / m
    ys, pm = phys.y_s, phys.p_m
    x, vx, y, vy = s.x, s.vx, s.y, s.vy
    xl, vxl = s.xl, s.vxl
    fa, vfa = s.xf, s.vxf
    fc, vfc = s.xf, s.vxf
    ok_a = np.ones(s.batch, dtype=bool)
    ok_c = np.ones(s.batch, dtype=bool)
    with_p = s.xp is not None and s.vxp is not None
    hp = s.p_mask()
    xp = s.xp if s.xp is not None else np.zeros(s.batch)
    vxp = s.vxp if s.vxp is not None else np.zeros(s.batch)
    level_p = phys.w_l - ys  # at or below it the ego overlaps the original lane

    def check() -> None:
        inside = y > ys
        gl = xl - x >= pm
        ok_a[:] &= ~inside | (gl & (x - fa >= pm))
        ok_c[:] &= ~inside | (gl & (x - fc >= pm))
        if with_p:
            gp = ~(hp & (y <= level_p)) | (xp - x >= pm)
            ok_a[:] &= gp
            ok_c[:] &= gp

    check()
    for j in range(n):
        for _ in range(m):
            x, vx = _substep(x, vx, cax[:, j], h)
            y, vy = y + vy * h + 0.5 * cay[:, j] * h * h, vy + cay[:, j] * h
            xl, vxl = _substep(xl, vxl, -phys.a_x_d, h)
            fa, vfa = _substep(fa, vfa, phys.a_x_f_a, h)
            fc, vfc = _substep(fc, vfc, -phys.a_x_f_d, h)
            if with_p:
                xp, vxp = _substep(xp, vxp, -phys.a_x_d, h)
            check()
    end_a = TrafficState(x, y, vx, vy, xl, vxl, fa, vfa)
    if with_p:
        end_a = end_a.with_own_leader(xp, vxp, hp)
    # One brute force for both modes: they share the ego's and L's (and P's)
    # motion; the cautious mode reads F's own end state (fc, vfc).
    r = oracle_safe(
        end_a,
        phys,
        dt_max=dt_max,
        cautious_f=(fc, vfc),
        **kwargs,  # type: ignore[arg-type]
    )
    ma = np.where(ok_a, r.margin_aggressive, -np.inf)
    mc = np.where(ok_c, r.margin_cautious, -np.inf)
    return OracleResult(
        safe_aggressive=ma >= 0.0,
        safe_cautious=mc >= 0.0,
        margin_aggressive=ma,
        margin_cautious=mc,
        t2_aggressive=r.t2_aggressive,
        t2_cautious=r.t2_cautious,
    )
