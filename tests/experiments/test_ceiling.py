"""The clairvoyant ceiling: lateral entry steps, soundness by replay, and dominance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from safin.config import Physics, SimConfig
from safin.experiments.ceiling import (
    CeilingConfig,
    entry_steps,
    lateral_profile,
    replay,
    run_ceiling,
    search,
)
from safin.planners.registry import make_planner
from safin.sim.behavior import Behavior
from safin.sim.dynamics import integrate
from safin.sim.rollout import rollout
from safin.sim.scenario import ScenarioBatch, sample_class
from safin.sim.state import TrafficState

PHYS = Physics()


def test_entry_steps_are_exact() -> None:
    ws, ks = entry_steps(100, PHYS, 1.0, 0.1)
    assert np.all(np.diff(ks) > 0) and ks[0] == 18  # y = t²/2 > 1.5 first at 1.8 s
    for w, ke in zip(ws, ks, strict=True):
        ay = lateral_profile(int(w), 100, PHYS, 1.0, 0.1)
        y, vy, ys = np.zeros(1), np.zeros(1), []
        for k in range(100):
            y, vy = integrate(y, vy, ay[k : k + 1], 0.1)
            ys.append(y[0])
        yy = np.array(ys)
        band = PHYS.w_l - PHYS.w_v
        assert np.all(yy[: ke - 1] <= band) and np.all(yy[ke - 1 :] > band)
        assert yy[-1] >= PHYS.w_l / 2 and np.all(np.abs(ay) <= 1.0)


def _scenario(horizon: float, **kw: float) -> ScenarioBatch:
    base = dict(x=0.0, y=0.0, vx=30.0, vy=0.0, xl=20.0, vxl=30.0, xf=-20.0, vxf=30.0)
    base.update(kw)
    s0 = TrafficState.from_arrays(**base)
    return ScenarioBatch(
        s0,
        Behavior.constant(np.zeros(1)),
        Behavior.idm(np.ones(1, np.int8), np.full(1, 6.0), np.full(1, 1.5)),
        SimConfig(horizon=horizon),
        np.zeros(1, np.int8),
    )


def test_too_short_a_horizon_has_no_solution() -> None:
    solved, kmin, *_ = search(_scenario(1.5), CeilingConfig())
    assert not solved[0] and kmin[0] == np.iinfo(np.int64).max


def test_found_trajectories_succeed_in_the_simulator() -> None:
    c = CeilingConfig(n=60)
    sc = sample_class(4, 60, 0)
    solved, _, bp, bw = search(sc, c)
    idx = np.flatnonzero(solved)
    assert idx.size > 0
    assert replay(sc.take(idx), c, bp[idx], bw[idx]).all()


def test_search_solves_whatever_a_planner_solves() -> None:
    # the search is a lower bound of the clairvoyant optimum: it must at least find
    # the scenarios a real planner (with the same lateral limit) completes
    sc = sample_class(3, 80, 1)
    solved, *_ = search(sc, CeilingConfig())
    ok = rollout(make_planner("safin", PHYS), sc, record=False).outcome.success
    assert not np.any(ok & ~solved)


def test_run_writes_a_table(tmp_path: Path) -> None:
    rows = run_ceiling(
        CeilingConfig(n=20, classes=(2,), verify=20), tmp_path, progress=False
    )
    assert rows[0]["n"] == 20 and 0 <= rows[0]["ceiling"] <= 1
    meta = json.loads((tmp_path / "ceiling.json").read_text())
    assert meta["rows"][0]["class"] == 2 and "version" in json.dumps(meta)
    assert (tmp_path / "ceiling.md").read_text().startswith("# The clairvoyant")


def test_class5_search_is_sound_and_sees_p() -> None:
    """With the own-lane leader P: every found trajectory succeeds in the simulator
    (no collision with P either), the search solves whatever SafIn solves, and a P
    braking at D right in front of E removes the solutions that stay behind it."""
    from safin.experiments.ceiling import exit_steps

    ws, ks = entry_steps(100, PHYS, 1.0, 0.1)
    kx = exit_steps(ws, 100, PHYS, 1.0, 0.1)
    assert np.all(np.diff(kx) >= 0) and np.all(kx > ks)
    for w, k_exit in zip(ws[::7], kx[::7], strict=True):
        ay = lateral_profile(int(w), 100, PHYS, 1.0, 0.1)
        y, vy, ys = np.zeros(1), np.zeros(1), []
        for k in range(100):
            y, vy = integrate(y, vy, ay[k : k + 1], 0.1)
            ys.append(y[0])
        yy = np.array(ys)  # p_y at steps 1..100
        assert np.all(yy[: k_exit - 1] < PHYS.w_v)
        assert k_exit == 101 or yy[k_exit - 1] >= PHYS.w_v
    c = CeilingConfig(n=60, classes=(5,))
    sc = sample_class(5, 60, 0)
    solved, _, bp, bw = search(sc, c)
    idx = np.flatnonzero(solved)
    assert idx.size > 0
    assert replay(sc.take(idx), c, bp[idx], bw[idx]).all()
    ok = rollout(make_planner("safin", PHYS), sc, record=False).outcome.success
    assert not np.any(ok & ~solved)
    # the same scenarios without P (class 4) solve at least as many
    solved4, *_ = search(sample_class(4, 60, 0), CeilingConfig(n=60, classes=(4,)))
    assert not np.any(solved & ~solved4)
