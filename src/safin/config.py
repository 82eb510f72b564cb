"""Typed, frozen configuration for safin.

Every physical constant of docs/method.md §1 lives in :class:`Physics` under the symbol
name docs/method.md §1 uses, so that a scenario file's ``params`` block (docs/formats.md §1) and
``safin check --params`` can override any of them by name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "IDMConfig",
    "Physics",
    "SimConfig",
    "physics_from_overrides",
]


@dataclass(frozen=True, slots=True)
class Physics:
    """Physical constants of the lane-change scenario (docs/method.md §1).

    Attributes:
        w_l: Lane width, also the centre of the target lane [m].
        w_v: Vehicle width [m].
        l_v: Vehicle length [m].
        p_m: Minimum longitudinal centre distance the safety analysis keeps [m];
            at least l_v (a smaller one would let the vehicles overlap).
        a_x_a: Maximum longitudinal acceleration of E, L and F [m/s^2].
        a_x_d: Maximum braking deceleration (magnitude) of E, L and F [m/s^2].
        a_x_f_a: Worst-case acceleration of an aggressive F [m/s^2].
        a_x_f_d: Deceleration a cautious F is assumed to reach at least [m/s^2].
        a_y_plan: Lateral acceleration limit of planned motion (MPC, hesitate) [m/s^2].
        a_y_evasion: Lateral acceleration limit of the evasion manoeuvre, the
            a_{y,m} of the safe-evasion equations (docs/method.md §5) [m/s^2].
        a_th: Threshold of the aggressiveness rule (paper Eq. 'behavior') [m/s^2].
        tol: Safety tolerance: gaps must be at least p_m + tol [m];
            > 0, as it absorbs the rounding of the analysis (and bounds the
            coordinates it accepts: :func:`safin.safety.frame.max_position`).
        latency: Reaction latency τ of the ego's actuation [s]: a command decided at
            t acts from t + τ, and until then the commands already sent hold. 0 is
            the ideal world; it must be a whole number of simulation steps
            (checked by :class:`SimConfig`).
        err_x: Bound on the perception error of the other vehicles' positions: the
            true p_{x,l}, p_{x,f} lie within ±err_x of the measured ones [m].
        err_v: Bound on the error of their measured speeds [m/s].
        err_a: Bound on the error of their measured accelerations (the a*_{x,f}
            of the assessment, L's a_{x,l}) [m/s^2]. The ego's own state is exact.
    """

    w_l: float = 3.5  # [m]
    w_v: float = 2.0  # [m]
    l_v: float = 5.0  # [m]
    p_m: float = 5.0  # [m]
    a_x_a: float = 4.0  # [m/s^2]
    a_x_d: float = 6.0  # [m/s^2]
    a_x_f_a: float = 4.0  # [m/s^2]
    a_x_f_d: float = 6.0  # [m/s^2]
    a_y_plan: float = 1.0  # [m/s^2]
    a_y_evasion: float = 2.0  # [m/s^2]
    a_th: float = 0.5  # [m/s^2]
    tol: float = 1e-6  # [m]
    latency: float = 0.0  # [s]
    err_x: float = 0.0  # [m]
    err_v: float = 0.0  # [m/s]
    err_a: float = 0.0  # [m/s^2]

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ValueError(f"params.{f.name}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"params.{f.name}: must be finite, got {value!r}")
        positive = ("w_l", "w_v", "l_v", "a_x_a", "a_x_d", "a_x_f_a", "a_x_f_d")
        for name in (*positive, "a_y_plan", "a_y_evasion"):
            if getattr(self, name) <= 0:
                raise ValueError(
                    f"params.{name}: must be > 0, got {getattr(self, name)}"
                )
        for name in ("p_m", "a_th", "latency", "err_x", "err_v", "err_a"):
            if getattr(self, name) < 0:
                raise ValueError(
                    f"params.{name}: must be >= 0, got {getattr(self, name)}"
                )
        if self.tol <= 0:
            raise ValueError(
                f"params.tol: must be > 0 (the margin that absorbs rounding: with "
                f"tol = 0 a verified gap can end 1e-15 m below p_m), got {self.tol}"
            )
        if self.p_m < self.l_v:
            raise ValueError(
                f"params.p_m: must be >= l_v = {self.l_v:g} (a smaller centre "
                f"distance lets the vehicles overlap), got {self.p_m:g}"
            )
        if self.w_v >= self.w_l:
            raise ValueError(
                f"params.w_v: vehicle width {self.w_v} must be below lane width {self.w_l}"
            )

    @property
    def y_s(self) -> float:
        """Lateral position below which E is completely in the original lane [m].

        y_s = (w_l − w_v) / 2 (paper, section 3.3).
        """
        return (self.w_l - self.w_v) / 2.0

    @property
    def y_border(self) -> float:
        """The lane border, w_l / 2 [m]; success means ending at or above it (docs/method.md §7)."""
        return self.w_l / 2.0

    def to_dict(self) -> dict[str, float]:
        """All constants as a plain dict (for JSON beside outputs)."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @property
    def exact_world(self) -> bool:
        """No latency and no perception error: the paper's idealised world."""
        return (
            self.latency == 0
            and self.err_x == 0
            and self.err_v == 0
            and self.err_a == 0
        )

    def nominal(self) -> Physics:
        """The same constants with τ = 0 and exact perception (``safin-nominal``)."""
        return dataclasses.replace(self, latency=0.0, err_x=0.0, err_v=0.0, err_a=0.0)

    def latency_steps(self, dt: float) -> int:
        """τ as a whole number of steps of ``dt``.

        Raises:
            ValueError: τ is not a multiple of dt (the message names ``params.latency``).
        """
        n = round(self.latency / dt)
        if abs(n * dt - self.latency) > 1e-9 * max(1.0, self.latency):
            raise ValueError(
                f"params.latency: must be a multiple of the step dt = {dt:g} s, "
                f"got {self.latency:g}"
            )
        return n


def physics_from_overrides(
    overrides: dict[str, Any] | None, base: Physics | None = None
) -> Physics:
    """Return ``base`` with the constants named in ``overrides`` replaced.

    Args:
        overrides: Mapping from constant name (a :class:`Physics` field) to value.
        base: Starting constants; the defaults (docs/method.md §1) when None.

    Raises:
        ValueError: On an unknown name or an invalid value; the message names it.
    """
    base = base or Physics()
    if not overrides:
        return base
    names = {f.name for f in dataclasses.fields(Physics)}
    for key in overrides:
        if key not in names:
            raise ValueError(
                f"params.{key}: unknown constant (known: {', '.join(sorted(names))})"
            )
    return dataclasses.replace(base, **overrides)


@dataclass(frozen=True, slots=True)
class IDMConfig:
    """Fixed parts of the Intelligent Driver Model of docs/method.md §2.3.

    The per-vehicle parameters h_s and t_g are data (arrays), not configuration.

    In a simulation the gains and the clip are not free: they are the physical
    constants (:meth:`SimConfig.idm_leader`, :meth:`SimConfig.idm_follower`: a = a_x_a,
    b = a_x_d, clip [−a_x_d, a_x_a], F's top also capped at a_x_f_a), so that the
    drivers obey the limits the safety analysis assumes of them. The values below are
    the defaults for standalone use (and equal the derived ones for the default
    constants); a :class:`SimConfig` refuses an ``IDMConfig`` whose a, b, a_min or
    a_max differ both from these defaults and from the derived values.

    Attributes:
        a: Maximum acceleration a of IDM [m/s^2] (paper: a_{x,a}).
        b: Comfortable deceleration b of IDM [m/s^2] (paper: a_{x,d}).
        delta: Free-road exponent δ [-].
        min_gap: Floor on the bumper gap s [m].
        min_v_m: Floor on the desired speed v_m [m/s]. a floor of 0.1 m/s (the first reading of
            the paper) with its v_m = v_lead that makes an F behind a stopped vehicle
            chatter between −6 and +3.8 m/s² and creep to a stop 27 m short of it
            (docs/method.md §10.6). A floor of 1 m/s removes the chatter and stops F at h_s
            (tests/sim/test_idm.py); it changes nothing while the leader moves
            faster than 1 m/s.
        a_min: Lower clip of the IDM output [m/s^2].
        a_max: Upper clip of the IDM output [m/s^2].
    """

    a: float = 4.0  # [m/s^2]
    b: float = 6.0  # [m/s^2]
    delta: float = 4.0  # [-]
    min_gap: float = 0.1  # [m]
    min_v_m: float = 1.0  # [m/s]
    a_min: float = -6.0  # [m/s^2]
    a_max: float = 4.0  # [m/s^2]


def _idm_gains(phys: Physics) -> dict[str, float]:
    """The IDM constants that are physical constants (see :class:`IDMConfig`)."""
    return {
        "a": float(phys.a_x_a),
        "b": float(phys.a_x_d),
        "a_min": -float(phys.a_x_d),
        "a_max": float(phys.a_x_a),
    }


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Simulation settings.

    Attributes:
        dt: Step of planner and simulator [s] (paper: δt).
        horizon: Simulated time per scenario [s] (paper: 10 s).
        physics: Physical constants (of the world and of the supervisor alike).
        idm: IDM settings for L and F; the gains and the clip come from ``physics``
            (:attr:`idm_leader`, :attr:`idm_follower`).

    Raises:
        ValueError: a_x_f_d > a_x_d (a cautious F could not brake as assumed), or an
            ``idm`` whose gains or clip contradict the physics.
    """

    dt: float = 0.1  # [s]
    horizon: float = 10.0  # [s]
    physics: Physics = field(default_factory=Physics)
    idm: IDMConfig = field(default_factory=IDMConfig)

    def __post_init__(self) -> None:
        phys = self.physics
        if phys.a_x_f_d > phys.a_x_d:
            raise ValueError(
                f"params.a_x_f_d: a cautious F is assumed to brake at least at "
                f"{phys.a_x_f_d:g} m/s^2, more than any vehicle can (a_x_d = "
                f"{phys.a_x_d:g}); set a_x_f_d <= a_x_d (such constants can be "
                f"checked with safin check, not simulated)"
            )
        derived = _idm_gains(phys)
        default = IDMConfig()
        for name, want in derived.items():
            got = getattr(self.idm, name)
            if got != want and got != getattr(default, name):
                raise ValueError(
                    f"idm.{name}: {got:g} contradicts the physical constants "
                    f"(expected {want:g}); set a_x_a / a_x_d in the physics instead"
                )
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt: must be a positive finite number, got {self.dt!r}")
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(
                f"horizon: must be positive and finite, got {self.horizon!r}"
            )
        self.physics.latency_steps(self.dt)  # raises unless τ is a multiple of dt
        if self.horizon / self.dt > 1_000_000:
            raise ValueError(
                f"horizon: {self.horizon} s is too many steps of {self.dt} s"
            )

    @property
    def idm_leader(self) -> IDMConfig:
        """IDM of an IDM leader: a = a_x_a, b = a_x_d, clip [−a_x_d, a_x_a]."""
        return dataclasses.replace(self.idm, **_idm_gains(self.physics))

    @property
    def idm_follower(self) -> IDMConfig:
        """IDM of F: as :attr:`idm_leader`, the top of the clip min(a_x_a, a_x_f_a).

        a_x_f_a is the acceleration the analysis assumes of an aggressive F at most
        (paper Eq. 4).
        """
        phys = self.physics
        gains = _idm_gains(phys)
        gains["a_max"] = min(phys.a_x_a, phys.a_x_f_a)
        return dataclasses.replace(self.idm, **gains)

    @property
    def n_steps(self) -> int:
        """Number of simulation steps, round(horizon / dt)."""
        return round(self.horizon / self.dt)
