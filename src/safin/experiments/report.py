"""`safin reproduce all`: every experiment into one Markdown report.

Table 1, Table 2, the figures and the real-world evaluation, with the config, seed,
version and commit recorded beside the results.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

from safin.io import atomic_write_text, run_metadata, write_json

__all__ = ["reproduce_all"]


def reproduce_all(
    out: Path,
    *,
    n: int,
    seed: int,
    classes: tuple[int, ...] = (1, 2, 3, 4),
    methods: tuple[str, ...] | None = None,
    a_y_evasion: tuple[float, ...] = (2.0,),
    data: Path | None = None,
    jobs: int = 0,
    progress: bool = True,
    backend: str = "local",
    address: str | None = None,
    n_table2: int = 200_000,
) -> Path:
    """Run everything into ``out`` and write ``out/report.md``; returns its path."""
    from safin.experiments.figures import reproduce_figures
    from safin.experiments.table1 import DEFAULT_METHODS, Table1Config, run_table1
    from safin.experiments.table2 import run_table2

    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    cfg = Table1Config(
        n=n,
        seed=seed,
        classes=classes,
        methods=methods or DEFAULT_METHODS,
        a_y_evasion=a_y_evasion,
        jobs=jobs,
    )
    run_table1(cfg, out / "table1", progress=progress, backend=backend, address=address)
    timings["table1"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_table2(out / "table2", n_eval=n_table2, seed=2023)
    timings["table2"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fig = reproduce_figures(
        out / "figures", table1_dir=out / "table1", progress=progress
    )
    timings["figures"] = time.perf_counter() - t0
    real: dict[str, Any] | None = None
    if data is not None:
        from safin.experiments.realworld.evaluate import reproduce_realworld

        t0 = time.perf_counter()
        real = reproduce_realworld(data, out / "realworld", progress=progress)
        timings["realworld"] = time.perf_counter() - t0

    meta = run_metadata(
        "reproduce all",
        {
            "table1": dataclasses.asdict(cfg),
            "data": str(data) if data else None,
            "n_table2": n_table2,
        },
    )
    meta["timings_s"] = {k: round(v, 1) for k, v in timings.items()}
    write_json(out / "run.json", meta)
    md = [
        "# safin: reproduction report",
        "",
        (
            f"safin {meta['safin_version']}, commit `{meta['commit']}`, seed {seed}, "
            f"{n} simulations per class; Python {meta['python']}, numpy {meta['numpy']}."
        ),
        "",
        "Timings: "
        + ", ".join(f"{k} {v:.0f} s" for k, v in meta["timings_s"].items())
        + ".",
        "",
        (out / "table1" / "table1.md").read_text().replace("# Table 1", "## Table 1"),
        (out / "table2" / "table2.md").read_text().replace("# ", "## ", 1),
        "## Figures",
        "",
        "Illustrative example (paper Fig. 3): ![](figures/fig3_example_snapshots.png)",
        "",
        "Lateral position and speed (paper Fig. 4): ![](figures/fig4_example_y_v.png)",
        "",
        "Animation with the supervisor's decision at every step: ![](figures/example_animation.gif)",
        "",
        "Lane-changing time per method and class: ![](figures/hist_lane_change_time.png)",
        "",
        "Final lateral position per method and class: ![](figures/hist_final_y.png)",
        "",
        "Example runs: "
        + "; ".join(
            f"{k}: collided={v['collided']}, success={v['success']}"
            for k, v in fig.items()
        ),
        "",
    ]
    if real is not None:
        md += [(out / "realworld" / "realworld.md").read_text().replace("# ", "## ", 1)]
    else:
        md += [
            "## Real-world evaluation",
            "",
            "Skipped: no `--data` directory given.",
            "",
        ]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(md) + "\n")
    return path
