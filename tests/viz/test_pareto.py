"""The Pareto plot is drawn from Table 1 rows and the ceiling."""

from __future__ import annotations

from pathlib import Path

from safin.experiments.table1 import read_table_csv
from safin.viz.pareto import main

REPO = Path(__file__).resolve().parents[2]


def test_draws_the_committed_table(tmp_path: Path) -> None:
    src = REPO / "results" / "table1" / "table1.csv"
    rows = read_table_csv(src)
    assert {r["method"] for r in rows} >= {"mpc", "nn"}
    out = tmp_path / "p.png"
    assert main([str(src), str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert main([str(src)]) == 2
