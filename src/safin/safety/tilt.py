"""E's body tilt: how far a box drawn along E's velocity reaches beyond its width.

The paper's ego is a point mass with independent a_x and a_y, and its occupancy
checks (p_y against y_s = (w_l − w_v)/2, docs/method.md §6) treat its body as a
box aligned with the road. A world that draws E's body along its velocity (the
real-world replay, :mod:`safin.experiments.realworld.sim`) turns the box by the
heading

    ψ = atan2(v_y, max(v_x, v_0)),   v_0 = :data:`HEADING_SPEED_FLOOR`,

(:func:`ego_heading`; the floor v_0 keeps a nearly stopped E from lying across
the road). A box of length l and width w at heading ψ reaches

    h(ψ) = (w/2)|cos ψ| + (l/2)|sin ψ|

either side of its centre line, so it reaches beyond the aligned box by

    δ(ψ) = h(ψ) − w/2 = (l/2)|sin ψ| − (w/2)(1 − |cos ψ|)   (Eq. 'tilt reach').

δ is tiny at highway speed (v_x = 20 m/s, v_y = 0.5 m/s: 6 cm for a 5 m car) and
large near standstill, where the point mass may still move sideways (v_x = 0.6
m/s, v_y = 0.3 m/s: ψ = 0.29 rad, δ = 0.71 m). The supervisor uses δ as a guard
(docs/method.md §6.10, :class:`~safin.safety.supervisor.Supervisor`): a proceed or
hesitate candidate must also be safe from a state δ higher, δ the larger of the
tilts at the start and at the end of the step. It is a guard, not part of the
proof: the evasion that follows is still the point mass's.
"""

from __future__ import annotations

import math

import numpy as np

from safin.types import FloatB

__all__ = [
    "HEADING_SPEED_FLOOR",
    "ego_heading",
    "tilt_reach",
    "tilt_reach_scalar",
]

HEADING_SPEED_FLOOR = 1.0
"""Longitudinal speed [m/s] below which E's heading is taken at this speed instead.

E is the paper's point mass with independent a_x and a_y; its box is drawn along its
velocity, ψ = atan2(v_y, v_x). Near standstill that is not a car's heading (a car
cannot move sideways while stopped: with the former floor of 1e-3 m/s a stopped E
with v_y = 0.09 m/s lay across the road at −1.56 rad and reached the next lane), so
ψ = atan2(v_y, max(v_x, 1 m/s)): exactly the velocity's direction at 1 m/s and above."""


def ego_heading(vx: FloatB, vy: FloatB) -> FloatB:
    """(B,) E's heading ψ = atan2(v_y, max(v_x, :data:`HEADING_SPEED_FLOOR`)) [rad]."""
    vx = np.asarray(vx, dtype=np.float64)
    vy = np.asarray(vy, dtype=np.float64)
    return np.asarray(np.arctan2(vy, np.maximum(vx, HEADING_SPEED_FLOOR)))


def tilt_reach(vx: FloatB, vy: FloatB, length: float, width: float) -> FloatB:
    """(B,) δ [m]: how far E's tilted body reaches beyond its width (Eq. 'tilt reach').

    δ = (l/2)|sin ψ| − (w/2)(1 − |cos ψ|) at ψ = :func:`ego_heading`; >= 0 whenever
    l >= w. :func:`tilt_reach_scalar` is the scalar reference.

    Args:
        vx: (B,) longitudinal speeds [m/s].
        vy: (B,) lateral speeds [m/s].
        length: E's body length l [m].
        width: E's body width w [m].
    """
    psi = ego_heading(vx, vy)
    return np.asarray(
        0.5 * length * np.abs(np.sin(psi)) - 0.5 * width * (1.0 - np.abs(np.cos(psi)))
    )


def tilt_reach_scalar(vx: float, vy: float, length: float, width: float) -> float:
    """Scalar reference of :func:`tilt_reach`: the highest corner of the turned box.

    Turns the four corners (±l/2, ±w/2) by ψ and returns the largest lateral
    coordinate less w/2.
    """
    psi = math.atan2(vy, max(vx, HEADING_SPEED_FLOOR))
    c, s = math.cos(psi), math.sin(psi)
    top = max(
        sx * 0.5 * length * s + sy * 0.5 * width * c
        for sx in (-1.0, 1.0)
        for sy in (-1.0, 1.0)
    )
    return top - 0.5 * width
