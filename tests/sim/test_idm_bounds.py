"""What the cautious model assumes of an IDM F, and the h_s bound it implies."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from safin.config import IDMConfig, Physics, SimConfig
from safin.planners.registry import make_planner
from safin.sim.behavior import Behavior
from safin.sim.idm import CAUTIOUS, idm_accel, min_standstill_gap
from safin.sim.rollout import rollout
from safin.sim.scenario import (
    ScenarioBatch,
    ScenarioError,
    parse_scenario,
    sample_class,
)

PHYS = Physics()


def test_the_bound_is_where_idm_brakes_as_assumed_at_the_boundary() -> None:
    """At the smallest bumper gap the analysis accepts, max(p_m − l_v, min_gap), an
    IDM F brakes at least at a_x_f_d for every pair of speeds iff h_s >= the bound."""
    cfg = SimConfig().idm_follower
    h = min_standstill_gap(PHYS, cfg)
    assert h == pytest.approx(0.1 * math.sqrt(1 + 6 / 4))
    s_b = max(PHYS.p_m - PHYS.l_v, cfg.min_gap)
    rng = np.random.default_rng(3)
    v_f, v_e = rng.uniform(0, 40, 5000), rng.uniform(0, 40, 5000)
    for h_s, ok in ((h * (1 + 1e-9), True), (h * 0.9, False)):
        a = idm_accel(np.full(5000, s_b), v_f, v_e, v_e, h_s, 1e-6, cfg)
        assert bool(np.all(a <= -PHYS.a_x_f_d)) is ok
    assert min_standstill_gap(Physics(p_m=7.0), cfg) == pytest.approx(
        2.0 * math.sqrt(2.5)
    )


def _follower(h_s: float, mode: str = "cautious") -> dict[str, object]:
    return {
        "ego": {"x": 0.0, "y": 0.0, "vx": 20.0, "vy": 0.0},
        "leader": {"x": 30.0, "vx": 20.0, "behavior": {"type": "constant", "accel": 0}},
        "follower": {
            "x": -20.0,
            "vx": 20.0,
            "behavior": {"type": "idm", "mode": mode, "h_s": h_s, "t_g": 1e-6},
        },
    }


def test_scenario_files_refuse_a_cautious_f_below_the_bound() -> None:
    with pytest.raises(
        ScenarioError, match=r"follower\.behavior\.h_s: must be >= 0\.158"
    ):
        parse_scenario(_follower(0.001))
    parse_scenario(_follower(0.16))
    parse_scenario(_follower(0.001, "aggressive"))  # follows L: not the cautious model


def _cautious_runs(h_s: float, t_g: float, n: int) -> int:
    cfg = SimConfig()
    sc = ScenarioBatch.concat([sample_class(c, n, 21, cfg) for c in (1, 2, 3, 4)])
    b = sc.batch
    fol = Behavior.idm(np.full(b, CAUTIOUS), np.full(b, h_s), np.full(b, t_g))
    sc = dataclasses.replace(sc, follower=fol)
    pl = make_planner("safin", cfg.physics, assess="oracle")
    o = rollout(pl, sc, record=False).outcome
    return int((o.occupancy_violation | o.collided).sum())


@pytest.mark.slow
def test_closed_loop_at_the_bound_and_below() -> None:
    """Cautious IDM followers, the true assessment: none of 2,400 runs at h_s = the
    bound breaks a gap (t_g = 1e-6 s and 2 s); at h_s = 0.05 m they do."""
    h = min_standstill_gap(PHYS, IDMConfig())
    assert _cautious_runs(h, 1e-6, 300) == 0
    assert _cautious_runs(h, 2.0, 300) == 0
    assert _cautious_runs(0.05, 1e-6, 300) > 0
