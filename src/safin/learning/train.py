"""Training of the planners NN_x, NN_y (docs/method.md §3.1) and the assessor (docs/method.md §3.2) in torch.

The training loop reads top to bottom (CleanRL style): load columns as float32 numpy,
standardise inputs and targets with training-split statistics, shuffle indices per
epoch with a generator seeded by (seed, epoch), take mini-batches by
``torch.from_numpy(X[idx])`` (no DataLoader), Adam on the MSE, evaluate the validation
RMSE after every epoch, stop early after ``patience`` epochs without improvement, and
write a checkpoint every epoch.

A checkpoint (``checkpoint.pt``) holds tensors-only state dicts and plain numbers:
models, optimizers, best models so far, epoch, torch RNG state and early-stopping
counters; it is written with ``torch.save`` and read with ``weights_only=True``. An
interrupted run started again with the same arguments resumes from it and ends with the
same weights as an uninterrupted run (shuffling depends only on (seed, epoch)).

At the end the best weights go to ``<name>.safetensors`` (read by
:mod:`safin.planners.neural` with numpy only) with ``<name>.json`` beside it: config,
input/output normalisation, data fingerprint, validation metrics, safin version.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from safin.learning.assessor_data import FEATURE_COLUMNS, TARGET_COLUMNS
from safin.planners.neural import (
    ASSESSOR_FEATURES,
    ASSESSOR_FILE,
    MLP,
    PLANNER_AL_X_FILE,
    PLANNER_AL_Y_FILE,
    PLANNER_FEATURES,
    PLANNER_FEATURES_AL,
    PLANNER_X_FILE,
    PLANNER_Y_FILE,
    save_mlp,
)

__all__ = [
    "ASSESSOR_TRAIN",
    "PLANNER_COLUMNS",
    "PLANNER_TRAIN",
    "PlannerData",
    "TrainConfig",
    "leader_accel_from_log",
    "load_planner_data",
    "planner_features",
    "train_assessor",
    "train_planners",
]

PLANNER_COLUMNS = ("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf", "ax", "ay")
"""Columns a planner-data shard must have (state of docs/formats.md §1 order + MPC action)."""

CHECKPOINT = "checkpoint.pt"


@dataclass(frozen=True, slots=True)
class TrainConfig:
    """Hyper-parameters of one training run (docs/method.md §3.1 / 3.2)."""

    hidden: tuple[int, ...] = (64, 64, 64)
    """Hidden layer widths (ReLU); docs/method.md §3.1: 64×64×64 planners, 64×64 assessor."""
    lr: float = 1e-3
    """Adam learning rate."""
    batch_size: int = 1024
    """Mini-batch rows."""
    epochs: int = 20
    """Maximum number of epochs."""
    val_fraction: float = 0.1
    """Fraction of rows held out for validation (a seeded random split)."""
    patience: int = 4
    """Stop after this many epochs without a validation improvement."""
    min_delta: float = 1e-4
    """Relative validation-loss decrease that counts as an improvement."""
    seed: int = 0
    """Seed of torch (initialisation) and numpy (split, shuffling)."""
    threads: int = 1
    """torch intra-op threads. 1 by default: for these small MLPs a second thread
    gains little, and when another process holds a core, 2 threads ran 16x slower
    (OpenMP barriers; measured 2.5 s vs 40 s per epoch of 450 k rows)."""
    max_rows: int | None = None
    """Use only the first this many rows (None: all)."""
    eval_batch: int = 65536
    """Rows per forward pass when evaluating the validation split."""
    progress: bool = True
    """Show a tqdm progress bar per epoch."""

    def __post_init__(self) -> None:
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden: need >= 1 positive widths, got {self.hidden}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr: must be positive, got {self.lr}")
        for name in ("batch_size", "epochs", "threads", "eval_batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(
                f"val_fraction: must be in (0, 1), got {self.val_fraction}"
            )
        if self.patience < 1:
            raise ValueError(f"patience: must be >= 1, got {self.patience}")
        if self.max_rows is not None and self.max_rows < 2:
            raise ValueError(f"max_rows: must be >= 2, got {self.max_rows}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d


PLANNER_TRAIN = TrainConfig(hidden=(64, 64, 64))
"""docs/method.md §3.1 planner settings: 7 → 64 → 64 → 64 → 1, Adam 1e-3, batch 1024, 20 epochs."""
ASSESSOR_TRAIN = TrainConfig(hidden=(64, 64))
"""docs/method.md §3.2 assessor settings: 5 → 64 → 64 → 2."""


# ------------------------------------------------------------------------------------
# data


def _shard_paths(data_dir: Path, verify: bool = True) -> tuple[list[Path], str]:
    """Parquet shards of a data directory and a fingerprint of the data.

    Shards are those listed under ``shards`` in ``manifest.json`` when present, else
    every ``*.parquet`` file (sorted). The fingerprint is
    :func:`safin.learning.synthesize.data_fingerprint` of the shard list (file
    names, row counts and, where the manifest has them, the shards' SHA-256), so it
    does not change when a manifest is rewritten with new timings. With ``verify``
    every listed hash is checked against the file's bytes.

    Raises:
        ValueError: No shards, bad manifest, a manifest marked incomplete, or a
            shard whose bytes do not match its listed SHA-256.
    """
    import pyarrow.parquet as pq

    from safin.learning.synthesize import data_fingerprint, file_sha256

    mpath = data_dir / "manifest.json"
    entries: list[dict[str, Any]] = []
    if mpath.is_file():
        try:
            manifest = json.loads(mpath.read_bytes())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{mpath}: invalid JSON ({exc})") from exc
        if not isinstance(manifest, dict):
            raise ValueError(f"{mpath}: expected a JSON object")
        if manifest.get("complete") is False:
            raise ValueError(
                f"{mpath}: the dataset is incomplete; finish `safin synthesize` first"
            )
        for e in manifest.get("shards", []):
            if not isinstance(e, dict) or "file" not in e:
                raise ValueError(f"{mpath}: shard entries need a 'file'")
            entries.append({k: e[k] for k in ("file", "rows", "sha256") if k in e})
    if not entries:
        for p in sorted(data_dir.glob("*.parquet")):
            entries.append(
                {"file": p.name, "rows": pq.ParquetFile(p).metadata.num_rows}
            )
    if not entries:
        raise ValueError(f"{data_dir}: no Parquet shards found")
    if verify:
        for e in entries:
            p = data_dir / e["file"]
            if "sha256" in e and p.is_file() and file_sha256(p) != e["sha256"]:
                raise ValueError(
                    f"{p}: its SHA-256 differs from the manifest's; the shard was "
                    "changed after synthesis"
                )
    return [data_dir / e["file"] for e in entries], data_fingerprint(entries)


def planner_features(
    cols: dict[str, np.ndarray], inputs: Sequence[str] = PLANNER_FEATURES
) -> np.ndarray:
    """The planner inputs from state columns, as (B, len(inputs)) float64.

    Columns (p_y, v_x, v_y, Δp_l = x_l − x, v_{x,l}, Δp_f = x − x_f, v_{x,f}) of docs/method.md §3.1, the same as :meth:`safin.sim.state.Observation.features`; with
    ``inputs = PLANNER_FEATURES_AL`` also L's acceleration ``cols["al"]``.
    """
    if tuple(inputs) not in (PLANNER_FEATURES, PLANNER_FEATURES_AL):
        raise ValueError(
            f"inputs: expected {PLANNER_FEATURES} or {PLANNER_FEATURES_AL}, "
            f"got {tuple(inputs)}"
        )
    x = np.asarray(cols["x"], dtype=np.float64)
    feats = [
        cols["y"],
        cols["vx"],
        cols["vy"],
        np.asarray(cols["xl"], dtype=np.float64) - x,
        cols["vxl"],
        x - np.asarray(cols["xf"], dtype=np.float64),
        cols["vxf"],
    ]
    if "a_xl" in inputs:
        feats.append(cols["al"])
    return np.stack(feats, axis=1).astype(np.float64)


def leader_accel_from_log(
    sim: np.ndarray, step: np.ndarray, vxl: np.ndarray, dt: float
) -> np.ndarray:
    """L's acceleration over each logged step, from its logged speeds.

    a_{x,l}(k) = (v_{x,l}(k+1) − v_{x,l}(k)) / δt where row k+1 is the same simulation
    one step later; this is the constant a_{x,l} of docs/method.md §2.2 (0 once L stands still,
    as the speed clip makes it). A row without a successor (the last logged step, or
    the step of a collision) repeats its predecessor's value (0 if it has none).

    Args:
        sim: (N,) simulation id of each row.
        step: (N,) step index of each row.
        vxl: (N,) L's speed [m/s].
        dt: Step [s].
    """
    sim = np.asarray(sim)
    step = np.asarray(step).astype(np.int64)
    vxl = np.asarray(vxl, dtype=np.float64)
    out = np.zeros(vxl.shape[0])
    if vxl.shape[0] < 2:
        return out
    nxt = (sim[1:] == sim[:-1]) & (step[1:] == step[:-1] + 1)
    out[:-1] = np.where(nxt, (vxl[1:] - vxl[:-1]) / dt, np.nan)
    out[-1] = np.nan
    # rows without a successor: copy the predecessor of the same simulation
    miss = np.flatnonzero(np.isnan(out))
    prev_ok = miss > 0
    prev_ok[prev_ok] = nxt[miss[prev_ok] - 1]
    fill = np.zeros(miss.shape[0])
    fill[prev_ok] = out[miss[prev_ok] - 1]
    out[miss] = np.nan_to_num(fill, nan=0.0)
    return out


class PlannerData(NamedTuple):
    """Planner training data in memory.

    Attributes:
        X: (N, n_in) float32 features (:data:`PLANNER_FEATURES`, or
            :data:`PLANNER_FEATURES_AL` with L's acceleration).
        Y: (N, 2) float32 targets (a_x, a_y) [m/s^2].
        groups: (N,) int64 simulation ids (column ``sim``) or None; rows of one
            simulation go to the same side of the validation split.
        fingerprint: SHA-256 of the shard list.
    """

    X: np.ndarray
    Y: np.ndarray
    groups: np.ndarray | None
    fingerprint: str


def load_planner_data(
    data_dir: str | Path,
    max_rows: int | None = None,
    inputs: Sequence[str] = PLANNER_FEATURES,
    dt: float = 0.1,
) -> PlannerData:
    """Load planner data as float32 features and targets, shard by shard.

    Args:
        data_dir: Directory of Parquet shards with columns :data:`PLANNER_COLUMNS`
            (more columns are allowed; ``sim``, if present, gives the split groups).
        max_rows: Read at most this many rows (None: all).
        inputs: Feature columns; with ``a_xl`` (:data:`PLANNER_FEATURES_AL`) L's
            acceleration is taken from a column ``al`` if the shards have one, else
            derived from the logged speeds (:func:`leader_accel_from_log`, needs the
            columns ``sim`` and ``step``).
        dt: Step of the logged simulations [s] (for the derivation).

    Raises:
        ValueError: No shards, a missing column, a row count that disagrees with the
            manifest, or a non-finite value (names the file).
    """
    import pyarrow.parquet as pq

    d = Path(data_dir)
    if not d.is_dir():
        raise ValueError(f"{d}: data directory not found")
    paths, fingerprint = _shard_paths(d)
    counts = []
    schemas: list[list[str]] = []
    has_sim = True
    for p in paths:
        try:
            meta = pq.ParquetFile(p)
        except Exception as exc:  # pyarrow raises several error types
            raise ValueError(f"{p}: cannot read Parquet shard ({exc})") from exc
        counts.append(meta.metadata.num_rows)
        names = meta.schema_arrow.names
        schemas.append(names)
        missing = [c for c in PLANNER_COLUMNS if c not in names]
        if missing:
            raise ValueError(f"{p}: missing columns {', '.join(missing)}")
        has_sim = has_sim and "sim" in names
        if "a_xl" in inputs and "al" not in names:
            lack = [c for c in ("sim", "step") if c not in names]
            if lack:
                raise ValueError(
                    f"{p}: input a_xl needs a column 'al', or 'sim' and 'step' to "
                    f"derive it (missing {', '.join(lack)})"
                )
    total = sum(counts) if max_rows is None else min(sum(counts), max_rows)
    X = np.empty((total, len(inputs)), dtype=np.float32)
    Y = np.empty((total, 2), dtype=np.float32)
    groups = np.empty(total, dtype=np.int64) if has_sim else None
    wanted = [*PLANNER_COLUMNS, "sim"] if has_sim else list(PLANNER_COLUMNS)
    row = 0
    for p, count, names in zip(paths, counts, schemas, strict=True):
        if row >= total:
            break
        extra = []
        if "a_xl" in inputs:
            extra = ["al"] if "al" in names else ["sim", "step"]
        try:
            table = pq.read_table(p, columns=list(dict.fromkeys(wanted + extra)))
        except Exception as exc:  # pyarrow raises several error types
            raise ValueError(f"{p}: cannot read Parquet shard ({exc})") from exc
        take = min(count, total - row)
        cols = {
            c: table.column(c).to_numpy()[:take].astype(np.float64)
            for c in PLANNER_COLUMNS
        }
        if "a_xl" in inputs:
            if "al" in names:
                cols["al"] = table.column("al").to_numpy()[:take].astype(np.float64)
            else:
                cols["al"] = leader_accel_from_log(
                    table.column("sim").to_numpy()[:take],
                    table.column("step").to_numpy()[:take],
                    cols["vxl"],
                    dt,
                )
        feats = planner_features(cols, inputs)
        targets = np.stack([cols["ax"], cols["ay"]], axis=1)
        if not (np.all(np.isfinite(feats)) and np.all(np.isfinite(targets))):
            raise ValueError(f"{p}: contains non-finite values")
        X[row : row + take] = feats
        Y[row : row + take] = targets
        if groups is not None:
            groups[row : row + take] = table.column("sim").to_numpy()[:take]
        row += take
    return PlannerData(X, Y, groups, fingerprint)


# ------------------------------------------------------------------------------------
# the generic loop


def _torch() -> Any:
    import torch

    return torch


def _make_model(n_in: int, hidden: Sequence[int], n_out: int) -> Any:
    """A torch MLP whose state dict uses the names of :mod:`safin.planners.neural`."""
    torch = _torch()
    nn = torch.nn

    class TorchMLP(nn.Module):  # type: ignore[misc,name-defined]
        def __init__(self) -> None:
            super().__init__()
            sizes = [n_in, *hidden, n_out]
            self.layers = nn.ModuleList(
                nn.Linear(a, b) for a, b in itertools.pairwise(sizes)
            )

        def forward(self, x: Any) -> Any:
            for layer in self.layers[:-1]:
                x = torch.relu(layer(x))
            return self.layers[-1](x)

    return TorchMLP()


def _split(
    n: int, cfg: TrainConfig, groups: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A seeded random train/validation split of row indices (each sorted).

    With ``groups`` (e.g. simulation ids), a fraction ``val_fraction`` of the groups
    is held out whole, so that no trajectory has steps on both sides.
    """
    rng = np.random.default_rng([cfg.seed, 0x5A1F])
    if groups is None:
        perm = rng.permutation(n)
        n_val = max(1, round(n * cfg.val_fraction))
        val = np.sort(perm[:n_val])
        train = np.sort(perm[n_val:])
    else:
        ids = np.unique(groups)
        n_val = max(1, round(ids.size * cfg.val_fraction))
        val_mask = np.isin(groups, rng.permutation(ids)[:n_val])
        val = np.flatnonzero(val_mask)
        train = np.flatnonzero(~val_mask)
    if train.size < 1 or val.size < 1:
        raise ValueError(f"data: {n} rows are too few for a validation split")
    return train, val


def _stats(a: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (floored at 1e-6 → 1) per column of ``a[rows]``, in float64.

    Two passes over chunks of ``rows`` (no full copy of the 32.4 M-row matrix).
    """
    step = 1 << 20
    s = np.zeros(a.shape[1])
    for i in range(0, rows.size, step):
        s += a[rows[i : i + step]].astype(np.float64).sum(axis=0)
    mean = s / rows.size
    ss = np.zeros(a.shape[1])
    for i in range(0, rows.size, step):
        c = a[rows[i : i + step]].astype(np.float64) - mean
        ss += (c * c).sum(axis=0)
    std = np.sqrt(ss / rows.size)
    return mean, np.where(std > 1e-6, std, 1.0)


def _predict(model: Any, X: np.ndarray, rows: np.ndarray, batch: int) -> np.ndarray:
    """Standardised predictions of ``model`` on ``X[rows]`` as float32 numpy."""
    torch = _torch()
    outs = []
    with torch.no_grad():
        for i in range(0, rows.shape[0], batch):
            xb = torch.from_numpy(X[rows[i : i + batch]])
            outs.append(model(xb).numpy())
    return np.concatenate(outs)


def _save_atomic(obj: Any, path: Path) -> None:
    torch = _torch()
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _train_models(
    *,
    X: np.ndarray,
    Y: np.ndarray,
    groups: np.ndarray | None,
    heads: Sequence[tuple[str, Sequence[int]]],
    out_dir: Path,
    cfg: TrainConfig,
    fingerprint: str,
    input_names: Sequence[str],
    output_names: Sequence[str],
    stop_after: int | None,
    extra_metrics: Any = None,
    data_info: dict[str, Any] | None = None,
) -> dict[str, dict[str, Any]]:
    """Train one MLP per head on shared mini-batches; export the best of each.

    Args:
        X: (N, n_in) float32 inputs in physical units.
        Y: (N, n_y) float32 targets in physical units.
        groups: (N,) split groups (simulation ids) or None for a row split.
        heads: (file stem, target column indices into Y) per model.
        out_dir: Where checkpoint, weights and JSON go.
        cfg: Hyper-parameters.
        fingerprint: Data fingerprint (checked on resume).
        input_names: Names of X's columns (for the JSON).
        output_names: Names of Y's columns (for the JSON).
        stop_after: Stop (as if interrupted) after this many epochs in this call.
        extra_metrics: Optional f(head_index, physical predictions on val rows,
            val rows) -> dict of extra metrics.
        data_info: Extra entries for the JSON's ``data`` block (e.g. the ranges).

    Returns:
        The JSON metadata of each head, by stem.
    """
    from tqdm import tqdm

    from safin import __version__
    from safin.progress import progress_bar

    torch = _torch()
    torch.set_num_threads(cfg.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    # --- data: split, standardise (training-split statistics) ------------------------
    train_rows, val_rows = _split(X.shape[0], cfg, groups)
    x_mean, x_std = _stats(X, train_rows)
    y_mean, y_std = _stats(Y, train_rows)
    Xs = X  # standardised in place (X is ours: built by the loader)
    for i in range(0, Xs.shape[0], 1 << 20):
        Xs[i : i + (1 << 20)] = (Xs[i : i + (1 << 20)] - x_mean) / x_std
    Ys = ((Y - y_mean) / y_std).astype(np.float32)

    # --- models and optimisers (seeded) ----------------------------------------------
    torch.manual_seed(cfg.seed)
    models = [_make_model(X.shape[1], cfg.hidden, len(cols)) for _, cols in heads]
    optims = [torch.optim.Adam(m.parameters(), lr=cfg.lr) for m in models]
    best_states = [{k: v.clone() for k, v in m.state_dict().items()} for m in models]
    best_val = [math.inf] * len(heads)
    best_epoch = [-1] * len(heads)
    bad_epochs = [0] * len(heads)
    stopped = [False] * len(heads)
    history: list[list[float]] = [[] for _ in heads]
    start_epoch = 0
    elapsed_before = 0.0
    config_json = json.dumps(cfg.to_dict(), sort_keys=True)

    # --- resume ----------------------------------------------------------------------
    ckpt_path = out_dir / CHECKPOINT
    if ckpt_path.is_file():
        ck = torch.load(ckpt_path, weights_only=True)
        if ck["config"] != config_json or ck["fingerprint"] != fingerprint:
            raise ValueError(
                f"{ckpt_path}: checkpoint is from another config or data; "
                "delete it or use another out_dir"
            )
        for k, (m, o) in enumerate(zip(models, optims, strict=True)):
            m.load_state_dict(ck["models"][k])
            o.load_state_dict(ck["optims"][k])
        best_states = list(ck["best_states"])
        best_val = [float(v) for v in ck["best_val"]]
        best_epoch = [int(v) for v in ck["best_epoch"]]
        bad_epochs = [int(v) for v in ck["bad_epochs"]]
        stopped = [bool(v) for v in ck["stopped"]]
        history = [[float(v) for v in h] for h in ck["history"]]
        start_epoch = int(ck["epoch"]) + 1
        elapsed_before = float(ck["elapsed_s"])
        torch.set_rng_state(ck["torch_rng"])

    # --- epochs ----------------------------------------------------------------------
    loss_fn = torch.nn.functional.mse_loss
    targets = [np.ascontiguousarray(Ys[:, list(cols)]) for _, cols in heads]
    epochs_this_call = 0
    for epoch in range(start_epoch, cfg.epochs):
        if all(stopped) or (stop_after is not None and epochs_this_call >= stop_after):
            break
        order = train_rows[
            np.random.default_rng([cfg.seed, epoch]).permutation(train_rows.size)
        ]
        for m, s in zip(models, stopped, strict=True):
            m.train(not s)
        bar = progress_bar(
            range(0, order.size, cfg.batch_size),
            desc=f"epoch {epoch + 1}/{cfg.epochs}",
            disable=not cfg.progress,
            leave=False,
        )
        for i in bar:
            idx = order[i : i + cfg.batch_size]
            xb = torch.from_numpy(Xs[idx])
            for k, (m, o) in enumerate(zip(models, optims, strict=True)):
                if stopped[k]:
                    continue
                yb = torch.from_numpy(targets[k][idx])
                o.zero_grad(set_to_none=True)
                loss = loss_fn(m(xb), yb)
                loss.backward()
                o.step()
        # validation (standardised MSE, averaged over the head's outputs)
        for k, m in enumerate(models):
            if stopped[k]:
                continue
            m.eval()
            pred = _predict(m, Xs, val_rows, cfg.eval_batch)
            val = float(np.mean((pred - targets[k][val_rows]) ** 2))
            history[k].append(val)
            if val < best_val[k] * (1.0 - cfg.min_delta):
                best_val[k], best_epoch[k], bad_epochs[k] = val, epoch, 0
                best_states[k] = {n: v.clone() for n, v in m.state_dict().items()}
            else:
                bad_epochs[k] += 1
                stopped[k] = bad_epochs[k] >= cfg.patience
        if cfg.progress:
            tqdm.write(
                f"epoch {epoch + 1}: val MSE (standardised) "
                + ", ".join(
                    f"{heads[k][0]}={history[k][-1]:.5f}" for k in range(len(heads))
                )
            )
        _save_atomic(
            {
                "config": config_json,
                "fingerprint": fingerprint,
                "epoch": epoch,
                "models": [m.state_dict() for m in models],
                "optims": [o.state_dict() for o in optims],
                "best_states": best_states,
                "best_val": best_val,
                "best_epoch": best_epoch,
                "bad_epochs": bad_epochs,
                "stopped": stopped,
                "history": history,
                "torch_rng": torch.get_rng_state(),
                "elapsed_s": elapsed_before + time.perf_counter() - t_start,
            },
            ckpt_path,
        )
        epochs_this_call += 1
    finished = all(stopped) or start_epoch + epochs_this_call >= cfg.epochs
    if not finished:
        return {}

    # --- export ----------------------------------------------------------------------
    from safin.io import git_commit

    elapsed = elapsed_before + time.perf_counter() - t_start
    commit = git_commit()
    meta_all: dict[str, dict[str, Any]] = {}
    for k, (stem, cols) in enumerate(heads):
        state = best_states[k]
        n_layers = len(cfg.hidden) + 1
        cols_l = list(cols)
        mlp = MLP(
            [state[f"layers.{i}.weight"].numpy() for i in range(n_layers)],
            [state[f"layers.{i}.bias"].numpy() for i in range(n_layers)],
            x_mean.astype(np.float32),
            x_std.astype(np.float32),
            y_mean[cols_l].astype(np.float32),
            y_std[cols_l].astype(np.float32),
            name=stem,
        )
        # validation metrics in physical units, with the exported numpy network
        pred = mlp(_unstandardise(Xs[val_rows], x_mean, x_std)).astype(np.float64)
        truth = Y[val_rows][:, cols_l].astype(np.float64)
        rmse = np.sqrt(np.mean((pred - truth) ** 2, axis=0))
        metrics: dict[str, Any] = {
            "val_rmse": {
                output_names[c]: float(r) for c, r in zip(cols_l, rmse, strict=True)
            },
            "val_mse_standardised": best_val[k],
            "best_epoch": best_epoch[k] + 1,
            "epochs_run": len(history[k]),
            "history_val_mse_standardised": history[k],
        }
        if extra_metrics is not None:
            metrics.update(extra_metrics(k, pred, val_rows))
        meta: dict[str, Any] = {
            "name": stem,
            "safin_version": __version__,
            "commit": commit,
            "architecture": {"sizes": list(mlp.sizes), "activation": "relu"},
            "inputs": list(input_names),
            "outputs": [output_names[c] for c in cols_l],
            "config": cfg.to_dict(),
            "normalization": {
                "input_mean": x_mean.tolist(),
                "input_std": x_std.tolist(),
                "output_mean": y_mean[cols_l].tolist(),
                "output_std": y_std[cols_l].tolist(),
            },
            "data": {
                "fingerprint_sha256": fingerprint,
                "rows": int(X.shape[0]),
                "train_rows": int(train_rows.size),
                "val_rows": int(val_rows.size),
                "split": "by row" if groups is None else "by simulation (column sim)",
                **(data_info or {}),
            },
            "metrics": metrics,
            "training_time_s": round(elapsed, 2),
            "torch_version": str(torch.__version__),
        }
        save_mlp(mlp, out_dir / f"{stem}.safetensors")
        text = json.dumps(meta, indent=2) + "\n"
        tmp = out_dir / f"{stem}.json.tmp{os.getpid()}"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out_dir / f"{stem}.json")
        meta_all[stem] = meta
    return meta_all


def _unstandardise(xs: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Standardised rows back in physical units (float32)."""
    out: np.ndarray = (xs.astype(np.float64) * std + mean).astype(np.float32)
    return out


# ------------------------------------------------------------------------------------
# public entry points


def train_planners(
    data_dir: str | Path,
    out_dir: str | Path,
    cfg: TrainConfig = PLANNER_TRAIN,
    stop_after: int | None = None,
    heads: Sequence[str] = ("x", "y"),
    inputs: Sequence[str] = PLANNER_FEATURES_AL,
) -> dict[str, dict[str, Any]]:
    """Train NN_x and NN_y (docs/method.md §3.1) on MPC data; write their safetensors and JSON.

    With ``inputs = PLANNER_FEATURES_AL`` (the default) the networks also see L's
    acceleration, which the MPC's "perfect model" uses (docs/method.md §4): files
    ``planner_al_{x,y}``; with the paper's seven inputs :data:`PLANNER_FEATURES`:
    ``planner_{x,y}``.

    Both networks see the same mini-batches; each has its own Adam and early stopping.
    ``heads`` selects the networks to train: two processes with ``("x",)`` and
    ``("y",)`` (and separate ``out_dir``) train them in parallel on two cores.

    Args:
        data_dir: Parquet shards with columns :data:`PLANNER_COLUMNS` (and optional
            ``manifest.json`` listing them under ``shards``).
        out_dir: Output directory (checkpoint, weights, JSON).
        cfg: Hyper-parameters.
        stop_after: Stop after this many epochs in this call (an interruption; run
            again to resume). None: run to the end.
        heads: Which of ``"x"`` and ``"y"`` to train.
        inputs: The input columns (see above).

    Returns:
        The JSON metadata by file stem; empty if stopped before the end.
    """
    al = "a_xl" in inputs
    table = {
        "x": (Path(PLANNER_AL_X_FILE if al else PLANNER_X_FILE).stem, [0]),
        "y": (Path(PLANNER_AL_Y_FILE if al else PLANNER_Y_FILE).stem, [1]),
    }
    if not heads or any(h not in table for h in heads):
        raise ValueError(f"heads: expected a subset of ('x', 'y'), got {tuple(heads)}")
    data = load_planner_data(data_dir, cfg.max_rows, inputs=inputs)
    return _train_models(
        X=data.X,
        Y=data.Y,
        groups=data.groups,
        heads=[table[h] for h in heads],
        out_dir=Path(out_dir),
        cfg=cfg,
        fingerprint=data.fingerprint,
        input_names=tuple(inputs),
        output_names=("a_x", "a_y"),
        stop_after=stop_after,
    )


def train_assessor(
    data_dir: str | Path,
    out_dir: str | Path,
    cfg: TrainConfig = ASSESSOR_TRAIN,
    stop_after: int | None = None,
    name: str = Path(ASSESSOR_FILE).stem,
) -> dict[str, Any]:
    """Train the assessor 5 → 64 → 64 → 2 (docs/method.md §3.2); write assessor.safetensors/json.

    Targets are ``a1_mean``, ``a0_mean`` (the mean over IDM parameters, see
    :mod:`safin.learning.assessor_data`). The JSON also reports the validation RMSE
    against the single-sample a_1, a_0 (which includes the IDM-parameter spread).

    Args:
        data_dir: Directory written by
            :func:`safin.learning.assessor_data.synthesize_assessor_data`.
        out_dir: Output directory.
        cfg: Hyper-parameters.
        stop_after: As in :func:`train_planners`.
        name: File stem of the outputs (``<name>.safetensors``, ``<name>.json``).

    Returns:
        The JSON metadata; empty if stopped before the end.
    """
    from safin.learning.assessor_data import load_assessor_data

    d = Path(data_dir)
    cols, manifest = load_assessor_data(
        d, (*FEATURE_COLUMNS, *TARGET_COLUMNS, "a1", "a0")
    )
    _, fingerprint = _shard_paths(d)
    n = cols[FEATURE_COLUMNS[0]].shape[0]
    if cfg.max_rows is not None:
        n = min(n, cfg.max_rows)
    X = np.stack([cols[c][:n] for c in FEATURE_COLUMNS], axis=1).astype(np.float32)
    Y = np.stack([cols[c][:n] for c in TARGET_COLUMNS], axis=1).astype(np.float32)
    single = np.stack([cols["a1"][:n], cols["a0"][:n]], axis=1)

    def extra(_k: int, pred: np.ndarray, val_rows: np.ndarray) -> dict[str, Any]:
        r = np.sqrt(np.mean((pred - single[val_rows]) ** 2, axis=0))
        return {"val_rmse_vs_single_sample": {"a1": float(r[0]), "a0": float(r[1])}}

    meta = _train_models(
        X=X,
        Y=Y,
        groups=None,
        heads=[(name, [0, 1])],
        out_dir=Path(out_dir),
        cfg=cfg,
        fingerprint=fingerprint,
        input_names=ASSESSOR_FEATURES,
        output_names=("a1", "a0"),
        stop_after=stop_after,
        extra_metrics=extra,
        data_info={"generator_config": manifest.get("config", {})},
    )
    return meta.get(name, {})
