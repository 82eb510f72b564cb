"""Exact zero-order-hold integration of point-mass vehicles (docs/method.md §2.1, 2.2).

Every vehicle is a double integrator per axis. Over a step of length dt with constant
acceleration a, p ← p + v·dt + a·dt²/2 and v ← v + a·dt, except that a longitudinal
speed never goes below zero: a braking vehicle stops inside the step and stays stopped.
"""

from __future__ import annotations

import numpy as np

from safin.types import EgoCommand, FloatB

__all__ = ["hold_command", "integrate", "integrate_clipped", "integrate_command"]


def integrate(
    p: FloatB, v: FloatB, a: FloatB, dt: float | FloatB
) -> tuple[FloatB, FloatB]:
    """Exact double-integrator step with constant a (no speed clipping).

    Args:
        p: (B,) position [m].
        v: (B,) speed [m/s].
        a: (B,) acceleration [m/s^2].
        dt: Step [s], scalar or (B,).

    Returns:
        (p', v') after dt.
    """
    return p + v * dt + 0.5 * a * dt * dt, v + a * dt


def integrate_clipped(
    p: FloatB, v: FloatB, a: FloatB, dt: float | FloatB
) -> tuple[FloatB, FloatB]:
    """Exact step with constant a and the speed clipped at 0 inside the step (docs/method.md §2.1).

    If v + a·dt < 0 (only when braking), the vehicle stops at t_s = −v/a after covering
    v²/(−2a), and stays at rest. A vehicle at rest with a < 0 stays at rest.

    Args:
        p: (B,) position [m].
        v: (B,) speed, >= 0 [m/s].
        a: (B,) acceleration [m/s^2].
        dt: Step [s], scalar or (B,).

    Returns:
        (p', v') after dt, with v' >= 0.
    """
    v_new = v + a * dt  # (B,) unclipped speed [m/s]
    stops = v_new < 0.0  # (B,)
    if not np.any(stops):
        return p + v * dt + 0.5 * a * dt * dt, v_new
    with np.errstate(divide="ignore", invalid="ignore"):
        stop_dist = np.where(stops, v * v / np.where(stops, -2.0 * a, 1.0), 0.0)
    p_new = np.where(stops, p + stop_dist, p + v * dt + 0.5 * a * dt * dt)
    return p_new, np.where(stops, 0.0, v_new)


def hold_command(ax: FloatB, ay: FloatB, dt: float) -> EgoCommand:
    """The one-phase command that holds (ax, ay) over the whole step."""
    b = ax.shape[0]
    end = np.full((b, 1), dt)
    return EgoCommand(ax=ax.reshape(b, 1), tx=end, ay=ay.reshape(b, 1), ty=end.copy())


def integrate_command(
    x: FloatB, vx: FloatB, y: FloatB, vy: FloatB, cmd: EgoCommand
) -> tuple[FloatB, FloatB, FloatB, FloatB]:
    """Integrate the ego exactly through a piecewise-constant :class:`EgoCommand`.

    Longitudinal phases are integrated with the speed clipped at 0
    (:func:`integrate_clipped`), lateral ones without clipping.

    Args:
        x: (B,) ego longitudinal position [m].
        vx: (B,) ego longitudinal speed [m/s].
        y: (B,) ego lateral position [m].
        vy: (B,) ego lateral speed [m/s].
        cmd: The in-step profile; phase end times are non-decreasing and end at dt.

    Returns:
        (x', vx', y', vy') at the end of the step.
    """
    t0 = np.zeros_like(x)
    for k in range(cmd.ax.shape[1]):
        h = np.maximum(cmd.tx[:, k] - t0, 0.0)
        x, vx = integrate_clipped(x, vx, cmd.ax[:, k], h)
        t0 = np.maximum(t0, cmd.tx[:, k])
    t0 = np.zeros_like(y)
    for k in range(cmd.ay.shape[1]):
        h = np.maximum(cmd.ty[:, k] - t0, 0.0)
        y, vy = integrate(y, vy, cmd.ay[:, k], h)
        t0 = np.maximum(t0, cmd.ty[:, k])
    return x, vx, y, vy
