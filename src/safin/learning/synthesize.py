"""Training data for the neural planners: closed-loop MPC runs logged to Parquet (docs/method.md §3.1).

``safin synthesize planner-data`` simulates ``n_sims`` scenarios of the paper's
distribution (docs/method.md §8.1; the four classes in equal shares, F's mode and IDM parameters
random) under the MPC and logs, at every step until the end or the collision, the eight
state variables of the paper's table of NN inputs and the MPC's (a_x, a_y), with the
scenario id, step, class, F mode and IDM parameters.

Work is split into shards of ``shard_sims`` simulations; shard j always holds the same
simulations (each class's stream is indexed by the shard), is written to a temporary
file and renamed when complete, so a killed run never leaves a half-written shard and a
restarted one skips the shards it finds. ``manifest.json`` records the config, the safin
version and commit, and for every shard its row count, the SHA-256 of its bytes and the
planner's counters; ``summary`` sums those counters over the shards and
``fingerprint_sha256`` (:func:`data_fingerprint`) identifies the data by content.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import SimConfig
from safin.io import atomic_write_bytes, run_metadata, write_json
from safin.sim.scenario import ScenarioBatch, sample_class

__all__ = [
    "PLANNER_COLUMNS",
    "SynthConfig",
    "data_fingerprint",
    "file_sha256",
    "read_planner_data",
    "shards_summary",
    "synthesize_planner_data",
]

PLANNER_COLUMNS = (
    "sim", "step", "cls", "f_mode", "h_s", "t_g",
    "x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf", "ax", "ay",
)  # fmt: skip
"""Columns of a planner-data shard."""


@dataclass(frozen=True, slots=True)
class SynthConfig:
    """Settings of ``safin synthesize planner-data``.

    Attributes:
        n_sims: Closed-loop simulations (the paper: about 360,000, 36 M entries, i.e.
            360,000 × 100 steps; here a run is logged only up to its collision, so
            the default gives 32.4 M rows).
        seed: Seed of the scenario streams (Table 1 uses its own seed, 0 by default;
            the default 1 keeps training scenarios apart from evaluation scenarios).
        shard_sims: Simulations per shard (a multiple of 4: the classes share a shard).
        planner: Planner that generates the actions (``mpc``; others for tests).
        jobs: Worker processes (0: one per CPU core).
    """

    n_sims: int = 360_000
    seed: int = 1
    shard_sims: int = 4_000
    planner: str = "mpc"
    jobs: int = 0

    def __post_init__(self) -> None:
        if self.n_sims <= 0:
            raise ValueError(f"--n-sims: must be positive, got {self.n_sims}")
        if self.shard_sims <= 0 or self.shard_sims % 4:
            raise ValueError(
                f"--shard-sims: must be a positive multiple of 4, got {self.shard_sims}"
            )
        if self.jobs < 0:
            raise ValueError(f"--jobs: must be >= 0, got {self.jobs}")
        from safin.planners.registry import PLANNER_CHOICES

        if self.planner not in PLANNER_CHOICES and not self.planner.startswith("onnx:"):
            raise ValueError(
                f"--planner: expected one of {', '.join(PLANNER_CHOICES)} or onnx:PATH, "
                f"got {self.planner!r}"
            )

    @property
    def n_shards(self) -> int:
        """Number of shards."""
        return -(-self.n_sims // self.shard_sims)


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes (hex), read in 1 MiB blocks."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def data_fingerprint(shards: list[dict[str, Any]]) -> str:
    """SHA-256 identifying a dataset: of its shard list (file, rows, sha256 per shard).

    With a ``sha256`` per shard the fingerprint changes exactly when some shard's
    bytes, name or row count do; timings and planner counters do not enter it.
    Entries without ``sha256`` (data written before the shard hashes) give the
    older fingerprint of names and row counts only.
    """
    keep = [{k: e[k] for k in ("file", "rows", "sha256") if k in e} for e in shards]
    return hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()


def shards_summary(shards: list[dict[str, Any]]) -> dict[str, int]:
    """Totals over the shard entries: ``n`` shards, ``rows`` and every counter.

    Only counters that every shard reports are summed (a counter some shard lacks
    was not measured there, so no total of it is written).
    """
    out = {"n": len(shards), "rows": int(sum(int(e["rows"]) for e in shards))}
    skip = {"index", "file", "rows", "sha256"}
    keys = set.intersection(*(set(e) - skip for e in shards)) if shards else set()
    for k in sorted(keys):
        if all(isinstance(e[k], int) and not isinstance(e[k], bool) for e in shards):
            out[k] = int(sum(e[k] for e in shards))
    return out


def shard_scenarios(cfg: SynthConfig, shard: int) -> tuple[ScenarioBatch, np.ndarray]:
    """The scenarios of a shard and their global simulation ids.

    Shard j holds, for each class c, scenarios j*q .. j*q+q-1 of class c's stream
    (q = shard_sims / 4); the last shard is cut to n_sims.
    """
    q = cfg.shard_sims // 4
    parts, ids = [], []
    first = shard * cfg.shard_sims
    n_here = min(cfg.shard_sims, cfg.n_sims - first)
    for c in range(1, 5):
        m = max(0, min(q, n_here - (c - 1) * q))
        if m == 0:
            continue
        parts.append(sample_class(c, m, cfg.seed, SimConfig(), start=shard * q))
        ids.append(first + (c - 1) * q + np.arange(m))
    return ScenarioBatch.concat(parts), np.concatenate(ids)


def synthesize_shard(cfg: SynthConfig, shard: int) -> tuple[bytes, int, dict[str, int]]:
    """Simulate one shard; returns (Parquet bytes, rows, planner statistics)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from safin.planners.registry import make_planner
    from safin.sim.rollout import rollout

    sc, ids = shard_scenarios(cfg, shard)
    planner = make_planner(cfg.planner, sc.cfg.physics, dt=sc.cfg.dt)
    res = rollout(planner, sc, record=True)
    tr = res.traj
    assert tr is not None
    steps = tr.ax.shape[0]
    alive = tr.alive[:-1]  # (T, B): steps whose action was applied
    t_idx, b_idx = np.nonzero(alive)  # row-major over (step, sim)
    order = np.lexsort((t_idx, b_idx))  # group rows by simulation, then step
    t_idx, b_idx = t_idx[order], b_idx[order]
    cols: dict[str, np.ndarray] = {
        "sim": ids[b_idx].astype(np.int64),
        "step": t_idx.astype(np.int16),
        "cls": sc.cls[b_idx].astype(np.int8),
        "f_mode": sc.follower.mode[b_idx].astype(np.int8),
        "h_s": sc.follower.h_s[b_idx].astype(np.float32),
        "t_g": sc.follower.t_g[b_idx].astype(np.float32),
    }
    for f in ("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf"):
        cols[f] = tr.states[f][t_idx, b_idx].astype(np.float32)
    cols["ax"] = tr.ax[t_idx, b_idx].astype(np.float32)
    cols["ay"] = tr.ay[t_idx, b_idx].astype(np.float32)
    table = pa.table({k: cols[k] for k in PLANNER_COLUMNS})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, compression="zstd")
    stats = {"collided_sims": int(res.outcome.collided.sum()), "steps": steps}
    st = getattr(planner, "stats", None)
    if callable(st):
        st = st()
    if isinstance(st, dict):
        stats.update({k: int(v) for k, v in st.items()})
    return sink.getvalue().to_pybytes(), int(t_idx.shape[0]), stats


def _shard_path(out: Path, shard: int) -> Path:
    return out / f"shard-{shard:05d}.parquet"


def synthesize_planner_data(
    cfg: SynthConfig,
    out: Path,
    *,
    progress: bool = True,
    on_shard: Callable[[int], None] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> dict[str, Any]:
    """Run (or resume) the synthesis into ``out``; returns the manifest.

    Shards run on ``cfg.jobs`` local processes or as Ray tasks (``backend="ray"``, a
    cluster at ``address`` or a local one), through
    :func:`safin.experiments.backends.make_executor`; the shards do not depend on
    where they ran.
    """
    from safin.experiments.backends import BACKENDS, make_executor

    if backend not in BACKENDS:
        raise ValueError(
            f"--backend: expected one of {', '.join(BACKENDS)}, got {backend!r}"
        )
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    conf = dataclasses.asdict(cfg)
    conf.pop("jobs")
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("synth_config") != conf:
            raise ValueError(
                f"{out}: holds data synthesized with another config "
                f"({old.get('synth_config')}); use a new --out"
            )
        shards = {int(e["index"]): e for e in old.get("shards", [])}
    else:
        shards = {}
    manifest: dict[str, Any] = run_metadata("synthesize planner-data", conf)
    manifest["synth_config"] = conf
    manifest["columns"] = list(PLANNER_COLUMNS)

    def save_manifest() -> None:
        listed = [shards[k] for k in sorted(shards)]
        manifest["shards"] = listed
        manifest["rows"] = int(sum(s["rows"] for s in listed))
        manifest["complete"] = len(shards) == cfg.n_shards
        manifest["summary"] = shards_summary(listed)
        manifest["fingerprint_sha256"] = data_fingerprint(listed)
        write_json(manifest_path, manifest)

    # A shard file without a manifest entry (killed between rename and manifest write)
    # is re-read for its row count and hash (its planner counters are lost, so the
    # summary then totals only the counters every shard has); an entry without a
    # hash (data of an older safin) gets one.
    for j in range(cfg.n_shards):
        p = _shard_path(out, j)
        if p.exists() and j not in shards:
            import pyarrow.parquet as pq

            try:
                rows = pq.ParquetFile(p).metadata.num_rows
                shards[j] = {"index": j, "file": p.name, "rows": rows}
            except Exception:  # noqa: BLE001  (pyarrow raises several types; a corrupt shard is recomputed)
                p.unlink()
                continue
        if p.exists() and "sha256" not in shards[j]:
            shards[j]["sha256"] = file_sha256(p)
    todo = [
        j
        for j in range(cfg.n_shards)
        if j not in shards or not _shard_path(out, j).exists()
    ]
    save_manifest()
    n_jobs = cfg.jobs or os.cpu_count() or 1
    pool = make_executor(backend, cfg.jobs, address) if todo else None  # before the bar
    bar: Any = None
    if progress:
        from safin.progress import progress_bar

        bar = progress_bar(
            total=cfg.n_shards,
            initial=cfg.n_shards - len(todo),
            desc="planner data",
            unit="shard",
        )
    t0 = time.perf_counter()

    def done(j: int, data: bytes, rows: int, stats: dict[str, int]) -> None:
        atomic_write_bytes(_shard_path(out, j), data)
        shards[j] = {
            "index": j,
            "file": _shard_path(out, j).name,
            "rows": rows,
            "sha256": hashlib.sha256(data).hexdigest(),
            **stats,
        }
        save_manifest()
        if bar is not None:
            bar.update(1)
            bar.set_postfix(rows=manifest["rows"])
        if on_shard is not None:
            on_shard(j)

    try:
        if pool is None:
            for j in todo:
                done(j, *synthesize_shard(cfg, j))
        else:
            futs: dict[Future[tuple[bytes, int, dict[str, int]]], int] = {}
            queue = list(todo)
            while queue or futs:
                while queue and len(futs) < n_jobs + 1:
                    j = queue.pop(0)
                    futs[pool.submit(synthesize_shard, cfg, j)] = j
                finished, _ = wait(list(futs), return_when=FIRST_COMPLETED)
                for f in finished:
                    done(futs.pop(f), *f.result())
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        if bar is not None:
            bar.close()
    manifest["wall_s_this_run"] = round(time.perf_counter() - t0, 1)
    save_manifest()
    return manifest


def read_planner_data(
    data_dir: Path, columns: tuple[str, ...] = PLANNER_COLUMNS
) -> dict[str, np.ndarray]:
    """Load the shards listed in a complete manifest as numpy columns.

    Raises:
        ValueError: Missing or incomplete manifest, or a missing / truncated shard
            (the message names the file).
    """
    import pyarrow.parquet as pq

    manifest_path = data_dir / "manifest.json"
    if not manifest_path.exists():
        raise ValueError(
            f"{manifest_path}: no manifest; is {data_dir} a planner-data directory?"
        )
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{manifest_path}: not valid JSON ({e.msg})") from None
    shards = manifest.get("shards", [])
    if not shards:
        raise ValueError(f"{manifest_path}: lists no shards")
    out: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    for entry in shards:
        p = data_dir / entry["file"]
        try:
            t = pq.read_table(p, columns=list(columns))
        except Exception as e:  # noqa: BLE001  (pyarrow raises several error types)
            raise ValueError(
                f"{p}: cannot read shard ({e.__class__.__name__}: {e})"
            ) from None
        if t.num_rows != entry["rows"]:
            raise ValueError(
                f"{p}: has {t.num_rows} rows, the manifest says {entry['rows']}"
            )
        for c in columns:
            out[c].append(t.column(c).to_numpy())
    return {c: np.concatenate(v) for c, v in out.items()}
