"""Synthetic real-world events (no recording needed) for the closed-loop tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from safin.experiments.realworld import (
    ExtractionRules,
    LaneChangeEvent,
    find_events,
    recording_from_commonroad,
)
from safin.experiments.realworld.modes import EventSetup, event_setup
from tests.integrations.conftest import DT, Road, Vehicle, basic_road


def synthetic_event(road: Road | None = None) -> LaneChangeEvent:
    """The one lane change of ``road`` (default: the basic synthetic road)."""
    road = road or basic_road()
    (ev,) = find_events(recording_from_commonroad(road.scenario()), ExtractionRules())
    return ev


def road_with(extra: list[tuple[int, float, float, float]], **kw: float) -> Road:
    """The basic road plus vehicles (id, s0 [m], speed [m/s], lateral y [m])."""
    road = basic_road(**kw)
    t = road.vehicles[0].t
    for vid, s0, v, y in extra:
        road.vehicles.append(Vehicle(vid, t, s0 + v * t, np.full_like(t, y)))
    return road


@pytest.fixture
def event() -> LaneChangeEvent:
    return synthetic_event()


@pytest.fixture
def setup_of() -> Callable[[LaneChangeEvent], EventSetup]:
    return event_setup


__all__ = ["DT", "road_with", "synthetic_event"]
