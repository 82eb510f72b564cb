"""The networks of SafIn, run on numpy: the planners NN_x, NN_y and the assessor.

Inference only; torch is never imported here (training lives in
:mod:`safin.learning.train`). Weights are read from safetensors files (no pickle) whose
tensors are named like a torch ``MLP`` state dict:

``layers.{k}.weight``  (out_k, in_k) float32, ``layers.{k}.bias`` (out_k,) float32,
``input_mean``, ``input_std``  (in_0,) float32: x_std = (x − mean) / std,
``output_mean``, ``output_std`` (out_L,) float32: y = y_std · std + mean.

Hidden layers use ReLU, the last layer is linear. A JSON file beside the weights (same
stem) holds the training configuration, data fingerprint and validation metrics; it is
informative and not needed to run the network.

Inference is float32, batched and chunked. The standardisation is folded into the first
and last layers, and each bias into a single ``max`` per hidden layer, using
relu(g + c)·W = max(g, −c)·W + c·W: so every hidden layer costs one matmul and one
elementwise pass. Large batches are split over two threads (numpy releases the GIL in
matmul and ufuncs) with OpenBLAS held to one thread meanwhile.

Networks (docs/method.md §3):
- planners NN_x, NN_y: 7 → 64 → 64 → 64 → 1, inputs (p_y, v_x, v_y, Δp_l, v_{x,l},
  Δp_f, v_{x,f}) = :meth:`safin.sim.state.Observation.features`, outputs a_x, a_y.
- assessor: 5 → 64 → 64 → 2, inputs (Δp_l, Δp_f, v_x, v_{x,l}, v_{x,f}), outputs
  (a_1, a_0): F's acceleration if cautious (follows E) and if aggressive (follows L).
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.resources
import math
import os
import re
import threading
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from safin.sim.state import Observation, TrafficState
from safin.types import FloatB

__all__ = [
    "ASSESSOR_FEATURES",
    "ASSESSOR_FILE",
    "ASSESSOR_WIDE_FILE",
    "MLP",
    "PLANNER_AL_X_FILE",
    "PLANNER_AL_Y_FILE",
    "PLANNER_FEATURES",
    "PLANNER_FEATURES_AL",
    "PLANNER_X_FILE",
    "PLANNER_Y_FILE",
    "WEIGHTS_ENV",
    "WEIGHT_FILES",
    "AssessorNet",
    "NNPlanner",
    "assessor_features",
    "leader_accel_feature",
    "load_mlp",
    "load_shipped",
    "load_shipped_assessor",
    "load_shipped_planner",
    "planner_inputs",
    "save_mlp",
    "shipped_assessor",
    "shipped_path",
    "shipped_planner",
    "use_weights",
    "weights_dirs",
]

Float32: Any = npt.NDArray[np.float32]

PLANNER_FEATURES = ("p_y", "v_x", "v_y", "dp_l", "v_xl", "dp_f", "v_xf")
"""Input columns of the paper's NN_x and NN_y (docs/method.md §3.1), as :meth:`Observation.features`."""
_P_Y = PLANNER_FEATURES.index("p_y")
_V_Y = PLANNER_FEATURES.index("v_y")
PLANNER_FEATURES_AL = (*PLANNER_FEATURES, "a_xl")
"""The same and L's acceleration a_{x,l}: the input the MPC's "perfect model" uses
(docs/method.md §4), without which its a_x is ambiguous (see :class:`NNPlanner`)."""
ASSESSOR_FEATURES = ("dp_l", "dp_f", "v_x", "v_xl", "v_xf")
"""Input columns of the assessor (docs/method.md §3.2)."""

ASSESSOR_FILE = "assessor.safetensors"
"""The assessor trained on the docs/method.md §3.2 ranges (Δp in [5, 40] m, v in [20, 40] m/s)."""
ASSESSOR_WIDE_FILE = "assessor_wide.safetensors"
"""The same network trained on wider ranges (Δp in [0, 120] m, v in [0, 50] m/s, 60
epochs) for closed-loop use, where gaps and speeds leave the paper-scale ranges (docs/method.md §3.2)."""
PLANNER_X_FILE = "planner_x.safetensors"
"""NN_x on the paper's seven inputs (``nn-paper``)."""
PLANNER_Y_FILE = "planner_y.safetensors"
"""NN_y on the paper's seven inputs (``nn-paper``)."""
PLANNER_AL_X_FILE = "planner_al_x.safetensors"
"""NN_x on the seven inputs and a_{x,l} (``nn``, the default)."""
PLANNER_AL_Y_FILE = "planner_al_y.safetensors"
"""NN_y on the seven inputs and a_{x,l} (``nn``, the default)."""

_CHUNK = (
    2048  # rows per matmul: 2048 x 64 float32 = 512 KiB, stays in L2 (measured best)
)
_LAYER_KEY = re.compile(r"^layers\.(\d+)\.(weight|bias)$")
_NORM_KEYS = ("input_mean", "input_std", "output_mean", "output_std")


# ------------------------------------------------------------------------------------
# OpenBLAS thread control (so our two worker threads do not oversubscribe 2 cores)


class _BlasThreads:
    """Set numpy's OpenBLAS thread count through ctypes, if it can be found."""

    def __init__(self) -> None:
        self._set: Callable[[int], None] | None = None
        self._get: Callable[[], int] | None = None
        self._lock = threading.Lock()
        self._found = False

    def _find(self) -> None:
        self._found = True
        try:
            with open("/proc/self/maps", encoding="utf-8") as fh:
                paths = {ln.split()[-1] for ln in fh if "openblas" in ln.lower()}
        except OSError:
            return
        names = (
            ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
            ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
            ("openblas_set_num_threads", "openblas_get_num_threads"),
        )
        for path in sorted(paths):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for set_name, get_name in names:
                if hasattr(lib, set_name) and hasattr(lib, get_name):
                    set_f, get_f = getattr(lib, set_name), getattr(lib, get_name)
                    set_f.restype = None
                    set_f.argtypes = [ctypes.c_int]
                    get_f.restype = ctypes.c_int
                    self._set, self._get = set_f, get_f
                    return

    @contextlib.contextmanager
    def limit(self, n: int) -> Iterator[bool]:
        """Hold OpenBLAS at ``n`` threads inside the block; yields whether it could."""
        with self._lock:
            if not self._found:
                self._find()
            if self._set is None or self._get is None:
                yield False
                return
            old = int(self._get())
            self._set(n)
            try:
                yield True
            finally:
                self._set(old)


_BLAS = _BlasThreads()
_POOL: ThreadPoolExecutor | None = None


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max_workers=2, thread_name_prefix="safin-nn")
    return _POOL


def _default_threads() -> int:
    """Worker threads: ``SAFIN_NN_THREADS`` if set, else 2 on >= 2 cores."""
    env = os.environ.get("SAFIN_NN_THREADS")
    if env is not None:
        if not env.isdigit() or int(env) < 1:
            raise ValueError(f"SAFIN_NN_THREADS: expected an integer >= 1, got {env!r}")
        return int(env)
    return 2 if (os.cpu_count() or 1) >= 2 else 1


# ------------------------------------------------------------------------------------
# The network


class MLP:
    """A ReLU multilayer perceptron with input/output standardisation, on numpy.

    Attributes:
        weights: Per layer, (out_k, in_k) float32 (torch ``nn.Linear`` layout).
        biases: Per layer, (out_k,) float32.
        input_mean, input_std: (n_in,) float32 input standardisation.
        output_mean, output_std: (n_out,) float32 output de-standardisation.
        name: Where the weights came from (used in error messages).
    """

    def __init__(
        self,
        weights: list[np.ndarray],
        biases: list[np.ndarray],
        input_mean: np.ndarray,
        input_std: np.ndarray,
        output_mean: np.ndarray,
        output_std: np.ndarray,
        name: str = "<memory>",
    ) -> None:
        self.name = name
        if len(weights) == 0 or len(weights) != len(biases):
            raise ValueError(f"{name}: need as many biases as weights (>= 1 layer)")
        ws = [np.ascontiguousarray(w, dtype=np.float32) for w in weights]
        bs = [np.ascontiguousarray(b, dtype=np.float32) for b in biases]
        for k, (w, b) in enumerate(zip(ws, bs, strict=True)):
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise ValueError(
                    f"{name}: layers.{k} has weight {w.shape} and bias {b.shape}"
                )
            if k > 0 and w.shape[1] != ws[k - 1].shape[0]:
                raise ValueError(
                    f"{name}: layers.{k}.weight takes {w.shape[1]} inputs but "
                    f"layers.{k - 1} gives {ws[k - 1].shape[0]}"
                )
        n_in, n_out = ws[0].shape[1], ws[-1].shape[0]
        norm = {
            "input_mean": (input_mean, n_in),
            "input_std": (input_std, n_in),
            "output_mean": (output_mean, n_out),
            "output_std": (output_std, n_out),
        }
        arrays: dict[str, np.ndarray] = {}
        for key, (value, size) in norm.items():
            a = np.ascontiguousarray(value, dtype=np.float32)
            if a.shape != (size,):
                raise ValueError(
                    f"{name}: {key} has shape {a.shape}, expected ({size},)"
                )
            arrays[key] = a
        for key in ("input_std", "output_std"):
            if not np.all(arrays[key] > 0):
                raise ValueError(f"{name}: {key} must be > 0")
        for key, a in [*arrays.items(), *(("weights", w) for w in ws)]:
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: {key} contains non-finite values")
        for b in bs:
            if not np.all(np.isfinite(b)):
                raise ValueError(f"{name}: biases contain non-finite values")
        self.weights = tuple(ws)
        self.biases = tuple(bs)
        self.input_mean = arrays["input_mean"]
        self.input_std = arrays["input_std"]
        self.output_mean = arrays["output_mean"]
        self.output_std = arrays["output_std"]
        self._fold()

    @property
    def n_in(self) -> int:
        """Number of inputs."""
        return int(self.weights[0].shape[1])

    @property
    def n_out(self) -> int:
        """Number of outputs."""
        return int(self.weights[-1].shape[0])

    @property
    def sizes(self) -> tuple[int, ...]:
        """Layer widths, inputs first, e.g. (7, 64, 64, 64, 1)."""
        return (self.n_in, *(int(w.shape[0]) for w in self.weights))

    def _fold(self) -> None:
        """Fold standardisation and biases into (W_k, −c_k) for the fast forward pass.

        With g_k = u_{k−1}·W_k and the true pre-activation z_k = g_k + c_k,
        relu(z_k) = max(g_k, −c_k) + c_k, so u_k = max(g_k, −c_k) and
        c_{k+1} = b_{k+1} + c_k·W_{k+1}. The input standardisation goes into W_1, c_1;
        the output one into the last layer. Folding is done in float64.
        """
        ws = [w.astype(np.float64).T for w in self.weights]  # (in_k, out_k)
        bs = [b.astype(np.float64) for b in self.biases]
        mean = self.input_mean.astype(np.float64)
        std = self.input_std.astype(np.float64)
        ws[0] = ws[0] / std[:, None]
        bs[0] = bs[0] - (mean / std) @ self.weights[0].astype(np.float64).T
        ws[-1] = ws[-1] * self.output_std.astype(np.float64)[None, :]
        bs[-1] = bs[-1] * self.output_std + self.output_mean.astype(np.float64)
        # c_{k+1} = b_{k+1} + c_k·W_{k+1}; for the last layer W_L, b_L already carry
        # the output scale, so c_L is the final additive constant.
        folded_c: list[np.ndarray] = [bs[0]]
        for k in range(1, len(ws)):
            folded_c.append(bs[k] + folded_c[-1] @ ws[k])
        self._w = tuple(np.ascontiguousarray(w, dtype=np.float32) for w in ws)
        self._negc = tuple(
            np.ascontiguousarray(-c, dtype=np.float32) for c in folded_c[:-1]
        )
        self._c_last = np.ascontiguousarray(folded_c[-1], dtype=np.float32)

    def _forward_rows(self, x: np.ndarray, out: np.ndarray) -> None:
        """Forward ``x`` (n, n_in) into ``out`` (n, n_out), chunk by chunk."""
        n = x.shape[0]
        widths = [w.shape[1] for w in self._w[:-1]]
        bufs = [np.empty((min(_CHUNK, n), m), dtype=np.float32) for m in widths]
        for i in range(0, n, _CHUNK):
            j = min(i + _CHUNK, n)
            h = np.ascontiguousarray(x[i:j], dtype=np.float32)  # (m, n_in)
            for w, negc, buf in zip(self._w[:-1], self._negc, bufs, strict=True):
                u = buf[: j - i]
                np.dot(h, w, out=u)
                np.maximum(u, negc, out=u)  # relu with the folded bias
                h = u
            o = out[i:j]
            np.dot(h, self._w[-1], out=o)
            o += self._c_last

    def __call__(self, x: npt.ArrayLike, threads: int | None = None) -> np.ndarray:
        """Evaluate the network.

        Args:
            x: (B, n_in) inputs in physical units (standardised inside).
            threads: Worker threads for large batches (default: ``SAFIN_NN_THREADS``
                or 2 on >= 2 cores).

        Returns:
            (B, n_out) float32 outputs in physical units.
        """
        a = np.asarray(x)
        if a.ndim != 2 or a.shape[1] != self.n_in:
            raise ValueError(
                f"{self.name}: expected inputs of shape (B, {self.n_in}), got {a.shape}"
            )
        n = a.shape[0]
        out = np.empty((n, self.n_out), dtype=np.float32)
        threads = _default_threads() if threads is None else max(1, int(threads))
        if threads == 1 or n < 4 * _CHUNK:
            # OpenBLAS's own threads only slow these thin matmuls down (and stall
            # badly when another process holds a core), so hold it to one thread.
            with _BLAS.limit(1):
                self._forward_rows(a, out)
            return out
        # Split into `threads` contiguous parts aligned to chunks.
        per = -(-n // threads)
        per = -(-per // _CHUNK) * _CHUNK
        parts = [(s, min(s + per, n)) for s in range(0, n, per)]
        with _BLAS.limit(1):
            futures = [
                _pool().submit(self._forward_rows, a[s:e], out[s:e]) for s, e in parts
            ]
            for f in futures:
                f.result()
        return out

    def reference_forward(self, x: npt.ArrayLike) -> np.ndarray:
        """Unfolded float64 forward pass (plain definition; for tests).

        Args:
            x: (B, n_in) inputs in physical units.

        Returns:
            (B, n_out) float64 outputs.
        """
        h = (np.asarray(x, dtype=np.float64) - self.input_mean) / self.input_std
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w.astype(np.float64).T + b
            if k < len(self.weights) - 1:
                h = np.maximum(h, 0.0)
        return np.asarray(h * self.output_std + self.output_mean, dtype=np.float64)

    def tensors(self) -> dict[str, np.ndarray]:
        """The tensors as stored in a safetensors file (torch state-dict names)."""
        t: dict[str, np.ndarray] = {}
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            t[f"layers.{k}.weight"] = w
            t[f"layers.{k}.bias"] = b
        t["input_mean"] = self.input_mean
        t["input_std"] = self.input_std
        t["output_mean"] = self.output_mean
        t["output_std"] = self.output_std
        return t

    @classmethod
    def from_tensors(cls, tensors: Mapping[str, np.ndarray], name: str) -> MLP:
        """Build from a name → array mapping (see the module docstring).

        Raises:
            ValueError: Missing, unknown or inconsistent tensors; names ``name``.
        """
        layers: dict[int, dict[str, np.ndarray]] = {}
        for key, value in tensors.items():
            m = _LAYER_KEY.match(key)
            if m:
                layers.setdefault(int(m.group(1)), {})[m.group(2)] = value
            elif key not in _NORM_KEYS:
                raise ValueError(f"{name}: unknown tensor {key!r}")
        missing = [k for k in _NORM_KEYS if k not in tensors]
        if not layers or missing:
            what = ", ".join(missing) if missing else "layers.*"
            raise ValueError(f"{name}: missing tensors {what}")
        if sorted(layers) != list(range(len(layers))):
            raise ValueError(f"{name}: layer indices {sorted(layers)} are not 0..n-1")
        for k, parts in layers.items():
            if set(parts) != {"weight", "bias"}:
                raise ValueError(f"{name}: layers.{k} needs both weight and bias")
        for key, value in tensors.items():
            if np.asarray(value).dtype != np.float32:
                raise ValueError(
                    f"{name}: {key} is {np.asarray(value).dtype}, not float32"
                )
        n = len(layers)
        return cls(
            [layers[k]["weight"] for k in range(n)],
            [layers[k]["bias"] for k in range(n)],
            tensors["input_mean"],
            tensors["input_std"],
            tensors["output_mean"],
            tensors["output_std"],
            name=name,
        )


def save_mlp(
    mlp: MLP, path: str | Path, metadata: Mapping[str, str] | None = None
) -> None:
    """Write an MLP to a safetensors file, atomically (temporary file + rename).

    Args:
        mlp: The network.
        path: Destination ``.safetensors`` file.
        metadata: Optional string metadata for the safetensors header.
    """
    from safetensors.numpy import save_file

    from safin.io import current_umask

    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    save_file(mlp.tensors(), str(tmp), metadata=dict(metadata) if metadata else None)
    os.chmod(tmp, 0o666 & ~current_umask())  # safetensors creates 0600 files
    os.replace(tmp, path)


def load_mlp(
    path: str | Path, n_in: int | None = None, n_out: int | None = None
) -> MLP:
    """Read an MLP from a safetensors file.

    Args:
        path: The ``.safetensors`` file.
        n_in: Required number of inputs, or None to accept any.
        n_out: Required number of outputs, or None to accept any.

    Raises:
        ValueError: The file is missing, unreadable, corrupted or truncated, or has
            unexpected tensors or shapes; the message names the file.
    """
    from safetensors.numpy import load_file

    path = Path(path)
    name = str(path)
    if not path.is_file():
        raise ValueError(f"{name}: weights file not found")
    try:
        tensors = load_file(str(path))
    except Exception as exc:  # safetensors raises its own error type (and OSError)
        raise ValueError(f"{name}: not a readable safetensors file ({exc})") from exc
    mlp = MLP.from_tensors(tensors, name=name)
    if n_in is not None and mlp.n_in != n_in:
        raise ValueError(f"{name}: network has {mlp.n_in} inputs, expected {n_in}")
    if n_out is not None and mlp.n_out != n_out:
        raise ValueError(f"{name}: network has {mlp.n_out} outputs, expected {n_out}")
    return mlp


WEIGHTS_ENV = "SAFIN_WEIGHTS"
"""Environment variable: folders of retrained weights, searched before ``safin/data``."""

WEIGHT_FILES = (
    PLANNER_AL_X_FILE,
    PLANNER_AL_Y_FILE,
    PLANNER_X_FILE,
    PLANNER_Y_FILE,
    ASSESSOR_FILE,
    ASSESSOR_WIDE_FILE,
)
"""The weight files safin looks up by name (what ``safin train`` writes)."""


def weights_dirs() -> tuple[Path, ...]:
    """The folders named by ``SAFIN_WEIGHTS``, in order.

    They are separated by ``os.pathsep`` or by commas (as ``--weights`` takes them).

    Raises:
        ValueError: A named folder does not exist (silently using the shipped
            weights instead would mislabel every result).
    """
    raw = os.environ.get(WEIGHTS_ENV, "")
    parts = [p.strip() for chunk in raw.split(os.pathsep) for p in chunk.split(",")]
    dirs = tuple(Path(p) for p in parts if p)
    for d in dirs:
        if not d.is_dir():
            raise ValueError(f"{WEIGHTS_ENV}: {d} is not a directory")
    return dirs


def use_weights(dirs: str | Path | tuple[str | Path, ...]) -> tuple[Path, ...]:
    """Search ``dirs`` for weight files before the shipped ones (sets ``SAFIN_WEIGHTS``).

    Each of :data:`WEIGHT_FILES` is taken from the first folder that holds it, and
    from ``safin/data`` otherwise, so a folder written by one ``safin train`` run
    (e.g. only ``planner_al_x.*``) replaces just those networks. Worker processes
    inherit the variable.

    Raises:
        ValueError: A folder does not exist or holds none of :data:`WEIGHT_FILES`.
    """
    items = (dirs,) if isinstance(dirs, str | Path) else dirs
    paths: list[Path] = []
    for item in items:
        for part in str(item).split(","):
            if not part.strip():
                continue
            d = Path(part.strip())
            if not d.is_dir():
                raise ValueError(f"--weights: {d} is not a directory")
            if not any((d / f).is_file() for f in WEIGHT_FILES):
                raise ValueError(
                    f"--weights: {d} holds none of {', '.join(WEIGHT_FILES)}"
                )
            paths.append(d.resolve())
    os.environ[WEIGHTS_ENV] = os.pathsep.join(str(p) for p in paths)
    return tuple(paths)


def shipped_path(filename: str) -> Path:
    """Path of a weight file: from ``SAFIN_WEIGHTS`` if there, else ``safin/data``.

    Raises:
        ValueError: The file is in neither place.
    """
    for d in weights_dirs():
        if (d / filename).is_file():
            return d / filename
    ref = importlib.resources.files("safin").joinpath("data", filename)
    path = Path(str(ref))
    if not path.is_file():
        raise ValueError(
            f"{filename}: not shipped in safin/data (train with `safin train`, then "
            "pass its output folder with --weights DIR or SAFIN_WEIGHTS)"
        )
    return path


def load_shipped(
    filename: str, n_in: int | None = None, n_out: int | None = None
) -> MLP:
    """Load a network shipped in ``safin/data`` (e.g. :data:`ASSESSOR_FILE`).

    Raises:
        ValueError: Missing or bad file (the message names it).
    """
    return load_mlp(shipped_path(filename), n_in=n_in, n_out=n_out)


# ------------------------------------------------------------------------------------
# The planners and the assessor


def _as_mlp(w: MLP | str | Path, n_in: int, n_out: int) -> MLP:
    if isinstance(w, MLP):
        if w.n_in != n_in or w.n_out != n_out:
            raise ValueError(
                f"{w.name}: network is {w.n_in} -> {w.n_out}, expected {n_in} -> {n_out}"
            )
        return w
    return load_mlp(w, n_in=n_in, n_out=n_out)


def leader_accel_feature(obs: Observation) -> FloatB:
    """The input a_{x,l}: L's acceleration as it acts, 0 once L stands still braking.

    ``obs.al`` is the acceleration L's behaviour commands; the speed clip of docs/method.md §2.2
    makes the effective value 0 at standstill, which is what the training data
    (:func:`safin.learning.train.leader_accel_from_log`) records.
    """
    al = np.asarray(obs.al, dtype=np.float64)
    return np.where((obs.state.vxl <= 0.0) & (al < 0.0), 0.0, al)


def planner_inputs(obs: Observation, n_in: int) -> np.ndarray:
    """A planner's (B, n_in) inputs from an observation.

    :data:`PLANNER_FEATURES` for n_in = 7; those and :func:`leader_accel_feature` for
    n_in = 8 (:data:`PLANNER_FEATURES_AL`).
    """
    f = obs.features()
    if n_in == len(PLANNER_FEATURES):
        return f
    if n_in != len(PLANNER_FEATURES_AL):
        raise ValueError(f"n_in: expected 7 or 8 planner inputs, got {n_in}")
    return np.concatenate([f, leader_accel_feature(obs)[:, None]], axis=1)


TRAINED_LANE_WIDTH = 3.5
"""Lane width w_l [m] of the world the shipped planner networks were trained in (the
default :class:`~safin.config.Physics`, in which the planner data is synthesized)."""


class NNPlanner:
    """The "only NN" planner: a_x = NN_x(features), a_y = NN_y(features) (docs/method.md §3.1).

    **Other lane widths.** The networks learned lane changes to a target lane centre at
    ``trained_lane_width`` (3.5 m); in a world with another w_l they would steer to
    3.5 m all the same (on the US-101 lanes, 3.3 m wide, that is a 0.2 m overshoot into
    the next lane). With ``lane_width`` set, the planner works in a lateral frame
    scaled by s = trained_lane_width / lane_width: it feeds s·p_y and s·v_y to both
    networks and returns a_y / s, so that (the lateral motion being a double
    integrator) its lateral trajectory is the trained one scaled to the world's lane.
    With ``lane_width`` equal to ``trained_lane_width`` (or None) the inputs are
    untouched, bit for bit.

    ``inputs`` names the feature columns: the paper's seven (:data:`PLANNER_FEATURES`,
    planner ``nn-paper``) or those and L's acceleration (:data:`PLANNER_FEATURES_AL`,
    planner ``nn``, the default). The MPC that generates the training data predicts L
    with its true acceleration (docs/method.md §4, "perfect model"), so on the seven inputs alone
    its a_x is ambiguous: on the same data NN_x's validation RMSE is 0.80 m/s² on
    seven inputs and 0.24 m/s² with a_{x,l}.

    Outputs are NOT clipped to the physical limits (docs/method.md §2.1).

    Args:
        weights_x: NN_x (n_in → 1) as an :class:`MLP` or a safetensors path.
        weights_y: NN_y (n_in → 1) as an :class:`MLP` or a safetensors path.
        inputs: The feature columns, :data:`PLANNER_FEATURES` or
            :data:`PLANNER_FEATURES_AL`.
        lane_width: The world's lane width w_l [m] (None: ``trained_lane_width``).
        trained_lane_width: The lane width the networks were trained at [m].
    """

    def __init__(
        self,
        weights_x: MLP | str | Path,
        weights_y: MLP | str | Path,
        inputs: tuple[str, ...] = PLANNER_FEATURES,
        *,
        lane_width: float | None = None,
        trained_lane_width: float = TRAINED_LANE_WIDTH,
    ) -> None:
        if tuple(inputs) not in (PLANNER_FEATURES, PLANNER_FEATURES_AL):
            raise ValueError(
                f"inputs: expected {PLANNER_FEATURES} or {PLANNER_FEATURES_AL}, "
                f"got {tuple(inputs)}"
            )
        for nm, v in (
            ("lane_width", lane_width),
            ("trained_lane_width", trained_lane_width),
        ):
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{nm}: expected a positive lane width [m], got {v}")
        self.inputs = tuple(inputs)
        n = len(self.inputs)
        self.nn_x = _as_mlp(weights_x, n, 1)
        self.nn_y = _as_mlp(weights_y, n, 1)
        self.trained_lane_width = float(trained_lane_width)
        self.lane_width = (
            self.trained_lane_width if lane_width is None else float(lane_width)
        )
        self.lane_scale = self.trained_lane_width / self.lane_width
        """s = trained_lane_width / lane_width (1: the trained world)."""

    def plan_features(self, features: npt.ArrayLike) -> tuple[FloatB, FloatB]:
        """Accelerations from a (B, n_in) feature matrix (columns ``self.inputs``).

        Returns:
            a_x, a_y: (B,) float64 accelerations [m/s^2].
        """
        f = np.ascontiguousarray(features, dtype=np.float32)
        ax = self.nn_x(f)[:, 0].astype(np.float64)
        ay = self.nn_y(f)[:, 0].astype(np.float64)
        return ax, ay

    def features(self, obs: Observation) -> np.ndarray:
        """The (B, n_in) input matrix of an observation."""
        return planner_inputs(obs, len(self.inputs))

    def __call__(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """Planner protocol: (a_x, a_y), each (B,) [m/s^2], from :meth:`features`.

        In the lateral frame scaled to the trained lane width (class docstring).
        """
        f = self.features(obs)
        s = self.lane_scale
        if s == 1.0:
            return self.plan_features(f)
        f = np.array(f, dtype=np.float64)
        f[:, _P_Y] *= s
        f[:, _V_Y] *= s
        ax, ay = self.plan_features(f)
        return ax, ay / s


def assessor_features(state: TrafficState) -> np.ndarray:
    """The assessor's 5 inputs (Δp_l, Δp_f, v_x, v_{x,l}, v_{x,f}) (docs/method.md §3.2).

    Args:
        state: Batch of traffic states.

    Returns:
        (B, 5) float64 matrix with columns :data:`ASSESSOR_FEATURES` [m, m, m/s ...].
    """
    return np.stack(
        [state.xl - state.x, state.x - state.xf, state.vx, state.vxl, state.vxf], axis=1
    )


class AssessorNet:
    """Predicts F's acceleration if cautious (a_1) and if aggressive (a_0) (docs/method.md §3.2).

    The network regresses the mean over the IDM parameters h_s ~ U[5, 8] m and
    t_g ~ U[1, 2] s of a_1 = IDM(F, leader E) and a_0 = IDM(F, leader L).

    The raw network output is returned by default, as in the paper. Outside the
    training ranges (Δp in [5, 40] m, v in [20, 40] m/s for the shipped weights) the
    network extrapolates and can leave IDM's output range; ``clip`` = (lo, hi), e.g.
    (−6, 4), bounds the predictions. (Clipping creates exact ties a_1 = a_0 = −6,
    which the rule of paper Eq. 'behavior' calls uncertain.)

    Args:
        weights: The 5 → 2 network as an :class:`MLP` or a safetensors path.
        clip: Optional (lo, hi) bounds on the predictions [m/s^2].
    """

    def __init__(
        self, weights: MLP | str | Path, clip: tuple[float, float] | None = None
    ) -> None:
        self.mlp = _as_mlp(weights, len(ASSESSOR_FEATURES), 2)
        if clip is not None and not (np.isfinite(clip).all() and clip[0] <= clip[1]):
            raise ValueError(f"clip: need finite lo <= hi, got {clip!r}")
        self.clip = clip

    def __call__(self, features5: npt.ArrayLike) -> tuple[FloatB, FloatB]:
        """Predict (a_1, a_0).

        Args:
            features5: (B, 5) inputs (Δp_l [m], Δp_f [m], v_x, v_{x,l}, v_{x,f} [m/s]).

        Returns:
            a_1, a_0: (B,) float64 predicted accelerations of F [m/s^2].
        """
        y = self.mlp(np.ascontiguousarray(features5, dtype=np.float32))
        if self.clip is not None:
            np.clip(y, self.clip[0], self.clip[1], out=y)
        return y[:, 0].astype(np.float64), y[:, 1].astype(np.float64)

    def predict_state(self, state: TrafficState) -> tuple[FloatB, FloatB]:
        """(a_1, a_0), each (B,) [m/s^2], for a batch of traffic states."""
        return self(assessor_features(state))


def shipped_assessor(
    filename: str = ASSESSOR_FILE, clip: tuple[float, float] | None = None
) -> AssessorNet:
    """The assessor trained by ``safin`` and shipped in ``safin/data``.

    Args:
        filename: Which shipped assessor (default :data:`ASSESSOR_FILE`, trained on
            the docs/method.md §3.2 ranges).
        clip: Optional bounds on the predictions, see :class:`AssessorNet`.
    """
    return AssessorNet(load_shipped(filename, n_in=5, n_out=2), clip=clip)


def shipped_planner(
    inputs: str = "leader-accel", lane_width: float | None = None
) -> NNPlanner:
    """The planners NN_x, NN_y shipped in ``safin/data``.

    Args:
        inputs: ``"leader-accel"`` (the default, planner ``nn``: the seven inputs and
            a_{x,l}) or ``"paper"`` (planner ``nn-paper``: the paper's seven inputs).
        lane_width: The world's lane width [m] (None: the trained 3.5 m); see
            :class:`NNPlanner`.

    Raises:
        ValueError: Unknown ``inputs``, or the weights are not shipped (names the file).
    """
    cols: tuple[str, ...]
    if inputs == "paper":
        n, files, cols = 7, (PLANNER_X_FILE, PLANNER_Y_FILE), PLANNER_FEATURES
    elif inputs == "leader-accel":
        n, files, cols = 8, (PLANNER_AL_X_FILE, PLANNER_AL_Y_FILE), PLANNER_FEATURES_AL
    else:
        raise ValueError(f"inputs: expected 'leader-accel' or 'paper', got {inputs!r}")
    return NNPlanner(
        load_shipped(files[0], n_in=n, n_out=1),
        load_shipped(files[1], n_in=n, n_out=1),
        inputs=cols,
        lane_width=lane_width,
    )


def load_shipped_planner() -> NNPlanner:
    """Alias of :func:`shipped_planner` (the name the planner registry uses)."""
    return shipped_planner()


def load_shipped_assessor() -> AssessorNet:
    """Alias of :func:`shipped_assessor` with the default file."""
    return shipped_assessor()
