"""Planner names of the command line (docs/formats.md §2) and how to build them."""

from __future__ import annotations

from typing import TYPE_CHECKING

from safin.config import Physics
from safin.types import Planner

if TYPE_CHECKING:
    from safin.safety.assessment import Assessment
    from safin.safety.supervisor import Supervisor

__all__ = [
    "ASSESS_CHOICES",
    "AX_SEARCH",
    "PLANNER_CHOICES",
    "ax_search_grid",
    "make_assessment",
    "make_planner",
    "supervisor_class",
]

PLANNER_CHOICES = (
    "mpc",
    "mpc-wait",
    "nn",
    "nn-paper",
    "safin",
    "safin-paper",
    "safin-nominal",
    "lane-keep",
    "feedback",
    "rss",
    "mobil",
    "cbf",
)
"""Built-in planners; ``onnx:PATH`` runs an ONNX model with the docs/method.md §3.1 inputs."""


def ax_search_grid(phys: Physics) -> tuple[float, ...]:
    """The a_x values [m/s^2] the ``safin`` supervisor tries in place of the planner's.

    Used when a candidate is rejected (``Supervisor(ax_search=...)``; ``safin-paper``
    keeps the planner's a_x, as the paper does). Fractions of the limits, so that
    every value lies in [−a_x_d, a_x_a] whatever the constants:
    (−1, −2/3, −1/3, −1/6) · a_x_d, 0 and (1/4, 1/2, 1) · a_x_a; with the defaults
    (a_x_d = 6, a_x_a = 4) this is −6, −4, −2, −1, 0, 1, 2, 4.
    """
    d, a = float(phys.a_x_d), float(phys.a_x_a)
    grid = (-d, -d * 2.0 / 3.0, -d / 3.0, -d / 6.0, 0.0, a / 4.0, a / 2.0, a)
    return tuple(sorted(set(grid)))


AX_SEARCH = ax_search_grid(Physics())
"""The a_x search grid for the default constants (:func:`ax_search_grid`)."""
ASSESS_CHOICES = ("learned", "aggressive", "oracle")
"""Assessment of F used by the SafIn supervisor."""


def make_assessment(name: str, phys: Physics, *, paper: bool = False) -> Assessment:
    """The supervisor's assessment of F for the command line's ``--assess``.

    :func:`safin.safety.assessment.make_assessment` restricted to
    :data:`ASSESS_CHOICES` (``aggressive``, ``oracle``, ``learned``); ``paper``: the
    paper's threshold rule as written (for the ``safin-paper`` planners).
    """
    from safin.safety.assessment import make_assessment as build

    if name not in ASSESS_CHOICES:
        raise ValueError(
            f"--assess: expected one of {', '.join(ASSESS_CHOICES)}, got {name!r}"
        )
    return build(name, phys, paper=paper)


def supervisor_class(phys: Physics) -> type[Supervisor]:
    """The supervisor class for a world: plain in the ideal one, else robust.

    :class:`~safin.safety.supervisor.Supervisor` in the ideal world (τ = 0, exact
    perception), else :class:`~safin.safety.robust.RobustSupervisor` (told the
    world's latency and error bounds).
    """
    if phys.exact_world:
        from safin.safety.supervisor import Supervisor

        return Supervisor
    from safin.safety.robust import RobustSupervisor

    return RobustSupervisor


def make_planner(
    name: str,
    phys: Physics,
    *,
    assess: str = "learned",
    dt: float = 0.1,
) -> Planner:
    """Build the planner called ``name`` for the given physical constants.

    Args:
        name: One of :data:`PLANNER_CHOICES`, ``onnx:PATH``, ``safin:NAME`` (the
            supervisor over the planner ``NAME``, e.g. ``safin:onnx:model.onnx``) or
            ``safin-paper:NAME`` (the supervisor under the paper's rule over ``NAME``:
            no a_x search, F's assessment used at every step; ``safin-paper:nn-paper``
            is the paper's system as written, its seven-input networks included).
        phys: Physical constants of the scenarios it will drive.
        assess: For ``safin``: how F is assessed (:data:`ASSESS_CHOICES`).
        dt: Planner step [s].

    Raises:
        ValueError: Unknown name or assessment.
    """
    if assess not in ASSESS_CHOICES:
        raise ValueError(
            f"--assess: expected one of {', '.join(ASSESS_CHOICES)}, got {assess!r}"
        )
    if name == "lane-keep":
        from safin.planners.basic import LaneKeep

        return LaneKeep(a_y_max=phys.a_y_plan)
    if name == "feedback":
        from safin.planners.basic import FeedbackLaneChange

        return FeedbackLaneChange(phys)
    if name in ("mpc", "mpc-wait"):
        from safin.planners.mpc import MPCConfig, MPCPlanner

        # 'mpc' is the paper's baseline: it always attempts the lane change, so that
        # success + collision = 100 % (docs/method.md §7). 'mpc-wait' also decides whether the gap
        # is reachable and otherwise waits at the edge of its own lane.
        decision = "always" if name == "mpc" else "feasible"
        return MPCPlanner(phys, MPCConfig(lane_decision=decision), dt=dt)
    if name in ("nn", "nn-paper"):
        from safin.planners.neural import shipped_planner

        # 'nn': the seven inputs of the paper and L's acceleration (the default);
        # 'nn-paper': the paper's seven inputs only (README, 'Choices').
        return shipped_planner(
            "paper" if name == "nn-paper" else "leader-accel", lane_width=phys.w_l
        )
    if name in ("safin", "safin-paper", "safin-nominal"):
        from safin.planners.neural import shipped_planner

        # 'safin': the a_x search and the assessment relied on only to avoid an
        # abort; 'safin-paper': the paper's rule (docs/method.md §6.6, §10.3);
        # 'safin-nominal': 'safin' assuming τ = 0 and exact perception.
        paper = name == "safin-paper"
        told = phys.nominal() if name == "safin-nominal" else phys
        return supervisor_class(told)(
            shipped_planner(lane_width=phys.w_l),
            told,
            make_assessment(assess, told, paper=paper),
            dt=dt,
            ax_search=() if paper else ax_search_grid(phys),
            assessment_use="always" if paper else "to-avoid-abort",
        )
    if name == "rss":
        from safin.planners.neural import shipped_planner
        from safin.planners.rss import RSSPlanner

        # 'nn' under RSS (ad-rss's formulas and proper response)
        return RSSPlanner(shipped_planner(lane_width=phys.w_l), phys, dt=dt)
    if name == "mobil":
        from safin.planners.mobil import MobilPlanner

        return MobilPlanner(phys, dt=dt)
    if name == "cbf":
        from safin.planners.neural import shipped_planner
        from safin.safety.cbf import CBFFilter

        # 'nn' under a control-barrier-function safety filter
        return CBFFilter(shipped_planner(lane_width=phys.w_l), phys, dt=dt)
    if name.startswith(("safin:", "safin-paper:")):
        # The supervisor under any other planner, e.g. safin:onnx:model.onnx, safin:mpc;
        # 'safin-paper:' with the paper's rule, as 'safin-paper' over the shipped NN.
        prefix, inner_name = name.split(":", 1)
        paper = prefix == "safin-paper"
        inner = make_planner(inner_name, phys, assess=assess, dt=dt)
        return supervisor_class(phys)(
            inner,
            phys,
            make_assessment(assess, phys, paper=paper),
            dt=dt,
            ax_search=() if paper else ax_search_grid(phys),
            assessment_use="always" if paper else "to-avoid-abort",
        )
    if name.startswith("onnx:"):
        from safin.planners.onnx import OnnxPlanner

        return OnnxPlanner(name[len("onnx:") :])
    raise ValueError(
        f"--planner: expected one of {', '.join(PLANNER_CHOICES)}, onnx:PATH, "
        f"safin:NAME or safin-paper:NAME, got {name!r}"
    )
