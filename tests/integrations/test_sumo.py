"""SUMO co-simulation: pure helpers always; SUMO itself when eclipse-sumo is installed."""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from safin.config import Physics
from safin.integrations.sumo import (
    EGO_ID,
    ORIGINAL_LANE,
    TARGET_LANE,
    EpisodeLayout,
    SumoCosimConfig,
    TrafficConfig,
    integrate_ego,
    network_xml,
    routes_xml,
    sample_layout,
    sumo_available,
    target_lane_neighbours,
)
from safin.planners.basic import FeedbackLaneChange, LaneKeep
from safin.sim.dynamics import integrate, integrate_clipped
from safin.sim.state import Observation, TrafficState
from safin.types import EgoCommand, PlanStep

PHYS = Physics()

# ------------------------------------------------------------------ pure helpers


def test_neighbours_pick_nearest_in_target_lane() -> None:
    x = np.array([30.0, 12.0, -8.0, 5.0, -3.0])
    v = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    a = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    in_target = np.array([True, True, True, False, True])
    nb = target_lane_neighbours(0.0, 30.0, x, v, a, in_target, 150.0)
    # 5.0 is nearer ahead but in the original lane; -3 is the nearest behind.
    assert (nb.il, nb.xl, nb.vxl, nb.al) == (1, 12.0, 2.0, 0.2)
    assert (nb.if_, nb.xf, nb.vxf, nb.af) == (4, -3.0, 5.0, 0.5)


def test_neighbours_virtual_when_missing() -> None:
    nb = target_lane_neighbours(
        10.0,
        27.0,
        np.array([20.0]),
        np.array([1.0]),
        np.zeros(1),
        np.zeros(1, bool),
        150.0,
    )
    assert (nb.il, nb.xl, nb.vxl, nb.al) == (-1, 160.0, 27.0, 0.0)
    assert (nb.if_, nb.xf, nb.vxf, nb.af) == (-1, -140.0, 27.0, 0.0)


def test_neighbour_alongside_counts_as_leader() -> None:
    nb = target_lane_neighbours(
        0.0,
        30.0,
        np.array([0.0]),
        np.array([30.0]),
        np.zeros(1),
        np.ones(1, bool),
        150.0,
    )
    assert nb.il == 0 and nb.if_ == -1


def test_layout_is_reproducible_and_in_range() -> None:
    tc = TrafficConfig()
    a = sample_layout(np.random.default_rng(7), tc)
    b = sample_layout(np.random.default_rng(7), tc)
    c = sample_layout(np.random.default_rng(8), tc)
    assert (
        a.ids == b.ids and np.array_equal(a.x, b.x) and np.array_equal(a.types, b.types)
    )
    assert not np.array_equal(
        a.x[: min(len(a.x), len(c.x))], c.x[: min(len(a.x), len(c.x))]
    )
    tgt = np.sort(a.x[a.lane == TARGET_LANE])
    assert tgt.size >= 8
    gaps = np.diff(tgt)
    assert np.all(gaps >= tc.target_spacing[0]) and np.all(gaps <= tc.target_spacing[1])
    orig = a.x[a.lane == ORIGINAL_LANE] - a.ego_x
    assert np.all((orig >= tc.clear_ahead[0]) | (orig <= -tc.clear_behind[0]))
    assert a.types.shape == (tc.drivers.n_types, len(EpisodeLayout.TYPE_PARAMS))
    lo, hi = tc.drivers.lc_assertive
    col = EpisodeLayout.TYPE_PARAMS.index("lcAssertive")
    assert np.all((a.types[:, col] >= lo) & (a.types[:, col] <= hi))
    assert np.ptp(a.types[:, col]) > 0.1  # drivers really differ


def test_routes_xml_structure() -> None:
    tc = TrafficConfig()
    lay = sample_layout(np.random.default_rng(0), tc)
    root = ET.fromstring(routes_xml(lay, PHYS, tc))
    dist = root.find("vTypeDistribution")
    assert dist is not None and dist.get("id") == "drivers"
    vtypes = dist.findall("vType")
    assert len(vtypes) == tc.drivers.n_types
    assert len({v.get("lcAssertive") for v in vtypes}) == tc.drivers.n_types
    vehicles = root.findall("vehicle")
    assert len(vehicles) == len(lay.ids) + 1
    ego = next(v for v in vehicles if v.get("id") == EGO_ID)
    assert ego.get("departLane") == "0"
    # departPos is SUMO's front bumper: centre + l_v / 2.
    assert float(ego.get("departPos", "nan")) == pytest.approx(lay.ego_x + PHYS.l_v / 2)
    assert all(v.get("type") == "drivers" for v in vehicles if v.get("id") != EGO_ID)


def test_network_xml_lanes() -> None:
    nodes, edges = network_xml(PHYS, TrafficConfig())
    edge = ET.fromstring(edges).find("edge")
    assert edge is not None and edge.get("numLanes") == "2"
    lanes = edge.findall("lane")
    assert [float(ln.get("width", "0")) for ln in lanes] == [PHYS.w_l, PHYS.w_l]
    assert lanes[1].get("changeRight") is not None  # the target lane is kept
    _, edges2 = network_xml(PHYS, TrafficConfig(keep_target_lane=False))
    assert "changeRight" not in edges2
    assert ET.fromstring(nodes).tag == "nodes"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"dt": 0.0}, "cosim.dt"),
        ({"backend": "carla"}, "cosim.backend"),
        ({"collision_action": "teleport"}, "cosim.collision_action"),
        ({"lateral_resolution": 4.0}, "cosim.lateral_resolution"),
        ({"horizon": 1.05}, "cosim.horizon"),
    ],
)
def test_config_rejects_bad_values(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=field):
        SumoCosimConfig(**kwargs)  # type: ignore[arg-type]


def test_traffic_config_rejects_bad_ranges() -> None:
    with pytest.raises(ValueError, match=r"traffic\.target_spacing"):
        TrafficConfig(target_spacing=(30.0, 10.0))
    with pytest.raises(ValueError, match=r"traffic\.road_length"):
        TrafficConfig(road_length=500.0)


def test_integrate_ego_matches_dynamics() -> None:
    s = TrafficState.from_arrays(
        x=0.0, y=0.5, vx=1.0, vy=0.2, xl=10.0, vxl=1.0, xf=-10.0, vxf=1.0
    )
    x, vx, y, vy, _, _, info = integrate_ego(
        s, (np.array([-20.0]), np.array([1.0])), 0.1
    )
    ex, evx = integrate_clipped(s.x, s.vx, np.array([-20.0]), 0.1)
    ey, evy = integrate(s.y, s.vy, np.array([1.0]), 0.1)
    assert (x, vx, y, vy) == (ex, evx, ey, evy)
    assert vx[0] == 0.0 and x[0] == pytest.approx(1.0 / 40.0)  # stopped in the step
    assert info == {}
    cmd = EgoCommand(
        ax=np.array([[2.0, -2.0]]),
        tx=np.array([[0.05, 0.1]]),
        ay=np.array([[0.0]]),
        ty=np.array([[0.1]]),
    )
    out = PlanStep(np.zeros(1), np.zeros(1), cmd, {"decision": np.array([2], np.int8)})
    x2, vx2, *_ = integrate_ego(s, out, 0.1)
    assert vx2[0] == pytest.approx(1.0)
    assert x2[0] == pytest.approx(
        0.1 + 0.5 * 2 * 0.05**2 + 0.1 * 0.05 - 0.5 * 2 * 0.05**2
    )
    with pytest.raises(ValueError, match="non-finite"):
        integrate_ego(s, (np.array([np.nan]), np.zeros(1)), 0.1)


# ------------------------------------------------------------------------- SUMO

needs_sumo = pytest.mark.skipif(
    not sumo_available(), reason="SUMO not installed (pip install eclipse-sumo traci)"
)

SHORT = SumoCosimConfig(horizon=4.0, traffic=TrafficConfig(warmup=1.0))


def _layout_with(
    vehicles: list[tuple[str, int, float, float]], ego_v: float = 28.0
) -> EpisodeLayout:
    base = sample_layout(np.random.default_rng(0), TrafficConfig())
    return dataclasses.replace(
        base,
        ego_v=ego_v,
        ids=tuple(v[0] for v in vehicles),
        lane=np.array([v[1] for v in vehicles], dtype=np.int64),
        x=np.array([v[2] for v in vehicles], dtype=np.float64),
        v=np.array([v[3] for v in vehicles], dtype=np.float64),
    )


class _Jump:
    """Traffic-blind: bang-bang lateral move to the target lane at 4 m/s^2, a_x = 0."""

    def __call__(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        s = obs.state
        rem = PHYS.w_l - s.y
        stop = s.vy * np.abs(s.vy) / 8.0
        ay = np.where(rem - stop > 1e-3, 4.0, np.where(s.vy > 0, -4.0, 0.0))
        return np.zeros(1), ay


@pytest.fixture(scope="module")
def sim():  # type: ignore[no-untyped-def]
    pytest.importorskip("traci")
    pytest.importorskip("sumo")
    from safin.integrations.sumo import SumoCosim

    with SumoCosim(SHORT) as s:
        yield s


@needs_sumo
def test_short_episodes_run_and_are_reproducible(sim) -> None:  # type: ignore[no-untyped-def]
    keep = LaneKeep(a_y_max=PHYS.a_y_plan)
    a = sim.run_episode(keep, 3)
    assert a["steps"] == SHORT.n_steps and not a["collided"] and not a["success"]
    assert a["final_y"] == pytest.approx(0.0, abs=1e-9)
    assert a["leaders"] and a["followers"]  # dense target lane: real L and F
    fb = FeedbackLaneChange(PHYS)
    b1 = sim.run_episode(fb, 4, record=True)
    b2 = sim.run_episode(fb, 4, record=True)
    b1.pop("wall_s"), b2.pop("wall_s")
    assert b1 == b2  # same seed: same SUMO traffic, same outcome
    ser = b1["series"]
    assert ser["y"][0] == 0.0 and max(ser["y"]) > 0.5
    assert b1["max_track_x"] < 1e-6 and b1["max_track_y"] < 1e-6
    json.dumps(b1, allow_nan=False)


@needs_sumo
def test_empty_target_lane_gives_the_paper_crossing_time(sim) -> None:  # type: ignore[no-untyped-def]
    lay = _layout_with([("o00", ORIGINAL_LANE, 250.0, 28.0)])
    rec = sim.run_episode(FeedbackLaneChange(PHYS), 0, layout=lay, record=True)
    assert not rec["collided"] and rec["success"]
    # Bang-bang at a_y_plan = 1 crosses y = 1.75 at 1.9 s on the 0.1 s grid (docs/method.md §1).
    assert rec["lane_change_time"] == pytest.approx(1.9)
    assert rec["virtual_leader_steps"] == SHORT.n_steps + 1
    assert rec["max_track_y"] < 1e-6
    # SUMO's ego follows the pure safin integration of the same planner exactly.
    planner, y, vy = FeedbackLaneChange(PHYS), np.zeros(1), np.zeros(1)
    ys = []
    for k in range(SHORT.n_steps):
        ys.append(y[0])
        st = TrafficState.from_arrays(
            x=0.0, y=y, vx=28.0, vy=vy, xl=150.0, vxl=28.0, xf=-150.0, vxf=28.0
        )
        _, ay = planner(Observation(st, k * 0.1, np.zeros(1), np.zeros(1), np.zeros(1)))
        y, vy = integrate(y, vy, ay, 0.1)
    np.testing.assert_allclose(rec["series"]["y"], ys, atol=1e-9)
    assert rec["final_y"] == pytest.approx(y[0], abs=1e-9)


@needs_sumo
def test_tiny_lateral_moves_are_tracked(sim) -> None:  # type: ignore[no-untyped-def]
    # SUMO's changeSublane drops moves of ~1e-4 m; these must still be followed.
    def creep(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(1), np.full(1, 0.005)

    lay = _layout_with([("o00", ORIGINAL_LANE, 250.0, 28.0)])
    rec = sim.run_episode(creep, 0, layout=lay)
    assert rec["max_track_y"] < 1e-9
    assert rec["final_y"] == pytest.approx(0.5 * 0.005 * SHORT.horizon**2, abs=1e-9)


@needs_sumo
def test_forced_collision_is_detected_by_sumo(sim) -> None:  # type: ignore[no-untyped-def]
    # A car in the target lane right beside the ego; the ego moves over regardless.
    lay = _layout_with([("t00", TARGET_LANE, 400.0, 28.0)])
    rec = sim.run_episode(_Jump(), 0, layout=lay)
    assert rec["collided"] and not rec["success"]
    assert rec["collision_partner"] == "t00"
    assert rec["collision_partner_role"] in ("L", "F")
    assert rec["collision_partner_lane"] == TARGET_LANE
    assert 0.3 < rec["collision_time"] < 2.5
    assert rec["steps"] < SHORT.n_steps
    # A body overlap of the target-lane car: only possible with p_y > w_l - w_v.
    assert rec["final_y"] > PHYS.w_l - PHYS.w_v


@needs_sumo
def test_no_collision_when_the_neighbour_is_far(sim) -> None:  # type: ignore[no-untyped-def]
    lay = _layout_with([("t00", TARGET_LANE, 440.0, 28.0)])
    rec = sim.run_episode(_Jump(), 0, layout=lay)
    assert not rec["collided"] and rec["success"]


@needs_sumo
def test_sumo_closed_after_exception() -> None:
    from safin.integrations.sumo import SumoCosim

    sim = SumoCosim(SHORT)
    seen: dict[str, object] = {}

    class Boom:
        def __call__(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
            if obs.t >= 0.3:
                proc = sim.process
                seen["proc"] = proc
                seen["alive"] = proc is not None and proc.poll() is None
                raise RuntimeError("planner failed")
            return np.zeros(1), np.zeros(1)

    def run() -> None:
        with sim:
            sim.run_episode(Boom(), 0)

    with pytest.raises(RuntimeError, match="planner failed"):
        run()
    assert seen["alive"] is True  # SUMO was running when the planner failed
    proc = seen["proc"]
    assert isinstance(proc, subprocess.Popen)
    assert proc.poll() is not None  # ... and has ended after the with-block
    assert sim.workdir is not None and not sim.workdir.exists()
    assert sim.process is None


_LIBSUMO_CHECK = """
from safin.integrations.sumo import SumoCosim, SumoCosimConfig, TrafficConfig
from safin.planners.basic import FeedbackLaneChange
recs = []
for backend in ("libsumo", "traci"):
    cfg = SumoCosimConfig(horizon=3.0, backend=backend, traffic=TrafficConfig(warmup=0.5))
    with SumoCosim(cfg) as sim:
        recs.append([sim.run_episode(FeedbackLaneChange(), s) for s in (1, 2)])
for r in recs[0] + recs[1]:
    r.pop("wall_s")
print("SAME" if recs[0] == recs[1] else "DIFFERENT", sum(r["steps"] for r in recs[0]))
"""


@needs_sumo
def test_libsumo_backend_matches_traci() -> None:
    # In a subprocess: libsumo is one simulation per process, inside the process.
    if importlib.util.find_spec("libsumo") is None:
        pytest.skip("libsumo not installed")
    out = subprocess.run(
        [sys.executable, "-c", _LIBSUMO_CHECK],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    verdict, steps = out.stdout.split()[-2:]
    assert verdict == "SAME" and int(steps) > 10


@needs_sumo
# traci.start drops the Popen of a SUMO that exits at once (here: bad options); it is
# collected while the process is still ending, which Python reports as a warning.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.filterwarnings("ignore::ResourceWarning")
def test_bad_sumo_options_raise(tmp_path: Path) -> None:
    from safin.integrations.sumo import SumoError, sumo_connection

    log = tmp_path / "sumo.log"
    with (
        pytest.raises(SumoError, match="exited"),
        sumo_connection(["--no-such-option"], log=log, timeout=10.0),
    ):
        pass
    assert "no-such-option" in log.read_text()


@needs_sumo
def test_run_cosim_summary_and_main(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from safin.experiments.cosim import cosim_main, format_table, run_cosim, summarize

    eps = run_cosim("lane-keep", 2, 10, config=SHORT)
    assert [e["seed"] for e in eps] == [10, 11]
    row = summarize(eps, "lane-keep")
    assert row["n"] == 2 and row["success_pct"] == 0.0
    table = format_table([row])
    assert table.splitlines()[2].startswith("| lane-keep | 2 |")
    with pytest.raises(ValueError, match="--n"):
        run_cosim("lane-keep", 0, 0, config=SHORT)
    with pytest.raises(ValueError, match="--planner"):
        run_cosim("nope", 1, 0, config=SHORT)

    args = argparse.Namespace(
        planner="feedback,lane-keep",
        n=2,
        seed=0,
        assess="learned",
        backend="traci",
        out=str(tmp_path / "out"),
    )
    assert cosim_main(args) == 0
    printed = capsys.readouterr().out
    assert "| feedback | 2 |" in printed and "| lane-keep | 2 |" in printed
    lines = (tmp_path / "out" / "episodes_feedback.jsonl").read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[0])["planner"] == "feedback"
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [r["planner"] for r in summary] == ["feedback", "lane-keep"]


class _Seen:
    """Feedback lane change that records what it is shown (L's and F's measured state)."""

    def __init__(self) -> None:
        self.inner = FeedbackLaneChange(PHYS)
        self.seen: list[tuple[float, float, float, float, float, float]] = []

    def reset(self, batch: int) -> None:
        self.seen.clear()

    def __call__(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        s = obs.state
        self.seen.append((s.xl[0], s.vxl[0], s.xf[0], s.vxf[0], obs.al[0], obs.af[0]))
        return self.inner(obs)


def _open_loop(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
    """a_y = +1 for 1 s, −1 for 1 s, then 0: a lane change that ignores the state."""
    ay = 1.0 if obs.t < 0.95 else (-1.0 if obs.t < 1.95 else 0.0)
    return np.zeros(1), np.full(1, ay)


@needs_sumo
def test_latency_delays_the_ego_and_noise_stays_in_its_bounds() -> None:
    """--params/--noise in SUMO: with τ = 0.2 s the ego's lateral path is the τ = 0 one
    two steps later; uniform errors reach what the planner sees, within the bounds,
    and never the simulation's own record (the true states)."""
    from safin.integrations.sumo import SumoCosim

    lay = _layout_with(
        [("o00", ORIGINAL_LANE, 250.0, 28.0), ("t00", TARGET_LANE, 330.0, 28.0)]
    )
    runs = {}
    for lat in (0.0, 0.2):
        cfg = dataclasses.replace(
            SHORT, physics=dataclasses.replace(PHYS, latency=lat), noise="none"
        )
        with SumoCosim(cfg) as s:
            runs[lat] = s.run_episode(_open_loop, 0, layout=lay, record=True)
    y0, y2 = np.asarray(runs[0.0]["series"]["y"]), np.asarray(runs[0.2]["series"]["y"])
    np.testing.assert_allclose(y2[2:], y0[:-2], atol=1e-9)
    assert y2[0] == y2[1] == y2[2] == 0.0 and y0[1] > 0.0
    bounds = dict(err_x=0.5, err_v=0.3, err_a=0.2)
    cfg = dataclasses.replace(
        SHORT, physics=dataclasses.replace(PHYS, **bounds), noise="uniform"
    )
    seen = _Seen()
    with SumoCosim(cfg) as s:
        rec = s.run_episode(seen, 0, layout=lay, record=True)
    got = np.asarray(seen.seen)
    ser = rec["series"]
    n = len(got)
    true = np.stack([ser[k][:n] for k in ("xl", "vxl", "xf", "vxf", "al", "af")], 1)
    err = np.abs(got - true)
    lim = np.array([0.5, 0.3, 0.5, 0.3, 0.2, 0.2])
    assert np.all(err <= lim + 1e-9)
    assert np.all(err.max(axis=0) > 0.3 * lim)  # every channel is perturbed


def test_cosim_params_are_validated() -> None:
    from safin.experiments.cosim import config_from_args

    def args(**kw: object) -> argparse.Namespace:
        base = dict(backend="traci", gui=False, net=None, sumocfg=None, edge=None)
        base.update(kw)
        return argparse.Namespace(**base)

    cfg = config_from_args(args(params='{"latency": 0.2, "err_x": 0.5}', noise="bias"))
    assert cfg.physics.latency == 0.2 and cfg.physics.err_x == 0.5
    assert cfg.noise == "bias"
    with pytest.raises(ValueError, match="latency"):
        config_from_args(args(params='{"latency": 0.15}', noise="none"))
    with pytest.raises(ValueError, match="params"):
        config_from_args(args(params='{"nope": 1}', noise="none"))


@needs_sumo
def test_robust_safin_in_sumo_forgets_the_overtaken_leader() -> None:
    """Episode 11 with τ = 0.2 s and ±0.5 m, ±0.5 m/s errors: E overtakes L, which
    becomes F 0.4 m behind. Carrying the old F's bounds over to it, the robust
    supervisor proceeded with F inside p_m and F hit E; with the slots' identities
    its observer starts the new F afresh and E stays clear."""
    from safin.integrations.sumo import SumoCosim
    from safin.planners.registry import make_planner

    phys = dataclasses.replace(PHYS, latency=0.2, err_x=0.5, err_v=0.5)
    cfg = SumoCosimConfig(physics=phys, noise="uniform")
    with SumoCosim(cfg) as s:
        pl = make_planner("safin", phys, assess="aggressive", dt=0.1)
        rec = s.run_episode(pl, 11, record=True)
    assert len(set(rec["series"]["follower"])) > 1  # F did change
    assert not rec["collided"]
