"""highway-env's frames and actions in safin's terms (see :mod:`safin.integrations.highway_env`).

:class:`HighwayBridge` converts between safin's (a_x, a_y) in the road frame and
highway-env's (acceleration, steering) of its kinematic bicycle, by the inversion at
the slip-free rear axle that :mod:`safin.integrations.highway_env`'s docstring derives;
:class:`LanePair` is the frame of one lane change (x, y measured on the original lane).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["HighwayBridge", "LanePair", "lane_pair"]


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
    return LanePair(tuple(origin), tuple(target), lo, 1.0 if r > 0 else -1.0, abs(r))
