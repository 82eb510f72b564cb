"""Planners from ONNX models (needs ``pip install onnxruntime``).

Convention (one model): input ``features``, float32, shape (B, 7) with the docs/method.md §3.1
columns of :meth:`safin.sim.state.Observation.features` in physical units
(p_y, v_x, v_y, Δp_l, v_{x,l}, Δp_f, v_{x,f}) [m, m/s], or shape (B, 8) with L's
acceleration a_{x,l} [m/s^2] appended (a model whose second input dimension is 8; see
:func:`safin.planners.neural.leader_accel_feature`); output ``actions``, float32,
shape (B, 2): (a_x, a_y) [m/s^2]. Any standardisation belongs inside the model. The
batch dimension should be symbolic (any B); a model with a fixed B is run on that
many rows at a time. :func:`safin.learning.export_onnx.export_onnx` writes safin's own
planners in this form. On the command line: ``--planner onnx:PATH``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from safin.sim.state import Observation
from safin.types import FloatB

__all__ = ["INPUT_NAME", "N_FEATURES", "OUTPUT_NAME", "OnnxPlanner"]

INPUT_NAME = "features"
"""Name of the model input: (B, 7) float32 docs/method.md §3.1 features (or (B, 8), with a_{x,l})."""
OUTPUT_NAME = "actions"
"""Name of the model output: (B, 2) float32 (a_x, a_y) [m/s^2]."""
N_FEATURES = 7
"""Columns of the docs/method.md §3.1 input; a model with 8 also gets a_{x,l}."""


def _dim(d: Any) -> int | None:
    return d if isinstance(d, int) and d > 0 else None


class OnnxPlanner:
    """Run an ONNX model with the docs/method.md §3.1 convention (module docstring) as a planner.

    Args:
        path: The ``.onnx`` file.
        threads: Intra-op threads of onnxruntime (default 1: the simulator batches).

    Raises:
        ValueError: Missing, unreadable or corrupt file, or a model whose inputs or
            outputs do not follow the convention; the message names the file.
    """

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        name = str(self.path)
        if not self.path.is_file():
            raise ValueError(f"{name}: ONNX file not found")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = max(1, int(threads))
        opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(
                name, sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own exception types
            msg = (
                str(exc).strip().splitlines()[0]
                if str(exc).strip()
                else type(exc).__name__
            )
            raise ValueError(f"{name}: not a loadable ONNX model ({msg})") from exc
        ins = {i.name: i for i in self.session.get_inputs()}
        outs = {o.name: o for o in self.session.get_outputs()}
        if INPUT_NAME not in ins or len(ins) != 1:
            raise ValueError(
                f"{name}: expected one input named {INPUT_NAME!r}, got {sorted(ins)}"
            )
        if OUTPUT_NAME not in outs:
            raise ValueError(
                f"{name}: expected an output named {OUTPUT_NAME!r}, got {sorted(outs)}"
            )
        i, o = ins[INPUT_NAME], outs[OUTPUT_NAME]
        if i.type != "tensor(float)" or o.type != "tensor(float)":
            raise ValueError(
                f"{name}: {INPUT_NAME} and {OUTPUT_NAME} must be float32 tensors, "
                f"got {i.type} and {o.type}"
            )
        if len(i.shape) != 2 or _dim(i.shape[1]) not in (None, N_FEATURES, 8):
            raise ValueError(
                f"{name}: input {INPUT_NAME} must have shape (B, {N_FEATURES}) or "
                f"(B, 8), got {i.shape}"
            )
        self.n_features = _dim(i.shape[1]) or N_FEATURES
        if len(o.shape) != 2 or _dim(o.shape[1]) not in (None, 2):
            raise ValueError(
                f"{name}: output {OUTPUT_NAME} must have shape (B, 2), got {o.shape}"
            )
        self.fixed_batch = _dim(i.shape[0])

    def plan_features(self, features: npt.ArrayLike) -> tuple[FloatB, FloatB]:
        """Accelerations from a (B, n_features) feature matrix.

        Returns:
            a_x, a_y: (B,) float64 [m/s^2].

        Raises:
            ValueError: Wrong input shape, or a model output of the wrong shape.
        """
        f = np.ascontiguousarray(features, dtype=np.float32)
        if f.ndim != 2 or f.shape[1] != self.n_features:
            raise ValueError(
                f"{self.path}: expected features of shape (B, {self.n_features}), "
                f"got {f.shape}"
            )
        n = f.shape[0]
        if self.fixed_batch is None:
            y = self._run(f)
        else:
            k = self.fixed_batch
            parts = []
            for s in range(0, n, k):
                chunk = f[s : s + k]
                m = chunk.shape[0]
                if m < k:
                    chunk = np.concatenate(
                        [chunk, np.repeat(chunk[-1:], k - m, axis=0)]
                    )
                parts.append(self._run(chunk)[:m])
            y = np.concatenate(parts) if parts else np.zeros((0, 2), np.float32)
        if y.shape != (n, 2):
            raise ValueError(
                f"{self.path}: output {OUTPUT_NAME} has shape {y.shape}, expected ({n}, 2)"
            )
        return y[:, 0].astype(np.float64), y[:, 1].astype(np.float64)

    def _run(self, f: np.ndarray) -> np.ndarray:
        try:
            (y,) = self.session.run([OUTPUT_NAME], {INPUT_NAME: f})
        except Exception as exc:
            msg = (
                str(exc).strip().splitlines()[0]
                if str(exc).strip()
                else type(exc).__name__
            )
            raise ValueError(f"{self.path}: inference failed ({msg})") from exc
        return np.asarray(y, dtype=np.float32)

    def __call__(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """Planner protocol: (a_x, a_y), each (B,) [m/s^2].

        The inputs are ``obs.features()``, and a_{x,l} for an 8-input model.
        """
        from safin.planners.neural import planner_inputs

        return self.plan_features(planner_inputs(obs, self.n_features))
