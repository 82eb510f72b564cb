"""Responsibility-Sensitive Safety (RSS) on the lane-change scene, vectorised.

RSS (Shalev-Shwartz, Shammah, Shashua 2017, arXiv 1708.06374) declares a pair of
vehicles *safe* while their longitudinal **or** their lateral distance is above a safe
distance, and prescribes a *proper response* (acceleration restrictions) once both are
below it. This module is a numpy transcription of the formulas of Intel's ``ad-rss``
library (version 5, ``ad::rss::structured`` and ``ad::rss::core``), checked against the
library itself on random constellations (tests/safety/test_rss.py, agreement to 1e-9),
so that a batch of 200,000 scenarios is checked per step without a Python loop.

Mapping of this world onto RSS (:func:`rss_params`):

- response time ρ = the step dt (or the ``latency`` physical constant where the world
  defines one): what the ego may do before its response acts;
- longitudinal: α_accel,max = a_x_a = 4, α_brake,min = α_brake,max = a_x_d = 6 m/s²
  (everyone may accelerate with 4 during ρ and brakes with 6 afterwards);
- lateral: α_lat,accel,max = a_y_plan = 1 (the planned lateral motion's limit),
  α_lat,brake,min = a_y_evasion (2: the lateral braking of an evasion); lateral
  fluctuation margin μ = 0;
- minimum longitudinal safety distance 0: RSS distances are bumper gaps, and the
  centre distance p_m = l_v the safety analysis keeps is a bumper gap of 0;
- max_speed_on_acceleration = 100 m/s (ad-rss's default; not reached here).

Geometry: the target lane lies at +y. In RSS's lateral frame the positive axis points
from the *left* object to the *right* object; E is the left object, L and F (in the
target lane) the right one, E's RSS lateral speed is +v_y, and the lateral distance is
the gap between the vehicles' sides, w_l − p_y − w_v (0 once they overlap).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from safin.config import Physics
from safin.types import BoolB, FloatB

__all__ = [
    "PRECISION",
    "RSSParams",
    "adrss_safe_distances",
    "is_safe",
    "lateral_offset",
    "lateral_offset_scalar",
    "longitudinal_offset",
    "longitudinal_offset_scalar",
    "rss_params",
    "safe_lateral_distance",
    "safe_lateral_distance_scalar",
    "safe_longitudinal_distance",
    "safe_longitudinal_distance_scalar",
]


@dataclass(frozen=True, slots=True)
class RSSParams:
    """RSS dynamics (ad-rss ``RssDynamics``), magnitudes positive.

    Attributes:
        response_time: ρ [s].
        lon_accel_max: α_lon,accel,max [m/s^2].
        lon_brake_min: α_lon,brake,min, the braking the responsible vehicle applies
            at least [m/s^2].
        lon_brake_max: α_lon,brake,max, the hardest braking of a leading vehicle
            [m/s^2].
        lat_accel_max: α_lat,accel,max [m/s^2].
        lat_brake_min: α_lat,brake,min [m/s^2].
        lat_fluctuation_margin: μ [m].
        min_lon_distance: Minimum longitudinal safety distance [m].
        max_speed_on_acceleration: Speed cap of the acceleration during ρ [m/s].
    """

    response_time: float = 0.1  # [s]
    lon_accel_max: float = 4.0  # [m/s^2]
    lon_brake_min: float = 6.0  # [m/s^2]
    lon_brake_max: float = 6.0  # [m/s^2]
    lat_accel_max: float = 1.0  # [m/s^2]
    lat_brake_min: float = 2.0  # [m/s^2]
    lat_fluctuation_margin: float = 0.0  # [m]
    min_lon_distance: float = 0.0  # [m]
    max_speed_on_acceleration: float = 100.0  # [m/s]

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"rss.{f.name}: must be finite and >= 0, got {v!r}")
        for name in ("lon_brake_min", "lon_brake_max", "lat_brake_min"):
            if getattr(self, name) <= 0:
                raise ValueError(f"rss.{name}: must be > 0")
        if self.lon_brake_max < self.lon_brake_min:
            raise ValueError("rss.lon_brake_max: must be >= lon_brake_min")


def rss_params(phys: Physics, dt: float) -> RSSParams:
    """The RSS parameters of this world (module docstring): ρ = latency or dt."""
    latency = getattr(phys, "latency", None)
    rho = float(latency) if latency is not None and latency > 0 else float(dt)
    return RSSParams(
        response_time=rho,
        lon_accel_max=phys.a_x_a,
        lon_brake_min=phys.a_x_d,
        lon_brake_max=phys.a_x_d,
        lat_accel_max=phys.a_y_plan,
        lat_brake_min=phys.a_y_evasion,
    )


PRECISION = 1e-3
"""ad-rss's comparison precision of distances and speeds (``ad::physics``'s
``cPrecisionValue``): two values closer than this compare equal, so its
``std::max(x, 0)`` keeps an x in (−1e-3, 0) and drops one in (0, 1e-3)."""
PRECISION_ACCEL = 1e-4
"""The same for accelerations."""


def _ad_less(a: FloatB | float, b: FloatB | float) -> BoolB:
    """ad-rss's a < b: strictly less and not equal within :data:`PRECISION`."""
    return np.asarray((a < b) & ~(np.abs(a - b) < PRECISION))


def _ad_max(a: FloatB, b: FloatB | float) -> FloatB:
    """``std::max(a, b)`` with ad-rss's comparison: a < b ? b : a."""
    return np.asarray(np.where(_ad_less(a, b), b, a), dtype=np.float64)


def _ad_min(a: FloatB, b: FloatB | float) -> FloatB:
    """``std::min(a, b)`` with ad-rss's comparison: b < a ? b : a."""
    return np.asarray(np.where(_ad_less(b, a), b, a), dtype=np.float64)


def _ad_less_s(a: float, b: float) -> bool:
    return a < b and not abs(a - b) < PRECISION


# ------------------------------------------------------------------ longitudinal


def longitudinal_offset(v: FloatB, p: RSSParams) -> FloatB:
    """Distance covered under the *stated braking pattern* (RSS Def. 1).

    ad-rss: ``calculateLongitudinalDistanceOffsetAfterStatedBrakingPattern``.

    Accelerate with α_accel,max for ρ (the speed floored at 0 and capped at
    max(v_cap, v)), then brake with α_brake,min to a stop:
    d = v·ρ + ½·a·t_a² + (v₁ − v)·(ρ − t_a) + v₁² / (2·α_brake,min), with
    v₁ = min(max(v + a·ρ, 0), max(v_cap, v)) and t_a = (v₁ − v)/a.

    Args:
        v: (B,) speed >= 0 [m/s].
        p: RSS parameters.
    """
    rho, a = p.response_time, p.lon_accel_max
    v = np.asarray(v, dtype=np.float64)
    v1 = _ad_max(np.zeros_like(v), v + a * rho)
    v1 = _ad_min(_ad_max(np.full_like(v, p.max_speed_on_acceleration), v), v1)
    ta = (v1 - v) / a if abs(a) >= PRECISION_ACCEL else np.zeros_like(v)
    d = v * rho + 0.5 * a * ta * ta + (v1 - v) * (rho - ta)
    return np.asarray(d + v1 * v1 / (2.0 * p.lon_brake_min), dtype=np.float64)


def longitudinal_offset_scalar(v: float, p: RSSParams) -> float:
    """Scalar reference of :func:`longitudinal_offset` (the same formula, in floats)."""
    rho, a = p.response_time, p.lon_accel_max
    x = v + a * rho
    v1 = x if _ad_less_s(0.0, x) else 0.0
    cap = (
        v if _ad_less_s(p.max_speed_on_acceleration, v) else p.max_speed_on_acceleration
    )
    v1 = v1 if _ad_less_s(v1, cap) else cap
    ta = (v1 - v) / a if abs(a) >= PRECISION_ACCEL else 0.0
    d = v * rho + 0.5 * a * ta * ta + (v1 - v) * (rho - ta)
    return d + v1 * v1 / (2.0 * p.lon_brake_min)


def safe_longitudinal_distance(
    v_follow: FloatB, v_lead: FloatB, p: RSSParams
) -> FloatB:
    """RSS safe longitudinal distance, same direction (RSS Def. 1).

    ad-rss: ``calculateSafeLongitudinalDistanceSameDirection``.

    d_min = max(d_brake(v_follow) − v_lead² / (2·α_brake,max), 0) + d_min,lon, with
    d_brake of :func:`longitudinal_offset`. The pair is safe iff the bumper gap is
    strictly above it.

    Args:
        v_follow: (B,) speed of the rear vehicle [m/s].
        v_lead: (B,) speed of the front vehicle [m/s].
        p: RSS parameters.
    """
    d = longitudinal_offset(v_follow, p) - v_lead * v_lead / (2.0 * p.lon_brake_max)
    return np.asarray(_ad_max(d, 0.0) + p.min_lon_distance, dtype=np.float64)


def safe_longitudinal_distance_scalar(
    v_follow: float, v_lead: float, p: RSSParams
) -> float:
    """Scalar reference of :func:`safe_longitudinal_distance`."""
    d = longitudinal_offset_scalar(v_follow, p) - v_lead * v_lead / (
        2.0 * p.lon_brake_max
    )
    return (0.0 if _ad_less_s(d, 0.0) else d) + p.min_lon_distance


# ------------------------------------------------------------------ lateral


def lateral_offset(v: FloatB, p: RSSParams, toward: float) -> FloatB:
    """Lateral offset under the stated lateral braking pattern (RSS Def. 4).

    ad-rss: ``calculateLateralDistanceOffsetAfterStatedBrakingPattern``.

    In the direction ``toward`` (+1: towards the right object, −1: towards the left
    one), accelerate with α_lat,accel,max for ρ, then, if still moving that way, brake
    with α_lat,brake,min to lateral rest: d = v·ρ + ½·a·ρ² + [v₁ moves towards]·
    v₁·|v₁| / (2·α_lat,brake,min), with a = toward·α_lat,accel,max and v₁ = v + a·ρ.

    Args:
        v: (B,) lateral speed in RSS's frame [m/s].
        p: RSS parameters.
        toward: +1 for the left object, −1 for the right one.
    """
    rho = p.response_time
    a = toward * p.lat_accel_max
    v1 = v + a * rho
    d = a * 0.5 * rho * rho + v * rho
    # ad-rss adds the stop when v1's sign differs from the braking's (−toward), i.e.
    # when v1 points "toward" (a zero v1 counts by its sign bit).
    moving = np.signbit(v1) != (toward > 0)
    stop = np.where(moving, v1 * v1 / (2.0 * toward * p.lat_brake_min), 0.0)
    return np.asarray(d + stop, dtype=np.float64)


def lateral_offset_scalar(v: float, p: RSSParams, toward: float) -> float:
    """Scalar reference of :func:`lateral_offset`."""
    rho = p.response_time
    a = toward * p.lat_accel_max
    v1 = v + a * rho
    d = a * 0.5 * rho * rho + v * rho
    if (math.copysign(1.0, v1) < 0) != (toward > 0):
        d += v1 * v1 / (2.0 * toward * p.lat_brake_min)
    return d


def safe_lateral_distance(v_left: FloatB, v_right: FloatB, p: RSSParams) -> FloatB:
    """RSS safe lateral distance (RSS Def. 4; ad-rss: ``calculateSafeLateralDistance``).

    d_min = max(d_left − d_right + μ, 0), the offsets of :func:`lateral_offset` of the
    left object (its lateral speed bound towards the right, v_lat,max) and of the right
    one (v_lat,min). Safe iff the lateral gap is strictly above it.

    Args:
        v_left: (B,) lateral speed of the left object in RSS's frame [m/s].
        v_right: (B,) lateral speed of the right object [m/s].
        p: RSS parameters.
    """
    d = lateral_offset(v_left, p, 1.0) - lateral_offset(v_right, p, -1.0)
    return _ad_max(d + p.lat_fluctuation_margin, 0.0)


def safe_lateral_distance_scalar(v_left: float, v_right: float, p: RSSParams) -> float:
    """Scalar reference of :func:`safe_lateral_distance`."""
    d = lateral_offset_scalar(v_left, p, 1.0) - lateral_offset_scalar(v_right, p, -1.0)
    d += p.lat_fluctuation_margin
    return 0.0 if _ad_less_s(d, 0.0) else d


def is_safe(distance: FloatB, safe: FloatB) -> BoolB:
    """ad-rss's check: safe iff the distance is above the safe distance.

    "Above" by more than :data:`PRECISION` (ad-rss's ``objectDistance > safe_distance``).
    """
    return _ad_less(safe, distance)


# ------------------------------------------------------------------ the library


def adrss_safe_distances(
    v_follow: np.ndarray,
    v_lead: np.ndarray,
    v_left: np.ndarray,
    v_right: np.ndarray,
    p: RSSParams,
) -> tuple[np.ndarray, np.ndarray]:
    """The same two safe distances computed by Intel's ``ad-rss`` (package ``ad-rss``).

    Calls ``ad_rss.rss.structured.calculateSafeLongitudinalDistanceSameDirection`` and
    ``calculateSafeLateralDistance`` once per row (a Python loop: for checking, not for
    batches). Requires the optional extra ``rss``.

    Returns:
        (longitudinal (n,), lateral (n,)) safe distances [m].

    Raises:
        RuntimeError: The library rejected an input (outside its valid ranges).
    """
    import warnings

    with warnings.catch_warnings():
        # the wheel registers some boost converters twice (harmless RuntimeWarnings)
        warnings.simplefilter("ignore", RuntimeWarning)
        import ad_rss  # type: ignore[import-untyped,import-not-found,unused-ignore]

    phys: Any = ad_rss.physics
    structured: Any = ad_rss.rss.structured

    def make() -> Any:
        o = ad_rss.rss.core.RelativeObjectState()
        o.object_type = ad_rss.rss.world.ObjectType.OtherVehicle
        d = o.dynamics
        d.alpha_lon.accel_max = phys.Acceleration(p.lon_accel_max)
        d.alpha_lon.brake_max = phys.Acceleration(-p.lon_brake_max)
        d.alpha_lon.brake_min = phys.Acceleration(-p.lon_brake_min)
        d.alpha_lon.brake_min_correct = phys.Acceleration(-p.lon_brake_min)
        d.alpha_lat.accel_max = phys.Acceleration(p.lat_accel_max)
        d.alpha_lat.brake_min = phys.Acceleration(-p.lat_brake_min)
        d.lateral_fluctuation_margin = phys.Distance(p.lat_fluctuation_margin)
        d.response_time = phys.Duration(p.response_time)
        d.max_speed_on_acceleration = phys.Speed(p.max_speed_on_acceleration)
        d.min_longitudinal_safety_distance = phys.Distance(p.min_lon_distance)
        u = d.unstructured_settings  # unused by these formulas, but validated
        for name in (
            "pedestrian_turning_radius",
            "vehicle_min_radius",
        ):
            setattr(u, name, phys.Distance(2.0))
        u.drive_away_max_angle = phys.Angle(2.4)
        u.vehicle_yaw_rate_change = phys.AngularAcceleration(0.3)
        u.vehicle_trajectory_calculation_step = phys.Duration(0.2)
        s = o.unstructured_object_state
        s.yaw = phys.Angle(0.0)
        s.yaw_rate = phys.AngularVelocity(0.0)
        s.steering_angle = phys.Angle(0.0)
        s.dimension.length = phys.Distance(5.0)
        s.dimension.width = phys.Distance(2.0)
        s.center_point.x = phys.Distance(0.0)
        s.center_point.y = phys.Distance(0.0)
        s.speed_range.minimum = phys.Speed(0.0)
        o.structured_object_state.distance_to_enter_intersection = phys.Distance(0.0)
        o.structured_object_state.distance_to_leave_intersection = phys.Distance(10.0)
        s.speed_range.maximum = phys.Speed(0.0)
        return o

    a, b = make(), make()
    n = len(v_follow)
    lon = np.empty(n)
    lat = np.empty(n)
    out = phys.Distance(0.0)
    for i in range(n):
        va = a.structured_object_state.velocity
        vb = b.structured_object_state.velocity
        # a: the following / left object, b: the leading / right object
        va.speed_lon_min = va.speed_lon_max = phys.Speed(float(v_follow[i]))
        vb.speed_lon_min = vb.speed_lon_max = phys.Speed(float(v_lead[i]))
        va.speed_lat_min = va.speed_lat_max = phys.Speed(float(v_left[i]))
        vb.speed_lat_min = vb.speed_lat_max = phys.Speed(float(v_right[i]))
        if not structured.calculateSafeLongitudinalDistanceSameDirection(b, a, out):
            raise RuntimeError(f"ad-rss rejected longitudinal row {i}")
        lon[i] = out.mDistance
        if not structured.calculateSafeLateralDistance(a, b, out):
            raise RuntimeError(f"ad-rss rejected lateral row {i}")
        lat[i] = out.mDistance
    return lon, lat
