"""The assessor's IDM dataset (docs/method.md §3.2)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from safin.config import IDMConfig
from safin.learning.assessor_data import (
    ASSESSOR_COLUMNS,
    AssessorDataConfig,
    assessor_targets_mean,
    load_assessor_data,
    sample_assessor_entries,
    synthesize_assessor_data,
)
from safin.sim.idm import idm_accel


def test_synthesize_writes_shards_and_manifest(tmp_path):
    cfg = AssessorDataConfig(shard_rows=700, mean_grid=4)
    m = synthesize_assessor_data(tmp_path / "d", n=2000, seed=3, cfg=cfg)
    assert m["rows"] == 2000 and m["seed"] == 3
    assert [s["rows"] for s in m["shards"]] == [700, 700, 600]
    assert json.loads((tmp_path / "d" / "manifest.json").read_text()) == m
    assert not list((tmp_path / "d").glob("*.tmp*"))
    data, _ = load_assessor_data(tmp_path / "d")
    assert set(data) == set(ASSESSOR_COLUMNS)
    assert data["a1"].shape == (2000,)
    again = synthesize_assessor_data(tmp_path / "e", n=2000, seed=3, cfg=cfg)
    assert [s["sha256"] for s in again["shards"]] == [s["sha256"] for s in m["shards"]]
    other = synthesize_assessor_data(tmp_path / "f", n=2000, seed=4, cfg=cfg)
    assert other["shards"][0]["sha256"] != m["shards"][0]["sha256"]


def test_entries_follow_spec(rng):
    d = sample_assessor_entries(5000, rng, AssessorDataConfig(mean_grid=4))
    for c, (lo, hi) in {
        "dp_l": (5, 40),
        "dp_f": (5, 40),
        "v_x": (20, 40),
        "v_xl": (20, 40),
        "v_xf": (20, 40),
        "h_s": (5, 8),
        "t_g": (1, 2),
    }.items():
        assert lo <= d[c].min() and d[c].max() <= hi, c
    cfg = IDMConfig()
    # a_1: F behind E with v_m = v_lead = v_x; a_0: F behind L, gap Δp_l + Δp_f − l_v
    a1 = idm_accel(
        d["dp_f"] - 5.0, d["v_xf"], d["v_x"], d["v_x"], d["h_s"], d["t_g"], cfg
    )
    a0 = idm_accel(
        d["dp_l"] + d["dp_f"] - 5.0,
        d["v_xf"],
        d["v_xl"],
        d["v_xl"],
        d["h_s"],
        d["t_g"],
        cfg,
    )
    np.testing.assert_array_equal(d["a1"], a1)
    np.testing.assert_array_equal(d["a0"], a0)
    assert np.all((d["a1_mean"] >= -6) & (d["a1_mean"] <= 4))
    # following L (farther away) is never harsher than following E at equal speeds
    assert np.mean(d["a0_mean"] >= d["a1_mean"] - 1e-9) > 0.7


def test_mean_targets_match_monte_carlo(rng):
    cfg = AssessorDataConfig()
    feats = np.array([[20.0, 25.0, 30.0, 30.0, 28.0], [35.0, 38.0, 25.0, 35.0, 22.0]])
    a1m, a0m = assessor_targets_mean(feats, cfg)
    h = rng.uniform(5, 8, 200_000)
    t = rng.uniform(1, 2, 200_000)
    for i, f in enumerate(feats):
        mc1 = idm_accel(f[1] - 5.0, f[4], f[2], f[2], h, t, IDMConfig()).mean()
        mc0 = idm_accel(f[0] + f[1] - 5.0, f[4], f[3], f[3], h, t, IDMConfig()).mean()
        assert a1m[i] == pytest.approx(mc1, abs=0.02)
        assert a0m[i] == pytest.approx(mc0, abs=0.02)


def test_bad_inputs_raise(tmp_path):
    with pytest.raises(ValueError, match="n:"):
        AssessorDataConfig(n=0)
    with pytest.raises(ValueError, match="v_range"):
        AssessorDataConfig(v_range=(40.0, 20.0))
    with pytest.raises(ValueError, match=r"manifest\.json"):
        load_assessor_data(tmp_path)


def test_assessor_data_uses_the_papers_ranges_and_idm(rng):
    """Pinned: Δp U[5, 40] m, speeds U[20, 40] m/s, h_s U[5, 8] m, t_g U[1, 2] s, and
    the targets from the paper's IDM (a = 4, b = 6, δ = 4; literals in idm_paper)."""
    from tests.helpers import idm_paper

    cfg = AssessorDataConfig()
    assert (cfg.dp_range, cfg.v_range) == ((5.0, 40.0), (20.0, 40.0))
    assert (cfg.h_s_range, cfg.t_g_range) == ((5.0, 8.0), (1.0, 2.0))
    assert cfg.physics.l_v == 5.0
    d = sample_assessor_entries(4000, rng, AssessorDataConfig(mean_grid=2))
    assert 5.0 <= d["h_s"].min() < 5.02 and 7.98 < d["h_s"].max() <= 8.0
    assert 1.0 <= d["t_g"].min() < 1.01 and 1.99 < d["t_g"].max() <= 2.0
    for i in range(0, 4000, 13):
        a1 = idm_paper(
            d["dp_f"][i] - 5.0, d["v_xf"][i], d["v_x"][i], d["h_s"][i], d["t_g"][i]
        )
        gap0 = d["dp_l"][i] + d["dp_f"][i] - 5.0
        a0 = idm_paper(gap0, d["v_xf"][i], d["v_xl"][i], d["h_s"][i], d["t_g"][i])
        assert d["a1"][i] == pytest.approx(a1, abs=1e-12)
        assert d["a0"][i] == pytest.approx(a0, abs=1e-12)
