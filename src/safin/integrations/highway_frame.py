"""highway-env in safin's terms: constants, frames and actions (see :mod:`safin.integrations.highway_env`).

:func:`highway_physics` and :func:`shield_physics` are the constants the shield's
supervisor assumes (the latter from the measured :data:`MODEL_MISMATCH`);
:class:`HighwayBridge` converts between safin's (a_x, a_y) in the road frame and
highway-env's (acceleration, steering) of its kinematic bicycle, by the inversion at
the slip-free rear axle that :mod:`safin.integrations.highway_env`'s docstring derives;
:class:`LanePair` is the frame of one lane change (x, y measured on the original lane).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from safin.config import Physics

__all__ = [
    "DISCRETE_MISMATCH",
    "MODEL_MISMATCH",
    "HighwayBridge",
    "LanePair",
    "discrete_shield_physics",
    "highway_physics",
    "lane_pair",
    "lateral_margin",
    "mismatch_physics",
    "shield_physics",
]


MODEL_MISMATCH = {"err_x": 0.1, "err_v": 0.1, "err_y": 0.15, "heading": 0.51}
"""The continuous shield's model mismatch, measured (``examples/highway_mismatch.py``).

Over 40 shielded episodes of the example's two agents (2,696 steps), one step after an
action the ego's state was at most 0.060 m (p_x) and 0.042 m/s (v_x) from safin's
point mass integrated from the step before (the bicycle's heading coupling and the
centre leading the slip-free rear axle), and its heading reached 0.51 rad (the random
agent; 0.26 rad the aggressive one). That was under the earlier shield (p_m + 1 m, the
plain supervisor); under this one the same command gives 2,702 steps, at most 0.060 m,
0.038 m/s and 0.48 rad. They enter the supervisor as:

* ``err_y`` (the largest lateral one-step error measured under this shield, 0.140 m
  over 2,702 steps, rounded up) and ``heading`` size the width margin
  (:func:`lateral_margin`: 0.62 m a side, replacing the hand-tuned 0.5 m);
* ``err_x``, ``err_v`` (about twice the largest measured): in the gaps that the
  analysis checks, an error of E's own predicted state is an error of L's and F's
  relative position and speed, which the robust supervisor's error bounds cover
  (docs/method.md §5.9). The latency is 0: highway-env applies a continuous action at
  once and holds it for the policy period (0.1 s at ``policy_frequency`` 10);
* ``heading``: highway-env collides rotated rectangles, and a box turned by ψ reaches
  (w/2)|sin ψ| further along the road, so two vehicles need
  p_m = l + w·sin(ψ_max) (:func:`shield_physics`: 0.98 m for w = 2 m; the earlier
  hand-tuned +1 m was this, unexplained). In the example's 300 episodes per agent
  the error bounds alone (p_m = l) were collision-free too; the term stays because
  the geometry needs it, not because those episodes showed it."""


DISCRETE_MISMATCH = {"err_y": 0.0, "heading": 0.47}
"""The discrete shield's model mismatch, measured (``examples/highway_mismatch.py
--action discrete``).

The discrete vetting predicts the ego by running a copy of highway-env's own vehicle
and controller under each meta-action (:func:`~safin.integrations.highway_meta.predict_meta`),
so its predicted positions are highway-env's: over 60 unshielded episodes of each of
the example's agents (1,661 control steps) the ego ended every step exactly where it
was predicted (0.0 m), hence ``err_y`` = 0 and no error bounds. What remains is the
rotated box: along the predicted sub-steps the ego's heading relative to its lane
reached 0.465 rad (the random agent, which chains lane changes; 0.237 rad the
aggressive one), rounded up to 0.47 rad. It sizes both margins as for the
continuous shield (:func:`discrete_shield_physics`): p_m = l + w·sin(ψ_max) = l +
0.91 m and a width margin of 0.51 m a side, where the discrete shield had the
hand-tuned +1 m and 0.5 m."""


def highway_physics(
    lane_width: float = 4.0,
    vehicle_length: float = 5.0,
    vehicle_width: float = 2.0,
    *,
    lateral_margin: float = 0.5,
    longitudinal_margin: float = 1.0,
    err_x: float = 0.0,
    err_v: float = 0.0,
    base: Physics | None = None,
) -> Physics:
    """Constants the supervisor assumes on highway-env (module docstring).

    Args:
        lane_width: highway-env's lane width (``StraightLane.DEFAULT_WIDTH`` = 4 m).
        vehicle_length: ``Vehicle.LENGTH`` [m].
        vehicle_width: ``Vehicle.WIDTH`` [m].
        lateral_margin: Added to each side of the ego's width [m].
        longitudinal_margin: Added to the minimum centre gap p_m = length [m].
        err_x: Perception-error bound on L's and F's positions [m]; with it (or
            ``err_v``) the shield runs the robust supervisor (docs/method.md §5.9).
        err_v: The same on their speeds [m/s].
        base: The other constants (accelerations, a_y limits); the defaults of docs/method.md §1 if None.

    Raises:
        ValueError: Inflated width not below the lane width, or negative margins.
    """
    if lateral_margin < 0 or longitudinal_margin < 0 or err_x < 0 or err_v < 0:
        raise ValueError("margins: must be >= 0")
    w_v = vehicle_width + 2 * lateral_margin
    if w_v >= lane_width:
        raise ValueError(
            f"lateral_margin: inflated width {w_v:g} m must be below the lane width {lane_width:g} m"
        )
    return dataclasses.replace(
        base or Physics(),
        w_l=lane_width,
        w_v=w_v,
        l_v=vehicle_length,
        p_m=vehicle_length + longitudinal_margin,
        err_x=err_x,
        err_v=err_v,
    )


def lateral_margin(
    vehicle_length: float, vehicle_width: float, heading: float, err_y: float
) -> float:
    """Per-side width margin [m] that covers a tilted ego and its lateral mismatch.

    The analysis tests lateral overlap of two vehicles as |p_y − y_O| < w_v (each
    taken as w_v wide); highway-env's ego turned by ψ reaches (w/2) cos ψ + (l/2)|sin ψ|
    from its centre across the road, and its centre is up to ``err_y`` from safin's
    point mass one step after an action. Covering both against an untilted other
    vehicle (w/2) needs w_v = w + 2m >= (w/2) cos ψ + (l/2)|sin ψ| + w/2 + err_y:

        m = ((l/2) sin ψ_max − (w/2)(1 − cos ψ_max) + err_y) / 2

    (0.62 m for highway-env's 5 x 2 m vehicles at the measured ψ_max = 0.51 rad and
    err_y = 0.15 m; the earlier hand-tuned value was 0.5 m).
    """
    s, c = math.sin(abs(heading)), math.cos(heading)
    return 0.5 * (0.5 * vehicle_length * s - 0.5 * vehicle_width * (1.0 - c) + err_y)


def mismatch_physics(
    mismatch: Mapping[str, float],
    vehicle_length: float = 5.0,
    vehicle_width: float = 2.0,
    lane_width: float = 4.0,
) -> Physics:
    """The shield's constants from a measured model mismatch.

    p_m = l + w·sin(ψ_max) (rotated boxes), the width margin of :func:`lateral_margin`
    (the tilted box and the lateral mismatch ``err_y``), and the error bounds
    ``err_x``, ``err_v`` where the mismatch has them (0 otherwise).
    """
    m = mismatch
    return highway_physics(
        lane_width,
        vehicle_length,
        vehicle_width,
        lateral_margin=lateral_margin(
            vehicle_length, vehicle_width, m["heading"], m["err_y"]
        ),
        longitudinal_margin=vehicle_width * math.sin(m["heading"]),
        err_x=m.get("err_x", 0.0),
        err_v=m.get("err_v", 0.0),
    )


def shield_physics(
    vehicle_length: float = 5.0, vehicle_width: float = 2.0, lane_width: float = 4.0
) -> Physics:
    """The continuous shield's constants, :func:`mismatch_physics` of :data:`MODEL_MISMATCH`.

    err_x, err_v from the one-step mismatch, so the robust supervisor runs.
    """
    return mismatch_physics(MODEL_MISMATCH, vehicle_length, vehicle_width, lane_width)


def discrete_shield_physics(
    vehicle_length: float = 5.0, vehicle_width: float = 2.0, lane_width: float = 4.0
) -> Physics:
    """The discrete shield's constants, :func:`mismatch_physics` of :data:`DISCRETE_MISMATCH`.

    No error bounds: the vetting's prediction is highway-env's own; err_y = 0.
    """
    return mismatch_physics(
        DISCRETE_MISMATCH, vehicle_length, vehicle_width, lane_width
    )


@dataclass(frozen=True, slots=True)
class HighwayBridge:
    """Frame and action conversions between highway-env and safin (highway_env docstring).

    Attributes:
        length: Vehicle length l [m] (the bicycle's wheelbase, l/2 each side).
        accel_range: highway-env's acceleration range [m/s^2].
        steer_range: highway-env's steering range [rad].
    """

    length: float = 5.0
    accel_range: tuple[float, float] = (-6.0, 4.0)
    steer_range: tuple[float, float] = (-math.pi / 4, math.pi / 4)

    def to_highway(
        self, ax: float, ay: float, v: float, psi: float
    ) -> tuple[float, float]:
        """(a_x, a_y) in the road frame → (acceleration, steering δ), unclipped.

        Args:
            ax: Longitudinal acceleration [m/s^2].
            ay: Lateral acceleration [m/s^2], in the frame ``psi`` is measured in
                (the mirror y → −y flips ψ and δ alike).
            v: Speed [m/s].
            psi: Heading relative to the road [rad].
        """
        c = max(math.cos(psi), 1e-3)
        a = ax / c
        v2 = max(v * v, 1.0)  # at a standstill a_y is not reachable: bounded δ
        arg = self.length * (ay - a * math.sin(psi)) / (v2 * c)
        beta = 0.5 * math.asin(min(1.0, max(-1.0, arg)))
        return a, math.atan(2.0 * math.tan(beta))

    def from_highway(
        self, a: float, delta: float, v: float, psi: float
    ) -> tuple[float, float]:
        """(acceleration, steering δ) → (a_x, a_y) in the road frame (forward model)."""
        beta = math.atan(0.5 * math.tan(delta))
        ay = (v * v / self.length) * math.sin(2 * beta) * math.cos(psi) + a * math.cos(
            beta
        ) * math.sin(psi)
        return a * math.cos(psi), ay

    def normalize(self, a: float, delta: float) -> np.ndarray:
        """(acceleration, steering) → highway-env's [−1, 1]² action (clipped)."""
        lo_a, hi_a = self.accel_range
        lo_d, hi_d = self.steer_range
        na = 2 * (a - lo_a) / (hi_a - lo_a) - 1
        nd = 2 * (delta - lo_d) / (hi_d - lo_d) - 1
        return np.clip(np.array([na, nd], dtype=np.float32), -1.0, 1.0)

    def denormalize(self, action: np.ndarray) -> tuple[float, float]:
        """highway-env's [−1, 1]² action → (acceleration, steering)."""
        u = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        lo_a, hi_a = self.accel_range
        lo_d, hi_d = self.steer_range
        return lo_a + (u[0] + 1) * 0.5 * (hi_a - lo_a), lo_d + (u[1] + 1) * 0.5 * (
            hi_d - lo_d
        )


@dataclass(frozen=True, slots=True)
class LanePair:
    """The frame of one lane change: safin's x, y measured on the original lane.

    Attributes:
        origin: highway-env lane index of the original lane.
        target: Lane index of the target lane (adjacent to ``origin``).
        lane: The original lane object (its ``local_coordinates``).
        sign: +1 / −1: safin's y is ``sign`` times the lane's lateral coordinate.
        w_l: Distance between the two lane centres [m].
    """

    origin: tuple[Any, Any, int]
    target: tuple[Any, Any, int]
    lane: Any
    sign: float
    w_l: float

    def coords(
        self, position: np.ndarray, heading: float, speed: float
    ) -> tuple[float, float, float, float]:
        """(x, y, v_x, v_y) in safin's frame of a vehicle centre (highway_env docstring)."""
        s, r = self.lane.local_coordinates(position)
        psi = heading - self.lane.heading_at(s)
        return (
            float(s),
            self.sign * float(r),
            speed * math.cos(psi),
            self.sign * speed * math.sin(psi),
        )


def lane_pair(
    net: Any, origin: tuple[Any, Any, int], target: tuple[Any, Any, int]
) -> LanePair:
    """The :class:`LanePair` of a change from ``origin`` to ``target`` on ``net``."""
    lo, lt = net.get_lane(origin), net.get_lane(target)
    r = float(lo.local_coordinates(lt.position(0.0, 0.0))[1])
    o = (origin[0], origin[1], int(origin[2]))
    g = (target[0], target[1], int(target[2]))
    return LanePair(o, g, lo, 1.0 if r > 0 else -1.0, abs(r))
