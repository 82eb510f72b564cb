"""Lateral clearance to traffic beyond the target lane (an addition to the paper).

The paper's world has nothing but L and F in the target lane and nothing beyond it;
the safe-evasion analysis is about longitudinal gaps. On real roads a vehicle in the
lane beyond the target lane may ride towards the target lane's edge (on US-101, a
2.26 m wide vehicle 1 m off its lane centre overlaps the 3.3 m target lane by 0.5 m),
so an ego at the target-lane centre, or overshooting it, side-swipes it. The
supervisor therefore keeps E's centre below a lateral bound Y supplied by the
environment in :attr:`~safin.sim.state.Observation.side_ymax` (what such a vehicle
leaves of the target lane, less E's half width and a clearance; +inf where there is
none, docs/method.md §6.7):

**Lateral cap (docs/method.md §6.7, Eq. 'side cap').** Holding a_y = a for one step
δt from (p_y, v_y) and then braking laterally at b until v_y = 0 gives the lateral
path y(t; a), pointwise non-decreasing in a; let peak(a) = max over t >= 0 of
y(t; a). With v_y' = v_y + a δt the largest a with peak(a) <= Y is:

* if p_y > Y: none (−inf: E is already beyond the bound);
* else, if v_y' can stay >= 0: the path rises to the end of the step (or dips and
  rises when v_y < 0, never above max(p_y, p_y')), so peak = p_y' + v_y'² / (2 b)
  with p_y' = p_y + (v_y + v_y') δt / 2, and peak = Y solves to

      v_y'* = b (−δt/2 + sqrt(δt²/4 − 2 (p_y + v_y δt/2 − Y) / b)),   a* = (v_y'* − v_y) / δt,

  when the root is real and v_y'* >= 0;
* else (v_y > 0 and even v_y' = 0 overshoots): the lateral speed must reverse
  inside the step, the peak is p_y + v_y² / (2 |a|), and a* = −v_y² / (2 (Y − p_y)).

The supervisor caps the wrapped planner's a_y at a* *before* it vets the candidate
(so the L, F and P guarantees are those of the capped action), with b = the hesitate
limit a_y_plan: the hesitation (v_y → 0 at up to a_y_plan) and the abort (lateral
braking at a_y_evasion >= a_y_plan, then back towards the original lane) both stop
at or below the peak of the cap. Where E is already beyond Y, a* is negative and the
cap steers back (the supervisor keeps it within −a_y_evasion).

**Lateral floor (Eq. 'side floor', the mirror image).** Traffic *below* E (in the
original lane, beside or coming up from behind once E has left it) gives a lower
bound Y_min (:attr:`~safin.sim.state.Observation.side_ymin`). Reflecting
p_y -> −p_y turns it into a cap: the smallest a_y whose lowest point, one step at
a_y and then lateral braking at b until v_y = 0, stays >= Y_min is
a_* = −side_cap(−p_y, −v_y, −Y_min, b, δt) (+inf where E is already below Y_min).
The supervisor raises the planner's a_y to a_* before vetting it, raises the
hesitation to it, and, where the abort's return towards the original lane would
fall below it, keeps E in its lane instead (:class:`~safin.safety.supervisor.Supervisor`).

What this is and is not: the bound Y is taken as given for the step; the
environment extrapolates the other vehicle's lateral drift (see
:func:`safin.experiments.realworld.sim.side_bound`). It is not part of the worst-case
guarantee (that vehicle's lateral motion is not bounded by the model), and it leaves
the paper's world (no traffic beyond the target lane, Y = +inf) exactly unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from safin.types import FloatB

__all__ = [
    "side_cap",
    "side_cap_scalar",
    "side_floor",
    "side_floor_scalar",
    "side_peak_scalar",
]


def side_cap(y: FloatB, vy: FloatB, y_max: FloatB, b: float, dt: float) -> FloatB:
    """Largest lateral acceleration a* [m/s^2] whose peak stays <= ``y_max`` (Eq. 'side cap').

    Vectorised over (B,) arrays; +inf where ``y_max`` is +inf (no bound). See the
    module docstring for the closed form; :func:`side_cap_scalar` is the scalar
    reference.

    Args:
        y: (B,) lateral positions p_y [m].
        vy: (B,) lateral speeds v_y [m/s].
        y_max: (B,) bounds Y on p_y [m] (+inf: none).
        b: Lateral braking after the step [m/s^2], > 0.
        dt: Step δt [s], > 0.
    """
    y = np.asarray(y, dtype=np.float64)
    vy = np.asarray(vy, dtype=np.float64)
    y_max = np.asarray(y_max, dtype=np.float64)
    bounded = np.isfinite(y_max)
    ym = np.where(bounded, y_max, 0.0)
    c = y + 0.5 * vy * dt - ym
    disc = 0.25 * dt * dt - 2.0 * c / b
    u = b * (-0.5 * dt + np.sqrt(np.maximum(disc, 0.0)))
    rise = (disc >= 0.0) & (u >= 0.0)
    room = ym - y
    with np.errstate(divide="ignore", invalid="ignore"):
        turn = np.where((vy > 0.0) & (room > 0.0), -(vy * vy) / (2.0 * room), -np.inf)
    a = np.where(rise, (u - vy) / dt, turn)
    a = np.where(y > ym, -np.inf, a)
    return np.asarray(np.where(bounded, a, np.inf))


def side_peak_scalar(y: float, vy: float, a: float, b: float, dt: float) -> float:
    """peak(a): the highest p_y over one step of ``a`` then lateral braking at ``b``."""
    v1 = vy + a * dt
    y1 = y + 0.5 * (vy + v1) * dt
    top = max(y, y1 + max(v1, 0.0) ** 2 / (2.0 * b))
    if vy > 0.0 > v1:  # the lateral speed reverses inside the step
        top = max(top, y + vy * vy / (2.0 * -a))
    return top


def side_cap_scalar(y: float, vy: float, y_max: float, b: float, dt: float) -> float:
    """Scalar reference of :func:`side_cap`: the same case analysis on Python floats."""
    if math.isinf(y_max):
        return math.inf
    if y > y_max:
        return -math.inf
    c = y + 0.5 * vy * dt - y_max
    disc = 0.25 * dt * dt - 2.0 * c / b
    if disc >= 0.0:
        u = b * (-0.5 * dt + math.sqrt(disc))
        if u >= 0.0:
            return (u - vy) / dt
    if vy > 0.0 and y_max > y:
        return -(vy * vy) / (2.0 * (y_max - y))
    return -math.inf


def side_floor(y: FloatB, vy: FloatB, y_min: FloatB, b: float, dt: float) -> FloatB:
    """Smallest lateral acceleration [m/s^2] whose lowest point stays >= ``y_min``.

    Eq. 'side floor': the mirror image of :func:`side_cap`,
    a_* = −side_cap(−p_y, −v_y, −Y_min, b, δt); −inf where ``y_min`` is −inf (no
    bound), +inf where E is already below it. :func:`side_floor_scalar` is the
    scalar reference.

    Args:
        y: (B,) lateral positions p_y [m].
        vy: (B,) lateral speeds v_y [m/s].
        y_min: (B,) bounds Y_min on p_y [m] (−inf: none).
        b: Lateral braking of a downward motion after the step [m/s^2], > 0.
        dt: Step δt [s], > 0.
    """
    y = np.asarray(y, dtype=np.float64)
    vy = np.asarray(vy, dtype=np.float64)
    y_min = np.asarray(y_min, dtype=np.float64)
    return np.asarray(-side_cap(-y, -vy, -y_min, b, dt))


def side_floor_scalar(y: float, vy: float, y_min: float, b: float, dt: float) -> float:
    """Scalar reference of :func:`side_floor` (the mirrored :func:`side_cap_scalar`)."""
    return -side_cap_scalar(-y, -vy, -y_min, b, dt)
