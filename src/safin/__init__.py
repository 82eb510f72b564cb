"""safin: safety-driven interactive lane changing with neural-network planners."""

from safin.config import IDMConfig, Physics, SimConfig
from safin.sim.state import Observation, TrafficState
from safin.types import EgoCommand, Planner, PlanStep

__version__ = "0.1.0"

__all__ = [
    "EgoCommand",
    "IDMConfig",
    "Observation",
    "Physics",
    "PlanStep",
    "Planner",
    "SimConfig",
    "TrafficState",
    "__version__",
]
