"""The supervisor's lateral guards on a recorded lane change (US-101 event E132-t4.2).

With L braking and F closing (a perturbation the real-world falsifier found), SafIn
aborts after E has entered the target lane. Before the floor (docs/method.md §6.8)
it swung back into its original lane beside the replayed own-lane follower passing
there: an at-fault side collision. With the floor it stays in the target lane.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from safin.experiments.realworld.events import extract_events
from safin.experiments.realworld.modes import event_setup, perturbed_world
from safin.experiments.realworld.sim import at_fault, simulate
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
    assert not tr.collided.any()
    assert not at_fault(w, tr).any()
    # it did abort, and kept to the target lane while the follower passed
    kept = tr.info["side_kept"].astype(bool)
    assert kept.any(axis=0).all()
    own = s.traffic.index("own_follower")
    assert own is not None
    assert np.nanmin(tr.margin[:, :, own]) > 0.0
