"""ONNX planners: the exported graph equals the numpy planner; errors name the file."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from safin.config import Physics, SimConfig
from safin.learning.export_onnx import build_model, export_onnx
from safin.planners.neural import MLP, NNPlanner
from safin.planners.onnx import OnnxPlanner
from safin.planners.registry import make_planner
from safin.sim.rollout import rollout
from safin.sim.scenario import sample_class


def _mlp(rng, sizes, name):
    ws = [rng.normal(0, 1 / np.sqrt(a), (b, a)) for a, b in itertools.pairwise(sizes)]
    bs = [rng.normal(0, 0.1, b) for b in sizes[1:]]
    return MLP(
        ws,
        bs,
        rng.normal(0, 5, sizes[0]),
        rng.uniform(0.5, 5, sizes[0]),
        rng.normal(0, 1, sizes[-1]),
        rng.uniform(0.5, 2, sizes[-1]),
        name=name,
    )


@pytest.fixture
def planner(rng):
    return NNPlanner(_mlp(rng, (7, 64, 64, 64, 1), "x"), _mlp(rng, (7, 32, 32, 1), "y"))


@pytest.fixture
def model_path(tmp_path, planner):
    return export_onnx(tmp_path / "p.onnx", planner)


def _features(rng, n):
    return np.column_stack(
        [
            rng.uniform(-1, 4, n),
            rng.uniform(20, 40, n),
            rng.uniform(-2, 2, n),
            rng.uniform(-10, 60, n),
            rng.uniform(20, 40, n),
            rng.uniform(-10, 60, n),
            rng.uniform(20, 40, n),
        ]
    )


def test_export_matches_numpy_planner(model_path, planner, rng):
    f = _features(rng, 3000)
    ax, ay = OnnxPlanner(model_path).plan_features(f)
    bx, by = planner.plan_features(f)
    scale = max(np.abs(bx).max(), np.abs(by).max(), 1.0)
    np.testing.assert_allclose(ax, bx, rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(ay, by, rtol=0, atol=1e-5 * scale)
    # and against the plain float64 definition
    np.testing.assert_allclose(
        ax, planner.nn_x.reference_forward(f)[:, 0], atol=1e-4 * scale
    )


def test_export_detects_a_wrong_weight(tmp_path, planner, rng):
    """The comparison can fail: perturb one weight after export."""
    import onnx
    from onnx import numpy_helper

    m = build_model(planner)
    for init in m.graph.initializer:
        if init.name == "nn_y.layers.0.weight":
            w = numpy_helper.to_array(init).copy()
            w[0, 0] += 1.0
            init.CopyFrom(numpy_helper.from_array(w, init.name))
    p = tmp_path / "bad.onnx"
    onnx.save_model(m, str(p))
    f = _features(rng, 500)
    _, ay = OnnxPlanner(p).plan_features(f)
    assert np.abs(ay - planner.plan_features(f)[1]).max() > 1e-3


def test_eight_input_model_gets_the_leader_acceleration(rng, tmp_path):
    from safin.planners.neural import PLANNER_FEATURES_AL
    from safin.sim.state import Observation, TrafficState

    p8 = NNPlanner(
        _mlp(rng, (8, 16, 1), "x8"),
        _mlp(rng, (8, 16, 1), "y8"),
        inputs=PLANNER_FEATURES_AL,
    )
    path = export_onnx(tmp_path / "p8.onnx", p8)
    o = OnnxPlanner(path)
    assert o.n_features == 8
    b = 300
    f = _features(rng, b)
    s = TrafficState.from_arrays(
        x=np.zeros(b),
        y=f[:, 0],
        vx=f[:, 1],
        vy=f[:, 2],
        xl=f[:, 3],
        vxl=f[:, 4],
        xf=-f[:, 5],
        vxf=f[:, 6],
    )
    obs = Observation(s, 0.0, np.zeros(b), rng.uniform(-6, 4, b), np.zeros(b, np.int8))
    np.testing.assert_allclose(o(obs), p8(obs), rtol=0, atol=1e-3)
    with pytest.raises(ValueError, match=r"shape \(B, 8\)"):
        o.plan_features(f)


def test_shipped_planner_export(tmp_path):
    from safin.planners.neural import shipped_planner

    try:
        native = shipped_planner()
    except ValueError as e:
        pytest.skip(str(e))
    p = export_onnx(tmp_path / "shipped.onnx")
    rng = np.random.default_rng(0)
    f = np.column_stack([_features(rng, 2000), rng.uniform(-6, 4, 2000)])  # + a_xl
    # float32 in both; the native path folds the standardisation into the weights, the
    # graph keeps it explicit: differences of a few 1e-4 m/s^2 on outputs of +-6 m/s^2.
    np.testing.assert_allclose(
        OnnxPlanner(p).plan_features(f), native.plan_features(f), rtol=0, atol=1e-3
    )


def test_registry_and_rollout_and_supervisor(model_path, planner):
    phys = Physics()
    onnx_planner = make_planner(f"onnx:{model_path}", phys)
    assert isinstance(onnx_planner, OnnxPlanner)
    sc = sample_class(1, 50, 0, SimConfig(horizon=2.0))
    a = rollout(onnx_planner, sc).outcome
    b = rollout(planner, sc).outcome
    np.testing.assert_allclose(a.final_y, b.final_y, atol=1e-3)
    from safin.safety.assessment import AlwaysAggressive
    from safin.safety.supervisor import Supervisor

    sup = Supervisor(onnx_planner, phys, AlwaysAggressive(), dt=0.1)
    res = rollout(sup, sc)
    assert "decision" in res.info_counts


def test_fixed_batch_model_is_run_in_chunks(tmp_path, planner, rng):
    import onnx

    m = build_model(planner)
    for vi in (*m.graph.input, *m.graph.output):
        vi.type.tensor_type.shape.dim[0].dim_value = 4
    p = tmp_path / "fixed.onnx"
    onnx.save_model(m, str(p))
    f = _features(rng, 10)
    np.testing.assert_allclose(
        OnnxPlanner(p).plan_features(f),
        OnnxPlanner(export_onnx(tmp_path / "d.onnx", planner)).plan_features(f),
        atol=1e-6,
    )


def test_errors_name_the_file(tmp_path, model_path):
    missing = tmp_path / "missing.onnx"
    with pytest.raises(ValueError, match=r"missing\.onnx: ONNX file not found"):
        OnnxPlanner(missing)
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(ValueError, match=r"corrupt\.onnx: not a loadable ONNX model"):
        OnnxPlanner(corrupt)
    with pytest.raises(
        ValueError, match=r"p.onnx: expected features of shape \(B, 7\)"
    ):
        OnnxPlanner(model_path).plan_features(np.zeros((3, 5)))


def test_wrong_model_signature(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    def save(name, in_name, in_shape, out_name, out_shape):
        node = helper.make_node("Identity", [in_name], [out_name])
        g = helper.make_graph(
            [node],
            "g",
            [helper.make_tensor_value_info(in_name, TensorProto.FLOAT, in_shape)],
            [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, out_shape)],
        )
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
        m.ir_version = 8
        p = tmp_path / name
        onnx.save_model(m, str(p))
        return p

    with pytest.raises(ValueError, match=r"w5\.onnx: input features must have shape"):
        OnnxPlanner(save("w5.onnx", "features", ["B", 5], "actions", ["B", 5]))
    with pytest.raises(
        ValueError, match=r"name\.onnx: expected one input named 'features'"
    ):
        OnnxPlanner(save("name.onnx", "x", ["B", 7], "actions", ["B", 7]))
    with pytest.raises(ValueError, match=r"out\.onnx: output actions must have shape"):
        OnnxPlanner(save("out.onnx", "features", ["B", 7], "actions", ["B", 7]))


def test_supervisor_over_an_onnx_planner_from_the_cli(tmp_path, model_path):
    """`--planner safin:onnx:PATH` puts the SafIn supervisor under any ONNX planner."""
    from safin.cli import main
    from safin.safety.supervisor import Supervisor

    sup = make_planner(f"safin:onnx:{model_path}", Physics(), assess="aggressive")
    assert isinstance(sup, Supervisor)
    assert isinstance(sup.planner, OnnxPlanner)
    sc = sample_class(4, 200, 0, SimConfig())
    assert not rollout(sup, sc, record=False).outcome.collided.any()
    scen = tmp_path / "s.json"
    scen.write_text(
        (Path(__file__).parents[2] / "src/safin/data/example.json").read_text()
    )
    out = tmp_path / "r.json"
    assert (
        main(
            [
                "simulate",
                str(scen),
                "--planner",
                f"safin:onnx:{model_path}",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert "decision" in out.read_text()
