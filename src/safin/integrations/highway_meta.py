"""Vetting highway-env's discrete meta-actions with the SafIn analysis.

highway-env's default action is ``DiscreteMetaAction``: LANE_LEFT, IDLE, LANE_RIGHT,
FASTER, SLOWER. Each sets a target lane or a target speed for highway-env's own
controller (a proportional lateral-position / heading controller and a
proportional speed controller, ``ControlledVehicle``), which then drives for one
control period T = 1 / ``policy_frequency`` (1 s by default) in sub-steps of
h = 1 / ``simulation_frequency``. The agent cannot intervene inside the period: T is
a latency of the shield. So a meta-action is judged on the whole period:

1. **predict** (:func:`predict_meta`): the ego's motion under the meta-action over
   T, by running a copy of the ego vehicle with highway-env's own ``act`` / ``step``
   on the road (the other vehicles are not moved), sub-step by sub-step;
2. **check** (:func:`period_safe`): in safin's frame of the lane change it belongs
   to (the original lane and the lane the ego moves towards), with L braking at
   a_x_d and F at its mode's worst case from now on (docs/method.md §5.2), the worst-case gaps
   must stay >= p_m + tol in every sub-step in which the ego overlaps the target
   lane (:func:`~safin.safety.evasion.step_min_gap`, the ego holding each sub-step's
   mean accelerations), and at the end of the period a safe evasion must exist
   (:func:`~safin.safety.evasion.safe_evasion`): at the next decision the ego can
   still return;
3. **replace** an unsafe meta-action by the safe one whose predicted motion is
   nearest to it (:func:`nearest_safe`): the distance of the predicted end states,
   |Δp_y| / w_l + |Δv_x| / 5 m/s. When none is safe, the one with the largest
   worst-case gap margin over the period (in practice: back towards the original
   lane, slower).

A meta-action that keeps the ego inside its lane (no target lane) has no lane
change for SafIn to check; it is checked against the leader in the ego's own lane
with the same worst case instead (:func:`own_lane_safe`: the L half of the analysis,
the ego braking at a_x_d behind an L braking at a_x_d), so that FASTER / IDLE do not
drive into it. A follower in the ego's own lane is that follower's business, as in
the paper.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safin.config import Physics
from safin.safety.evasion import predict_worst, safe_evasion, step_min_gap
from safin.sim.state import TrafficState

__all__ = [
    "MetaPrediction",
    "nearest_safe",
    "own_lane_safe",
    "period_safe",
    "predict_meta",
]

SPEED_SCALE = 5.0
"""[m/s] speed difference counted like one lane width in :func:`nearest_safe`
(highway-env's default target speeds are 5 m/s apart)."""


@dataclass(frozen=True, slots=True)
class MetaPrediction:
    """The ego's predicted motion over one control period under a meta-action.

    Attributes:
        label: The meta-action (``"LANE_LEFT"``, ...).
        target_lane: highway-env's target lane index after the action.
        position: (n + 1, 2) centre positions at the sub-steps [m].
        heading: (n + 1,) headings [rad].
        speed: (n + 1,) speeds [m/s].
    """

    label: str
    target_lane: tuple[Any, Any, int]
    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray


def predict_meta(ego: Any, label: str, n: int, h: float) -> MetaPrediction:
    """Run a copy of highway-env's ego under ``label`` for ``n`` sub-steps of ``h``.

    The same calls as highway-env's ``AbstractEnv._simulate``: the meta-action at
    the first sub-step, then the controller (``act()``) and the kinematic bicycle
    (``step(h)``) at every one. The real ego and the road are not changed.

    Args:
        ego: highway-env's controlled vehicle (an ``MDPVehicle``).
        label: Meta-action label.
        n: Sub-steps per control period.
        h: Sub-step [s].
    """
    v = copy.copy(ego)
    v.position = np.array(ego.position, dtype=np.float64)
    v.action = dict(ego.action)
    v.history = copy.copy(getattr(ego, "history", None))
    pos = [v.position.copy()]
    head = [float(v.heading)]
    spd = [float(v.speed)]
    target = None
    for k in range(n):
        if k == 0:
            v.act(label)
            target = tuple(v.target_lane_index)
        v.act()
        v.step(h)
        pos.append(np.array(v.position, dtype=np.float64))
        head.append(float(v.heading))
        spd.append(float(v.speed))
    assert target is not None
    return MetaPrediction(
        label=label,
        target_lane=target,
        position=np.array(pos),
        heading=np.array(head),
        speed=np.array(spd),
    )


def period_safe(
    ego_xy: np.ndarray,
    lead: tuple[float, float],
    follow: tuple[float, float],
    aggressive: bool,
    h: float,
    phys: Physics,
) -> tuple[bool, float]:
    """Whether a predicted period is safe in safin's frame (module docstring, step 2).

    Args:
        ego_xy: (n + 1, 4) the ego's predicted (p_x, p_y, v_x, v_y) at the sub-steps,
            in safin's frame of the lane change [m, m/s].
        lead: L's (p_x, v_x) now.
        follow: F's (p_x, v_x) now.
        aggressive: Treat F as aggressive.
        h: Sub-step [s].
        phys: Constants.

    Returns:
        (safe, margin): the verdict and the smallest worst-case gap − p_m over the
        sub-steps in which the ego overlaps the target lane [m] (+inf if it never
        does).
    """
    e = np.asarray(ego_xy, dtype=np.float64)
    n = e.shape[0] - 1
    xl, vxl, xf, vxf = [lead[0]], [lead[1]], [follow[0]], [follow[1]]
    for _ in range(n):  # L braking at D, F at its worst case, sub-step by sub-step
        s = TrafficState.from_arrays(x=0.0, y=0.0, vx=0.0, vy=0.0, xl=xl[-1],
                                     vxl=vxl[-1], xf=xf[-1], vxf=vxf[-1])  # fmt: skip
        p = predict_worst(s, np.zeros(1), np.zeros(1), np.array([aggressive]), h, phys)
        xl.append(float(p.xl[0]))
        vxl.append(float(p.vxl[0]))
        xf.append(float(p.xf[0]))
        vxf.append(float(p.vxf[0]))
    states = TrafficState(
        x=e[:, 0].copy(), y=e[:, 1].copy(), vx=np.maximum(e[:, 2], 0.0),
        vy=e[:, 3].copy(), xl=np.array(xl), vxl=np.array(vxl), xf=np.array(xf),
        vxf=np.array(vxf),
    )  # fmt: skip
    ax = np.diff(e[:, 2]) / h
    ay = np.diff(e[:, 3]) / h
    head = states.take(np.arange(n))
    margins = step_min_gap(head, ax, ay, np.full(n, aggressive), h, phys)
    margin = float(np.min(margins)) if n else math.inf
    end = states.take(np.array([n]))
    ok = margin >= phys.tol and bool(safe_evasion(end, aggressive, phys).safe[0])
    return ok, margin


def own_lane_safe(
    ego_x: np.ndarray,
    lead: tuple[float, float] | None,
    h: float,
    phys: Physics,
) -> tuple[bool, float]:
    """Whether a predicted in-lane period is safe behind the own-lane leader.

    L brakes at a_x_d from now on (its worst case, docs/method.md §5.2). Over the period the
    gap must stay >= p_m + tol (checked inside every sub-step by
    :func:`~safin.safety.evasion.step_min_gap` with the ego fully in L's lane), and
    at its end the ego, braking at a_x_d as well, must stop behind L: with gap g,
    speeds v and v_l (the analysis' L constraint with both braking at D)

        g + (v_l² − v²) / (2 a_x_d) >= p_m + tol    (when v > v_l).

    Args:
        ego_x: (n + 1, 2) the ego's predicted (p_x, v_x) at the sub-steps [m, m/s],
            p_x along the leader's lane.
        lead: L's (p_x, v_x) now, or None when the lane ahead is empty.
        h: Sub-step [s].
        phys: Constants.

    Returns:
        (safe, margin): the verdict and the smallest worst-case gap − p_m [m].
    """
    if lead is None:
        return True, math.inf
    e = np.asarray(ego_x, dtype=np.float64)
    n = e.shape[0] - 1
    far = e[:, 0] - 1e4  # no follower in this check
    xl, vxl = [lead[0]], [lead[1]]
    for _ in range(n):
        s = TrafficState.from_arrays(x=0.0, y=0.0, vx=0.0, vy=0.0, xl=xl[-1],
                                     vxl=vxl[-1], xf=-1e4, vxf=0.0)  # fmt: skip
        p = predict_worst(s, np.zeros(1), np.zeros(1), np.array([False]), h, phys)
        xl.append(float(p.xl[0]))
        vxl.append(float(p.vxl[0]))
    vx = np.maximum(e[:, 1], 0.0)
    states = TrafficState(
        x=e[:, 0].copy(), y=np.full(n + 1, phys.w_l), vx=vx, vy=np.zeros(n + 1),
        xl=np.array(xl), vxl=np.array(vxl), xf=far, vxf=np.zeros(n + 1),
    )  # fmt: skip
    ax = np.diff(vx) / h
    margins = step_min_gap(states.take(np.arange(n)), ax, np.zeros(n),
                           np.zeros(n, dtype=bool), h, phys)  # fmt: skip
    margin = float(np.min(margins)) if n else math.inf
    g, v, v_l = xl[-1] - e[-1, 0], float(vx[-1]), vxl[-1]
    stop = g + (v_l * v_l - v * v) / (2.0 * phys.a_x_d) if v > v_l else g
    margin = min(margin, stop - phys.p_m)
    return margin >= phys.tol, margin


def nearest_safe(
    proposed: int,
    safe: Mapping[int, bool],
    end_state: Mapping[int, tuple[float, float]],
    margin: Mapping[int, float],
    w_l: float,
    order: Sequence[int],
) -> int:
    """The replacement of an unsafe meta-action (module docstring, step 3).

    Args:
        proposed: The agent's action index.
        safe: Verdict of each candidate.
        end_state: Each candidate's predicted (p_y, v_x) at the end of the period, in
            one common frame [m, m/s].
        margin: Each candidate's smallest worst-case gap − p_m [m].
        w_l: Lane width [m].
        order: Candidates in a fixed order (ties go to the earlier one).

    Returns:
        ``proposed`` if it is safe, else the nearest safe candidate, else the one
        with the largest margin.
    """
    if safe[proposed]:
        return proposed
    y0, v0 = end_state[proposed]

    def dist(c: int) -> float:
        y, v = end_state[c]
        return abs(y - y0) / w_l + abs(v - v0) / SPEED_SCALE

    ok = [c for c in order if safe[c]]
    if ok:
        return min(ok, key=dist)
    return max(order, key=lambda c: margin[c])
