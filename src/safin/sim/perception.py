"""Perception errors the simulator injects into what the planner sees.

The ego's own state is exact (its odometry); the other vehicles are measured: the
planner, the assessment and the supervisor see p_{x,l}, v_{x,l}, p_{x,f}, v_{x,f} with
errors within ±``err_x`` [m] and ±``err_v`` [m/s], and L's and F's accelerations with
errors within ±``err_a`` [m/s²] (the constants of :class:`~safin.config.Physics` that
describe the world). The own-lane leader P, where the state has one, is measured
like L: p_{x,P}, v_{x,P} within ±``err_x``, ±``err_v`` (:data:`P_CHANNELS`; its
acceleration ``Observation.ap``, read only by the CBF baseline, is passed exact).
P's errors come from a stream of their own, so L's and F's are the same draws with
and without P. Measured speeds are clipped at 0 (the clipped value is still within
the bound of the true, non-negative speed). The true state drives the simulation and
the metrics.

Error modes (:data:`NOISE_MODES`):

* ``none``: exact measurements;
* ``uniform``: independent at every step, uniform within the bounds;
* ``bias``: slowly varying: ``bound · sin(2π t / T + φ)`` per channel and scenario,
  with T ~ U[4, 16] s and φ ~ U[0, 2π) (a calibration error that drifts);
* ``adversarial``: chosen against the safety analysis. In the falsifier the errors are
  search variables (:class:`ScheduledErrors`, piecewise constant in time within the
  bounds); elsewhere they are the optimistic corner the robust analysis guards
  against (:class:`OptimisticErrors`): L and P seen further ahead and faster, F
  further behind and slower, L's acceleration higher and F's lower.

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
    "P_CHANNELS",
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

P_CHANNELS = ("xp", "vxp")
"""The own-lane leader's measured quantities, in the column order of (B, 2) arrays."""

_P_STREAM = 0x4F574E50
"""Spawn-key word of P's error stream (a child of the model's seed, distinct from
the children a caller spawns with ``SeedSequence.spawn``)."""


def _bounds(phys: Physics) -> np.ndarray:
    """(6,) error bounds of :data:`CHANNELS`."""
    ex, ev, ea = phys.err_x, phys.err_v, phys.err_a
    return np.array([ex, ev, ex, ev, ea, ea])


def _p_bounds(phys: Physics) -> np.ndarray:
    """(2,) error bounds of :data:`P_CHANNELS` (those of L's position and speed)."""
    return np.array([phys.err_x, phys.err_v])


def _p_seed(seed: int | np.random.SeedSequence) -> np.random.SeedSequence:
    """The seed of P's error stream: a fixed child of ``seed``."""
    ss = (
        seed
        if isinstance(seed, np.random.SeedSequence)
        else np.random.SeedSequence(seed)
    )
    return np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, _P_STREAM))


def apply_errors(
    state: TrafficState,
    al: FloatB,
    af: FloatB,
    unit: np.ndarray,
    phys: Physics,
    p_unit: np.ndarray | None = None,
) -> tuple[TrafficState, FloatB, FloatB]:
    """The measurement: truth + ``unit`` · bound per channel (speeds clipped at 0).

    Args:
        state: (B,) true states.
        al: (B,) L's true acceleration [m/s^2].
        af: (B,) F's true acceleration [m/s^2].
        unit: (B, 6) errors in units of the bounds, each in [−1, 1] (:data:`CHANNELS`).
        phys: The world's constants (err_x, err_v, err_a).
        p_unit: (B, 2) errors of the own-lane leader P in units of err_x, err_v
            (:data:`P_CHANNELS`); ignored where the state has no P, P exact when None.
    """
    e = np.clip(unit, -1.0, 1.0) * _bounds(phys)[None, :]
    meas = state.replace(
        xl=state.xl + e[:, 0],
        vxl=np.maximum(state.vxl + e[:, 1], 0.0),
        xf=state.xf + e[:, 2],
        vxf=np.maximum(state.vxf + e[:, 3], 0.0),
    )
    if p_unit is not None and state.xp is not None and state.vxp is not None:
        ep = np.clip(p_unit, -1.0, 1.0) * _p_bounds(phys)[None, :]
        meas = meas.replace(
            xp=state.xp + ep[:, 0], vxp=np.maximum(state.vxp + ep[:, 1], 0.0)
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

    def p_unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """(B, 2) errors of the own-lane leader P in units of the bounds at step k."""
        raise NotImplementedError

    def __call__(
        self, k: int, t: float, state: TrafficState, al: FloatB, af: FloatB
    ) -> tuple[TrafficState, FloatB, FloatB]:
        """The measured (state, a_l, a_f) at step k (P's state too, where present)."""
        b = state.batch
        unit = self.unit_errors(k, t, b)
        p_unit = self.p_unit_errors(k, t, b) if state.xp is not None else None
        return apply_errors(state, al, af, unit, self.phys, p_unit)


class UniformErrors(Perception):
    """Independent errors at every step, uniform within the bounds."""

    def __init__(self, phys: Physics, seed: int | np.random.SeedSequence) -> None:
        super().__init__(phys)
        self.rng = np.random.default_rng(seed)
        self.rng_p = np.random.default_rng(_p_seed(seed))

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """Fresh U[−1, 1] draws."""
        return self.rng.uniform(-1.0, 1.0, (batch, len(CHANNELS)))

    def p_unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """Fresh U[−1, 1] draws from P's own stream."""
        return self.rng_p.uniform(-1.0, 1.0, (batch, len(P_CHANNELS)))


class BiasErrors(Perception):
    """A slowly varying bias: bound · sin(2π t / T + φ), T ~ U[4, 16] s, φ ~ U[0, 2π)."""

    def __init__(self, phys: Physics, seed: int | np.random.SeedSequence) -> None:
        super().__init__(phys)
        self.rng = np.random.default_rng(seed)
        self.rng_p = np.random.default_rng(_p_seed(seed))
        self.period = np.ones((0, len(CHANNELS)))
        self.phase = np.zeros((0, len(CHANNELS)))
        self.period_p = np.ones((0, len(P_CHANNELS)))
        self.phase_p = np.zeros((0, len(P_CHANNELS)))

    def reset(self, batch: int) -> None:
        """Draw each scenario's periods and phases (P's from P's own stream)."""
        super().reset(batch)
        self.period = self.rng.uniform(4.0, 16.0, (batch, len(CHANNELS)))
        self.phase = self.rng.uniform(0.0, 2.0 * np.pi, (batch, len(CHANNELS)))
        self.period_p = self.rng_p.uniform(4.0, 16.0, (batch, len(P_CHANNELS)))
        self.phase_p = self.rng_p.uniform(0.0, 2.0 * np.pi, (batch, len(P_CHANNELS)))

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """The bias at time t."""
        if self.period.shape[0] != batch:
            self.reset(batch)
        return np.asarray(np.sin(2.0 * np.pi * t / self.period + self.phase))

    def p_unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """P's bias at time t."""
        if self.period_p.shape[0] != batch:
            self.reset(batch)
        return np.asarray(np.sin(2.0 * np.pi * t / self.period_p + self.phase_p))


class OptimisticErrors(Perception):
    """The corner the robust analysis guards against, at every step.

    L (and the own-lane leader P) is seen err_x further ahead and err_v faster, F
    err_x further behind and err_v slower (the measured gaps and closing speeds
    flattered by the full bound), L's acceleration err_a higher and F's err_a lower.
    """

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """The constant corner (+1, +1, −1, −1, +1, −1)."""
        return np.tile(np.array([1.0, 1.0, -1.0, -1.0, 1.0, -1.0]), (batch, 1))

    def p_unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """P's corner (+1, +1): seen ahead and faster, like L."""
        return np.ones((batch, len(P_CHANNELS)))


class ScheduledErrors(Perception):
    """Errors given per scenario as a piecewise-constant schedule (the falsifier's).

    Args:
        phys: The world's constants.
        unit: (B, K, 6) errors in units of the bounds on K equal segments of
            ``horizon`` (:data:`CHANNELS`), or (B, K, 8) with the own-lane leader's
            two (:data:`P_CHANNELS`) last; with six, P is measured exactly.
        horizon: Length of the schedule [s].
    """

    def __init__(self, phys: Physics, unit: np.ndarray, horizon: float) -> None:
        super().__init__(phys)
        self.unit = np.clip(np.asarray(unit, dtype=np.float64), -1.0, 1.0)
        n_ch = len(CHANNELS)
        if self.unit.ndim != 3 or self.unit.shape[2] not in (
            n_ch,
            n_ch + len(P_CHANNELS),
        ):
            raise ValueError(
                f"errors: expected (B, K, 6) or (B, K, 8), got {self.unit.shape}"
            )
        self.horizon = float(horizon)

    def _segment(self, t: float) -> int:
        n_seg = int(self.unit.shape[1])
        return min(int(t / self.horizon * n_seg), n_seg - 1)

    def unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """The segment holding t."""
        return np.asarray(self.unit[:batch, self._segment(t), : len(CHANNELS)])

    def p_unit_errors(self, k: int, t: float, batch: int) -> np.ndarray:
        """P's errors in the segment holding t (zeros without P channels)."""
        if self.unit.shape[2] == len(CHANNELS):
            return np.zeros((batch, len(P_CHANNELS)))
        return np.asarray(self.unit[:batch, self._segment(t), len(CHANNELS) :])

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
