"""Export safin's planners NN_x, NN_y to one ONNX model (needs ``pip install onnx``).

The graph is built with the ``onnx`` helper API straight from the numpy weights (no
torch). It follows the convention of :mod:`safin.planners.onnx`: input ``features``
(B, 7) float32 (or (B, 8) with L's acceleration appended, for the default ``nn``),
output ``actions`` (B, 2) float32 = (a_x, a_y) [m/s^2]. Each network
is a branch:

    x_std = (features − input_mean) / input_std
    h_k   = relu(h_{k−1} · W_kᵀ + b_k)          (Gemm with transB, then Relu)
    y     = h_L · W_Lᵀ + b_L                     (no Relu)
    out   = y · output_std + output_mean

and the two (B, 1) outputs are concatenated. The weights are stored unfolded, as in
the safetensors files, so the model can be inspected layer by layer.

The model carries its own description as ONNX metadata (``metadata_props``, read with
``onnx.load(path).metadata_props`` or onnxruntime's
``InferenceSession.get_modelmeta().custom_metadata_map``): :data:`METADATA_KEYS`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from safin.planners.neural import MLP, NNPlanner

__all__ = [
    "FEATURE_DOC",
    "METADATA_KEYS",
    "OPSET",
    "build_model",
    "export_onnx",
    "model_metadata",
    "weights_sha256",
]

FEATURE_DOC = {
    "p_y": ("m", "ego lateral position (0: centre of the original lane)"),
    "v_x": ("m/s", "ego longitudinal speed"),
    "v_y": ("m/s", "ego lateral speed (positive towards the target lane)"),
    "dp_l": ("m", "p_x,l - p_x: leader centre ahead of the ego centre"),
    "v_xl": ("m/s", "leader speed"),
    "dp_f": ("m", "p_x - p_x,f: ego centre ahead of the follower centre"),
    "v_xf": ("m/s", "follower speed"),
    "a_xl": (
        "m/s^2",
        "leader acceleration as it acts (0 once the leader stands still)",
    ),
}
"""Unit and meaning of each planner input, by the names of ``NNPlanner.inputs``."""

METADATA_KEYS = (
    "safin.version",
    "safin.input_name",
    "safin.input_order",
    "safin.inputs",
    "safin.output_name",
    "safin.outputs",
    "safin.weights_sha256",
)
"""Metadata of an exported model: the version, the input's name, its columns in
order (comma-separated), each column's unit and meaning (JSON), the output's name
and meaning (JSON), and the SHA-256 of the weights (JSON, per network)."""

OPSET = 17
"""ONNX opset of the exported model (onnxruntime >= 1.14 runs it)."""


def _branch(mlp: MLP, prefix: str, inp: str) -> tuple[list[Any], list[Any], str]:
    from onnx import helper, numpy_helper

    nodes: list[Any] = []
    inits: list[Any] = []

    def const(name: str, a: np.ndarray) -> str:
        full = f"{prefix}.{name}"
        inits.append(numpy_helper.from_array(np.ascontiguousarray(a, np.float32), full))
        return full

    mean, std = const("input_mean", mlp.input_mean), const("input_std", mlp.input_std)
    nodes.append(helper.make_node("Sub", [inp, mean], [f"{prefix}.centred"]))
    nodes.append(helper.make_node("Div", [f"{prefix}.centred", std], [f"{prefix}.h0"]))
    h = f"{prefix}.h0"
    n = len(mlp.weights)
    for k, (w, b) in enumerate(zip(mlp.weights, mlp.biases, strict=True)):
        wn, bn = const(f"layers.{k}.weight", w), const(f"layers.{k}.bias", b)
        z = f"{prefix}.z{k + 1}"
        nodes.append(helper.make_node("Gemm", [h, wn, bn], [z], transB=1))
        if k < n - 1:
            h = f"{prefix}.h{k + 1}"
            nodes.append(helper.make_node("Relu", [z], [h]))
        else:
            h = z
    ostd, omean = (
        const("output_std", mlp.output_std),
        const("output_mean", mlp.output_mean),
    )
    nodes.append(helper.make_node("Mul", [h, ostd], [f"{prefix}.scaled"]))
    out = f"{prefix}.out"
    nodes.append(helper.make_node("Add", [f"{prefix}.scaled", omean], [out]))
    return nodes, inits, out


def weights_sha256(mlp: MLP) -> str:
    """SHA-256 of a network's weights.

    Of its safetensors file if it came from one, else of its tensors in the file's
    order (names, shapes and float32 bytes).
    """
    path = Path(mlp.name)
    if path.suffix == ".safetensors" and path.is_file():
        return hashlib.sha256(path.read_bytes()).hexdigest()
    h = hashlib.sha256()
    for k, v in mlp.tensors().items():
        a = np.ascontiguousarray(v, np.float32)
        h.update(f"{k}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def model_metadata(planner: NNPlanner) -> dict[str, str]:
    """The ONNX metadata of a planner (:data:`METADATA_KEYS`), as strings."""
    from safin import __version__

    names = tuple(planner.inputs)
    return {
        "safin.version": __version__,
        "safin.input_name": "features",
        "safin.input_order": ",".join(names),
        "safin.inputs": json.dumps(
            [
                {"name": n, "unit": FEATURE_DOC[n][0], "meaning": FEATURE_DOC[n][1]}
                for n in names
            ]
        ),
        "safin.output_name": "actions",
        "safin.outputs": json.dumps(
            [
                {
                    "name": "a_x",
                    "unit": "m/s^2",
                    "meaning": "ego longitudinal "
                    "acceleration command (NN_x), positive speeds up",
                },
                {
                    "name": "a_y",
                    "unit": "m/s^2",
                    "meaning": "ego lateral acceleration "
                    "command (NN_y), positive towards the target lane",
                },
            ]
        ),
        # The networks steer to a target lane centre at this lateral offset; for
        # another lane width scale p_y, v_y by it / w_l and a_y by w_l / it
        # (safin.planners.neural.NNPlanner).
        "safin.trained_lane_width_m": repr(planner.trained_lane_width),
        "safin.weights_sha256": json.dumps(
            {
                "nn_x": weights_sha256(planner.nn_x),
                "nn_y": weights_sha256(planner.nn_y),
            }
        ),
    }


def build_model(planner: NNPlanner, doc: str = "") -> Any:
    """The ONNX ``ModelProto`` of a planner (see the module docstring).

    Raises:
        ValueError: The networks are not 7 → … → 1 or 8 → … → 1.
    """
    from onnx import TensorProto, checker, helper

    n_in = planner.nn_x.n_in
    for nm, mlp in (("nn_x", planner.nn_x), ("nn_y", planner.nn_y)):
        if mlp.n_in not in (7, 8) or mlp.n_in != n_in or mlp.n_out != 1:
            raise ValueError(
                f"{mlp.name}: {nm} is {mlp.n_in} -> {mlp.n_out}, expected 7 -> 1 or "
                "8 -> 1 (both networks alike)"
            )
    nx, ix, ox = _branch(planner.nn_x, "nn_x", "features")
    ny, iy, oy = _branch(planner.nn_y, "nn_y", "features")
    concat = helper.make_node("Concat", [ox, oy], ["actions"], axis=1)
    graph = helper.make_graph(
        [*nx, *ny, concat],
        "safin_planner",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["B", n_in])],
        [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["B", 2])],
        initializer=[*ix, *iy],
        doc_string=doc
        or f"safin planners NN_x, NN_y (docs/method.md §3.1): features (B,{n_in}) -> actions (B,2) "
        "= (a_x, a_y) [m/s^2]",
    )
    model = helper.make_model(
        graph,
        producer_name="safin",
        opset_imports=[helper.make_opsetid("", OPSET)],
    )
    model.ir_version = 8  # readable by onnxruntime >= 1.14
    helper.set_model_props(model, model_metadata(planner))
    checker.check_model(model)
    return model


def export_onnx(out_path: str | Path, planner: NNPlanner | None = None) -> Path:
    """Write a planner (default: the shipped NN_x, NN_y) as one ONNX model.

    Args:
        out_path: Destination ``.onnx`` file (written atomically).
        planner: The planner to export; :func:`safin.planners.neural.shipped_planner`
            when None.

    Returns:
        The path written.

    Raises:
        ValueError: The shipped weights are missing, or the networks are not 7 → 1
            or 8 → 1.
    """
    import onnx

    from safin.planners.neural import shipped_planner

    p = planner if planner is not None else shipped_planner()
    model = build_model(p)
    out = Path(out_path)
    tmp = out.with_name(out.name + ".tmp")
    onnx.save_model(model, str(tmp))
    tmp.replace(out)
    return out
