"""The record of one co-simulation episode, accumulated step by step."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from safin.config import Physics
from safin.integrations.sumo_traffic import EGO_ID, EpisodeLayout
from safin.sim.state import TrafficState
from safin.types import FloatB

if TYPE_CHECKING:
    from safin.integrations.sumo import Neighbours, _Snapshot

__all__ = ["EpisodeMetrics", "append_series"]


def append_series(
    series: dict[str, list[Any]],
    t: float,
    s: TrafficState,
    nb: Neighbours,
    ax: FloatB,
    ay: FloatB,
    lid: str,
    fid: str,
    info: Mapping[str, np.ndarray],
) -> None:
    """Append one step's values (state, L/F, action, ids, diagnostics) to ``series``."""
    values: dict[str, Any] = {
        "t": t,
        "x": float(s.x[0]),
        "y": float(s.y[0]),
        "vx": float(s.vx[0]),
        "vy": float(s.vy[0]),
        "ax": float(ax[0]),
        "ay": float(ay[0]),
        "xl": nb.xl,
        "vxl": nb.vxl,
        "al": nb.al,
        "xf": nb.xf,
        "vxf": nb.vxf,
        "af": nb.af,
        "leader": lid,
        "follower": fid,
    }
    for key, val in info.items():
        arr = np.asarray(val)
        if arr.shape == (1,):
            values[key] = arr[0].item()
    for key, val in values.items():
        series.setdefault(key, []).append(val)


class EpisodeMetrics:
    """Accumulates one episode's metrics (docs/method.md §7 where they apply) step by step."""

    def __init__(self, phys: Physics) -> None:
        self.phys = phys
        self.warmup_collision = False
        self.steps = 0
        self.y = 0.0
        self.y_prev: float | None = None
        self.lct: float | None = None
        self.min_gl = math.inf
        self.min_gf = math.inf
        self.min_af = math.inf
        self.overlap_lf = False
        self.occupancy = False
        self.max_tx = 0.0
        self.max_ty = 0.0
        self.virtual_l = 0
        self.virtual_f = 0
        self.leaders: list[str] = []
        self.followers: list[str] = []
        self.lid = ""
        self.fid = ""
        self.info_counts: dict[str, dict[int, int]] = {}
        self.traffic_pairs: set[tuple[str, str]] = set()
        self.hit: dict[str, Any] = {}
        self._prev_ids = ("", "")

    def collisions(self, cols: Sequence[Any]) -> Any:
        """Sort SUMO's collisions of this step; return the ego's first, or None."""
        ego = None
        for col in cols:
            if EGO_ID in (col.collider, col.victim):
                ego = ego if ego is not None else col
            else:
                self.traffic_pairs.add((str(col.collider), str(col.victim)))
        return ego

    def track(self, ex: float, ey: float) -> None:
        """Record the tracking error of SUMO's ego against safin's prediction [m]."""
        self.max_tx = max(self.max_tx, abs(ex))
        self.max_ty = max(self.max_ty, abs(ey))

    def observe(
        self, t: float, x: float, y: float, nb: Neighbours, lid: str, fid: str
    ) -> None:
        """Update the metrics with the state at time t (after the step into it)."""
        p = self.phys
        if self.y_prev is not None and self.y_prev < p.y_border <= y:
            self.lct = t
        self.y_prev = self.y = y
        # The neighbours of the previous step are the ones a collision is charged to.
        if not self.leaders or self.leaders[-1] != lid:
            self.leaders.append(lid)
        if not self.followers or self.followers[-1] != fid:
            self.followers.append(fid)
        self.virtual_l += nb.il < 0
        self.virtual_f += nb.if_ < 0
        if y > p.w_l - p.w_v:
            self.min_gl = min(self.min_gl, nb.xl - x)
            self.min_gf = min(self.min_gf, x - nb.xf)
            self.min_af = min(self.min_af, nb.af)
        near_l, near_f = abs(nb.xl - x), abs(x - nb.xf)
        if abs(y - p.w_l) < p.w_v and min(near_l, near_f) < p.l_v:
            self.overlap_lf = True
        if y > p.y_s and min(near_l, near_f) < p.p_m:
            self.occupancy = True
        self._prev_ids = (self.lid, self.fid)
        self.lid, self.fid = lid, fid

    def record_hit(self, col: Any, snap: _Snapshot, t: float) -> None:
        """Describe the ego's collision (charged to L / F of the step into it)."""
        partner = str(col.victim if col.collider == EGO_ID else col.collider)
        lid, fid = self._prev_ids
        role = "L" if partner == lid else "F" if partner == fid else "other"
        lane = int(snap.lane[snap.ids.index(partner)]) if partner in snap.ids else None
        self.hit = {
            "collision_time": t,
            "collision_type": str(col.type),
            "collision_partner": partner,
            "collision_partner_role": role,
            "collision_partner_lane": lane,
            "ego_was_collider": col.collider == EGO_ID,
        }

    def count_info(self, info: Mapping[str, np.ndarray]) -> None:
        """Count the integer planner diagnostics (e.g. ``decision``) of one step."""
        for key, val in info.items():
            arr = np.asarray(val)
            if arr.dtype.kind in "iub" and arr.shape == (1,):
                d = self.info_counts.setdefault(key, {})
                code = int(arr[0])
                d[code] = d.get(code, 0) + 1

    def record(self, seed: int, layout: EpisodeLayout) -> dict[str, Any]:
        """The episode record (keys ``safin.experiments.cosim.RECORD_FIELDS``)."""
        collided = self.warmup_collision or bool(self.hit)
        success = (not collided) and self.y >= self.phys.y_border

        def fin(v: float) -> float | None:
            return None if math.isinf(v) else float(v)

        rec: dict[str, Any] = {
            "seed": int(seed),
            "collided": collided,
            "warmup_collision": self.warmup_collision,
            "collision_time": None,
            "collision_type": None,
            "collision_partner": None,
            "collision_partner_role": None,
            "collision_partner_lane": None,
            "ego_was_collider": None,
            "success": success,
            "lane_change_time": self.lct if success else None,
            "final_y": float(self.y),
            "steps": self.steps,
            "overlap_lf": self.overlap_lf,
            "occupancy_violation": self.occupancy,
            "min_gap_leader": fin(self.min_gl),
            "min_gap_follower": fin(self.min_gf),
            "min_af_in_target": fin(self.min_af),
            "leaders": [s for s in self.leaders if s],
            "followers": [s for s in self.followers if s],
            "virtual_leader_steps": int(self.virtual_l),
            "virtual_follower_steps": int(self.virtual_f),
            "traffic_collisions": len(self.traffic_pairs),
            "max_track_x": float(self.max_tx),
            "max_track_y": float(self.max_ty),
            "ego_v0": float(layout.ego_v),
            "n_vehicles": len(layout.ids),
            "info_counts": {
                k: {str(code): n for code, n in sorted(v.items())}
                for k, v in self.info_counts.items()
            },
        }
        rec.update(self.hit)
        return rec
