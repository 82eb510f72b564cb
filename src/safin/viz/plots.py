"""Matplotlib figures of rollouts (no simulation logic here)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import Physics
from safin.sim.rollout import Trajectory

__all__ = ["plot_scenario", "plot_snapshots"]

DECISION_COLORS = ("tab:green", "tab:orange", "tab:red")


def _mpl() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _road(ax, phys: Physics, x0: float, x1: float) -> None:  # type: ignore[no-untyped-def]
    w = phys.w_l
    ax.axhspan(-w / 2, 1.5 * w, color="0.92", zorder=0)
    for yy, ls in ((-w / 2, "-"), (w / 2, "--"), (1.5 * w, "-")):
        ax.plot([x0, x1], [yy, yy], color="0.4", ls=ls, lw=1, zorder=1)
    ax.set_xlim(x0, x1)
    ax.set_ylim(-w / 2 - 0.3, 1.5 * w + 0.3)


def _car(ax, x: float, y: float, phys: Physics, color: str, label: str) -> None:  # type: ignore[no-untyped-def]
    from matplotlib.patches import Rectangle

    ax.add_patch(
        Rectangle(
            (x - phys.l_v / 2, y - phys.w_v / 2),
            phys.l_v,
            phys.w_v,
            facecolor=color,
            edgecolor="k",
            lw=0.8,
            zorder=3,
        )
    )
    ax.text(x, y, label, ha="center", va="center", fontsize=7, color="w", zorder=4)


def plot_snapshots(
    axes: Sequence[object],
    traj: Trajectory,
    i: int,
    phys: Physics,
    times: Sequence[float],
) -> None:
    """Top-down snapshots of scenario ``i`` at ``times`` into ``axes`` (paper Fig. 3)."""
    st = traj.states
    for ax, tt in zip(axes, times, strict=True):
        k = int(np.argmin(np.abs(traj.t - tt)))
        xe = st["x"][k, i]
        _road(ax, phys, xe - 30, xe + 30)
        _car(ax, st["xl"][k, i], phys.w_l, phys, "0.15", "L")
        _car(ax, st["xf"][k, i], phys.w_l, phys, "0.15", "F")
        _car(ax, xe, st["y"][k, i], phys, "tab:red", "E")
        ax.set_title(f"t = {traj.t[k]:.1f} s", fontsize=9)  # type: ignore[attr-defined]
        ax.set_yticks([0, phys.w_l])  # type: ignore[attr-defined]
        ax.tick_params(labelsize=7)  # type: ignore[attr-defined]


def plot_scenario(
    traj: Trajectory,
    i: int,
    phys: Physics,
    path: str | Path,
    *,
    title: str = "",
    collision_time: float | None = None,
) -> None:
    """Figure of one rollout: four top-down snapshots, the ego's y(t) and v_x(t).

    Where the rollout carries supervisor decisions, the y(t) panel is shaded by the
    decision taken at each step (green proceed, orange hesitate, red abort).
    """
    plt = _mpl()
    fig = plt.figure(figsize=(11, 6.2), constrained_layout=True)
    gs = fig.add_gridspec(2, 4, height_ratios=[1, 1.4])
    t_end = (
        float(collision_time)
        if collision_time is not None and np.isfinite(collision_time)
        else float(traj.t[-1])
    )
    times = [float(v) for v in np.linspace(0.0, t_end, 4)]
    snap_axes = [fig.add_subplot(gs[0, j]) for j in range(4)]
    plot_snapshots(snap_axes, traj, i, phys, times)
    ax_y = fig.add_subplot(gs[1, :2])
    ax_v = fig.add_subplot(gs[1, 2:])
    t = traj.t
    alive = traj.alive[:, i]
    ax_y.plot(t, traj.states["y"][:, i], color="tab:red", lw=1.8, label="ego y")
    ax_y.axhline(phys.y_border, color="0.4", ls="--", lw=1, label="lane border")
    ax_y.axhline(phys.y_s, color="0.6", ls=":", lw=1, label="y_s (fully in own lane)")
    ax_y.axhline(phys.w_l, color="0.6", ls="-.", lw=1, label="target lane centre")
    if "decision" in traj.info:
        d = traj.info["decision"][:, i]
        for k in range(d.shape[0]):
            if alive[k]:
                ax_y.axvspan(
                    t[k], t[k + 1], color=DECISION_COLORS[int(d[k])], alpha=0.18, lw=0
                )
    ax_y.set_xlabel("t [s]")
    ax_y.set_ylabel("lateral position y [m]")
    ax_y.legend(fontsize=7, loc="lower right")
    ax_v.plot(t, traj.states["vx"][:, i], color="tab:red", label="E")
    ax_v.plot(t, traj.states["vxl"][:, i], color="0.2", ls="--", label="L")
    ax_v.plot(t, traj.states["vxf"][:, i], color="0.5", ls=":", label="F")
    ax_v.set_xlabel("t [s]")
    ax_v.set_ylabel("longitudinal speed v_x [m/s]")
    ax_v.legend(fontsize=7)
    if collision_time is not None and np.isfinite(collision_time):
        for a in (ax_y, ax_v):
            a.axvline(collision_time, color="k", lw=1.5)
            a.text(collision_time, a.get_ylim()[1], " collision", va="top", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
    plt.close(fig)
