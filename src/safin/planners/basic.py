"""Simple reference planners: lane keeping and a traffic-blind feedback lane change."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from safin.config import Physics
from safin.sim.state import Observation
from safin.types import FloatB

__all__ = ["FeedbackLaneChange", "LaneKeep"]


@dataclass(frozen=True, slots=True)
class LaneKeep:
    """Keep the original lane at constant speed: a_x = 0, a_y a PD pull to y = 0.

    Attributes:
        k_p: Lateral position gain [1/s^2].
        k_d: Lateral speed gain [1/s].
        a_y_max: Lateral acceleration bound [m/s^2].
    """

    k_p: float = 1.0  # [1/s^2]
    k_d: float = 2.0  # [1/s]
    a_y_max: float = 1.0  # [m/s^2]

    def __call__(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """(a_x, a_y) = (0, clip(−k_p·y − k_d·v_y)) for every scenario."""
        s = obs.state
        ay = np.clip(-self.k_p * s.y - self.k_d * s.vy, -self.a_y_max, self.a_y_max)
        return np.zeros(s.batch), ay


@dataclass(frozen=True, slots=True)
class FeedbackLaneChange:
    """A time-optimal-ish lateral move to the target lane with no regard for traffic.

    Laterally: bang-bang towards y = w_l (brake when the stopping distance at a_y_max
    reaches the remaining distance). Longitudinally: match L's speed. It is the kind of
    unsafe nominal planner that the supervisor is meant to sit under.

    Attributes:
        phys: Constants (w_l, a_y_plan).
        k_v: Speed-matching gain [1/s].
    """

    phys: Physics = field(default_factory=Physics)
    k_v: float = 0.5  # [1/s]

    def __call__(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """(a_x, a_y) of the feedback law."""
        s, p = obs.state, self.phys
        a = p.a_y_plan
        rem = p.w_l - s.y  # (B,) remaining lateral distance [m]
        stop = s.vy * np.abs(s.vy) / (2 * a)  # (B,) signed stopping distance [m]
        ay = np.where(
            rem - stop > 1e-3, a, np.where(rem - stop < -1e-3, -a, -s.vy / 0.1)
        )
        ay = np.clip(ay, -a, a)
        ax = np.clip(self.k_v * (s.vxl - s.vx), -p.a_x_d, p.a_x_a)
        return ax, ay
