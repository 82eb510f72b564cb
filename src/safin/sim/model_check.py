"""Whether replayed trajectories stay inside the worst-case model of the analysis.

The guarantee of the supervisor covers L and F only while they move within the limits
it assumes (paper section 3.3): L brakes at a_x_d at most, F accelerates at
min(a_x_a, a_x_f_a) at most. Constant, schedule and IDM drivers are bounded by
construction (the scenario parser and :meth:`~safin.config.SimConfig.idm_follower`);
a logged trajectory is not (of L, F or the own-lane leader P, which is bound as L is). Replayed from sparse samples (linear interpolation of
positions *and* speeds) it is also inconsistent within a sample interval: from 1 s
samples of exact braking at −6 m/s², the replayed L is up to 0.27 m per 0.1 s step
behind where braking at −6 from its replayed state would put it.

:func:`trajectory_model_excess` measures this per scenario, step by step on the
simulation grid, against the supervisor's own one-step worst case
(:func:`~safin.sim.dynamics.integrate_clipped` at −a_x_d for L, +min(a_x_a, a_x_f_a)
for F, from the replayed position and speed):

* ``*_shortfall``: how far the replayed vehicle ends a step beyond that prediction
  (behind it for L, ahead of it for F) [m];
* ``*_accel``: the same as an acceleration, 2·shortfall/dt² [m/s²]: by how much the
  constant acceleration that takes the replayed state to the next replayed position
  exceeds the bound.

Other rows give 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safin.sim.behavior import Behavior, Kind
from safin.sim.dynamics import integrate_clipped
from safin.sim.scenario import ScenarioBatch, follower_accel_bounds
from safin.types import FloatB

__all__ = [
    "EXCESS_TOL",
    "ModelExcess",
    "model_excess_fields",
    "model_excess_message",
    "trajectory_model_excess",
]

EXCESS_TOL = 1e-9
"""Shortfalls up to this [m] are rounding, not a departure from the model."""


@dataclass(frozen=True, slots=True)
class ModelExcess:
    """Per-scenario departure of the replayed L and F from the worst case; (B,) each.

    Attributes:
        leader_shortfall: Largest distance by which a step ends L behind braking at
            a_x_d from its replayed state [m].
        leader_accel: The same as deceleration beyond a_x_d, 2·shortfall/dt² [m/s²].
        follower_shortfall: Largest distance by which a step ends F ahead of
            accelerating at min(a_x_a, a_x_f_a) from its replayed state [m].
        follower_accel: The same as acceleration beyond that bound [m/s²].
        own_leader_shortfall: As ``leader_shortfall``, for the own-lane leader P
            (0 where the scenarios have none) [m].
        own_leader_accel: As ``leader_accel``, for P [m/s²].
    """

    leader_shortfall: FloatB
    leader_accel: FloatB
    follower_shortfall: FloatB
    follower_accel: FloatB
    own_leader_shortfall: FloatB
    own_leader_accel: FloatB

    @property
    def exceeds(self) -> np.ndarray:
        """(B,) whether L or F leaves the model by more than :data:`EXCESS_TOL`."""
        return np.asarray(
            (self.leader_shortfall > EXCESS_TOL)
            | (self.follower_shortfall > EXCESS_TOL)
            | (self.own_leader_shortfall > EXCESS_TOL)
        )


def _role_shortfall(
    b: Behavior, sc: ScenarioBatch, accel: float, sign: float
) -> FloatB:
    """Largest per-step shortfall of the replayed rows of ``b`` [m] (0 elsewhere)."""
    cfg = sc.cfg
    out = np.zeros(sc.batch)
    rows = np.flatnonzero(b.kind == Kind.TRAJECTORY)
    if rows.size == 0:
        return out
    sub = b.take(rows)
    dt = cfg.dt
    a = np.full(rows.size, accel)
    x, v, _ = sub.replay(0.0)
    worst = np.zeros(rows.size)
    for k in range(cfg.n_steps):
        x1, v1, _ = sub.replay((k + 1) * dt)
        px, _ = integrate_clipped(x, v, a, dt)
        worst = np.maximum(worst, sign * (x1 - px))
        x, v = x1, v1
    out[rows] = worst
    return out


def trajectory_model_excess(sc: ScenarioBatch) -> ModelExcess:
    """How far the replayed L and F of ``sc`` leave the worst-case model (see module)."""
    phys = sc.cfg.physics
    dt2 = sc.cfg.dt**2
    l_sh = _role_shortfall(sc.leader, sc, -phys.a_x_d, -1.0)
    f_sh = _role_shortfall(sc.follower, sc, follower_accel_bounds(phys)[1], 1.0)
    p_sh = np.zeros(sc.batch)
    if sc.own_leader is not None:
        p_sh = _role_shortfall(sc.own_leader, sc, -phys.a_x_d, -1.0)
        p_sh = np.where(sc.state0.p_mask(), p_sh, 0.0)
    return ModelExcess(
        l_sh, 2.0 * l_sh / dt2, f_sh, 2.0 * f_sh / dt2, p_sh, 2.0 * p_sh / dt2
    )


def model_excess_fields(sc: ScenarioBatch, row: int = 0) -> dict[str, float]:
    """Row ``row``'s excess as result fields [m per step] (0 inside the model).

    Keys ``model_excess_leader_m`` and ``model_excess_follower_m``: the largest
    ``leader_shortfall`` and ``follower_shortfall`` of :class:`ModelExcess`.
    """
    ex = trajectory_model_excess(sc.take(np.array([row])))
    return {
        "model_excess_leader_m": float(ex.leader_shortfall[0]),
        "model_excess_follower_m": float(ex.follower_shortfall[0]),
    }


def model_excess_message(ex: ModelExcess, row: int, name: str) -> str | None:
    """One line describing row ``row``'s excess, or None inside the model."""
    parts = []
    for role, sh, acc, what in (
        ("leader", ex.leader_shortfall, ex.leader_accel, "behind braking at a_x_d"),
        ("follower", ex.follower_shortfall, ex.follower_accel, "ahead of its bound"),
        (
            "own_leader",
            ex.own_leader_shortfall,
            ex.own_leader_accel,
            "behind braking at a_x_d",
        ),
    ):
        if sh[row] > EXCESS_TOL:
            parts.append(
                f"{role}.behavior: the replayed trajectory ends a step up to "
                f"{sh[row]:.3g} m {what} ({acc[row]:.3g} m/s^2 beyond the limit)"
            )
    if not parts:
        return None
    return (
        f"{name}: {'; '.join(parts)}: outside the worst-case model, the safety "
        f"guarantee does not cover it"
    )
