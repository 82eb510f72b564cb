"""Perception errors the simulator injects into what the planner sees.

The ego's own state is exact (its odometry); the other vehicles are measured: the
planner, the assessment and the supervisor see p_{x,l}, v_{x,l}, p_{x,f}, v_{x,f} with
errors within ±``err_x`` [m] and ±``err_v`` [m/s], and L's and F's accelerations with
errors within ±``err_a`` [m/s²] (the constants of :class:`~safin.config.Physics` that
describe the world). Measured speeds are clipped at 0 (the clipped value is still
within the bound of the true, non-negative speed). The true state drives the
simulation and the metrics.

Error modes (:data:`NOISE_MODES`):

* ``none``: exact measurements;
* ``uniform``: independent at every step, uniform within the bounds;
* ``bias``: slowly varying: ``bound · sin(2π t / T + φ)`` per channel and scenario,
  with T ~ U[4, 16] s and φ ~ U[0, 2π) (a calibration error that drifts);
* ``adversarial``: chosen against the safety analysis. In the falsifier the errors are
  search variables (:class:`ScheduledErrors`, piecewise constant in time within the
  bounds); elsewhere they are the optimistic corner the robust analysis guards
  against (:class:`OptimisticErrors`): L seen further ahead and faster, F further
  behind and slower, L's acceleration higher and F's lower.

A perception model is a callable ``model(k, t, state, al, af) -> (state, al, af)``
with a ``reset(batch)``; each is seeded and pure given its seed.
"""

from __future__ import annotations

import numpy as np

from safin.config import Physics
from safin.sim.state import TrafficState
from safin.types import FloatB

__all__ = [
    "CHANNELS",
    "NOISE_MODES",
    "BiasErrors",
    "OptimisticErrors",
    "Perception",
    "ScheduledErrors",
    "UniformErrors",
    "apply_errors",
    "make_perception",
]

NOISE_MODES = ("none", "uniform", "bias", "adversarial")
"""Values of ``--noise``."""

CHANNELS = ("xl", "vxl", "xf", "vxf", "al", "af")
"""The measured quantities, in the column order of error arrays (B, 6)."""


def _bounds(phys: Physics) -> np.ndarray:
    """(6,) error bounds of :data:`CHANNELS`."""
    ex, ev, ea = phys.err_x, phys.err_v, phys.err_a
    return np.array([ex, ev, ex, ev, ea, ea])


def apply_errors(
    state: TrafficState, al: FloatB, af: FloatB, unit: np.ndarray, phys: Physics
) -> tuple[TrafficState, FloatB, FloatB]:
    """The measurement: truth + ``unit`` · bound per channel (speeds clipped at 0).

    Args:
        state: (B,) true states.
        al: (B,) L's true acceleration [m/s^2].
        af: (B,) F's true acceleration [m/s^2].
        unit: (B, 6) errors in units of the bounds, each in [−1, 1] (:data:`CHANNELS`).
        phys: The world's constants (err_x, err_v, err_a).
    """
    e = np.clip(unit, -1.0, 1.0) * _bounds(phys)[None, :]
    meas = state.replace(
        xl=state.xl + e[:, 0],
        vxl=np.maximum(state.vxl + e[:, 1], 0.0),
        xf=state.xf + e[:, 2],
        vxf=np.maximum(state.vxf + e[:, 3], 0.0),
    )
    return meas, al + e[:, 4], af + e[:, 5]


class Perception:
    """Base of the error models: ``reset(batch)``, then one call per step."""

    def __init__(self, phys: Physics) -> None:
        self.phys = phys
        self.batch = 0

    def reset(self, batch: int) -> None:
        """Start a new batch of ``batch`` scenarios."""
        self.batch = batch

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """(B, 6) errors in units of the bounds at step k (time t)."""
        raise NotImplementedError

    def __call__(
        self, k: int, t: float, state: TrafficState, al: FloatB, af: FloatB
    ) -> tuple[TrafficState, FloatB, FloatB]:
        """The measured (state, a_l, a_f) at step k."""
        return apply_errors(
            state, al, af, self.unit_errors(k, t, state.batch), self.phys
        )


class UniformErrors(Perception):
    """Independent errors at every step, uniform within the bounds."""

    def __init__(self, phys: Physics, seed: int | np.random.SeedSequence) -> None:
        super().__init__(phys)
        self.rng = np.random.default_rng(seed)

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """Fresh U[−1, 1] draws."""
        return self.rng.uniform(-1.0, 1.0, (batch, len(CHANNELS)))


class BiasErrors(Perception):
    """A slowly varying bias: bound · sin(2π t / T + φ), T ~ U[4, 16] s, φ ~ U[0, 2π)."""

    def __init__(self, phys: Physics, seed: int | np.random.SeedSequence) -> None:
        super().__init__(phys)
        self.rng = np.random.default_rng(seed)
        self.period = np.ones((0, len(CHANNELS)))
        self.phase = np.zeros((0, len(CHANNELS)))

    def reset(self, batch: int) -> None:
        """Draw each scenario's periods and phases."""
        super().reset(batch)
        self.period = self.rng.uniform(4.0, 16.0, (batch, len(CHANNELS)))
        self.phase = self.rng.uniform(0.0, 2.0 * np.pi, (batch, len(CHANNELS)))

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """The bias at time t."""
        if self.period.shape[0] != batch:
            self.reset(batch)
        return np.asarray(np.sin(2.0 * np.pi * t / self.period + self.phase))


class OptimisticErrors(Perception):
    """The corner the robust analysis guards against, at every step.

    L is seen err_x further ahead and err_v faster, F err_x further behind and err_v
    slower (the measured gaps and closing speeds flattered by the full bound), L's
    acceleration err_a higher and F's err_a lower.
    """

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """The constant corner (+1, +1, −1, −1, +1, −1)."""
        return np.tile(np.array([1.0, 1.0, -1.0, -1.0, 1.0, -1.0]), (batch, 1))


class ScheduledErrors(Perception):
    """Errors given per scenario as a piecewise-constant schedule (the falsifier's).

    Args:
        phys: The world's constants.
        unit: (B, K, 6) errors in units of the bounds on K equal segments of
            ``horizon``.
        horizon: Length of the schedule [s].
    """

    def __init__(self, phys: Physics, unit: np.ndarray, horizon: float) -> None:
        super().__init__(phys)
        self.unit = np.clip(np.asarray(unit, dtype=np.float64), -1.0, 1.0)
        if self.unit.ndim != 3 or self.unit.shape[2] != len(CHANNELS):
            raise ValueError(f"errors: expected (B, K, 6), got {self.unit.shape}")
        self.horizon = float(horizon)

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """The segment holding t."""
        n_seg = self.unit.shape[1]
        j = min(int(t / self.horizon * n_seg), n_seg - 1)
        return np.asarray(self.unit[:batch, j, :])

    def take(self, idx: np.ndarray | slice) -> ScheduledErrors:
        """The schedules of a sub-batch."""
        return ScheduledErrors(self.phys, self.unit[idx], self.horizon)


def make_perception(
    mode: str, phys: Physics, seed: int | np.random.SeedSequence = 0
) -> Perception | None:
    """The world's error model by name (:data:`NOISE_MODES`); None for exact perception.

    ``none``, or a world without error bounds, gives None. ``adversarial`` outside the
    falsifier is :class:`OptimisticErrors`.

    Raises:
        ValueError: Unknown mode.
    """
    if mode not in NOISE_MODES:
        raise ValueError(
            f"--noise: expected one of {', '.join(NOISE_MODES)}, got {mode!r}"
        )
    if mode == "none" or not np.any(_bounds(phys) > 0):
        return None
    if mode == "uniform":
        return UniformErrors(phys, seed)
    if mode == "bias":
        return BiasErrors(phys, seed)
    return OptimisticErrors(phys)
