"""safin's all-vehicle collision check against the CommonRoad drivability checker.

Runs in the CommonRoad venv (scripts/test.sh: .venv-commonroad); skipped elsewhere.
Each small case is simulated by safin, exported as a CommonRoad file and checked by
``commonroad_dc``: verdict, first step and the vehicle hit must agree.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("commonroad_dc")

from safin.experiments.realworld.checker import check_file
from safin.experiments.realworld.export import EGO_ID, obstacle_id, write_run
from safin.experiments.realworld.modes import (
    challenging_world,
    event_setup,
    reactive_world,
    replay_world,
)
from safin.experiments.realworld.sim import simulate
from tests.experiments.realworld.conftest import road_with, synthetic_event
from tests.experiments.realworld.test_sim import change_now, keep_lane


def _agree(tmp_path: Path, w, planner) -> list[bool]:
    tr = simulate(planner, w)
    verdicts = []
    for b in range(w.batch):
        write_run(tmp_path, w, tr, b, f"run{b}")
        c = check_file(tmp_path / f"run{b}.xml", EGO_ID)
        assert c["collided"] == bool(tr.collided[b])
        if c["collided"]:
            assert c["collision_step"] == int(tr.collision_step[b])
            hit = obstacle_id(int(w.traffic.ids[int(tr.collided_row[b])]))
            assert hit in c["collided_with"]
        verdicts.append(c["collided"])
    return verdicts


def test_rear_end_into_p_and_a_clean_run(tmp_path: Path) -> None:
    s = event_setup(synthetic_event(road_with([(6, 80.0, 0.0, 0.0)])))
    assert _agree(tmp_path, replay_world(s), keep_lane) == [True]
    s2 = event_setup(synthetic_event())
    assert _agree(tmp_path, replay_world(s2), keep_lane) == [False]
    assert _agree(tmp_path, reactive_world(s2), keep_lane) == [False]


def test_side_collision_of_a_yawed_ego(tmp_path: Path) -> None:
    s = event_setup(synthetic_event())
    five = int(np.flatnonzero(s.traffic.ids == 5)[0])
    w = dataclasses.replace(
        replay_world(s), ego_x0=np.asarray([s.traffic.x[five, 0] - 1.0])
    )
    assert _agree(tmp_path, w, change_now) == [True]


@pytest.mark.parametrize(("offset", "hit"), [(0.01, False), (-0.01, True)])
def test_one_centimetre_either_side(tmp_path: Path, offset: float, hit: bool) -> None:
    """A vehicle beside E whose side is 1 cm off E's (or 1 cm into it)."""
    s = event_setup(synthetic_event())
    five = int(np.flatnonzero(s.traffic.ids == 5)[0])
    half = 0.5 * (s.event.ego_size[1] + s.traffic.width[five])
    y = s.traffic.y.copy()
    y[five] = half + offset
    heading = s.traffic.heading.copy()
    heading[five] = 0.0
    tr = dataclasses.replace(s.traffic, y=y, heading=heading)
    w = dataclasses.replace(
        replay_world(s), traffic=tr, ego_x0=np.asarray([s.traffic.x[five, 0]])
    )

    def straight(obs):
        b = obs.state.batch
        return np.zeros(b), np.zeros(b)

    assert _agree(tmp_path, w, straight) == [hit]


def test_challenging_variants(tmp_path: Path) -> None:
    s = event_setup(synthetic_event())
    w, _ = challenging_world(s, 6, seed=1, event_index=0)
    _agree(tmp_path, w, change_now)
