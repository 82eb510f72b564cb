"""Training loops: smoke tests, resume after an interruption, export."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

import pyarrow as pa
import pyarrow.parquet as pq

from safin.learning.assessor_data import AssessorDataConfig, synthesize_assessor_data
from safin.learning.train import (
    CHECKPOINT,
    TrainConfig,
    _split,
    leader_accel_from_log,
    load_planner_data,
    train_assessor,
    train_planners,
)
from safin.planners.neural import AssessorNet, NNPlanner, load_mlp
from safin.sim.state import Observation
from tests.helpers import uniform_states

TINY = TrainConfig(
    hidden=(16, 16), batch_size=128, epochs=6, patience=3, seed=1, progress=False
)


def policy(c: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A smooth analytic 'MPC' for the tests."""
    ax = 0.1 * (c["xl"] - c["x"] - 20.0) - 0.2 * (c["vx"] - c["vxl"])
    ax = ax + 0.5 * c.get("al", 0.0)
    ay = 1.0 - 0.5 * c["y"] - c["vy"]
    return ax, ay


def make_planner_data(
    d: Path, n: int, seed: int, shards: int = 2, with_al: bool = False
) -> None:
    rng = np.random.default_rng(seed)
    d.mkdir(parents=True)
    for k in range(shards):
        m = n // shards
        c = {
            "x": rng.uniform(0, 200, m),
            "y": rng.uniform(0, 3.5, m),
            "vx": rng.uniform(20, 40, m),
            "vy": rng.uniform(-1, 1, m),
            "vxl": rng.uniform(20, 40, m),
            "vxf": rng.uniform(20, 40, m),
        }
        c["xl"] = c["x"] + rng.uniform(5, 40, m)
        c["xf"] = c["x"] - rng.uniform(5, 40, m)
        if with_al:
            c["al"] = rng.uniform(-6, 4, m)
        c["ax"], c["ay"] = policy(c)
        c["step"] = np.zeros(m)  # extra metadata columns are allowed
        c["sim"] = (k * m + np.arange(m)) // 10  # 10 rows per "simulation"
        pq.write_table(pa.table(c), d / f"part-{k:03d}.parquet")


def test_load_planner_data(tmp_path):
    make_planner_data(tmp_path / "p", 1000, 0)
    X, Y, groups, fp = load_planner_data(tmp_path / "p")
    assert groups is not None and groups.max() == 99
    assert X.shape == (1000, 7) and Y.shape == (1000, 2) and X.dtype == np.float32
    t = pq.read_table(tmp_path / "p" / "part-000.parquet").to_pydict()
    np.testing.assert_allclose(X[0, 3], t["xl"][0] - t["x"][0], rtol=1e-6)
    np.testing.assert_allclose(X[0, 5], t["x"][0] - t["xf"][0], rtol=1e-6)
    assert len(fp) == 64
    X2, *_ = load_planner_data(tmp_path / "p", max_rows=300)
    assert X2.shape == (300, 7)
    pq.write_table(pa.table({"x": [1.0]}), tmp_path / "p" / "part-999.parquet")
    with pytest.raises(ValueError, match=r"part-999.parquet.*missing columns"):
        load_planner_data(tmp_path / "p")


def test_leader_accel_from_log():
    # two simulations (L at -6 until it stops, then 0; L at +4) and one single row
    v = np.array([1.5, 0.9, 0.3, 0.0, 0.0, 20.0, 20.4, 20.8, 7.0])
    sim = np.array([0, 0, 0, 0, 0, 1, 1, 1, 2])
    step = np.array([0, 1, 2, 3, 4, 0, 1, 2, 0])
    a = leader_accel_from_log(sim, step, v, 0.1)
    np.testing.assert_allclose(a, [-6, -6, -3, 0, 0, 4, 4, 4, 0], atol=1e-9)
    # a gap in the steps (a dropped row) is not differenced across
    a2 = leader_accel_from_log(
        np.zeros(3), np.array([0, 1, 3]), np.array([1.0, 2, 9]), 1.0
    )
    np.testing.assert_allclose(a2, [1, 1, 0])  # step 3 has no step-2 predecessor


def test_load_planner_data_with_leader_accel(tmp_path):
    from safin.planners.neural import PLANNER_FEATURES_AL

    d = tmp_path / "p"
    d.mkdir()
    n = 40
    sim = np.repeat(np.arange(4), 10)
    step = np.tile(np.arange(10), 4)
    al = np.repeat([-2.0, 1.0, 0.5, 3.0], 10)
    vxl = 25.0 + al * step * 0.1
    c = {k: np.zeros(n) for k in ("x", "y", "vx", "vy", "xl", "xf", "vxf", "ax", "ay")}
    c.update(vxl=vxl, sim=sim, step=step)
    pq.write_table(pa.table(c), d / "part-000.parquet")
    X, *_ = load_planner_data(d, inputs=PLANNER_FEATURES_AL)
    assert X.shape == (n, 8)
    np.testing.assert_allclose(X[:, 7], al, atol=1e-4)
    # an explicit 'al' column wins over the derivation
    c["al"] = np.full(n, 9.0)
    pq.write_table(pa.table(c), d / "part-000.parquet")
    X, *_ = load_planner_data(d, inputs=PLANNER_FEATURES_AL)
    np.testing.assert_array_equal(X[:, 7], 9.0)
    del c["al"], c["step"]
    pq.write_table(pa.table(c), d / "part-000.parquet")
    with pytest.raises(ValueError, match="a_xl needs a column 'al'"):
        load_planner_data(d, inputs=PLANNER_FEATURES_AL)


def test_split_keeps_simulations_whole():
    groups = np.repeat(np.arange(50), 7)
    train, val = _split(groups.size, TINY, groups)
    assert np.intersect1d(groups[train], groups[val]).size == 0
    assert train.size + val.size == groups.size and val.size == 5 * 7
    _, v2 = _split(groups.size, TINY, groups)
    np.testing.assert_array_equal(v2, val)  # seeded


def test_incomplete_manifest_refused(tmp_path):
    make_planner_data(tmp_path / "p", 100, 0)
    (tmp_path / "p" / "manifest.json").write_text(
        json.dumps(
            {"complete": False, "shards": [{"file": "part-000.parquet", "rows": 50}]}
        )
    )
    with pytest.raises(ValueError, match="incomplete"):
        load_planner_data(tmp_path / "p")


@pytest.mark.parametrize("with_al", [False, True])
def test_train_planners_learns_and_exports(tmp_path, with_al):
    from safin.planners.neural import PLANNER_FEATURES, PLANNER_FEATURES_AL

    make_planner_data(tmp_path / "p", 6000, 0, with_al=with_al)
    inputs = PLANNER_FEATURES_AL if with_al else PLANNER_FEATURES
    meta = train_planners(tmp_path / "p", tmp_path / "out", TINY, inputs=inputs)
    px, py = ("planner_al_x", "planner_al_y") if with_al else ("planner_x", "planner_y")
    assert set(meta) == {px, py}
    for stem, out in ((px, "a_x"), (py, "a_y")):
        m = json.loads((tmp_path / "out" / f"{stem}.json").read_text())
        h = m["metrics"]["history_val_mse_standardised"]
        assert h[-1] < 0.5 * h[0]  # the loss decreased
        assert m["metrics"]["val_rmse"][out] < 0.25  # targets have std ~ 1.5 / 0.8
        assert m["data"]["rows"] == 6000 and m["data"]["val_rows"] == 600
        assert m["data"]["split"].startswith("by simulation")
        assert m["config"]["hidden"] == [16, 16]
        assert tuple(m["inputs"]) == inputs
        # provenance: the commit of the code and the data's content fingerprint
        from safin.io import git_commit
        from safin.learning.train import _shard_paths

        assert m["commit"] == git_commit()
        assert m["data"]["fingerprint_sha256"] == _shard_paths(tmp_path / "p")[1]
    # exported weights run on numpy and reproduce the policy
    planner = NNPlanner(
        tmp_path / "out" / f"{px}.safetensors",
        tmp_path / "out" / f"{py}.safetensors",
        inputs=inputs,
    )
    rng = np.random.default_rng(9)
    b = 400
    s = uniform_states(rng, b, v=(22, 38), gap=(8, 37))
    al = rng.uniform(-5, 3, b) if with_al else np.zeros(b)
    ax, ay = planner(Observation(s, 0.0, np.zeros(b), al, np.zeros(b, np.int8)))
    cols = {f: getattr(s, f) for f in ("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf")}
    tx, ty = policy({**cols, "al": al})
    assert np.sqrt(np.mean((ax - tx) ** 2)) < 0.3
    assert np.sqrt(np.mean((ay - ty) ** 2)) < 0.3


def test_interrupted_training_resumes_to_same_weights(tmp_path):
    make_planner_data(tmp_path / "p", 3000, 1)
    cfg = dataclasses.replace(TINY, epochs=4, patience=10)
    full = tmp_path / "full"
    from safin.planners.neural import PLANNER_FEATURES

    train_planners(tmp_path / "p", full, cfg, inputs=PLANNER_FEATURES)
    part = tmp_path / "part"
    assert (
        train_planners(tmp_path / "p", part, cfg, stop_after=2, inputs=PLANNER_FEATURES)
        == {}
    )
    assert (part / CHECKPOINT).is_file() and not (
        part / "planner_x.safetensors"
    ).exists()
    meta = train_planners(tmp_path / "p", part, cfg, inputs=PLANNER_FEATURES)
    assert meta["planner_x"]["metrics"]["epochs_run"] == 4
    for stem in ("planner_x", "planner_y"):
        a = load_mlp(full / f"{stem}.safetensors")
        b = load_mlp(part / f"{stem}.safetensors")
        for wa, wb in zip(a.weights + a.biases, b.weights + b.biases, strict=True):
            np.testing.assert_array_equal(wa, wb)
    # a checkpoint from another config is refused
    with pytest.raises(ValueError, match="checkpoint"):
        train_planners(
            tmp_path / "p",
            part,
            dataclasses.replace(cfg, lr=5e-4),
            inputs=PLANNER_FEATURES,
        )


def test_train_assessor_smoke(tmp_path):
    synthesize_assessor_data(
        tmp_path / "a", n=6000, seed=0, cfg=AssessorDataConfig(mean_grid=4)
    )
    meta = train_assessor(
        tmp_path / "a", tmp_path / "out", dataclasses.replace(TINY, epochs=8)
    )
    rm = meta["metrics"]["val_rmse"]
    assert rm["a1"] < 1.2 and rm["a0"] < 1.2  # targets have std ~ 2.7 / 2.3
    h = meta["metrics"]["history_val_mse_standardised"]
    assert h[-1] < h[0]
    assert "val_rmse_vs_single_sample" in meta["metrics"]
    net = AssessorNet(tmp_path / "out" / "assessor.safetensors")
    a1, a0 = net(np.array([[20.0, 30.0, 30.0, 30.0, 30.0]]))
    assert a1.shape == (1,) and a0.shape == (1,)


def test_config_validation():
    with pytest.raises(ValueError, match="val_fraction"):
        TrainConfig(val_fraction=1.0)
    with pytest.raises(ValueError, match="hidden"):
        TrainConfig(hidden=())
    with pytest.raises(ValueError, match="batch_size"):
        TrainConfig(batch_size=0)
