"""The supervisor's lateral guards on recorded lane changes (US-101 events E132-t4.2,
E423-t2.7 and E124-t4.8).

E132-t4.2: with L braking and F closing (a perturbation the real-world falsifier
found), SafIn aborts after E has entered the target lane. Before the floor
(docs/method.md §6.8) it swung back into its original lane beside the replayed
own-lane follower passing there: an at-fault side collision. With the floor it stayed
in the target lane; with that follower in the evasion (§6.9) it aborts early enough
to be back in its lane before the follower arrives.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from safin.experiments.realworld.events import extract_events
from safin.experiments.realworld.modes import event_setup, perturbed_world
from safin.experiments.realworld.sim import (
    COLLISION_TYPES,
    at_fault,
    collision_type,
    simulate,
)
from safin.planners.registry import make_planner

# L's and F's perturbations [m/s^2] on five equal segments of the window
PERTURBATIONS = np.array(
    [
        [[-2.0, -2.0, 2.0, -2.0, -2.0], [-2.0, 2.0, -2.0, -2.0, -2.0]],
        [[-2.0, -2.0, 2.0, 2.0, 2.0], [-2.0, 2.0, 2.0, -2.0, -2.0]],
    ]
)


def test_safin_does_not_swing_back_into_passing_traffic(ngsim_dir: Path) -> None:
    (ev,) = [e for e in extract_events(ngsim_dir) if "E132-t4.2" in e.name]
    s = event_setup(ev)
    w = perturbed_world(s, PERTURBATIONS, "replay")
    tr = simulate(make_planner("safin", s.phys, assess="aggressive", dt=s.dt), w)
    assert not at_fault(w, tr).any()
    # With B in the evasion, E aborts while B is still far behind and is back in its
    # lane before B arrives: the replayed B, which cannot brake, then runs into E's
    # rear (its driver's doing); E never straddles the border beside it.
    types = collision_type(w, tr)
    own = s.traffic.index("own_follower")
    for i in np.flatnonzero(tr.collided):
        assert tr.collided_row[i] == own
        assert COLLISION_TYPES[int(types[i])] == "rear"


# E423-t2.7: L brakes, E hesitates across the border while the replayed own-lane
# follower B closes at 15 m/s against E's 7 m/s. Without B in the evasion E waited
# there, and B hit its side (at fault); with it, E returns while B is still far.
E423_PERTURBATIONS = np.array(
    [
        [[-1.61, -1.58, -1.96, -2.0, -2.0], [0.47, -2.0, -0.68, -2.0, -0.61]],
        [[-2.0, -2.0, -1.4, -1.2, -2.0], [0.26, -2.0, -1.29, -2.0, -0.66]],
        [[-0.62, -1.48, -2.0, -2.0, -2.0], [0.84, -1.32, -1.18, -2.0, 0.62]],
        [[-2.0, -1.84, -2.0, -2.0, -2.0], [-0.29, -1.29, -1.44, -2.0, 0.63]],
    ]
)

# E124-t4.8: E aborts, the floor (traffic passing in the original lane) blocks the
# return, and a fast target-lane vehicle (the recorded F's follower, which drives
# through the slowed F of the non-reactive replay) closes from behind. Steering into
# the target lane before it arrives was impossible: E now holds its lateral position
# between the two streams until they have passed.
E124_PERTURBATIONS = np.array(
    [
        [[-2.0, -1.24, -1.33, -1.61, -1.87], [-2.0, -1.27, -0.87, -0.35, 1.67]],
        [[-1.63, -2.0, -1.13, -2.0, -1.84], [-2.0, -1.21, -1.19, -0.93, -0.09]],
        [[-1.94, -1.87, -1.82, -1.34, -2.0], [-1.48, -1.3, -1.28, -2.0, 1.62]],
        [[-2.0, -2.0, -1.46, -2.0, -2.0], [-1.18, -2.0, -2.0, -1.49, 1.3]],
    ]
)


@pytest.mark.parametrize(
    ("event", "perturbations"),
    [("E423-t2.7", E423_PERTURBATIONS), ("E124-t4.8", E124_PERTURBATIONS)],
)
def test_safin_is_not_boxed_in_by_replayed_traffic(
    ngsim_dir: Path, event: str, perturbations: np.ndarray
) -> None:
    (ev,) = [e for e in extract_events(ngsim_dir) if event in e.name]
    s = event_setup(ev)
    w = perturbed_world(s, perturbations, "replay")
    tr = simulate(make_planner("safin", s.phys, assess="aggressive", dt=s.dt), w)
    assert not at_fault(w, tr).any()
