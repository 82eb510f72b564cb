"""The paper's illustrative example (Figs. 3-4, docs/method.md §8.3), its animation, and histograms.

Scenario (docs/method.md §8.3): all vehicles at 30 m/s, L 10 m ahead of E and F 10 m behind (an L-F
gap of 20 m), L at constant speed. F is scripted: a = 0 until t = 2 s, then it
accelerates at +4 m/s² to close the gap and settles about 17 m behind L at L's speed.
The paper's wording ("until p_l − p_f ≤ 17 m, then keeps that distance") is not
physically consistent: F is then 5 m/s faster than L and cannot keep the distance with
a = a_l. safin uses the smooth reading: +4 m/s² on [2.0, 2.9) s, −4 m/s² on
[2.9, 3.8) s, then 0, which ends at 30 m/s with p_l − p_f = 16.76 m.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import Physics, SimConfig
from safin.planners.registry import make_planner
from safin.sim.behavior import Behavior
from safin.sim.rollout import RolloutResult, rollout
from safin.sim.scenario import ScenarioBatch
from safin.sim.state import TrafficState

__all__ = ["example_scenario", "plot_histograms", "reproduce_figures"]

DECISION_LABELS = ("proceed", "hesitate", "abort")
DECISION_COLORS = ("tab:green", "tab:orange", "tab:red")


def example_scenario(phys: Physics | None = None) -> ScenarioBatch:
    """The illustrative example of docs/method.md §8.3 as a one-row batch."""
    cfg = SimConfig(physics=phys or Physics())
    state = TrafficState.from_arrays(
        x=0.0, y=0.0, vx=30.0, vy=0.0, xl=10.0, vxl=30.0, xf=-10.0, vxf=30.0
    )
    follower = Behavior.schedule(
        [np.array([0.0, 2.0, 2.9, 3.8])], [np.array([0.0, 4.0, -4.0, 0.0])]
    )
    return ScenarioBatch(
        state,
        Behavior.constant([0.0]),
        follower,
        cfg,
        np.zeros(1, dtype=np.int8),
        ("paper-example",),
    )


def _mpl() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _run(planner: str, assess: str, sc: ScenarioBatch) -> RolloutResult:
    pl = make_planner(planner, sc.cfg.physics, assess=assess, dt=sc.cfg.dt)
    return rollout(pl, sc, record=True)


def plot_fig3(runs: dict[str, RolloutResult], phys: Physics, path: Path) -> None:
    """Top-down snapshots at four times for each planner (the paper's Fig. 3)."""
    from safin.viz.plots import plot_snapshots

    plt = _mpl()
    times = [1.0, 3.0, 5.0, 7.0]
    fig, axes = plt.subplots(
        len(runs),
        4,
        figsize=(13, 2.4 * len(runs)),
        squeeze=False,
        constrained_layout=True,
    )
    for row, (name, res) in enumerate(runs.items()):
        assert res.traj is not None
        plot_snapshots(list(axes[row]), res.traj, 0, phys, times)
        o = res.outcome
        status = (
            f"collides at t = {o.collision_time[0]:.1f} s"
            if o.collided[0]
            else ("changes lanes" if o.success[0] else "stays out")
        )
        axes[row][0].set_ylabel(f"{name}\n{status}", fontsize=9)
    fig.suptitle(
        "Illustrative example (paper Fig. 3): red = ego E, black = L (ahead) and F"
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_fig4(runs: dict[str, RolloutResult], phys: Physics, path: Path) -> None:
    """Ego lateral position and longitudinal speed under each planner (paper Fig. 4)."""
    plt = _mpl()
    fig, (ay, av) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    styles = {
        "only NN, paper's inputs": ("tab:green", "-."),
        "only NN": ("tab:blue", "-"),
        "SafIn NN": ("tab:red", "-"),
    }
    for name, res in runs.items():
        assert res.traj is not None
        tr = res.traj
        color, ls = styles.get(name, ("tab:gray", "--"))
        k = len(tr.t)
        if res.outcome.collided[0]:
            k = round(float(res.outcome.collision_time[0]) / (tr.t[1] - tr.t[0])) + 1
        ay.plot(tr.t[:k], tr.states["y"][:k, 0], color=color, ls=ls, label=name)
        av.plot(tr.t[:k], tr.states["vx"][:k, 0], color=color, ls=ls, label=name)
        if res.outcome.collided[0]:
            ay.plot(tr.t[k - 1], tr.states["y"][k - 1, 0], "kx", ms=10)
            av.plot(tr.t[k - 1], tr.states["vx"][k - 1, 0], "kx", ms=10)
    ay.axhline(phys.y_border, color="0.4", ls="--", lw=1)
    ay.text(0.1, phys.y_border + 0.05, "lane border", fontsize=8, color="0.3")
    ay.set(xlabel="t [s]", ylabel="ego lateral position y [m]")
    av.set(xlabel="t [s]", ylabel="ego longitudinal speed v_x [m/s]")
    ay.legend()
    av.legend()
    fig.suptitle("Illustrative example (paper Fig. 4); x marks a collision")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def animate(
    res: RolloutResult, phys: Physics, path: Path, title: str, fps: int = 10
) -> None:
    """GIF of one recorded rollout with the supervisor's decision at every step."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Rectangle

    plt = _mpl()
    tr = res.traj
    assert tr is not None
    st = tr.states
    fig, ax = plt.subplots(figsize=(8, 2.8), constrained_layout=True)
    w = phys.w_l
    ax.set_ylim(-w / 2 - 0.3, 1.5 * w + 0.3)
    ax.set_yticks([0, w])
    rects = {}
    for key, color in (("E", "tab:red"), ("L", "0.15"), ("F", "0.15")):
        r = Rectangle((0, 0), phys.l_v, phys.w_v, facecolor=color, edgecolor="k")
        ax.add_patch(r)
        rects[key] = r
    lines = [
        ax.axhline(v, color="0.4", ls=ls, lw=1)
        for v, ls in ((-w / 2, "-"), (w / 2, "--"), (1.5 * w, "-"))
    ]
    del lines
    text = ax.text(
        0.01,
        0.97,
        "",
        transform=ax.transAxes,
        va="top",
        fontsize=10,
        family="monospace",
    )
    decision = tr.info.get("decision")
    mode = tr.info.get("mode")

    def frame(k: int) -> list[Any]:
        xe = st["x"][k, 0]
        ax.set_xlim(xe - 35, xe + 35)
        rects["E"].set_xy((xe - phys.l_v / 2, st["y"][k, 0] - phys.w_v / 2))
        rects["L"].set_xy((st["xl"][k, 0] - phys.l_v / 2, w - phys.w_v / 2))
        rects["F"].set_xy((st["xf"][k, 0] - phys.l_v / 2, w - phys.w_v / 2))
        kk = min(k, tr.ax.shape[0] - 1)
        label = f"t = {tr.t[k]:4.1f} s  y = {st['y'][k, 0]:5.2f} m  v = {st['vx'][k, 0]:5.1f} m/s"
        if decision is not None and tr.alive[kk, 0]:
            d = int(decision[kk, 0])
            label += f"  decision: {DECISION_LABELS[d]}"
            text.set_color(DECISION_COLORS[d])
            if mode is not None:
                label += (
                    f"  F assessed {'aggressive' if mode[kk, 0] == 1 else 'cautious'}"
                )
        if not tr.alive[k, 0]:
            label += "  COLLISION"
            text.set_color("k")
        text.set_text(label)
        return [*rects.values(), text]

    ax.set_title(title, fontsize=10)
    anim = FuncAnimation(fig, frame, frames=len(tr.t), blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)


def plot_histograms(parts_dir: Path, path_prefix: Path) -> list[Path]:
    """Histograms of lane-changing time and final lateral position per method and class.

    Reads the chunk files of a Table 1 run (``OUT/parts``); returns the written paths.
    """
    plt = _mpl()
    methods = sorted(p.name for p in parts_dir.iterdir() if p.is_dir())
    if not methods:
        return []
    written = []
    for metric, xlabel, bins in (
        (
            "lane_change_time",
            "lane-changing time [s] (successful runs)",
            np.arange(1.0, 10.05, 0.1),
        ),
        (
            "final_y",
            "final lateral position [m] (runs without collision)",
            np.linspace(-0.5, 4.0, 46),
        ),
    ):
        fig, axes = plt.subplots(
            1, 4, figsize=(16, 3.6), sharey=False, constrained_layout=True
        )
        for c, ax in zip(range(1, 5), axes, strict=True):
            for m in methods:
                files = sorted((parts_dir / m / f"class{c}").glob("chunk*.npz"))
                if not files:
                    continue
                vals = []
                for f in files:
                    with np.load(f, allow_pickle=False) as z:
                        v = z[metric].astype(np.float64)
                        keep = (
                            z["success"]
                            if metric == "lane_change_time"
                            else ~z["collided"]
                        )
                        vals.append(v[keep.astype(bool)])
                data = np.concatenate(vals)
                if data.size:
                    ax.hist(
                        data, bins=bins, histtype="step", density=True, label=m, lw=1.3
                    )
            ax.set_title(f"class {c}")
            ax.set_xlabel(xlabel, fontsize=8)
        axes[0].set_ylabel("density")
        axes[-1].legend(fontsize=7)
        p = Path(f"{path_prefix}_{metric}.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written


def reproduce_figures(
    out: Path,
    *,
    planners: Sequence[tuple[str, str, str]] = (
        ("only NN, paper's inputs", "nn-paper", "learned"),
        ("only NN", "nn", "learned"),
        ("SafIn NN", "safin", "learned"),
    ),
    table1_dir: Path | None = None,
    gif: bool = True,
    progress: bool = False,
) -> dict[str, Any]:
    """Write Fig. 3, Fig. 4, the animation and (if a Table 1 run is given) histograms.

    ``progress`` shows a bar over the steps (each run, each figure).

    Returns:
        A summary of the example runs (collision, success, first abort time, ...).
    """
    from safin.progress import progress_bar

    out.mkdir(parents=True, exist_ok=True)
    hist = table1_dir is not None and (table1_dir / "parts").is_dir()
    bar = progress_bar(
        total=len(planners) + 2 + int(gif) + int(hist),
        desc="figures",
        unit="step",
        disable=not progress,
    )
    sc = example_scenario()
    phys = sc.cfg.physics
    runs = {}
    for label, name, assess in planners:
        runs[label] = _run(name, assess, sc)
        bar.update(1)
    plot_fig3(runs, phys, out / "fig3_example_snapshots.png")
    bar.update(1)
    plot_fig4(runs, phys, out / "fig4_example_y_v.png")
    bar.update(1)
    summary: dict[str, Any] = {}
    for label, res in runs.items():
        o = res.outcome
        tr = res.traj
        assert tr is not None
        info: dict[str, Any] = {
            "collided": bool(o.collided[0]),
            "collision_time": float(o.collision_time[0]),
            "success": bool(o.success[0]),
            "final_y": float(o.final_y[0]),
        }
        if "decision" in tr.info:
            d = tr.info["decision"][:, 0]
            aborts = np.flatnonzero(d == 2)
            info["first_abort_time"] = float(tr.t[aborts[0]]) if aborts.size else None
            info["decisions"] = {
                n: int(np.sum(d == i)) for i, n in enumerate(DECISION_LABELS)
            }
        summary[label] = info
    if gif:
        for label, res in runs.items():
            if res.traj is not None and "decision" in res.traj.info:
                animate(
                    res,
                    phys,
                    out / "example_animation.gif",
                    f"{label}: illustrative example",
                )
                break
        bar.update(1)
    if hist:
        assert table1_dir is not None
        plot_histograms(table1_dir / "parts", out / "hist")
        bar.update(1)
    bar.close()
    return summary
