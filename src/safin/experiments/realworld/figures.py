"""Per-event figure of the real-world evaluation: every vehicle, every mode.

One row per mode (the challenging mode shows its first variant). Left: the road
from above in the event's paper frame, every vehicle's centre path (L, F and P in
colour, the others grey) with its box at the end of the run (or at E's collision),
and E's path under each method. Right: E's lateral position over time per method,
a cross where it collided, with the lane border and the target lane's centre.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from safin.experiments.realworld.events import LaneChangeEvent
from safin.experiments.realworld.modes import EventSetup
from safin.experiments.realworld.sim import RunTrace, World

__all__ = ["plot_event"]

METHOD_COLORS = {
    "mpc": "tab:purple",
    "nn": "tab:blue",
    "nn-paper": "tab:cyan",
    "safin": "tab:red",
    "safin-paper": "tab:pink",
    "safin-aggressive": "tab:orange",
}
ROLE_COLORS = {
    "leader": "0.05",
    "follower": "0.45",
    "own_leader": "tab:green",
    "own_follower": "tab:olive",
    "other": "0.75",
}


def _box(
    ax: Any, x: float, y: float, h: float, ln: float, wd: float, **kw: Any
) -> None:
    c, s = np.cos(h), np.sin(h)
    u = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1], [1, 1]], dtype=float)
    px = x + c * u[:, 0] * ln / 2 - s * u[:, 1] * wd / 2
    py = y + s * u[:, 0] * ln / 2 + c * u[:, 1] * wd / 2
    ax.plot(px, py, **kw)


def plot_event(
    ev: LaneChangeEvent,
    setup: EventSetup,
    runs: dict[tuple[str, str], tuple[World, RunTrace]],
    path: Path,
) -> None:
    """Draw ``runs`` ({(mode, method): (world, trace)}) of one event into ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = list(dict.fromkeys(m for m, _ in runs))
    fig, axes = plt.subplots(
        len(modes),
        2,
        figsize=(14, 3.2 * len(modes)),
        squeeze=False,
        gridspec_kw={"width_ratios": [2.2, 1]},
        constrained_layout=True,
    )
    w_l = setup.phys.w_l
    tr = setup.traffic
    for r, mode in enumerate(modes):
        ax_top, ax_y = axes[r]
        items = [(m, wt) for (mm, m), wt in runs.items() if mm == mode]
        _, t0 = items[0][1]
        b = 0
        k_end = t0.t.shape[0] - 1
        for i in range(tr.n):
            role = tr.roles[i]
            ok = t0.present[:, i] & np.isfinite(t0.x[:, b, i])
            if not ok.any():
                continue
            col = ROLE_COLORS[role]
            ax_top.plot(
                t0.x[ok, b, i],
                t0.y[ok, i],
                color=col,
                lw=1.5 if role != "other" else 0.8,
                label={
                    "leader": "L",
                    "follower": "F",
                    "own_leader": "P",
                    "own_follower": "own-lane follower",
                }.get(role),
            )
            k = int(np.flatnonzero(ok)[-1])
            k = min(k, k_end)
            _box(
                ax_top,
                float(t0.x[k, b, i]),
                float(t0.y[k, i]),
                float(np.nan_to_num(t0.heading[k, i])),
                float(tr.length[i]),
                float(tr.width[i]),
                color=col,
                lw=0.8,
            )
        for m, (w, t) in items:
            col = METHOD_COLORS.get(m, "tab:gray")
            coll = bool(t.collided[b])
            k = int(t.collision_step[b]) if coll else t.t.shape[0] - 1
            lab = m + (" (collides)" if coll else "")
            ax_top.plot(
                t.ego["x"][: k + 1, b],
                t.ego["y"][: k + 1, b],
                color=col,
                lw=1.6,
                label=lab,
            )
            ax_y.plot(
                t.t[: k + 1], t.ego["y"][: k + 1, b], color=col, lw=1.6, label=lab
            )
            if coll:
                ax_top.plot(t.ego["x"][k, b], t.ego["y"][k, b], "kx", ms=9)
                ax_y.plot(t.t[k], t.ego["y"][k, b], "kx", ms=9)
                _box(
                    ax_top,
                    float(t.ego["x"][k, b]),
                    float(t.ego["y"][k, b]),
                    float(t.ego["heading"][k, b]),
                    w.ego_size[0],
                    w.ego_size[1],
                    color=col,
                    lw=1.2,
                )
        n = min(ev.t.shape[0], t0.t.shape[0])
        ax_y.plot(ev.t[:n], ev.ego_y[:n], "k:", label="E (human, recorded)")
        for j in (-1, 0, 1, 2):
            ax_top.axhline((j + 0.5) * w_l, color="0.85", lw=0.8, ls="--")
        ax_y.axhline(w_l / 2, color="0.4", ls="--", lw=1)
        ax_y.axhline(w_l, color="0.6", ls="-.", lw=1)
        ax_top.set(
            xlabel="x [m]", ylabel="y [m]", title=f"{mode}: every vehicle from above"
        )
        ax_y.set(
            xlabel="t [s]", ylabel="ego y [m]", title=f"{mode}: ego lateral position"
        )
        ax_top.legend(fontsize=6, ncol=4, loc="upper left")
        ax_y.legend(fontsize=6)
    fig.suptitle(f"{ev.name} (NGSIM US-101; {tr.n} vehicles around E)")
    fig.savefig(path, dpi=90)
    plt.close(fig)
