"""SUMO co-simulation on the user's own network / .sumocfg, sumo-gui, the CLI options."""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from safin.integrations.sumo import (
    ORIGINAL_LANE,
    TARGET_LANE,
    SumoCosimConfig,
    TrafficConfig,
    sample_layout,
    sumo_available,
)

pytestmark = pytest.mark.skipif(
    not sumo_available(), reason="SUMO not installed (pip install eclipse-sumo traci)"
)


def _tiny_network(d: Path, width: float = 3.2, length: float = 1800.0) -> Path:
    """A user's network: a 2-lane edge "hw" (curving gently) and a 1-lane ramp."""
    from safin.integrations.sumo_connection import _sumo_env, sumo_binary

    (d / "u.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0"/><node id="b" x="900" y="40"/>'
        f'<node id="c" x="{length}" y="0"/><node id="r" x="-300" y="-100"/></nodes>'
    )
    (d / "u.edg.xml").write_text(
        '<edges><edge id="hw" from="a" to="c" numLanes="2" speed="33" '
        f'width="{width}" shape="0,0 900,40 {length},0"/>'
        '<edge id="ramp" from="r" to="a" numLanes="1" speed="20"/></edges>'
    )
    net = d / "user.net.xml"
    subprocess.run(
        [str(sumo_binary("netconvert")), "--node-files", str(d / "u.nod.xml"),
         "--edge-files", str(d / "u.edg.xml"), "-o", str(net), "--no-warnings"],
        check=True, capture_output=True, env=_sumo_env(), timeout=60,
    )  # fmt: skip
    return net


def test_network_edge_picks_and_checks_the_users_edge(tmp_path: Path) -> None:
    from safin.integrations.sumo_network import NetworkError, network_edge

    net = _tiny_network(tmp_path)
    road = network_edge(net)
    assert road.edge == "hw" and road.lane_width == pytest.approx(3.2)
    assert road.length > 1800.0  # the curve is longer than the chord
    with pytest.raises(NetworkError, match="no edge 'nope'"):
        network_edge(net, "nope")
    with pytest.raises(NetworkError, match="fewer than two lanes"):
        network_edge(net, "ramp")
    with pytest.raises(NetworkError, match="does not exist"):
        network_edge(tmp_path / "missing.net.xml")


def _args(**kw: object) -> argparse.Namespace:
    base = dict(planner="feedback", n=2, seed=0, assess="learned", backend="traci",
                out=None, net=None, sumocfg=None, edge=None, gui=False)  # fmt: skip
    base.update(kw)
    return argparse.Namespace(**base)


def test_cosim_on_the_users_network(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from safin.experiments.cosim import config_from_args, cosim_main

    net = _tiny_network(tmp_path)
    cfg = config_from_args(_args(net=str(net)))
    assert cfg.physics.w_l == pytest.approx(3.2) and cfg.edge == "hw"
    out = tmp_path / "out"
    assert cosim_main(_args(net=str(net), out=str(out))) == 0
    printed = capsys.readouterr()
    assert "user.net.xml" in printed.out and "| feedback | 2 |" in printed.out
    assert "cosim sumo" in printed.err  # the progress bar
    recs = [
        json.loads(x)
        for x in (out / "episodes_feedback.jsonl").read_text().splitlines()
    ]
    assert len(recs) == 2 and all(r["steps"] > 0 for r in recs)
    assert all(r["max_track_y"] < 1e-6 for r in recs)  # followed along a curved lane
    # too short an edge for the traffic placement, and bad combinations
    short = _tiny_network(tmp_path, length=900.0)
    with pytest.raises(ValueError, match="too short"):
        config_from_args(_args(net=str(short)))
    with pytest.raises(ValueError, match="--edge: needs"):
        config_from_args(_args(edge="hw"))


def test_cosim_with_the_users_sumocfg_keeps_their_traffic(tmp_path: Path) -> None:
    from safin.experiments.cosim import config_from_args
    from safin.integrations.sumo import SumoCosim
    from safin.planners.basic import LaneKeep

    net = _tiny_network(tmp_path, width=3.5)
    (tmp_path / "user.rou.xml").write_text(
        '<routes><route id="ur" edges="hw"/>'
        '<vehicle id="user0" route="ur" depart="0" departLane="1" departPos="450" '
        'departSpeed="28"/></routes>'
    )
    cfg_file = tmp_path / "user.sumocfg"
    cfg_file.write_text(
        '<configuration><input><net-file value="user.net.xml"/>'
        '<route-files value="user.rou.xml"/></input></configuration>'
    )
    cfg = config_from_args(_args(sumocfg=str(cfg_file)))
    cfg = dataclasses.replace(
        cfg, horizon=2.0, traffic=dataclasses.replace(cfg.traffic, warmup=0.5)
    )
    base = sample_layout(np.random.default_rng(0), TrafficConfig())
    only_own = dataclasses.replace(  # no safin traffic in the target lane
        base, ids=("o00",), lane=np.array([ORIGINAL_LANE]), x=np.array([700.0]),
        v=np.array([28.0]),
    )  # fmt: skip
    with SumoCosim(cfg) as sim:
        rec = sim.run_episode(LaneKeep(), 0, layout=only_own)
    assert rec["leaders"] == ["user0"]  # the user's vehicle is the target-lane L
    assert TARGET_LANE == 1 and net.is_file()


def test_gui_options(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from safin.experiments.cosim import config_from_args
    from safin.integrations import sumo

    with pytest.raises(ValueError, match="traci"):
        config_from_args(_args(gui=True, backend="libsumo"))
    with pytest.raises(ValueError, match="traci"):
        SumoCosimConfig(gui=True, backend="libsumo")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ValueError, match="needs a display"):
        config_from_args(_args(gui=True))
    monkeypatch.setenv("DISPLAY", ":99")
    cfg = config_from_args(_args(gui=True))  # sumo-gui ships with eclipse-sumo
    assert cfg.gui
    with sumo.SumoCosim(cfg, workdir=tmp_path) as sim:
        args = sim._sumo_args(tmp_path / "r.rou.xml", 0)
    assert args[:4] == ["--start", "true", "--quit-on-end", "true"]

    def missing(name: str = "sumo") -> Path:
        raise sumo.SumoError(f"{name}: not found")

    monkeypatch.setattr(sumo, "sumo_binary", missing)
    with pytest.raises(ValueError, match="sumo-gui is not installed"):
        config_from_args(_args(gui=True))
