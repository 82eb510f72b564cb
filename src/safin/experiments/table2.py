"""Table 2 of the paper: performance of the aggressiveness assessment (docs/method.md §8.2).

Protocol. Held-out entries are drawn like the assessor's training data
(:func:`safin.learning.assessor_data.sample_assessor_entries`) but from their own seed
(default 200,000 entries, seed 2023; the training set uses seed 0). For each entry the
true accelerations a*_1 (cautious: F follows E) and a*_2 (aggressive: F follows L) come
from the entry's own IDM parameters (h_s, t_g); the true mode is drawn with probability
0.5 and a* = a*_mode. The predictor gives (a_1, a_0) from the 5 state features only (it
does not know h_s, t_g) and the rule of paper Eq. 'behavior' classifies F
(:func:`safin.safety.assessment.classify`):

    cautious    if |a* − a_1| < |a* − a_0| − a_th
    aggressive  if |a* − a_0| < |a* − a_1| − a_th
    uncertain   otherwise

Difficulty by δa* = |a*_1 − a*_2|: easy if δa* > 0.5, medium if 0.25 < δa* ≤ 0.5, hard
if δa* ≤ 0.25 [PAPER]. Uncertain rate = #uncertain / #entries of the class; error rate
= #definite-but-wrong / #entries of the class [CHOICE of denominator, docs/method.md §8.2].
Rates in ``table2.csv`` are fractions (0–1); ``table2.md`` shows percentages beside the
paper's.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safin.learning.assessor_data import (
    FEATURE_COLUMNS,
    AssessorDataConfig,
    sample_assessor_entries,
)
from safin.safety.assessment import Assessed, classify

__all__ = [
    "A_THS",
    "DIFFICULTIES",
    "PAPER_TABLE2",
    "Table2Row",
    "difficulty_of",
    "run_table2",
    "table2",
    "table2_markdown",
    "write_table2",
]

A_THS = (0.0, 0.15, 0.25, 0.5, 1.0)
"""The thresholds a_th of the paper's sweep [m/s^2]."""
DIFFICULTIES = ("easy", "medium", "hard")

# Paper Table 2: (difficulty, a_th) -> (uncertain rate %, error rate %).
PAPER_TABLE2: dict[tuple[str, float], tuple[float, float]] = {
    ("easy", 0.0): (0.0, 4.61),
    ("easy", 0.15): (2.28, 3.6),
    ("easy", 0.25): (4.05, 3.05),
    ("easy", 0.5): (9.16, 2.01),
    ("easy", 1.0): (19.3, 0.91),
    ("medium", 0.0): (0.0, 36.73),
    ("medium", 0.15): (18.38, 28.82),
    ("medium", 0.25): (31.33, 24.53),
    ("medium", 0.5): (56.32, 15.87),
    ("medium", 1.0): (79.65, 7.16),
    ("hard", 0.0): (0.0, 49.76),
    ("hard", 0.15): (65.26, 17.18),
    ("hard", 0.25): (74.16, 12.76),
    ("hard", 0.5): (85.57, 7.1),
    ("hard", 1.0): (94.39, 2.74),
}

_CAUTIOUS = int(Assessed.CAUTIOUS)
_AGGRESSIVE = int(Assessed.AGGRESSIVE)
_UNCERTAIN = int(Assessed.UNCERTAIN)

Predictor = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True, slots=True)
class Table2Row:
    """One cell pair of Table 2.

    Attributes:
        difficulty: "easy", "medium" or "hard".
        a_th: Threshold [m/s^2].
        uncertain_rate: Fraction of the class classified uncertain.
        error_rate: Fraction of the class classified definitely and wrongly.
        n: Entries in the class.
    """

    difficulty: str
    a_th: float
    uncertain_rate: float
    error_rate: float
    n: int


def difficulty_of(delta_a: np.ndarray) -> np.ndarray:
    """Difficulty index 0 easy / 1 medium / 2 hard from δa* = |a*_1 − a*_2| (paper §4.3).

    Args:
        delta_a: (B,) δa* [m/s^2].

    Returns:
        (B,) int8 index into :data:`DIFFICULTIES`.
    """
    d = np.full(np.shape(delta_a), 2, dtype=np.int8)
    d[delta_a > 0.25] = 1
    d[delta_a > 0.5] = 0
    return d


def table2(
    predictor: Predictor,
    n_eval: int = 200_000,
    seed: int = 2023,
    a_ths: Sequence[float] = A_THS,
    data: Mapping[str, np.ndarray] | None = None,
    data_cfg: AssessorDataConfig | None = None,
) -> list[Table2Row]:
    """Compute Table 2 (docs/method.md §8.2) for a predictor of (a_1, a_0).

    Args:
        predictor: Maps (B, 5) features (:data:`FEATURE_COLUMNS`) to (a_1, a_0), each
            (B,) [m/s^2], e.g. :class:`safin.planners.neural.AssessorNet`.
        n_eval: Held-out entries to draw (ignored when ``data`` is given).
        seed: Seed of the held-out entries and of the true modes.
        a_ths: Thresholds to sweep [m/s^2].
        data: Optional held-out entries (columns of
            :data:`safin.learning.assessor_data.ASSESSOR_COLUMNS`, at least the
            features, ``a1`` and ``a0``) instead of drawing them.
        data_cfg: Ranges of the drawn entries (default: the training distribution).

    Returns:
        Rows ordered by difficulty (easy, medium, hard), then a_th.
    """
    if n_eval < 1:
        raise ValueError(f"n_eval: must be >= 1, got {n_eval}")
    ss_entries, ss_modes = np.random.SeedSequence(seed).spawn(2)
    if data is None:
        data = sample_assessor_entries(
            n_eval, np.random.default_rng(ss_entries), data_cfg
        )
    feats = np.stack(
        [np.asarray(data[c], dtype=np.float64) for c in FEATURE_COLUMNS], 1
    )
    a1_true = np.asarray(data["a1"], dtype=np.float64)  # (B,) cautious, leader E
    a0_true = np.asarray(data["a0"], dtype=np.float64)  # (B,) aggressive, leader L
    n = a1_true.shape[0]
    aggressive = np.random.default_rng(ss_modes).random(n) < 0.5  # (B,) true mode
    af = np.where(aggressive, a0_true, a1_true)  # (B,) a* [m/s^2]
    true_code = np.where(aggressive, _AGGRESSIVE, _CAUTIOUS)
    a1_hat, a0_hat = predictor(feats)
    a1_hat = np.asarray(a1_hat, dtype=np.float64).reshape(n)
    a0_hat = np.asarray(a0_hat, dtype=np.float64).reshape(n)
    diff = difficulty_of(np.abs(a1_true - a0_true))
    rows: list[Table2Row] = []
    for a in a_ths:
        if not (np.isfinite(a) and a >= 0):
            raise ValueError(f"a_ths: thresholds must be finite and >= 0, got {a!r}")
    # the rule of paper Eq. 'behavior', shared with the supervisor
    codes = {float(a): classify(af, a1_hat, a0_hat, float(a)) for a in a_ths}
    for di, name in enumerate(DIFFICULTIES):
        in_class = diff == di
        m = int(in_class.sum())
        for a_th, code in codes.items():
            c = code[in_class]
            unc = float(np.mean(c == _UNCERTAIN)) if m else float("nan")
            err_mask = (c != _UNCERTAIN) & (c != true_code[in_class])
            err = float(np.mean(err_mask)) if m else float("nan")
            rows.append(Table2Row(name, a_th, unc, err, m))
    return rows


def table2_markdown(rows: Sequence[Table2Row], note: str = "") -> str:
    """Markdown table of ``rows`` (percent) beside the paper's Table 2."""
    lines = [
        "# Table 2: aggressiveness assessment (ours vs paper)",
        "",
    ]
    if note:
        lines += [note, ""]
    lines += [
        (
            "| difficulty | a_th | n | uncertain (ours) | uncertain (paper) "
            "| error (ours) | error (paper) |"
        ),
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        paper = PAPER_TABLE2.get((r.difficulty, float(r.a_th)))
        pu = f"{paper[0]:.2f} %" if paper else "–"
        pe = f"{paper[1]:.2f} %" if paper else "–"
        lines.append(
            f"| {r.difficulty} | {r.a_th:g} | {r.n} | {100 * r.uncertain_rate:.2f} % | "
            f"{pu} | {100 * r.error_rate:.2f} % | {pe} |"
        )
    return "\n".join(lines) + "\n"


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_table2(
    rows: Sequence[Table2Row],
    out_dir: str | Path,
    meta: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write table2.csv, table2.md (beside the paper's numbers) and table2.json.

    ``table2.csv`` has exactly the columns difficulty, a_th, uncertain_rate,
    error_rate, n (rates as fractions); ``table2.json`` also holds ``meta``.

    Returns:
        Paths of the CSV and Markdown files.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out / "table2.csv", out / "table2.md"
    tmp = csv_path.with_name(csv_path.name + f".tmp{os.getpid()}")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["difficulty", "a_th", "uncertain_rate", "error_rate", "n"])
        for r in rows:
            w.writerow(
                [
                    r.difficulty,
                    f"{r.a_th:g}",
                    f"{r.uncertain_rate:.6f}",
                    f"{r.error_rate:.6f}",
                    r.n,
                ]
            )
    os.replace(tmp, csv_path)
    note = ""
    if meta:
        note = ", ".join(
            f"{k} = {v}" for k, v in meta.items() if not isinstance(v, dict)
        )
    _atomic_write(md_path, table2_markdown(rows, note))
    payload = {"meta": dict(meta or {}), "rows": [asdict(r) for r in rows]}
    _atomic_write(out / "table2.json", json.dumps(payload, indent=2) + "\n")
    return csv_path, md_path


def run_table2(
    out_dir: str | Path,
    n_eval: int = 200_000,
    seed: int = 2023,
    predictor: Predictor | None = None,
) -> list[Table2Row]:
    """``safin reproduce table2``: the shipped assessor on held-out entries, written out.

    Args:
        out_dir: Directory for table2.csv / table2.md / table2.json.
        n_eval: Held-out entries.
        seed: Seed of the held-out entries and true modes.
        predictor: Defaults to :func:`safin.planners.neural.shipped_assessor`.

    Returns:
        The rows.
    """
    from safin import __version__

    if predictor is None:
        from safin.planners.neural import shipped_assessor

        predictor = shipped_assessor()
    rows = table2(predictor, n_eval=n_eval, seed=seed)
    meta = {
        "n_eval": n_eval,
        "seed": seed,
        "predictor": type(predictor).__name__,
        "safin_version": __version__,
    }
    write_table2(rows, out_dir, meta)
    return rows
