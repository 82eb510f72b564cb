"""The falsifier finds collisions of an unsafe planner; its scenarios replay identically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from safin.cli import main
from safin.config import SimConfig
from safin.experiments.falsify import FalsifyConfig, decode, falsify


def test_finds_collisions_and_files_replay(tmp_path: Path) -> None:
    cfg = FalsifyConfig(
        planner="feedback", budget=1024, population=128, top_k=3, seed=1
    )
    s = falsify(cfg, tmp_path, progress=False)
    assert s["simulations"] == 1024
    assert s["collisions_found"] > 0
    assert s["closest_geometric_margin_m"] < 0
    for w in s["worst"]:
        out = tmp_path / (w["file"] + ".result.json")
        assert (
            main(
                [
                    "simulate",
                    str(tmp_path / w["file"]),
                    "--planner",
                    "feedback",
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        r = json.loads(out.read_text())
        assert r["collided"] == w["collided"]
        if w["collided"]:
            assert r["collision_time"] == pytest.approx(w["collision_time"])


def test_lane_keep_never_collides() -> None:
    """A planner that stays in its lane is safe: the search must not invent a collision."""
    s = falsify(
        FalsifyConfig(planner="lane-keep", budget=512, population=64),
        None,
        progress=False,
    )
    assert s["collisions_found"] == 0
    assert s["occupancy_violations_found"] == 0
    assert s["closest_geometric_margin_m"] > 0


def test_decode_respects_bounds() -> None:
    cfg = FalsifyConfig(cls=4, segments=3)
    z = np.random.default_rng(0).uniform(-0.5, 1.5, (50, cfg.dim))
    sc = decode(z, cfg, SimConfig())
    assert sc.state0.xl.min() >= 7 and sc.state0.xl.max() <= 17
    assert sc.leader.sched_a.min() >= -6 and sc.follower.sched_a.max() <= 4


@pytest.mark.parametrize(
    "args", [["--budget", "0"], ["--class", "9"], ["--dp", "5"], ["--segments", "-1"]]
)
def test_bad_arguments(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str]
) -> None:
    assert (
        main(["falsify", "--planner", "feedback", "--out", str(tmp_path / "o"), *args])
        == 2
    )
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_with_p_searches_p_and_its_scenarios_replay(tmp_path: Path) -> None:
    """With an own-lane leader: lane keeping is hit by a braking P; the supervisor
    (F always aggressive) is not; the worst scenarios carry P and replay."""
    s = falsify(
        FalsifyConfig(planner="lane-keep", budget=256, population=64, with_p=True),
        None,
        progress=False,
    )
    assert s["with_p"]
    assert s["collisions_found"] > 0
    cfg = FalsifyConfig(
        planner="safin", assess="aggressive", budget=512, population=128,
        with_p=True, top_k=2, seed=2,
    )  # fmt: skip
    s = falsify(cfg, tmp_path, progress=False)
    assert s["collisions_found"] == 0
    assert s["occupancy_violations_found"] == 0
    w = json.loads((tmp_path / s["worst"][0]["file"]).read_text())
    assert "own_leader" in w
    z = np.random.default_rng(0).uniform(0, 1, (20, cfg.dim))
    sc = decode(z, cfg, SimConfig())
    st = sc.state0
    assert st.xp is not None
    assert st.vxp is not None
    ph = SimConfig().physics
    need = ph.p_m + np.maximum(st.vx**2 - st.vxp**2, 0) / (2 * ph.a_x_d)
    assert (st.xp - st.x >= need).all()
    assert cfg.dim == 5 + 2 * 10 + 2 + 10


def test_a_stopped_search_resumes_to_the_same_result(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stopped after two generations, the search continues from its checkpoint and
    ends exactly where an uninterrupted run ends; the checkpoint is then removed."""
    import safin.experiments.falsify as fz

    cfg = FalsifyConfig(planner="feedback", budget=640, population=64, seed=3)
    whole = falsify(cfg, tmp_path / "whole", progress=False)
    real = fz.margins
    calls = {"n": 0}

    def stop_at_third(*args: object, **kw: object) -> object:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(fz, "margins", stop_at_third)
    with pytest.raises(KeyboardInterrupt):
        falsify(cfg, tmp_path / "part", progress=False)
    assert (tmp_path / "part" / fz.CHECKPOINT).exists()
    monkeypatch.setattr(fz, "margins", real)
    other = FalsifyConfig(planner="feedback", budget=640, population=64, seed=4)
    with pytest.raises(ValueError, match="another configuration"):
        falsify(other, tmp_path / "part", progress=False)
    resumed = falsify(cfg, tmp_path / "part", progress=False)
    assert not (tmp_path / "part" / fz.CHECKPOINT).exists()
    for key in ("simulations", "generations", "restarts", "collisions_found",
                "simulations_to_first_collision", "closest_geometric_margin_m",
                "closest_occupancy_margin_m"):  # fmt: skip
        assert resumed[key] == whole[key], key
    assert [w["geometric_margin_m"] for w in resumed["worst"]] == [
        w["geometric_margin_m"] for w in whole["worst"]
    ]


def test_search_reaches_the_faces_of_the_box() -> None:
    """Points outside the unit box are evaluated clipped, and pay a penalty."""
    from safin.experiments.falsify import penalized_objective

    z = np.array([[0.5, 0.5], [1.2, -0.1], [1.0, 0.0]])
    pen = penalized_objective(z, np.zeros(3))
    assert pen[0] == 0.0 and pen[2] == 0.0
    assert pen[1] == pytest.approx(0.2**2 + 0.1**2)
