"""render_mode="rgb_array" / "human" of safin/LaneChange-v0."""

from __future__ import annotations

import time

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import safin.envs  # noqa: E402, F401
from safin.config import Physics  # noqa: E402
from safin.envs.lane_change import LaneChangeEnv  # noqa: E402
from safin.envs.render import DECISION_COLOURS, RenderConfig, render_frame  # noqa: E402

PHYS = Physics()


def _has(frame: np.ndarray, rgb: tuple[int, int, int]) -> int:
    return int(np.all(frame == np.array(rgb, dtype=np.uint8), axis=-1).sum())


def test_frame_shows_the_three_vehicles_and_the_decision():
    cfg = RenderConfig(width=640, height=192, span=120.0)
    state = np.array([0.0, 0.0, 30.0, 0.0, 20.0, 30.0, -20.0, 30.0])
    f = render_frame(state, PHYS, decision=1, config=cfg)
    assert f.shape == (192, 640, 3) and f.dtype == np.uint8
    assert _has(f, DECISION_COLOURS[1]) > 100  # the hesitating ego
    assert _has(f, DECISION_COLOURS[2]) == 0
    grey = _has(f, (190, 190, 195))
    assert grey > 200  # L and F
    # the ego in the target lane is drawn higher up than in its own lane
    up = render_frame(state + np.array([0, PHYS.w_l, 0, 0, 0, 0, 0, 0]), PHYS,
                      decision=0, config=cfg)  # fmt: skip
    rows_up = np.flatnonzero(np.all(up == DECISION_COLOURS[0], axis=-1).any(axis=1))
    rows_lo = np.flatnonzero(np.all(f == DECISION_COLOURS[1], axis=-1).any(axis=1))
    assert rows_up.mean() < rows_lo.mean() - 30
    # a far leader is out of view: no grey body for it, but an arrow
    far = state.copy()
    far[4] = 500.0
    assert _has(render_frame(far, PHYS, config=cfg), (190, 190, 195)) < grey


def test_rgb_array_env_renders_each_step_fast():
    env = gym.make("safin/LaneChange-v0", shield=True, assess="aggressive",
                   render_mode="rgb_array")  # fmt: skip
    env.reset(seed=0)
    frames = [env.render()]
    t0 = time.process_time()  # CPU time: the shared machine's load does not count
    for _ in range(20):
        env.step(np.array([0.0, 1.0], dtype=np.float32))
        frames.append(env.render())
    per_frame = (time.process_time() - t0) / 20
    assert all(f.shape == (192, 640, 3) for f in frames)
    assert not np.array_equal(frames[0], frames[-1])
    # the decision colour of the ego is one of the shield's
    assert any(_has(frames[-1], DECISION_COLOURS[d]) > 100 for d in (0, 1, 2))
    assert per_frame < 0.05  # step + frame: well over 20 frames/s, fit for video
    assert env.metadata["render_fps"] == pytest.approx(10.0)


def test_unshielded_ego_is_blue():
    env = gym.make("safin/LaneChange-v0", render_mode="rgb_array")
    env.reset(seed=1)
    assert _has(env.render(), DECISION_COLOURS[-1]) > 100
    env.close()


def test_human_mode_with_sdl_dummy_driver(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = LaneChangeEnv(render_mode="human")
    env.reset(seed=0)
    assert env.render() is None
    env.step(np.zeros(2, dtype=np.float32))
    env.close()


def test_human_mode_without_display_and_bad_mode(monkeypatch):
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(var, raising=False)
    pytest.importorskip("pygame")
    with pytest.raises(ValueError, match="display"):
        LaneChangeEnv(render_mode="human")
    with pytest.raises(ValueError, match="render_mode"):
        LaneChangeEnv(render_mode="ansi")
