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

__all__ = [
    "ASSESSMENTS",
    "FILTER_SHIELDS",
    "AgentAction",
    "FilterShield",
    "Shield",
    "make_assessment",
]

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
        phys: Constants the supervisor assumes (the worst cases, the vehicle size);
            with a latency or error bounds the robust supervisor
            (:class:`~safin.safety.robust.RobustSupervisor`) runs.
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
        from safin.safety.robust import RobustSupervisor
        from safin.safety.supervisor import Supervisor

        self.agent = AgentAction()
        a = make_assessment(assess, phys) if isinstance(assess, str) else assess
        # Error bounds get the robust supervisor. The environments that use the
        # shield apply a command within its step, so a latency is refused.
        if phys.latency > 0:
            raise ValueError(
                f"latency: the shield's environments apply each command at once, "
                f"so it must be 0, got {phys.latency:g} s"
            )
        self._robust = not phys.exact_world
        cls = RobustSupervisor if self._robust else Supervisor
        self.supervisor = cls(self.agent, phys, a, dt=dt, **supervisor_kw)

    def reset_rows(self, rows: np.ndarray, batch: int) -> None:
        """New episodes start in ``rows`` of a batch of ``batch``.

        The supervisor keeps no per-episode memory (each step is decided from the
        current state), so only a full reset is forwarded. The robust supervisor's
        interval observer does remember the last bounds: it is reset for every row
        (without a latency that only forgets how much the bounds had tightened,
        which is sound).
        """
        if rows.size == batch or self._robust:
            self.supervisor.reset(batch)

    def __call__(self, obs: Observation, ax: FloatB, ay: FloatB) -> PlanStep:
        """Filter the agent's (a_x, a_y), each (B,) [m/s^2], through the supervisor.

        Returns:
            The supervisor's :class:`PlanStep` (``info``: ``decision``, ``mode``).
        """
        self.agent.set(ax, ay)
        return self.supervisor(obs)


FILTER_SHIELDS = ("rss", "cbf")
"""The other safety filters usable as a shield (``shield="rss"`` / ``"cbf"``)."""


class FilterShield:
    """RSS or the CBF filter over externally given actions.

    :class:`~safin.planners.rss.RSSPlanner` or :class:`~safin.safety.cbf.CBFFilter`
    with :class:`AgentAction` as the nominal planner.

    Reports ``decision`` 1 where the filter changed the action (0 otherwise) and
    ``mode`` −1 (these filters do not assess F), so the environments' intervention
    penalty and info work as with :class:`Shield`.

    Args:
        kind: ``"rss"`` or ``"cbf"``.
        phys: Physical constants.
        dt: Step [s].
    """

    def __init__(self, kind: str, phys: Physics, dt: float = 0.1) -> None:
        self.agent = AgentAction()
        self.kind = kind
        if kind == "rss":
            from safin.planners.rss import RSSPlanner

            self.filter: Any = RSSPlanner(self.agent, phys, dt=dt)
        elif kind == "cbf":
            from safin.safety.cbf import CBFFilter

            self.filter = CBFFilter(self.agent, phys, dt=dt)
        else:
            raise ValueError(
                f"shield: expected True, False or one of {', '.join(FILTER_SHIELDS)}, "
                f"got {kind!r}"
            )

    def reset_rows(self, rows: np.ndarray, batch: int) -> None:
        """New episodes start in ``rows``: forget RSS's memory of those pairs."""
        reset_rows = getattr(self.filter, "reset_rows", None)
        if callable(reset_rows):
            reset_rows(rows, batch)

    def __call__(self, obs: Observation, ax: FloatB, ay: FloatB) -> PlanStep:
        """Filter the agent's (a_x, a_y), each (B,) [m/s^2]."""
        self.agent.set(ax, ay)
        plan: PlanStep = self.filter(obs)
        changed = (np.abs(plan.ax - self.agent.ax) > 1e-12) | (
            np.abs(plan.ay - self.agent.ay) > 1e-12
        )
        info = dict(plan.info)
        info["decision"] = changed.astype(np.int8)
        info["mode"] = np.full(obs.state.batch, -1, np.int8)
        return PlanStep(ax=plan.ax, ay=plan.ay, command=plan.command, info=info)
