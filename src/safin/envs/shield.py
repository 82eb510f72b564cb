"""The SafIn supervisor as a shield over an agent's actions (docs/method.md §6).

An RL agent is not a :class:`~safin.types.Planner`: it produces its action outside
the simulator's loop. :class:`AgentAction` turns a given action into a planner (it
returns what was last set), and :class:`Shield` runs the
:class:`~safin.safety.supervisor.Supervisor` over it, so every agent action is
checked (proceed), replaced by the paper's hesitation, or overridden by the exact
evasion (abort).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from safin.config import Physics
from safin.sim.state import Observation
from safin.types import BoolB, FloatB, PlanStep

__all__ = ["ASSESSMENTS", "AgentAction", "Shield", "make_assessment"]

ASSESSMENTS = ("learned", "aggressive", "oracle", "cautious")
"""Names accepted by :func:`make_assessment`."""


class AgentAction:
    """A planner that returns the action it was last given.

    Attributes:
        ax: (B,) longitudinal acceleration to return [m/s^2].
        ay: (B,) lateral acceleration to return [m/s^2].
    """

    def __init__(self) -> None:
        self.ax: FloatB = np.zeros(0)
        self.ay: FloatB = np.zeros(0)

    def set(self, ax: FloatB, ay: FloatB) -> None:
        """Set the action the next call returns."""
        self.ax = np.asarray(ax, dtype=np.float64)
        self.ay = np.asarray(ay, dtype=np.float64)

    def __call__(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """Planner protocol: the stored (a_x, a_y)."""
        b = obs.state.batch
        if self.ax.shape != (b,) or self.ay.shape != (b,):
            raise ValueError(
                f"agent action: expected shape ({b},), got {self.ax.shape} and {self.ay.shape}"
            )
        return self.ax, self.ay


def make_assessment(name: str, phys: Physics) -> Callable[[Observation], BoolB]:
    """F's assessment by name (:func:`safin.safety.assessment.make_assessment`).

    Raises:
        ValueError: Unknown name.
    """
    from safin.safety.assessment import make_assessment as _make

    return _make(name, phys)


class Shield:
    """The SafIn supervisor over externally given actions.

    Args:
        phys: Constants the supervisor assumes (the worst cases, the vehicle size).
        assess: An assessment name (:data:`ASSESSMENTS`) or an assessment callable.
        dt: Step [s].
        **supervisor_kw: Passed to :class:`~safin.safety.supervisor.Supervisor`
            (``hesitate_a_y``, ``within_step``).
    """

    def __init__(
        self,
        phys: Physics,
        assess: str | Callable[[Observation], BoolB] = "learned",
        dt: float = 0.1,
        **supervisor_kw: Any,
    ) -> None:
        from safin.safety.supervisor import Supervisor

        self.agent = AgentAction()
        a = make_assessment(assess, phys) if isinstance(assess, str) else assess
        self.supervisor = Supervisor(self.agent, phys, a, dt=dt, **supervisor_kw)

    def reset_rows(self, rows: np.ndarray, batch: int) -> None:
        """New episodes start in ``rows`` of a batch of ``batch``.

        The supervisor keeps no per-episode memory (each step is decided from the
        current state), so only a full reset is forwarded.
        """
        if rows.size == batch:
            self.supervisor.reset(batch)

    def __call__(self, obs: Observation, ax: FloatB, ay: FloatB) -> PlanStep:
        """Filter the agent's (a_x, a_y), each (B,) [m/s^2], through the supervisor.

        Returns:
            The supervisor's :class:`PlanStep` (``info``: ``decision``, ``mode``).
        """
        self.agent.set(ax, ay)
        return self.supervisor(obs)
