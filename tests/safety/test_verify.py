"""verify / check_states, the library side of ``safin verify`` and ``safin check``."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import Physics
from safin.safety.evasion import safe_evasion_vectorized
from safin.safety.verify import check_states, format_table, sample_states, verify


def test_verify_table_shape_and_text() -> None:
    table = verify(300, seed=1)
    assert len(table.rows) == 4
    assert {(r.analysis, r.mode) for r in table.rows} == {
        (a, m) for a in ("exact", "paper-faithful") for m in ("aggressive", "cautious")
    }
    text = format_table(table)
    assert "says safe, brute force unsafe" in text and "paper-faithful" in text
    assert table.row("exact", "cautious").n == 300
    with pytest.raises(KeyError):
        table.row("exact", "sideways")
    with pytest.raises(ValueError, match="n"):
        verify(0, seed=1)


def test_sample_states_is_reproducible_and_puts_states_near_the_boundary() -> None:
    phys = Physics()
    a, near_a = sample_states(2000, np.random.default_rng(5), phys)
    b, near_b = sample_states(2000, np.random.default_rng(5), phys)
    np.testing.assert_array_equal(a.to_matrix(), b.to_matrix())
    np.testing.assert_array_equal(near_a, near_b)
    assert 0.2 < near_a.mean() <= 0.3
    m_agg = safe_evasion_vectorized(a, True, phys).margin
    m_cau = safe_evasion_vectorized(a, False, phys).margin
    close = np.minimum(np.abs(m_agg), np.abs(m_cau)) < 0.2
    assert close[near_a].mean() > 0.9
    assert close[~near_a].mean() < 0.3
    assert np.any(a.y < phys.y_s) and np.any(a.vx < 15)


def test_check_states_columns_and_validation() -> None:
    m = np.array(
        [
            [0.0, 3.5, 30.0, 0.0, 25.0, 30.0, -25.0, 30.0],
            [0.0, 3.5, 30.0, 0.0, 3.0, 30.0, -25.0, 30.0],
            [0.0, 0.0, 30.0, 0.0, 3.0, 30.0, -2.0, 30.0],
        ]
    )
    out = check_states(m, "aggressive", Physics())
    assert set(out) == {"safe", "t_yf", "t2", "margin", "robust_margin"}
    np.testing.assert_array_equal(out["robust_margin"] >= 0.999e-6, out["safe"])
    assert out["robust_margin"][0] > 1.0 > out["margin"][0]
    np.testing.assert_array_equal(out["safe"], [True, False, True])
    assert np.isnan(out["t2"][1]) and out["margin"][2] == np.inf and out["t_yf"][2] == 0
    assert check_states(m[0], "cautious")["safe"].shape == (1,)
    with pytest.raises(ValueError, match="mode"):
        check_states(m, "bold")
    with pytest.raises(ValueError, match="8"):
        check_states(m[:, :7], "cautious")
    bad = m.copy()
    bad[0, 5] = -1.0
    with pytest.raises(ValueError, match="vxl"):
        check_states(bad, "cautious")
    bad[0, 5] = np.nan
    with pytest.raises(ValueError, match="vxl"):
        check_states(bad, "cautious")


def test_verify_with_p_has_no_false_safe() -> None:
    """With an own-lane leader on every state: 0 false-safe for the exact analysis;
    the P-blind paper-faithful analysis has many."""
    table = verify(300, seed=4, with_p=True)
    assert table.with_p
    for mode in ("aggressive", "cautious"):
        assert table.row("exact", mode).false_safe == 0
        assert table.row("exact", mode).false_unsafe <= 6
    assert table.row("paper-faithful", "aggressive").false_safe > 20
    assert "own-lane leader" in format_table(table)
    # The states without P are the same draws as before.
    phys = Physics()
    a, _ = sample_states(500, np.random.default_rng(5), phys)
    b, _ = sample_states(500, np.random.default_rng(5), phys, with_p=True)
    assert a.xp is None
    assert b.xp is not None
    same = b.y == a.y
    assert same.mean() > 0.7


WORLD = '{"latency": 0.2, "err_x": 0.5, "err_v": 0.5}'


def test_cli_verify_with_p_runs_in_a_world_with_latency_and_errors(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from safin.cli import main

    assert main(["verify", "--n", "20", "--params", WORLD, "--with-p", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "own-lane leader P" in out and "robust" in out
    assert "latency = 0.2 s" in out


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ('{"latency": 0.2, "err_x": -0.5}', "params.err_x: must be >= 0"),
        ('{"err_v": -1}', "params.err_v: must be >= 0"),
    ],
)
def test_cli_verify_with_p_bad_bound_exits_2_naming_the_field(
    capsys: pytest.CaptureFixture[str], params: str, field: str
) -> None:
    from safin.cli import main

    assert main(["verify", "--n", "20", "--params", params, "--with-p"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0]
