"""The clairvoyant ceiling: the best success rate any planner could reach on a class.

For each scenario of a seeded subsample (the first n of the class, the same scenarios
as Table 1's), a clairvoyant ego, which knows L's future and F's model (its IDM mode
and parameters) exactly, searches for a collision-free, completed lane change within
the ego's limits (a_x ∈ [−a_x_d, a_x_a] with the speed clipped at 0, |a_y| ≤ A):

- **Lateral.** A collision needs lateral overlap, |p_y − w_l| < w_v, i.e.
  p_y > w_l − w_v for an ego coming from y = 0; success needs p_y(T) ≥ w_l/2, which
  is inside that band. So a trajectory succeeds iff the ego is longitudinally clear of
  L and F (|Δx| ≥ l_v) at every step from its first step inside the band (its *entry
  step* k_e) to T, and entering later only removes constraints. The lateral family
  is "keep y = 0 until step w, then bang-bang towards w_l at ±A"
  (:func:`lateral_profile`); its entry steps k_e(w) are computed exactly on the grid.
- **Longitudinal.** Two-phase profiles: a_1 until step s, then a_2, with a_1, a_2 on
  a 1 m/s² grid over [−a_x_d, a_x_a] and s every 0.5 s (:func:`ax_profiles`,
  2,420 profiles). Each profile is simulated with the simulator's own dynamics and
  driver models (F reacts to the ego: a cautious F follows it), for every scenario
  and profile at once.
- A scenario is solved iff some profile's last overlapping step lb has an entry step
  k_e(w) ∈ (lb, K] (K: the latest entry that still ends at p_y(T) ≥ w_l/2).
- **With an own-lane leader P** (class 5), E must also be clear of P longitudinally
  while it overlaps the original lane (|p_y| < w_v): up to its exit step k_x(w)
  (:func:`exit_steps`; the family never returns). Both k_e and k_x increase with w,
  so the smallest w with k_e(w) > lb is the only candidate, and it is feasible iff
  k_x(w) is at most the profile's first P-overlapping step. The
  search also returns each scenario's earliest feasible entry, which gives stricter
  ceilings: the target lane entered by a deadline (:attr:`CeilingConfig.entry_by`).

Soundness: every success is a concrete trajectory; :func:`replay` drives found
trajectories through :func:`~safin.sim.rollout.rollout` (the Table 1 simulator), and
:func:`run_ceiling` raises unless the first :attr:`CeilingConfig.verify` of each class
all succeed there (``safin.experiments.ceiling_gap`` replays every one). The search covers a family, so the rate is a
lower bound on the true clairvoyant optimum; to keep it an upper bound for the
methods measured, a scenario that any given method solved (Table 1's chunk files)
counts as solved too (``from_methods`` counts them).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import Physics, SimConfig
from safin.experiments.table1 import wilson
from safin.io import atomic_write_text, run_metadata, write_json
from safin.sim.dynamics import integrate, integrate_clipped
from safin.sim.rollout import (
    leader_desired_speed,
    own_leader_accel,
    own_leader_desired_speed,
    rollout,
    traffic_accels,
)
from safin.sim.scenario import ScenarioBatch, sample_class
from safin.sim.state import Observation, TrafficState
from safin.types import FloatB

__all__ = [
    "CeilingConfig",
    "ReplayPlanner",
    "ax_profiles",
    "entry_steps",
    "exit_steps",
    "lateral_profile",
    "replay",
    "run_ceiling",
    "search",
]


@dataclass(frozen=True, slots=True)
class CeilingConfig:
    """Settings of the ceiling search.

    Attributes:
        n: Scenarios per class (the first n of Table 1's stream).
        seed: Seed of the scenario streams.
        classes: Classes.
        a_y: Lateral limit A of the search [m/s^2]; None: a_y_plan (the limit of the
            planned lane changes of every method here).
        entry_by: Deadlines of the stricter ceilings [s]: the target lane entered
            (p_y > w_l − w_v) by then; the earliest possible entry is
            sqrt(2·(w_l − w_v)/A) (1.8 s on the grid at A = 1).
        ax_step: Grid of a_1, a_2 [m/s^2].
        switch_every: Grid of the switch step s [s].
        chunk: Scenarios per vectorised block.
        verify: Scenarios per class whose found trajectories are replayed.
    """

    n: int = 2000
    seed: int = 0
    classes: tuple[int, ...] = (1, 2, 3, 4)
    a_y: float | None = None
    entry_by: tuple[float, ...] = (2.0, 2.5, 3.0, 5.0)
    ax_step: float = 1.0
    switch_every: float = 0.5
    chunk: int = 50
    verify: int = 500

    def __post_init__(self) -> None:
        if self.n <= 0:
            raise ValueError(f"--n: must be positive, got {self.n}")
        for c in self.classes:
            if c not in (1, 2, 3, 4, 5):
                raise ValueError(f"--classes: expected values in 1-5, got {c}")
        if self.a_y is not None and not (math.isfinite(self.a_y) and self.a_y > 0):
            raise ValueError(f"a_y: must be positive, got {self.a_y}")


def lateral_profile(w: int, n_steps: int, phys: Physics, a: float, dt: float) -> FloatB:
    """The lateral family: a_y per step, (n_steps,).

    0 until step w, then +A until p_y ≥ w_l/2, then −A (at most what stops v_y within
    the step) until v_y = 0, then 0.
    """
    ay = np.zeros(n_steps)
    y, vy = 0.0, 0.0
    for k in range(n_steps):
        if k >= w:
            if y < phys.w_l / 2:
                ay[k] = a
            elif vy > 0:
                ay[k] = -min(a, vy / dt)
        y, vy = y + vy * dt + 0.5 * ay[k] * dt * dt, vy + ay[k] * dt
    return ay


def entry_steps(
    n_steps: int, phys: Physics, a: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Entry step k_e(w) of each start step w whose profile ends at p_y(T) ≥ w_l/2.

    Returns:
        (w (m,), k_e (m,)), k_e strictly increasing: the first step index k >= 1 with
        p_y,k > w_l − w_v; the profile stays in the band up to T.
    """
    ws: list[int] = []
    ks: list[int] = []
    band_lo, band_hi = phys.w_l - phys.w_v, phys.w_l + phys.w_v
    for w in range(n_steps):
        yy = _lateral_positions(w, n_steps, phys, a, dt)  # y at steps 1..n
        inside = np.flatnonzero(yy > band_lo)
        if yy[-1] < phys.w_l / 2 or inside.size == 0:
            continue
        ke = int(inside[0]) + 1
        stays = np.all(yy[ke - 1 :] > band_lo) and np.all(yy < band_hi)
        if stays and (not ks or ke > ks[-1]):
            ws.append(w)
            ks.append(ke)
    return np.array(ws, np.int64), np.array(ks, np.int64)


def _lateral_positions(
    w: int, n_steps: int, phys: Physics, a: float, dt: float
) -> FloatB:
    """p_y at steps 1..n_steps of :func:`lateral_profile` ``w``, integrated exactly."""
    ay = lateral_profile(w, n_steps, phys, a, dt)
    y, vy = np.zeros(1), np.zeros(1)
    ys = []
    for k in range(n_steps):
        y, vy = integrate(y, vy, ay[k : k + 1], dt)
        ys.append(float(y[0]))
    return np.array(ys)


def exit_steps(
    ws: np.ndarray, n_steps: int, phys: Physics, a: float, dt: float
) -> np.ndarray:
    """Exit step k_x(w) of each start step w: the first k >= 1 with p_y,k >= w_v.

    From then on E no longer overlaps the original lane's P (|p_y| < w_v, the overlap
    test of :func:`~safin.sim.rollout.overlap_own_leader`); the profiles rise to
    the target lane and stay there, so it never overlaps P again. n_steps + 1 where
    E is still within w_v at T. (m,), non-decreasing.
    """
    out = []
    for w in ws:
        out_of = np.flatnonzero(
            _lateral_positions(int(w), n_steps, phys, a, dt) >= phys.w_v
        )
        out.append(int(out_of[0]) + 1 if out_of.size else n_steps + 1)
    return np.array(out, np.int64)


def ax_profiles(phys: Physics, n_steps: int, dt: float, c: CeilingConfig) -> FloatB:
    """The two-phase longitudinal profiles, (P, n_steps)."""
    grid = np.arange(-phys.a_x_d, phys.a_x_a + 1e-9, c.ax_step)
    every = max(round(c.switch_every / dt), 1)
    rows = []
    for a1 in grid:
        for s in range(0, n_steps, every):
            for a2 in grid:
                r = np.full(n_steps, a2)
                r[:s] = a1
                rows.append(r)
    return np.array(rows)


def _last_bad(sc: ScenarioBatch, prof: FloatB) -> tuple[np.ndarray, np.ndarray]:
    """Per (scenario, profile), (S, P): the last L/F-bad and the first P-bad step.

    The last step (1..T) at which E overlaps L or F longitudinally (0 if never), and
    the first step at which it overlaps the own-lane leader P longitudinally (T + 1 if
    never, or without P). P drives its scenario's behaviour, as in the simulator.
    """
    cfg, phys = sc.cfg, sc.cfg.physics
    dt, n_steps = cfg.dt, cfg.n_steps
    S, P = sc.batch, prof.shape[0]
    rep = np.repeat(np.arange(S), P)
    big = sc.take(rep)
    s = big.state0
    v_m = leader_desired_speed(big)
    ax_all = np.tile(prof, (S, 1))  # (S·P, n_steps)
    last = np.zeros(S * P, np.int64)
    first_p = np.full(S * P, n_steps + 1, np.int64)
    own = big.own_leader
    with_p = own is not None and s.xp is not None
    v_m_p = own_leader_desired_speed(big) if with_p else None
    for k in range(n_steps):
        al, af = traffic_accels(s, k * dt, big.leader, big.follower, cfg, v_m)
        x, vx = integrate_clipped(s.x, s.vx, ax_all[:, k], dt)
        xl, vxl = integrate_clipped(s.xl, s.vxl, al, dt)
        xf, vxf = integrate_clipped(s.xf, s.vxf, af, dt)
        nxt = TrafficState(x, s.y, vx, s.vy, xl, vxl, xf, vxf)
        if with_p:
            assert own is not None
            assert v_m_p is not None
            assert s.xp is not None
            assert s.vxp is not None
            ap = own_leader_accel(s, k * dt, own, cfg, v_m_p)
            xp, vxp = integrate_clipped(s.xp, s.vxp, ap, dt)
            nxt = nxt.with_own_leader(xp, vxp, s.p_mask())
            hit_p = s.p_mask() & (np.abs(xp - x) < phys.l_v)
            first_p = np.where(hit_p & (first_p > n_steps), k + 1, first_p)
        s = nxt
        bad = (np.abs(xl - x) < phys.l_v) | (np.abs(x - xf) < phys.l_v)
        last = np.where(bad, k + 1, last)
    return last.reshape(S, P), first_p.reshape(S, P)


def _earliest_entry(
    sc: ScenarioBatch, prof: FloatB, ks: np.ndarray, chunk: int, kx: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per scenario: the earliest feasible entry step over the profiles.

    A (profile, w) pair is feasible iff E is clear of L and F from its entry step on
    (k_e(w) > last bad step) and clear of P until it has left the original lane
    (k_x(w) <= first P-bad step). Both k_e and k_x increase with w, so the smallest
    w with k_e(w) > last bad step is the only candidate. Returns the entry step and
    the profile that attains it (int64 max and 0 where none).
    """
    never = np.iinfo(np.int64).max
    kmin = np.full(sc.batch, never, np.int64)
    pick = np.zeros(sc.batch, np.int64)
    if ks.size == 0:  # no lateral profile ends in the target lane
        return kmin, pick
    for start in range(0, sc.batch, chunk):
        sub = sc.take(slice(start, start + chunk))
        lb, fb = _last_bad(sub, prof)  # (s, P) each
        j = np.searchsorted(ks, lb, side="right")  # the first ks[j] > lb
        jj = np.minimum(j, ks.size - 1)
        ok = (j < ks.size) & (kx[jj] <= fb)
        ke = np.where(ok, ks[jj], never)
        p = np.argmin(ke, axis=1)
        sl = slice(start, start + sub.batch)
        kmin[sl] = ke[np.arange(sub.batch), p]
        pick[sl] = p
    return kmin, pick


def search(
    sc: ScenarioBatch, c: CeilingConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ceiling search on a batch (module docstring).

    Staged for speed: the constant-acceleration profiles first, the whole two-phase
    family only for scenarios not yet solved with an entry by the deadline (the result
    is the same as searching the whole family for those: a scenario's earliest entry
    over a superset of profiles is at most its earliest over the subset).

    Returns:
        (solved (S,), earliest feasible entry step (S,; int64 max where unsolved),
        profile index into :func:`ax_profiles` (S,), lateral start step w (S,));
        -1 where unsolved. The profile and w are those of the earliest entry.
    """
    cfg, phys = sc.cfg, sc.cfg.physics
    a = c.a_y if c.a_y is not None else phys.a_y_plan
    ws, ks = entry_steps(cfg.n_steps, phys, a, cfg.dt)
    kx = exit_steps(ws, cfg.n_steps, phys, a, cfg.dt)
    prof = ax_profiles(phys, cfg.n_steps, cfg.dt, c)
    k_dead = round(min(c.entry_by, default=cfg.horizon) / cfg.dt)
    # the constant profiles are the rows with a_1 == a_2 at switch step 0
    const = np.flatnonzero(np.all(prof == prof[:, :1], axis=1))
    const = const[np.unique(prof[const, 0], return_index=True)[1]]
    kmin, pick = _earliest_entry(sc, prof[const], ks, c.chunk, kx)
    pick = const[pick]
    rest = np.flatnonzero(kmin > k_dead)
    if rest.size:
        k2, p2 = _earliest_entry(sc.take(rest), prof, ks, c.chunk, kx)
        better = k2 < kmin[rest]
        kmin[rest] = np.where(better, k2, kmin[rest])
        pick[rest] = np.where(better, p2, pick[rest])
    never = np.iinfo(np.int64).max
    solved = kmin < never
    best_w = np.full(sc.batch, -1, np.int64)
    if ks.size:
        wj = np.searchsorted(ks, np.where(solved, kmin, ks[0]))
        best_w = np.where(solved, ws[np.minimum(wj, ws.size - 1)], -1)
    return solved, kmin, np.where(solved, pick, -1), best_w


class ReplayPlanner:
    """Replays per-row (a_x, a_y) sequences: a planner for checking found trajectories."""

    def __init__(self, ax: FloatB, ay: FloatB, dt: float) -> None:
        self.ax, self.ay, self.dt = ax, ay, dt

    def __call__(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """The k-th column of the sequences."""
        k = round(obs.t / self.dt)
        return self.ax[:, k], self.ay[:, k]


def replay(
    sc: ScenarioBatch, c: CeilingConfig, best_p: np.ndarray, best_w: np.ndarray
) -> np.ndarray:
    """Drive the found trajectories through the Table 1 simulator; success per row."""
    cfg, phys = sc.cfg, sc.cfg.physics
    a = c.a_y if c.a_y is not None else phys.a_y_plan
    prof = ax_profiles(phys, cfg.n_steps, cfg.dt, c)
    lat = {
        int(w): lateral_profile(int(w), cfg.n_steps, phys, a, cfg.dt)
        for w in set(best_w)
    }
    ax = prof[best_p]
    ay = np.stack([lat[int(w)] for w in best_w])
    res = rollout(ReplayPlanner(ax, ay, cfg.dt), sc, record=False)
    return res.outcome.success


def _method_success(table1: Path, method: str, cls: int, n: int) -> np.ndarray | None:
    d = table1 / "parts" / method / f"class{cls}"
    files = sorted(d.glob("chunk*.npz"))
    if not files:
        return None
    parts = []
    got = 0
    for f in files:
        with np.load(f) as z:
            parts.append(z["success"].astype(bool))
        got += parts[-1].size
        if got >= n:
            break
    arr = np.concatenate(parts)
    return arr[:n] if arr.size >= n else None


def run_ceiling(
    c: CeilingConfig,
    out: Path,
    *,
    table1_dirs: Sequence[Path] = (),
    methods: Sequence[str] = (),
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run the ceiling per class into ``out`` (``ceiling.json``, ``ceiling.md``).

    ``table1_dirs``/``methods``: Table 1 output directories whose chunk files give the
    per-scenario successes of the named methods on the same scenarios (optional).
    """
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for cls in c.classes:
        t0 = time.perf_counter()
        sc = sample_class(cls, c.n, c.seed, SimConfig())
        solved, kmin, bp, bw = search(sc, c)
        t_search = time.perf_counter() - t0
        idx = np.flatnonzero(solved)[: c.verify]
        ok = replay(sc.take(idx), c, bp[idx], bw[idx]) if idx.size else np.ones(0, bool)
        if not ok.all():
            raise RuntimeError(
                f"class {cls}: {int((~ok).sum())} found trajectories fail in the simulator"
            )
        union = solved.copy()
        by_method: dict[str, float] = {}
        for m in methods:
            for d in table1_dirs:
                ms = _method_success(Path(d), m, cls, c.n)
                if ms is not None:
                    by_method[m] = float(ms.mean())
                    union |= ms
                    break
        k = int(union.sum())
        lo, hi = wilson(k, c.n)
        by_deadline: dict[str, list[float]] = {}
        for deadline in c.entry_by:
            kd = int(np.sum(kmin <= round(deadline / sc.cfg.dt)))
            by_deadline[f"{deadline:g}"] = [kd / c.n, *wilson(kd, c.n)]
        row = {
            "class": cls,
            "n": c.n,
            "ceiling": k / c.n,
            "ceiling_ci_low": lo,
            "ceiling_ci_high": hi,
            "search_solved": float(solved.mean()),
            "from_methods": int((union & ~solved).sum()),
            "entry_by": by_deadline,
            "earliest_entry_mean_s": float(np.mean(kmin[solved]) * sc.cfg.dt)
            if solved.any()
            else math.nan,
            "verified": int(idx.size),
            "methods_on_subsample": by_method,
            "wall_s": round(time.perf_counter() - t0, 1),
            "search_s": round(t_search, 1),
        }
        rows.append(row)
        if progress:
            print(
                f"class {cls}: ceiling {100 * k / c.n:.2f} % "
                f"[{100 * lo:.2f}, {100 * hi:.2f}], entry by "
                + ", ".join(f"{d} s {100 * v[0]:.2f} %" for d, v in by_deadline.items())
                + f"; {row['wall_s']} s",
                flush=True,
            )
        _write(rows, c, out)
    return rows


def _write(rows: list[dict[str, Any]], c: CeilingConfig, out: Path) -> None:
    write_json(
        out / "ceiling.json",
        {"rows": rows, **run_metadata("reproduce ceiling", dataclasses.asdict(c))},
    )
    a = c.a_y if c.a_y is not None else Physics().a_y_plan
    deadlines = [f"{d:g}" for d in c.entry_by]
    md = [
        "# The clairvoyant ceiling",
        "",
        (
            f"First {c.n} scenarios of each class (seed {c.seed}, Table 1's), "
            f"|a_y| <= {a:g} m/s^2; 95 % Wilson intervals. 'entered by t' is the "
            "stricter ceiling with the target lane entered (p_y > w_l - w_v) by t."
        ),
        "",
        "| class | n | ceiling [%] | "
        + " | ".join(f"entered by {d} s [%]" for d in deadlines)
        + " | mean earliest entry [s] | added from methods | method success on the subsample [%] |",
        "|---|---|---|" + "---|" * len(deadlines) + "---|---|---|",
    ]
    for r in rows:
        ms = ", ".join(
            f"{m} {100 * v:.2f}" for m, v in r["methods_on_subsample"].items()
        )
        cells = " | ".join(
            f"{100 * v[0]:.2f} [{100 * v[1]:.2f}, {100 * v[2]:.2f}]"
            for v in (r["entry_by"][d] for d in deadlines)
        )
        md.append(
            f"| {r['class']} | {r['n']} | {100 * r['ceiling']:.2f} "
            f"[{100 * r['ceiling_ci_low']:.2f}, {100 * r['ceiling_ci_high']:.2f}] "
            f"| {cells} | {r['earliest_entry_mean_s']:.2f} | {r['from_methods']} | {ms} |"
        )
    atomic_write_text(out / "ceiling.md", "\n".join(md) + "\n")
