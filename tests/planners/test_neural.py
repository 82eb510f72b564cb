"""numpy inference of the SafIn networks: equality with torch, file handling, planners."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from safin.config import IDMConfig, Physics
from safin.planners import neural
from safin.planners.neural import (
    ASSESSOR_FILE,
    ASSESSOR_WIDE_FILE,
    MLP,
    PLANNER_AL_X_FILE,
    PLANNER_X_FILE,
    AssessorNet,
    NNPlanner,
    assessor_features,
    load_mlp,
    load_shipped,
    save_mlp,
    shipped_assessor,
    shipped_path,
    shipped_planner,
)
from safin.sim.idm import idm_accel
from safin.sim.state import Observation, TrafficState


def random_mlp(rng: np.random.Generator, sizes: tuple[int, ...]) -> MLP:
    ws = [
        rng.standard_normal((o, i)) / np.sqrt(i) for i, o in itertools.pairwise(sizes)
    ]
    bs = [0.3 * rng.standard_normal(o) for o in sizes[1:]]
    return MLP(
        ws,
        bs,
        input_mean=rng.standard_normal(sizes[0]) * 10,
        input_std=rng.uniform(0.5, 10, sizes[0]),
        output_mean=rng.standard_normal(sizes[-1]),
        output_std=rng.uniform(0.5, 3, sizes[-1]),
    )


def random_state(rng: np.random.Generator, b: int) -> TrafficState:
    return TrafficState.from_arrays(
        x=rng.uniform(-5, 5, b),
        y=rng.uniform(0, 3.5, b),
        vx=rng.uniform(20, 40, b),
        vy=rng.uniform(-1, 1, b),
        xl=rng.uniform(10, 45, b),
        vxl=rng.uniform(20, 40, b),
        xf=rng.uniform(-45, -10, b),
        vxf=rng.uniform(20, 40, b),
    )


@pytest.mark.parametrize("sizes", [(7, 64, 64, 64, 1), (5, 64, 64, 2), (3, 2)])
def test_numpy_equals_torch(rng, sizes):
    torch = pytest.importorskip("torch")
    from safin.learning.train import _make_model

    torch.manual_seed(0)
    model = _make_model(sizes[0], sizes[1:-1], sizes[-1])
    state = {k: v.detach().numpy() for k, v in model.state_dict().items()}
    n = len(sizes) - 1
    mean = rng.standard_normal(sizes[0]).astype(np.float32)
    std = rng.uniform(0.5, 5, sizes[0]).astype(np.float32)
    omean = rng.standard_normal(sizes[-1]).astype(np.float32)
    ostd = rng.uniform(0.5, 3, sizes[-1]).astype(np.float32)
    mlp = MLP(
        [state[f"layers.{k}.weight"] for k in range(n)],
        [state[f"layers.{k}.bias"] for k in range(n)],
        mean,
        std,
        omean,
        ostd,
    )
    x = (rng.standard_normal((3000, sizes[0])) * 8).astype(np.float32)
    with torch.no_grad():
        ref = model(torch.from_numpy((x - mean) / std)).numpy() * ostd + omean
    got = mlp(x)
    assert got.dtype == np.float32
    assert got.shape == (3000, sizes[-1])
    scale = float(np.abs(ref).max())
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5 * max(scale, 1.0))
    # the unfolded float64 reference agrees too
    np.testing.assert_allclose(
        got, mlp.reference_forward(x), atol=2e-5 * max(scale, 1.0)
    )


def test_threaded_equals_serial(rng):
    mlp = random_mlp(rng, (7, 64, 64, 64, 1))
    x = rng.standard_normal((5 * 2048 + 17, 7)).astype(np.float32)
    np.testing.assert_array_equal(mlp(x, threads=2), mlp(x, threads=1))


def test_safetensors_round_trip(rng, tmp_path):
    mlp = random_mlp(rng, (5, 64, 64, 2))
    path = tmp_path / "net.safetensors"
    save_mlp(mlp, path)
    back = load_mlp(path, n_in=5, n_out=2)
    for a, b in zip(mlp.weights + mlp.biases, back.weights + back.biases, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(mlp.input_std, back.input_std)
    x = rng.standard_normal((100, 5)).astype(np.float32)
    np.testing.assert_array_equal(mlp(x), back(x))
    assert not list(tmp_path.glob("*.tmp*"))


@pytest.fixture
def saved(rng, tmp_path) -> Path:
    path = tmp_path / "weights.safetensors"
    save_mlp(random_mlp(rng, (7, 64, 64, 64, 1)), path)
    return path


def test_missing_file_names_it(tmp_path):
    path = tmp_path / "nope.safetensors"
    with pytest.raises(ValueError, match=r"nope.safetensors"):
        load_mlp(path)


def test_truncated_file_names_it(saved):
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"weights.safetensors"):
        load_mlp(saved)


def test_corrupted_header_names_it(saved):
    data = bytearray(saved.read_bytes())
    data[8:40] = b"\xff" * 32  # garbage inside the JSON header
    saved.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"weights.safetensors"):
        load_mlp(saved)


def test_random_bytes_names_it(tmp_path, rng):
    path = tmp_path / "junk.safetensors"
    path.write_bytes(rng.bytes(1000))
    with pytest.raises(ValueError, match=r"junk.safetensors"):
        load_mlp(path)


def test_wrong_shapes_rejected(tmp_path, rng):
    from safetensors.numpy import save_file

    good = random_mlp(rng, (7, 64, 64, 64, 1)).tensors()
    bad = dict(good)
    bad["layers.1.weight"] = np.zeros((64, 32), np.float32)  # does not chain
    path = tmp_path / "bad.safetensors"
    save_file(bad, str(path))
    with pytest.raises(ValueError, match=r"bad.safetensors.*layers.1"):
        load_mlp(path)
    bad = dict(good)
    bad["input_std"] = np.ones(6, np.float32)
    save_file(bad, str(path))
    with pytest.raises(ValueError, match="input_std"):
        load_mlp(path)
    bad = {k: v for k, v in good.items() if k != "layers.3.bias"}
    save_file(bad, str(path))
    with pytest.raises(ValueError, match=r"layers.3"):
        load_mlp(path)
    bad = dict(good)
    bad["input_std"] = np.zeros(7, np.float32)
    save_file(bad, str(path))
    with pytest.raises(ValueError, match="input_std must be > 0"):
        load_mlp(path)
    save_file(good, str(path))
    with pytest.raises(ValueError, match="expected 5"):
        load_mlp(path, n_in=5)
    with pytest.raises(ValueError, match="expected 5"):
        AssessorNet(path)


def test_unknown_shipped_file_names_it():
    with pytest.raises(ValueError, match=r"no_such_net.safetensors"):
        load_shipped("no_such_net.safetensors")


def test_nn_planner_uses_features_and_does_not_clip(rng, tmp_path):
    b = 500
    state = random_state(rng, b)
    obs = Observation(state, 0.0, np.zeros(b), np.zeros(b), np.zeros(b, np.int8))
    # a linear "network": a_x = 100 + 2·Δp_l (far beyond the 4 m/s^2 limit)
    w = np.zeros((1, 7))
    w[0, 3] = 2.0
    lin = MLP(
        [w], [np.array([100.0])], np.zeros(7), np.ones(7), np.zeros(1), np.ones(1)
    )
    w_y = np.zeros((1, 7))
    w_y[0, 0] = -1.0
    lin_y = MLP([w_y], [np.zeros(1)], np.zeros(7), np.ones(7), np.zeros(1), np.ones(1))
    save_mlp(lin_y, tmp_path / "y.safetensors")
    planner = NNPlanner(lin, tmp_path / "y.safetensors")
    ax, ay = planner(obs)
    assert ax.shape == (b,) and ax.dtype == np.float64
    np.testing.assert_allclose(ax, 100 + 2 * (state.xl - state.x), rtol=1e-5)
    np.testing.assert_allclose(ay, -state.y, atol=1e-5)
    assert ax.max() > 4.0  # not clipped (docs/method.md §2.1)
    with pytest.raises(ValueError, match="expected 7 -> 1"):
        NNPlanner(random_mlp(rng, (5, 8, 2)), lin)


def test_nn_planner_with_leader_accel_input(rng):
    from safin.planners.neural import PLANNER_FEATURES_AL, leader_accel_feature

    b = 400
    state = random_state(rng, b)
    state = dataclasses.replace(state, vxl=np.where(np.arange(b) < 50, 0.0, state.vxl))
    al = rng.uniform(-6, 4, b)
    obs = Observation(state, 0.0, np.zeros(b), al, np.zeros(b, np.int8))
    # a_x = 3·a_xl: the eighth column must be L's acceleration, 0 when L stands braking
    w = np.zeros((1, 8))
    w[0, 7] = 3.0
    lin = MLP([w], [np.zeros(1)], np.zeros(8), np.ones(8), np.zeros(1), np.ones(1))
    planner = NNPlanner(lin, lin, inputs=PLANNER_FEATURES_AL)
    ax, _ = planner(obs)
    eff = np.where((state.vxl <= 0) & (al < 0), 0.0, al)
    np.testing.assert_allclose(ax, 3 * eff, atol=1e-5)
    np.testing.assert_array_equal(leader_accel_feature(obs), eff)
    assert np.any((eff == 0) & (al < 0))  # the standstill rows were exercised
    with pytest.raises(ValueError, match="expected 8 -> 1"):
        NNPlanner(random_mlp(rng, (7, 8, 1)), lin, inputs=PLANNER_FEATURES_AL)
    with pytest.raises(ValueError, match="inputs: expected"):
        NNPlanner(lin, lin, inputs=("p_y",))


@pytest.mark.parametrize(("inputs", "n_in"), [("paper", 7), ("leader-accel", 8)])
def test_shipped_planners_have_their_inputs(inputs, n_in):
    p = shipped_planner(inputs)
    assert p.nn_x.n_in == p.nn_y.n_in == n_in == len(p.inputs)
    stem = Path(PLANNER_AL_X_FILE if n_in == 8 else PLANNER_X_FILE).stem
    meta = json.loads(shipped_path(stem + ".json").read_text())
    assert tuple(meta["inputs"]) == p.inputs
    with pytest.raises(ValueError, match="inputs: expected"):
        shipped_planner("nope")


def test_assessor_features_order(rng):
    s = random_state(rng, 10)
    f = assessor_features(s)
    np.testing.assert_array_equal(f[:, 0], s.xl - s.x)
    np.testing.assert_array_equal(f[:, 1], s.x - s.xf)
    np.testing.assert_array_equal(f[:, 2:], np.stack([s.vx, s.vxl, s.vxf], 1))


@pytest.mark.parametrize(
    ("filename", "dp", "v", "tol"),
    [
        (ASSESSOR_FILE, (5, 40), (20, 40), 0.05),
        (ASSESSOR_WIDE_FILE, (0, 120), (0, 50), 0.15),
        (ASSESSOR_WIDE_FILE, (5, 40), (20, 40), 0.12),
    ],
)
def test_shipped_assessor_matches_idm_mean(rng, filename, dp, v, tol):
    """The shipped weights reproduce the mean over (h_s, t_g) of IDM behind E and L."""
    net = shipped_assessor(filename)
    assert net.mlp.sizes == (5, 64, 64, 2)
    n = 2000
    dp_l, dp_f = rng.uniform(*dp, (2, n))
    v_x, v_xl, v_xf = rng.uniform(*v, (3, n))
    k = 16
    g = (np.arange(k) + 0.5) / k
    hh, tt = (a.ravel() for a in np.meshgrid(5 + 3 * g, 1 + g, indexing="ij"))
    cfg, l_v = IDMConfig(), Physics().l_v
    col = lambda a: a[:, None]  # noqa: E731
    a1 = idm_accel(col(dp_f) - l_v, col(v_xf), col(v_x), col(v_x), hh, tt, cfg).mean(1)
    a0 = idm_accel(
        col(dp_l + dp_f) - l_v, col(v_xf), col(v_xl), col(v_xl), hh, tt, cfg
    ).mean(1)
    feats = np.stack([dp_l, dp_f, v_x, v_xl, v_xf], 1)
    p1, p0 = net(feats)
    # the folded float32 pass agrees with the plain float64 definition
    np.testing.assert_allclose(
        np.stack([p1, p0], 1), net.mlp.reference_forward(feats), atol=1e-4
    )
    assert np.sqrt(np.mean((p1 - a1) ** 2)) < tol
    assert np.sqrt(np.mean((p0 - a0) ** 2)) < tol
    assert (neural.shipped_path(filename).with_suffix(".json")).is_file()


def test_assessor_clip_and_threads_env(rng, monkeypatch):
    w = np.zeros((2, 5))
    w[0, 0] = 1.0  # a_1 = Δp_l, a_0 = −Δp_l (far outside IDM's range)
    w[1, 0] = -1.0
    m = MLP([w], [np.zeros(2)], np.zeros(5), np.ones(5), np.zeros(2), np.ones(2))
    f = np.array([[30.0, 10, 25, 25, 25], [-1.0, 10, 25, 25, 25]])
    a1, a0 = AssessorNet(m)(f)
    np.testing.assert_allclose(a1, [30.0, -1.0])
    a1, a0 = AssessorNet(m, clip=(-6.0, 4.0))(f)
    np.testing.assert_allclose(a1, [4.0, -1.0])
    np.testing.assert_allclose(a0, [-6.0, 1.0])
    with pytest.raises(ValueError, match="clip"):
        AssessorNet(m, clip=(4.0, -6.0))
    monkeypatch.setenv("SAFIN_NN_THREADS", "two")
    with pytest.raises(ValueError, match="SAFIN_NN_THREADS"):
        m(f)
    monkeypatch.setenv("SAFIN_NN_THREADS", "1")
    big = rng.standard_normal((5 * 2048, 5)).astype(np.float32)
    np.testing.assert_array_equal(m(big), m(big, threads=2))


def test_lane_width_scaling_is_identity_at_the_trained_width(rng):
    b = 300
    state = random_state(rng, b)
    obs = Observation(
        state, 0.0, np.zeros(b), rng.uniform(-6, 4, b), np.zeros(b, np.int8)
    )
    base = shipped_planner()
    again = NNPlanner(base.nn_x, base.nn_y, base.inputs, lane_width=3.5)
    for same in (base, again, shipped_planner(lane_width=3.5)):
        ax, ay = same(obs)
        ax0, ay0 = base.plan_features(base.features(obs))
        np.testing.assert_array_equal(ax, ax0)
        np.testing.assert_array_equal(ay, ay0)
    with pytest.raises(ValueError, match="lane_width"):
        shipped_planner(lane_width=0.0)
    with pytest.raises(ValueError, match="lane_width"):
        NNPlanner(base.nn_x, base.nn_y, base.inputs, lane_width=float("nan"))


@pytest.mark.parametrize("w_l", [3.2, 3.8])
@pytest.mark.parametrize("inputs", ["leader-accel", "paper"])
def test_lane_width_scaling_steers_to_the_worlds_lane(w_l, inputs):
    from safin.config import SimConfig
    from safin.sim.rollout import rollout
    from safin.sim.scenario import sample_class

    phys = dataclasses.replace(Physics(), w_l=w_l)
    sc = sample_class(1, 400, seed=3, cfg=SimConfig(physics=phys))
    raw = rollout(shipped_planner(inputs), sc, record=False).outcome
    scaled = rollout(shipped_planner(inputs, lane_width=w_l), sc, record=False).outcome
    done = ~raw.collided & ~scaled.collided
    assert done.sum() > 100
    # unscaled, the networks steer to the trained 3.5 m; scaled, to the world's lane
    assert np.median(np.abs(raw.final_y[done] - 3.5)) < 0.05
    assert np.median(np.abs(scaled.final_y[done] - w_l)) < 0.05
