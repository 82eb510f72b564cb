"""Array aliases, the planner protocol and the ego command (the bottom of the package).

Everything here is plain data and protocols, so that ``sim/`` can drive any planner
without importing ``planners/`` or ``safety/``.

Shape convention: ``B`` is the batch of scenarios, ``K`` the phases of a command inside
one step.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, TypeAlias, runtime_checkable

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from safin.sim.state import Observation

__all__ = [
    "BoolB",
    "EgoCommand",
    "FloatB",
    "IntB",
    "PlanStep",
    "Planner",
    "PlannerOutput",
]

FloatB: TypeAlias = npt.NDArray[np.float64]
"""A ``(B,)`` (or ``(B, K)``) float64 array."""
IntB: TypeAlias = npt.NDArray[np.int8]
"""A ``(B,)`` small-integer array (modes, decisions)."""
BoolB: TypeAlias = npt.NDArray[np.bool_]
"""A ``(B,)`` boolean mask."""


@dataclass(frozen=True, slots=True)
class EgoCommand:
    """Piecewise-constant ego accelerations inside one step, integrated exactly.

    Phase k of the longitudinal command holds ``ax[:, k]`` from ``tx[:, k-1]`` (0 for
    k = 0) to ``tx[:, k]``; likewise laterally. The last end time must be the step dt.
    This is how an evasion that switches acceleration inside a step (docs/method.md §2.1, 6.4) is
    applied without the zero-order-hold error.

    Attributes:
        ax: (B, K) longitudinal accelerations [m/s^2].
        tx: (B, K) end times of the longitudinal phases within the step [s].
        ay: (B, K) lateral accelerations [m/s^2].
        ty: (B, K) end times of the lateral phases within the step [s].
    """

    ax: FloatB
    tx: FloatB
    ay: FloatB
    ty: FloatB


@dataclass(frozen=True, slots=True)
class PlanStep:
    """A planner's output for one step, with optional exact command and diagnostics.

    Attributes:
        ax: (B,) longitudinal acceleration, the step mean when ``command`` is set [m/s^2].
        ay: (B,) lateral acceleration, the step mean when ``command`` is set [m/s^2].
        command: Exact in-step profile; None means hold (ax, ay) over the step.
        info: Per-step diagnostics, each a (B,) array (e.g. the supervisor's
            ``decision`` and assessed ``mode``), recorded by the rollout.
    """

    ax: FloatB
    ay: FloatB
    command: EgoCommand | None = None
    info: Mapping[str, np.ndarray] = field(default_factory=dict)


PlannerOutput: TypeAlias = "tuple[FloatB, FloatB] | PlanStep"


@runtime_checkable
class Planner(Protocol):
    """Anything that maps a batch of observations to ego accelerations.

    A plain function ``f(obs) -> (a_x, a_y)`` qualifies. Stateful planners (the MPC's
    warm start, the supervisor's records) may also define ``reset(batch: int)``, which
    the rollout calls before the first step.
    """

    def __call__(self, obs: Observation, /) -> PlannerOutput:
        """Return (a_x, a_y), each (B,), or a :class:`PlanStep`."""
        ...
