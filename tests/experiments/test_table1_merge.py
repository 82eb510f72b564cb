"""Merging Table 1 rows of separate runs reproduces the tables exactly."""

from __future__ import annotations

from pathlib import Path

from safin.experiments.table1 import main, merge_tables, read_table_csv

REPO = Path(__file__).resolve().parents[2]


def test_round_trip_of_the_committed_table(tmp_path: Path) -> None:
    src = REPO / "results" / "table1" / "table1.csv"
    merge_tables(tmp_path, [src])
    assert (tmp_path / "table1.csv").read_text() == src.read_text()
    assert (tmp_path / "table1.md").read_text() == (
        src.parent / "table1.md"
    ).read_text()


def test_later_source_replaces_a_row(tmp_path: Path) -> None:
    src = REPO / "results" / "table1" / "table1.csv"
    rows = read_table_csv(src)
    lines = src.read_text().splitlines()
    one = tmp_path / "one.csv"
    first = lines[1].split(",")
    first[2] = "1000"  # n
    one.write_text(lines[0] + "\n" + ",".join(first) + "\n")
    merged = merge_tables(tmp_path / "out", [src, one])
    assert len(merged) == len(rows)
    assert merged[0]["n"] == 1000 and merged[0]["method"] == rows[0]["method"]
    assert main(["merge", str(tmp_path / "o2"), str(tmp_path / "missing.csv")]) == 2
