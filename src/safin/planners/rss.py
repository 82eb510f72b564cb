"""The ``rss`` planner: a nominal planner under Responsibility-Sensitive Safety.

At every step, for each other vehicle O of the target lane (L, F):

1. RSS's longitudinal check (:func:`~safin.safety.rss.safe_longitudinal_distance`,
   the rear vehicle of the pair as the follower) on the bumper gap, and its lateral
   check (:func:`~safin.safety.rss.safe_lateral_distance`) on the gap between the
   vehicles' sides; the pair is *dangerous* when neither holds (ad-rss
   ``isDangerous``).
2. The proper response of ad-rss (``RssNonIntersectionConstellationChecker`` and
   ``RssResponseResolving``, RSS paper Def. 10): the dimension that was still safe at
   the last non-dangerous step decides. Lateral response: the ego brakes laterally
   away from O with at least α_lat,brake,min (while moving towards O: a_y ≤
   −α_lat,brake,min; once moving away: −α_lat,accel,max ≤ a_y ≤ 0). Longitudinal
   response, only where O is in front of the ego: a_x ≤ −α_lon,brake,min (the ego
   behind F has none: F is responsible). Both apply when both were safe before; a
   pair that is dangerous from its first step while laterally overlapping is treated
   as longitudinally safe before (ad-rss does the same).
   The own-lane leader P, where the state has one, is a third pair (its lane
   centre 0; the lateral response then points away from P's lane; responses away
   from both sides at once hold a_y = 0).
3. Otherwise the nominal action, clipped to RSS's absolute ranges
   a_x ∈ [−α_lon,brake,max, α_lon,accel,max], |a_y| ≤ α_lat,accel,max.

So the ego proceeds laterally only while each pair is longitudinally or laterally
safe, which is RSS's lane-change rule; it guarantees no collision *for which the ego
is responsible* under RSS's assumptions on the others (they respond properly too):
an aggressive F that does not brake can still hit it.
"""

from __future__ import annotations

import numpy as np

from safin.config import Physics
from safin.safety.rss import (
    RSSParams,
    is_safe,
    rss_params,
    safe_lateral_distance,
    safe_longitudinal_distance,
)
from safin.sim.state import Observation
from safin.types import BoolB, FloatB, Planner, PlanStep

__all__ = ["RESPONSE_LAT", "RESPONSE_LON", "RSSPlanner", "rss_pair_state"]

RESPONSE_LAT = 1
"""Bit of ``info["rss_response"]``: a lateral proper response applies."""
RESPONSE_LON = 2
"""Bit of ``info["rss_response"]``: a longitudinal proper response applies."""


def rss_pair_state(
    x: FloatB,
    y: FloatB,
    vx: FloatB,
    vy: FloatB,
    xo: FloatB,
    vxo: FloatB,
    yo: float,
    phys: Physics,
    p: RSSParams,
) -> tuple[BoolB, BoolB, BoolB]:
    """RSS state of the pair (E, O), O driving along the lane centre y = ``yo``.

    Returns:
        (lon_safe, lat_safe, o_in_front), each (B,): the longitudinal and lateral
        checks (gap strictly above the safe distance; a longitudinal overlap is a gap
        of 0, a lateral overlap is never safe) and whether O is ahead of E.
    """
    front = xo > x  # (B,) O ahead of E
    v_follow = np.where(front, vx, vxo)
    v_lead = np.where(front, vxo, vx)
    gap = np.maximum(np.abs(xo - x) - phys.l_v, 0.0)  # (B,) bumper gap [m]
    lon_safe = is_safe(gap, safe_longitudinal_distance(v_follow, v_lead, p))
    # RSS's lateral frame points from the left object to the right one: towards O
    # while E is on O's lower-y side, else towards E; E's speed along it is +v_y.
    below = y <= yo
    zero = np.zeros_like(vy)
    v_left = np.where(below, vy, zero)
    v_right = np.where(below, zero, vy)
    lat_gap = np.abs(yo - y) - phys.w_v  # (B,) gap between the sides [m]
    lat_safe = (lat_gap > 0) & is_safe(
        lat_gap, safe_lateral_distance(v_left, v_right, p)
    )
    return lon_safe, lat_safe, front


class RSSPlanner:
    """A planner under RSS (module docstring); itself a :class:`~safin.types.Planner`.

    Args:
        inner: The nominal planner (``nn`` for the ``rss`` planner).
        phys: Physical constants (geometry, and the RSS mapping of
            :func:`~safin.safety.rss.rss_params`).
        dt: Step [s] (RSS's response time unless ``phys`` defines a latency).
        params: RSS parameters replacing the mapping.

    ``info["rss_response"]`` (int8) is 0 (safe), or a sum of :data:`RESPONSE_LAT`
    and :data:`RESPONSE_LON`; ``info["rss_dangerous"]`` (int8) is 1 where some pair
    was dangerous.
    """

    def __init__(
        self,
        inner: Planner,
        phys: Physics,
        dt: float = 0.1,
        params: RSSParams | None = None,
    ) -> None:
        self.inner = inner
        self.phys = phys
        self.dt = dt
        self.params = params or rss_params(phys, dt)
        self.reset(0)

    def reset(self, batch: int) -> None:
        """Forget the pairs' last safe states; reset the nominal planner."""
        self._batch = batch
        # per pair (L, F): was it longitudinally / laterally safe at the last
        # non-dangerous step; `seen` false until the pair's first step
        self._seen = np.zeros((3, batch), bool)
        self._lon = np.zeros((3, batch), bool)
        self._lat = np.zeros((3, batch), bool)
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            reset(batch)

    def reset_rows(self, rows: np.ndarray, batch: int) -> None:
        """New episodes in ``rows`` of a batch of ``batch`` (the gymnasium shield)."""
        if self._batch != batch or rows.size == batch:
            self.reset(batch)
            return
        self._seen[:, rows] = False
        self._lon[:, rows] = False
        self._lat[:, rows] = False

    def __call__(self, obs: Observation) -> PlanStep:
        """Nominal action where every pair is RSS-safe, else RSS's proper response."""
        s, phys, p = obs.state, self.phys, self.params
        if self._batch != s.batch:
            self.reset(s.batch)
        out = self.inner(obs)
        if isinstance(out, PlanStep):
            ax0, ay0 = np.asarray(out.ax, float), np.asarray(out.ay, float)
        else:
            ax0 = np.broadcast_to(np.asarray(out[0], float), (s.batch,))
            ay0 = np.broadcast_to(np.asarray(out[1], float), (s.batch,))
        lon_resp = np.zeros(s.batch, bool)
        lat_up = np.zeros(s.batch, bool)  # a lateral response away from a pair above
        lat_down = np.zeros(s.batch, bool)  # ... and from a pair below (P's lane)
        danger_any = np.zeros(s.batch, bool)
        pairs: list[tuple[FloatB, FloatB, float, BoolB | None]] = [
            (s.xl, s.vxl, phys.w_l, None),
            (s.xf, s.vxf, phys.w_l, None),
        ]
        if s.xp is not None and s.vxp is not None:
            # the own-lane leader P (lane centre 0) is a third pair where present
            has = s.has_p if s.has_p is not None else np.ones(s.batch, bool)
            pairs.append((s.xp, s.vxp, 0.0, has))
        for i, (xo, vxo, yo, present) in enumerate(pairs):
            lon_ok, lat_ok, front = rss_pair_state(
                s.x, s.y, s.vx, s.vy, xo, vxo, yo, phys, p
            )
            danger = ~lon_ok & ~lat_ok
            if present is not None:
                danger &= present
            first = ~self._seen[i]
            overlap = np.abs(yo - s.y) < phys.w_v
            # memory of the last non-dangerous step (Def. 10 of the RSS paper)
            mem_lon = np.where(danger, np.where(first, overlap, self._lon[i]), lon_ok)
            mem_lat = np.where(danger, np.where(first, False, self._lat[i]), lat_ok)
            self._lon[i], self._lat[i] = mem_lon, mem_lat
            self._seen[i] = True
            only_lat = mem_lat & ~mem_lon  # lateral was the last safe: lateral resp.
            only_lon = mem_lon & ~mem_lat
            lat = danger & ~only_lon
            # away from the pair's lane, towards the other one (L and F: the target
            # lane above; P: the own lane below), as before P existed
            if yo > 0:
                lat_up |= lat
            else:
                lat_down |= lat
            lon_resp |= danger & ~only_lat & front
            danger_any |= danger
        ax = np.clip(ax0, -p.lon_brake_max, p.lon_accel_max)
        ax = np.where(lon_resp, np.minimum(ax, -p.lon_brake_min), ax)
        ay = np.clip(ay0, -p.lat_accel_max, p.lat_accel_max)
        # away from a pair above: brake with brake_min while moving towards it, then
        # do not accelerate towards it; the mirror image for a pair below
        up_ay = np.where(
            s.vy > 0, -p.lat_brake_min, np.clip(ay0, -p.lat_accel_max, 0.0)
        )
        down_ay = np.where(
            s.vy < 0, p.lat_brake_min, np.clip(ay0, 0.0, p.lat_accel_max)
        )
        ay = np.where(lat_up & lat_down, 0.0, np.where(lat_up, up_ay, ay))
        ay = np.where(lat_down & ~lat_up, down_ay, ay)
        lat_resp = lat_up | lat_down
        code = lat_resp * RESPONSE_LAT + lon_resp * RESPONSE_LON
        info = {
            "rss_response": code.astype(np.int8),
            "rss_dangerous": danger_any.astype(np.int8),
        }
        return PlanStep(ax=ax, ay=ay, info=info)
