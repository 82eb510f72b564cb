"""Planner-data synthesis: rows, determinism, resumption, truncated shards."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safin.learning.synthesize import (
    SynthConfig,
    read_planner_data,
    synthesize_planner_data,
)


def _cfg(**kw: object) -> SynthConfig:
    base = dict(n_sims=24, shard_sims=8, planner="feedback", jobs=1)
    base.update(kw)
    return SynthConfig(**base)  # type: ignore[arg-type]


def test_rows_and_columns(tmp_path: Path) -> None:
    m = synthesize_planner_data(_cfg(), tmp_path, progress=False)
    assert m["complete"]
    d = read_planner_data(tmp_path)
    # 24 simulations of at most 100 steps; collided ones stop at the collision.
    assert len(np.unique(d["sim"])) == 24
    assert m["rows"] == d["sim"].shape[0] <= 2400
    assert set(np.unique(d["cls"])) == {1, 2, 3, 4}
    # Steps are consecutive from 0 within a simulation.
    for s in np.unique(d["sim"]):
        st = d["step"][d["sim"] == s]
        np.testing.assert_array_equal(st, np.arange(st.shape[0]))
    assert np.all(d["y"][d["step"] == 0] == 0)


def test_resume_after_kill_gives_same_data(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    synthesize_planner_data(_cfg(), a, progress=False)

    class Kill(Exception):
        pass

    def kill_after_first(j: int) -> None:
        raise Kill

    with pytest.raises(Kill):
        synthesize_planner_data(_cfg(), b, progress=False, on_shard=kill_after_first)
    assert len(list(b.glob("shard-*.parquet"))) == 1
    assert not json.loads((b / "manifest.json").read_text())["complete"]
    assert not list(b.glob("*.tmp"))
    synthesize_planner_data(_cfg(), b, progress=False)
    da, db = read_planner_data(a), read_planner_data(b)
    for k in da:
        np.testing.assert_array_equal(da[k], db[k])


def test_other_config_refused_and_truncated_shard_named(tmp_path: Path) -> None:
    synthesize_planner_data(_cfg(), tmp_path, progress=False)
    with pytest.raises(ValueError, match="another config"):
        synthesize_planner_data(_cfg(seed=5), tmp_path, progress=False)
    shard = tmp_path / "shard-00001.parquet"
    shard.write_bytes(shard.read_bytes()[:100])
    with pytest.raises(ValueError, match=r"shard-00001.parquet: cannot read shard"):
        read_planner_data(tmp_path)


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_parallel_backends_give_the_serial_data(tmp_path: Path, backend: str) -> None:
    if backend == "ray":
        pytest.importorskip("ray")
    serial, par = tmp_path / "serial", tmp_path / backend
    synthesize_planner_data(_cfg(), serial, progress=False)
    synthesize_planner_data(_cfg(jobs=2), par, progress=False, backend=backend)
    da, db = read_planner_data(serial), read_planner_data(par)
    for k in da:
        np.testing.assert_array_equal(da[k], db[k])
    with pytest.raises(ValueError, match="--backend"):
        synthesize_planner_data(_cfg(), tmp_path / "x", progress=False, backend="mpi")
    assert not (tmp_path / "x").exists()


def test_manifest_hashes_shards_and_sums_counters(tmp_path: Path) -> None:
    import hashlib

    from safin.learning.synthesize import data_fingerprint
    from safin.learning.train import _shard_paths

    a, b = tmp_path / "a", tmp_path / "b"
    ma = synthesize_planner_data(_cfg(planner="mpc"), a, progress=False)
    mb = synthesize_planner_data(_cfg(planner="mpc", jobs=2), b, progress=False)
    for e in ma["shards"]:
        assert e["sha256"] == hashlib.sha256((a / e["file"]).read_bytes()).hexdigest()
    # Same config, other process count: the same bytes, so the same fingerprint.
    assert [e["sha256"] for e in ma["shards"]] == [e["sha256"] for e in mb["shards"]]
    assert ma["fingerprint_sha256"] == mb["fingerprint_sha256"]
    assert _shard_paths(a)[1] == ma["fingerprint_sha256"]
    # The summary is the sum of what the shards measured (the MPC's counters).
    s = ma["summary"]
    assert s["n"] == 3 and s["rows"] == ma["rows"]
    for k in ("qp", "admm", "osqp", "failed", "fallback", "collided_sims", "iters"):
        assert s[k] == sum(e[k] for e in ma["shards"])
    assert s["qp"] > 0 and s["iters"] > 0
    # The fingerprint follows the content: one changed byte in a shard is refused.
    p = a / "shard-00002.parquet"
    raw = bytearray(p.read_bytes())
    raw[len(raw) // 2] ^= 1
    p.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=r"shard-00002\.parquet: its SHA-256 differs"):
        _shard_paths(a)
    changed = [dict(e) for e in ma["shards"]]
    changed[2]["sha256"] = hashlib.sha256(bytes(raw)).hexdigest()
    assert data_fingerprint(changed) != ma["fingerprint_sha256"]


def test_resume_hashes_an_unlisted_shard(tmp_path: Path) -> None:
    m = synthesize_planner_data(_cfg(), tmp_path, progress=False)
    man = json.loads((tmp_path / "manifest.json").read_text())
    man["shards"] = man["shards"][
        :1
    ]  # killed between a shard's rename and the manifest
    man["shards"][0].pop("sha256")  # and an entry of an older safin without a hash
    (tmp_path / "manifest.json").write_text(json.dumps(man))
    m2 = synthesize_planner_data(_cfg(), tmp_path, progress=False)
    assert m2["fingerprint_sha256"] == m["fingerprint_sha256"]
    # The re-read shards lack the planner's counters, so no total of them is claimed.
    assert "collided_sims" not in m2["summary"] and m2["summary"]["rows"] == m["rows"]
