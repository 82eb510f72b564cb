"""The IDM dataset of the aggressiveness assessor (docs/method.md §3.2, paper section 3.2).

Each entry is a random three-vehicle state with the ego E between F and L:
Δp_l = p_{x,l} − p_x ~ U[5, 40] m, Δp_f = p_x − p_{x,f} ~ U[5, 40] m, and
v_x, v_{x,l}, v_{x,f} ~ U[20, 40] m/s, independent. F's IDM parameters are drawn per
entry, h_s ~ U[5, 8] m and t_g ~ U[1, 2] s, and

    a_1 = IDM(F, leader E):  gap = Δp_f − l_v,        v_lead = v_m = v_x      (cautious)
    a_0 = IDM(F, leader L):  gap = Δp_l + Δp_f − l_v, v_lead = v_m = v_{x,l}  (aggressive)

with :func:`safin.sim.idm.idm_accel` (docs/method.md §2.3: v_m = ḣ + v_{x,f} = v_lead).

Regression target [CHOICE]. docs/method.md §3.2: "the NN regresses the mean over IDM parameters".
Besides the single-sample a_1, a_0 (the "true" accelerations of that entry's F, used by
Table 2), every entry stores ``a1_mean`` and ``a0_mean``: the mean of a_1, a_0 over
(h_s, t_g) ~ U[5,8] × U[1,2], computed by a midpoint rule on a ``mean_grid`` ×
``mean_grid`` grid (12 × 12 by default: RMS error about 0.002 m/s^2 against a 100 × 100
grid). Training on single-sample targets with MSE converges to the same conditional
mean, but the per-entry noise is about 0.8–0.9 m/s^2 (RMS), so the quadrature targets
give a much cleaner fit from the same 1 M states. The assessor is trained on the
``*_mean`` columns.

Output: Parquet shards ``assessor-XXXXX.parquet`` and ``manifest.json`` (config, safin
version, rows, seed, columns, per-shard SHA-256), all written atomically.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import IDMConfig, Physics
from safin.sim.idm import H_S_RANGE, T_G_RANGE, idm_accel

__all__ = [
    "ASSESSOR_COLUMNS",
    "FEATURE_COLUMNS",
    "TARGET_COLUMNS",
    "AssessorDataConfig",
    "assessor_targets_mean",
    "load_assessor_data",
    "sample_assessor_entries",
    "synthesize_assessor_data",
]

FEATURE_COLUMNS = ("dp_l", "dp_f", "v_x", "v_xl", "v_xf")
"""The assessor's inputs, in order (docs/method.md §3.2)."""
TARGET_COLUMNS = ("a1_mean", "a0_mean")
"""The regression targets: mean over IDM parameters of a_1 and a_0."""
ASSESSOR_COLUMNS = (*FEATURE_COLUMNS, "h_s", "t_g", "a1", "a0", *TARGET_COLUMNS)
"""All columns of an assessor shard."""


@dataclass(frozen=True, slots=True)
class AssessorDataConfig:
    """How the assessor's IDM dataset is drawn (docs/method.md §3.2)."""

    n: int = 1_000_000
    """Number of entries (the paper: one million)."""
    seed: int = 0
    """Seed of the numpy generator that draws states and IDM parameters."""
    dp_range: tuple[float, float] = (5.0, 40.0)
    """Range of Δp_l and Δp_f [m] (uniform)."""
    v_range: tuple[float, float] = (20.0, 40.0)
    """Range of v_x, v_{x,l}, v_{x,f} [m/s] (uniform)."""
    h_s_range: tuple[float, float] = H_S_RANGE
    """Range of F's standstill gap h_s [m] (paper)."""
    t_g_range: tuple[float, float] = T_G_RANGE
    """Range of F's time gap t_g [s] (paper)."""
    mean_grid: int = 12
    """Midpoint-rule points per IDM parameter for the mean targets."""
    shard_rows: int = 500_000
    """Rows per Parquet shard."""
    physics: Physics = dataclasses.field(default_factory=Physics)
    """Physical constants (l_v)."""
    idm: IDMConfig = dataclasses.field(default_factory=IDMConfig)
    """IDM constants (a, b, δ, clips)."""

    def __post_init__(self) -> None:
        if self.n < 1:
            raise ValueError(f"n: must be >= 1, got {self.n}")
        if self.mean_grid < 1:
            raise ValueError(f"mean_grid: must be >= 1, got {self.mean_grid}")
        if self.shard_rows < 1:
            raise ValueError(f"shard_rows: must be >= 1, got {self.shard_rows}")
        for name in ("dp_range", "v_range", "h_s_range", "t_g_range"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise ValueError(f"{name}: need finite lo <= hi, got {(lo, hi)}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return dataclasses.asdict(self)


def _idm_pair(
    dp_l: np.ndarray,
    dp_f: np.ndarray,
    v_x: np.ndarray,
    v_xl: np.ndarray,
    v_xf: np.ndarray,
    h_s: np.ndarray | float,
    t_g: np.ndarray | float,
    cfg: AssessorDataConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """(a_1, a_0): F's IDM acceleration behind E and behind L (docs/method.md §2.3, 3.2).

    All arrays broadcast together; returns accelerations [m/s^2].
    """
    l_v = cfg.physics.l_v
    a1 = idm_accel(dp_f - l_v, v_xf, v_x, v_x, h_s, t_g, cfg.idm)
    a0 = idm_accel(dp_l + dp_f - l_v, v_xf, v_xl, v_xl, h_s, t_g, cfg.idm)
    return a1, a0


def assessor_targets_mean(
    features: np.ndarray, cfg: AssessorDataConfig, chunk: int = 20_000
) -> tuple[np.ndarray, np.ndarray]:
    """Mean of a_1 and a_0 over (h_s, t_g) ~ U[h_s_range] × U[t_g_range] (docs/method.md §3.2).

    Midpoint rule on a ``cfg.mean_grid`` × ``cfg.mean_grid`` grid.

    Args:
        features: (B, 5) columns :data:`FEATURE_COLUMNS` [m, m, m/s, m/s, m/s].
        cfg: Dataset configuration.
        chunk: Rows evaluated at once (memory: chunk × grid² floats).

    Returns:
        a1_mean, a0_mean: (B,) float64 [m/s^2].
    """
    k = cfg.mean_grid
    mid = (np.arange(k) + 0.5) / k  # (k,)
    h = cfg.h_s_range[0] + mid * (cfg.h_s_range[1] - cfg.h_s_range[0])
    t = cfg.t_g_range[0] + mid * (cfg.t_g_range[1] - cfg.t_g_range[0])
    hh, tt = (g.ravel()[None, :] for g in np.meshgrid(h, t, indexing="ij"))  # (1, k²)
    f = np.asarray(features, dtype=np.float64)
    a1m = np.empty(f.shape[0])
    a0m = np.empty(f.shape[0])
    for i in range(0, f.shape[0], chunk):
        c = f[i : i + chunk, :, None]  # (m, 5, 1)
        a1, a0 = _idm_pair(c[:, 0], c[:, 1], c[:, 2], c[:, 3], c[:, 4], hh, tt, cfg)
        a1m[i : i + chunk] = a1.mean(axis=1)
        a0m[i : i + chunk] = a0.mean(axis=1)
    return a1m, a0m


def sample_assessor_entries(
    n: int, rng: np.random.Generator, cfg: AssessorDataConfig | None = None
) -> dict[str, np.ndarray]:
    """Draw ``n`` entries of the IDM dataset (docs/method.md §3.2), in memory.

    Args:
        n: Number of entries.
        rng: Random generator (the only source of randomness).
        cfg: Ranges and constants; ``cfg.n`` and ``cfg.seed`` are ignored here.

    Returns:
        Mapping from each of :data:`ASSESSOR_COLUMNS` to an (n,) float64 array.
    """
    cfg = cfg or AssessorDataConfig()
    dp = rng.uniform(*cfg.dp_range, size=(2, n))  # (2, n) [m]
    v = rng.uniform(*cfg.v_range, size=(3, n))  # (3, n) [m/s]
    h_s = rng.uniform(*cfg.h_s_range, size=n)  # (n,) [m]
    t_g = rng.uniform(*cfg.t_g_range, size=n)  # (n,) [s]
    cols: dict[str, np.ndarray] = {
        "dp_l": dp[0],
        "dp_f": dp[1],
        "v_x": v[0],
        "v_xl": v[1],
        "v_xf": v[2],
        "h_s": h_s,
        "t_g": t_g,
    }
    a1, a0 = _idm_pair(
        cols["dp_l"],
        cols["dp_f"],
        cols["v_x"],
        cols["v_xl"],
        cols["v_xf"],
        h_s,
        t_g,
        cfg,
    )
    cols["a1"], cols["a0"] = a1, a0
    feats = np.stack([cols[c] for c in FEATURE_COLUMNS], axis=1)
    cols["a1_mean"], cols["a0_mean"] = assessor_targets_mean(feats, cfg)
    return {c: np.ascontiguousarray(cols[c]) for c in ASSESSOR_COLUMNS}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def synthesize_assessor_data(
    out_dir: str | Path,
    n: int | None = None,
    seed: int | None = None,
    cfg: AssessorDataConfig | None = None,
) -> dict[str, Any]:
    """Draw the assessor dataset and write it as Parquet shards + ``manifest.json``.

    Shard k is drawn from its own generator, ``SeedSequence(seed).spawn(...)[k]``; the
    data are a function of (seed, shard_rows, ranges) only.

    Args:
        out_dir: Directory to create or reuse; existing shards are overwritten.
        n: Number of entries (overrides ``cfg.n``; default 1,000,000).
        seed: Seed (overrides ``cfg.seed``; default 0).
        cfg: Dataset configuration (ranges, grid, shard size).

    Returns:
        The manifest (also written to ``out_dir/manifest.json``).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from safin import __version__
    from safin.io import git_commit

    cfg = cfg or AssessorDataConfig()
    if n is not None:
        cfg = dataclasses.replace(cfg, n=n)
    if seed is not None:
        cfg = dataclasses.replace(cfg, seed=seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_shards = -(-cfg.n // cfg.shard_rows)
    seeds = np.random.SeedSequence(cfg.seed).spawn(n_shards)
    shards = []
    for k in range(n_shards):
        rows = min(cfg.shard_rows, cfg.n - k * cfg.shard_rows)
        cols = sample_assessor_entries(rows, np.random.default_rng(seeds[k]), cfg)
        table = pa.table({c: pa.array(cols[c]) for c in ASSESSOR_COLUMNS})
        name = f"assessor-{k:05d}.parquet"
        tmp = out / f"{name}.tmp{os.getpid()}"
        pq.write_table(table, tmp)
        os.replace(tmp, out / name)
        shards.append({"file": name, "rows": rows, "sha256": _sha256(out / name)})
    manifest: dict[str, Any] = {
        "kind": "safin-assessor-data",
        "safin_version": __version__,
        "commit": git_commit(),
        "rows": cfg.n,
        "seed": cfg.seed,
        "columns": list(ASSESSOR_COLUMNS),
        "features": list(FEATURE_COLUMNS),
        "targets": list(TARGET_COLUMNS),
        "config": cfg.to_dict(),
        "shards": shards,
    }
    text = json.dumps(manifest, indent=2) + "\n"
    _write_atomic_text(out / "manifest.json", text)
    return dict(json.loads(text))  # tuples as lists, exactly as on disk


def load_assessor_data(
    data_dir: str | Path, columns: tuple[str, ...] = ASSESSOR_COLUMNS
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read the shards listed in ``data_dir/manifest.json``.

    Args:
        data_dir: Directory written by :func:`synthesize_assessor_data`.
        columns: Columns to read.

    Returns:
        (columns as float64 arrays, the manifest).

    Raises:
        ValueError: Missing/invalid manifest, missing shard or column, row mismatch.
    """
    import pyarrow.parquet as pq

    d = Path(data_dir)
    mpath = d / "manifest.json"
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{mpath}: cannot read the data manifest ({exc})") from exc
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    for shard in manifest.get("shards", []):
        path = d / shard["file"]
        try:
            table = pq.read_table(path, columns=list(columns))
        except Exception as exc:  # pyarrow raises several error types
            raise ValueError(f"{path}: cannot read shard ({exc})") from exc
        if table.num_rows != shard["rows"]:
            raise ValueError(
                f"{path}: has {table.num_rows} rows, manifest says {shard['rows']}"
            )
        for c in columns:
            parts[c].append(table.column(c).to_numpy().astype(np.float64, copy=False))
    if not parts[columns[0]]:
        raise ValueError(f"{mpath}: lists no shards")
    data = {c: np.concatenate(v) for c, v in parts.items()}
    return data, manifest
