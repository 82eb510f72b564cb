"""Table 2: the a_th rule, difficulty classes, sweep properties and output files."""

from __future__ import annotations

import csv
import itertools

import numpy as np
import pytest

from safin.experiments.table2 import (
    A_THS,
    PAPER_TABLE2,
    difficulty_of,
    run_table2,
    table2,
    write_table2,
)
from safin.learning.assessor_data import AssessorDataConfig, sample_assessor_entries
from safin.safety.assessment import classify as assess_rule


def test_rule_cases():
    af = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    a1 = np.array([0.1, 1.0, 0.5, 0.6, 1.0])
    a0 = np.array([1.0, 0.1, 0.5, 0.0, 1.0])
    np.testing.assert_array_equal(assess_rule(af, a1, a0, 0.0), [0, 1, 2, 1, 2])
    # d1 = 0.1, d0 = 1.0: cautious iff 0.1 < 1.0 − a_th, i.e. a_th < 0.9
    assert assess_rule(af[:1], a1[:1], a0[:1], 0.89)[0] == 0
    assert assess_rule(af[:1], a1[:1], a0[:1], 0.9)[0] == 2
    with pytest.raises(ValueError, match="a_th"):
        assess_rule(af, a1, a0, -0.1)
    with pytest.raises(ValueError, match="a_ths"):
        table2(lambda f: (f[:, 0], f[:, 0]), n_eval=10, a_ths=(float("nan"),))


def test_difficulty_thresholds():
    d = difficulty_of(np.array([0.0, 0.25, 0.2501, 0.5, 0.5001, 3.0]))
    np.testing.assert_array_equal(d, [2, 2, 1, 1, 0, 0])


@pytest.fixture(scope="module")
def held_out():
    return sample_assessor_entries(
        30_000, np.random.default_rng(7), AssessorDataConfig(mean_grid=6)
    )


def test_sweep_is_monotone(held_out):
    noisy = np.random.default_rng(3)

    def predictor(f):  # mean targets plus noise: an imperfect predictor
        n = f.shape[0]
        return (
            held_out["a1_mean"] + 0.2 * noisy.standard_normal(n),
            held_out["a0_mean"] + 0.2 * noisy.standard_normal(n),
        )

    a_ths = (0.0, 0.1, 0.15, 0.25, 0.5, 0.75, 1.0, 2.0)
    rows = table2(predictor, data=held_out, seed=1, a_ths=a_ths)
    assert len(rows) == 3 * len(a_ths)
    for diff in ("easy", "medium", "hard"):
        r = [x for x in rows if x.difficulty == diff]
        assert [x.a_th for x in r] == list(a_ths)
        unc = [x.uncertain_rate for x in r]
        err = [x.error_rate for x in r]
        assert all(b >= a for a, b in itertools.pairwise(unc)), (diff, unc)
        assert all(b <= a for a, b in itertools.pairwise(err)), (diff, err)
        assert r[0].uncertain_rate < 0.01  # a_th = 0: ties only
    assert sum(x.n for x in rows if x.a_th == 0.0) == 30_000


def test_oracle_predictor_never_errs(held_out):
    rows = table2(lambda f: (held_out["a1"], held_out["a0"]), data=held_out, seed=2)
    assert all(r.error_rate == 0.0 for r in rows)


def test_write_table2(tmp_path, held_out):
    rows = table2(lambda f: (held_out["a1_mean"], held_out["a0_mean"]), data=held_out)
    csv_path, md_path = write_table2(rows, tmp_path, {"n_eval": 30_000})
    with open(csv_path, newline="") as fh:
        got = list(csv.reader(fh))
    assert got[0] == ["difficulty", "a_th", "uncertain_rate", "error_rate", "n"]
    assert len(got) == 1 + 3 * len(A_THS)
    md = md_path.read_text()
    assert "15.87 %" in md and "n_eval = 30000" in md
    assert len(PAPER_TABLE2) == 15


def test_shipped_assessor_table2(tmp_path):
    """Regression check of the shipped weights on a small held-out set."""
    rows = run_table2(tmp_path, n_eval=40_000, seed=11)
    by = {(r.difficulty, r.a_th): r for r in rows}
    assert by[("easy", 0.5)].error_rate < 0.06
    assert by[("hard", 0.5)].error_rate < 0.09
    assert by[("hard", 0.0)].uncertain_rate < 0.01
    assert (tmp_path / "table2.csv").is_file() and (tmp_path / "table2.md").is_file()
