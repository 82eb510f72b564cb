"""Success against collision rate per class, every method, and the clairvoyant ceiling.

``python -m safin.viz.pareto results/table1/table1.csv results/ceiling/ceiling.json
results/pareto.png`` draws one panel per class: each method a point (95 % Wilson
intervals as bars), the collision axis linear up to 1 % and logarithmic above (so 0 %
and 20 % both show), and the ceiling's interval as a band. Upper left is better.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["PARETO_METHODS", "pareto_plot"]

PARETO_METHODS: dict[str, tuple[str, str, str]] = {
    # row id: (label, marker, colour)
    "mpc": ("MPC", "s", "tab:gray"),
    "nn": ("only NN", "v", "tab:brown"),
    "nn-paper": ("only NN (paper's 7 inputs)", "1", "tab:pink"),
    "safin[a_y_evasion=2]": ("SafIn", "*", "tab:red"),
    "safin-paper[a_y_evasion=2]": ("SafIn, paper's rule", "P", "tab:orange"),
    "rss": ("RSS (ad-rss) over NN", "o", "tab:blue"),
    "mobil": ("IDM + MOBIL", "^", "tab:green"),
    "cbf": ("CBF filter over NN", "D", "tab:purple"),
}
"""The rows drawn (SafIn variants at a_y_evasion = 2) and their style."""


def pareto_plot(
    rows: Sequence[dict[str, Any]],
    ceiling: Sequence[dict[str, Any]],
    out: Path,
) -> None:
    """Draw the plot into ``out`` (PNG).

    Args:
        rows: Table 1 rows (``read_table_csv``), any methods.
        ceiling: Rows of ``ceiling.json`` (may be empty).
        out: Output path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 4.8), sharey=False)
    ceil = {int(r["class"]): r for r in ceiling}
    for ax, cls in zip(axes, (1, 2, 3, 4), strict=True):
        lo_y = 100.0
        for r in rows:
            if int(r["class"]) != cls or r["method"] not in PARETO_METHODS:
                continue
            label, marker, colour = PARETO_METHODS[str(r["method"])]
            x, y = 100 * float(r["collision_rate"]), 100 * float(r["success_rate"])
            xe = [
                [x - 100 * float(r["collision_ci_low"])],
                [100 * float(r["collision_ci_high"]) - x],
            ]
            ye = [
                [y - 100 * float(r["success_ci_low"])],
                [100 * float(r["success_ci_high"]) - y],
            ]
            ax.errorbar(
                x,
                y,
                xerr=xe,
                yerr=ye,
                fmt=marker,
                color=colour,
                ms=9,
                label=f"{label} (n={int(r['n']):,})",
                capsize=2,
            )
            lo_y = min(lo_y, y)
        c = ceil.get(cls)
        if c is not None:
            ax.axhspan(
                100 * c["ceiling_ci_low"],
                100 * c["ceiling_ci_high"],
                color="0.8",
                zorder=0,
            )
            ax.axhline(
                100 * c["ceiling"],
                color="k",
                lw=1,
                ls="--",
                label=f"clairvoyant ceiling (n={c['n']:,})",
            )
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlim(-0.1, 60)
        ax.set_ylim(max(0.0, math.floor(lo_y / 5) * 5 - 2), 100.5)
        ax.set_title(f"class {cls}")
        ax.set_xlabel("collision rate [%] (linear to 1 %, log above)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("success rate [%]")
    handles, labels = axes[0].get_legend_handles_labels()
    seen = dict(zip([lab.split(" (n=")[0] for lab in labels], handles, strict=True))
    fig.legend(seen.values(), seen.keys(), loc="lower center", ncol=5, frameon=False)
    fig.suptitle(
        "Success against collision rate (Table 1 scenarios, 95 % intervals); upper "
        "left is better"
    )
    fig.tight_layout(rect=(0, 0.1, 1, 0.95))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m safin.viz.pareto TABLE1.csv [CEILING.json] OUT.png``."""
    from safin.experiments.table1 import read_table_csv

    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) not in (2, 3):
        print("usage: python -m safin.viz.pareto TABLE1.csv [CEILING.json] OUT.png")
        return 2
    rows = read_table_csv(Path(args[0]))
    ceiling = json.loads(Path(args[1]).read_text())["rows"] if len(args) == 3 else []
    pareto_plot(rows, ceiling, Path(args[-1]))
    print(f"wrote {args[-1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
