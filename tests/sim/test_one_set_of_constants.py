"""One set of constants: the simulated world obeys the constants the supervisor is told.

Every physical constant is varied in turn; the drivers of L and F (the paper's
classes: constant L, IDM F; and IDM leaders that brake at their clip towards a lower
desired speed) are built from the same :class:`~safin.config.SimConfig`, and the
supervisor under the unconditional (``aggressive``) and the true (``oracle``)
assessment must then keep every gap: no occupancy violation, no collision.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safin.config import IDMConfig, Physics, SimConfig
from safin.planners.registry import make_planner
from safin.sim.behavior import Behavior
from safin.sim.idm import AGGRESSIVE, follower_idm_accel, idm_accel
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch, sample_class

VARIED = {
    "a_x_d=4": {"a_x_d": 4.0, "a_x_f_d": 4.0},
    "a_x_d=8": {"a_x_d": 8.0},
    "a_x_a=2": {"a_x_a": 2.0},
    "a_x_a=6": {"a_x_a": 6.0, "a_x_f_a": 6.0},
    "a_x_f_a=2.5": {"a_x_f_a": 2.5},
    "a_x_f_d=3": {"a_x_f_d": 3.0},
    "a_y_evasion=1": {"a_y_evasion": 1.0},
    "a_y_plan=0.5": {"a_y_plan": 0.5},
    "p_m=7": {"p_m": 7.0},
    "l_v=4,p_m=4": {"l_v": 4.0, "p_m": 4.0},
    "w_l=4,w_v=1.8": {"w_l": 4.0, "w_v": 1.8},
    "tol=1e-3": {"tol": 1e-3},
    "a_th=1": {"a_th": 1.0},
}


def _scenarios(phys: Physics, n: int, seed: int) -> ScenarioBatch:
    """Class 1 and 3 scenarios; a third of them with an IDM leader that brakes hard
    towards a desired speed below its own (it brakes at its clip, −a_x_d)."""
    cfg = SimConfig(physics=phys)
    sc = ScenarioBatch.concat(
        [sample_class(1, n, seed, cfg), sample_class(3, n, seed, cfg)]
    )
    rng = np.random.default_rng(seed)
    b = sc.batch
    idm_l = rng.random(b) < 1 / 3
    v_m = sc.state0.vxl * rng.uniform(0.0, 0.8, b)
    lead_idm = Behavior.idm(np.full(b, AGGRESSIVE), 2.0, 1.0, v_m)
    rows = np.flatnonzero(idm_l)
    other = np.flatnonzero(~idm_l)
    order = np.argsort(np.concatenate([rows, other]))
    leader = Behavior.concat([lead_idm.take(rows), sc.leader.take(other)]).take(order)
    return dataclasses.replace(sc, leader=leader)


@pytest.mark.slow
@pytest.mark.parametrize("change", list(VARIED.values()), ids=list(VARIED))
def test_closed_loop_keeps_the_varied_constants(change: dict[str, float]) -> None:
    """Before the constants were shared, a_x_d = 4 gave 6 collisions in 600 runs
    (L and IDM leaders still braked at −6)."""
    phys = dataclasses.replace(Physics(), **change)
    sc = _scenarios(phys, 300, seed=5)
    for planner, assess in (
        ("safin", "aggressive"),
        ("safin", "oracle"),
        ("safin-paper", "aggressive"),
    ):
        pl = make_planner(planner, phys, assess=assess)
        o = rollout(pl, sc, record=False).outcome
        assert int(o.collided.sum()) == 0, (planner, assess)
        assert int(o.occupancy_violation.sum()) == 0, (planner, assess)


def test_idm_clip_and_gains_follow_the_constants() -> None:
    """The IDM's a, b and clip are a_x_a, a_x_d and [−a_x_d, a_x_a]; F's top is
    also capped at a_x_f_a, the worst case the analysis assumes of it."""
    phys = Physics(a_x_a=3.0, a_x_d=4.5, a_x_f_a=2.5, a_x_f_d=4.5)
    cfg = SimConfig(physics=phys)
    for idm in (cfg.idm_leader, cfg.idm_follower):
        assert (idm.a, idm.b, idm.a_min) == (3.0, 4.5, -4.5)
    assert cfg.idm_leader.a_max == 3.0 and cfg.idm_follower.a_max == 2.5
    # A leader far above its desired speed brakes at −a_x_d, not at −6.
    a = idm_accel(
        np.array([np.inf]), np.array([30.0]), np.array([30.0]), np.array([5.0]),
        2.0, 1.0, cfg.idm_leader,
    )  # fmt: skip
    assert a[0] == -4.5
    # An aggressive F on a free road accelerates at a_x_f_a at most.
    af = follower_idm_accel(
        np.array([0.0]), np.array([30.0]), np.array([1e6]), np.array([30.0]),
        np.array([-20.0]), np.array([0.0]), np.array([AGGRESSIVE]), 2.0, 1.0,
        phys.l_v, cfg.idm_follower,
    )  # fmt: skip
    assert af[0] == 2.5


def test_an_idm_config_that_contradicts_the_constants_is_refused() -> None:
    phys = Physics(a_x_d=4.0, a_x_f_d=4.0)
    with pytest.raises(ValueError, match=r"idm\.a_min"):
        SimConfig(physics=phys, idm=IDMConfig(a_min=-7.0))
    # The defaults and the tunables (delta, floors) are free.
    SimConfig(physics=phys, idm=IDMConfig(delta=3.0, min_v_m=0.5))
    with pytest.raises(ValueError, match="a_x_f_d"):
        SimConfig(physics=Physics(a_x_f_d=8.0))
