"""Frames of the lane-change task: the road, E, L, F and the supervisor's decision.

:func:`render_frame` draws one state with PIL (about a millisecond a frame, fast
enough to record every step of an episode as video); :class:`HumanWindow` shows the
frames in a pygame window (``render_mode="human"``).

The picture is a bird's-eye view in safin's frame: x to the right, the original lane
at the bottom (its centre at y = 0), the target lane above it (centre at y = w_l).
The camera follows the ego, which sits at 35 % of the width; the view spans
``span`` metres of road, and the lateral scale is stretched so that the two lanes
fill the frame's height. The ego is blue without a shield and, with one, green
(proceed), amber (hesitate) or red (abort); L and F are grey, and a vehicle outside
the view is marked by an arrow at the edge with its gap in metres.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from safin.config import Physics

__all__ = [
    "DECISION_COLOURS",
    "DECISION_NAMES",
    "RENDER_MODES",
    "HumanWindow",
    "RenderConfig",
    "display_available",
    "render_frame",
]

RENDER_MODES = ("rgb_array", "human")
"""The render modes of the lane-change environment."""

DECISION_NAMES = {-1: "no shield", 0: "proceed", 1: "hesitate", 2: "abort"}
"""Label of each ``info["decision"]`` value (-1: an unshielded environment)."""

DECISION_COLOURS: dict[int, tuple[int, int, int]] = {
    -1: (40, 110, 220),
    0: (40, 170, 70),
    1: (235, 165, 20),
    2: (215, 40, 40),
}
"""RGB colour of the ego for each decision."""

_ASPHALT = (70, 72, 78)
_VERGE = (120, 160, 100)
_MARKING = (235, 235, 235)
_OTHER = (190, 190, 195)
_TEXT = (255, 255, 255)


@dataclass(frozen=True, slots=True)
class RenderConfig:
    """Size and view of the rendered frames.

    Attributes:
        width: Frame width [px] (a multiple of 16 suits video encoders).
        height: Frame height [px].
        span: Road length shown [m].
    """

    width: int = 640
    height: int = 192
    span: float = 120.0

    def __post_init__(self) -> None:
        if self.width < 64 or self.height < 64:
            raise ValueError("render: width and height must be >= 64 px")
        if not (np.isfinite(self.span) and self.span > 0):
            raise ValueError(f"render.span: expected > 0 m, got {self.span!r}")


def render_frame(
    state: np.ndarray,
    phys: Physics,
    *,
    t: float = 0.0,
    decision: int = -1,
    mode: int = -1,
    config: RenderConfig | None = None,
) -> np.ndarray:
    """One frame of the scene (module docstring).

    Args:
        state: (8,) the state ``x, y, v_x, v_y, x_l, v_{x,l}, x_f, v_{x,f}`` [m, m/s].
        phys: Lane width and vehicle size.
        t: Time shown in the caption [s].
        decision: The supervisor's decision (0 proceed, 1 hesitate, 2 abort; -1 none).
        mode: F's assessed mode (1 aggressive, 0 cautious, -1 not shown).
        config: Frame size and view.

    Returns:
        (height, width, 3) uint8 RGB image.
    """
    from PIL import Image, ImageDraw

    cfg = config or RenderConfig()
    x, y, vx, _vy, xl, _vxl, xf, _vxf = (float(v) for v in np.asarray(state))
    w, h = cfg.width, cfg.height
    caption = 22  # [px] text band at the top
    k = w / cfg.span  # [px/m] along the road
    ky = 0.8 * (h - caption) / (2 * phys.w_l)  # [px/m] across it (stretched)
    top = caption + 0.1 * (h - caption)
    x0 = x - 0.35 * cfg.span  # road coordinate at the left edge

    def px(xr: float) -> float:
        return (xr - x0) * k

    def py(yr: float) -> float:  # y = 3 w_l / 2 at the top of the road
        return top + (1.5 * phys.w_l - yr) * ky

    img = Image.new("RGB", (w, h), _VERGE)
    d = ImageDraw.Draw(img)
    d.rectangle([0, 0, w, caption], fill=(30, 30, 34))
    d.rectangle([0, py(1.5 * phys.w_l), w, py(-0.5 * phys.w_l)], fill=_ASPHALT)
    for edge in (1.5 * phys.w_l, -0.5 * phys.w_l):
        d.line([0, py(edge), w, py(edge)], fill=_MARKING, width=2)
    # dashed centre line, 3 m dashes every 12 m, fixed to the road
    first = np.floor(x0 / 12.0) * 12.0
    for xs in np.arange(first, x0 + cfg.span + 12.0, 12.0):
        d.line([px(xs), py(0.5 * phys.w_l), px(xs + 3.0), py(0.5 * phys.w_l)],
               fill=_MARKING, width=2)  # fmt: skip

    def car(xc: float, yc: float, fill: tuple[int, int, int], label: str) -> None:
        left, right = px(xc - phys.l_v / 2), px(xc + phys.l_v / 2)
        if right < 0 or left > w:  # outside the view: an arrow with the gap
            gap = xc - x
            ya = py(yc)
            if gap > 0:
                d.polygon([(w - 2, ya), (w - 14, ya - 7), (w - 14, ya + 7)], fill=fill)
                d.text((w - 64, ya - 6), f"{label} {gap:.0f} m", fill=_TEXT)
            else:
                d.polygon([(2, ya), (14, ya - 7), (14, ya + 7)], fill=fill)
                d.text((18, ya - 6), f"{label} {-gap:.0f} m", fill=_TEXT)
            return
        d.rectangle(
            [left, py(yc + phys.w_v / 2), right, py(yc - phys.w_v / 2)],
            fill=fill, outline=(20, 20, 20),
        )  # fmt: skip
        d.text((left + 2, py(yc + phys.w_v / 2) + 1), label, fill=(0, 0, 0))

    car(xl, phys.w_l, _OTHER, "L")
    car(xf, phys.w_l, _OTHER, "F")
    car(x, y, DECISION_COLOURS.get(int(decision), DECISION_COLOURS[-1]), "E")
    text = f"t = {t:4.1f} s   v = {vx:4.1f} m/s   y = {y:5.2f} m   "
    text += DECISION_NAMES.get(int(decision), str(decision))
    if mode in (0, 1):
        text += f"   F: {'aggressive' if mode == 1 else 'cautious'}"
    d.text((6, 5), text, fill=_TEXT)
    return np.asarray(img, dtype=np.uint8)


def display_available() -> bool:
    """Whether a window can be opened (an X11 / Wayland display or SDL's own driver)."""
    return bool(
        os.environ.get("DISPLAY")
        or os.environ.get("WAYLAND_DISPLAY")
        or os.environ.get("SDL_VIDEODRIVER")
    )


class HumanWindow:
    """A pygame window that shows frames at the environment's rate (``human`` mode).

    Raises:
        gymnasium.error.DependencyNotInstalled: pygame is missing.
        ValueError: No display (set ``DISPLAY``, or ``SDL_VIDEODRIVER=dummy`` to run
            headless).
    """

    def __init__(self, fps: float, title: str = "safin") -> None:
        try:
            import pygame
        except ImportError as exc:
            from gymnasium.error import DependencyNotInstalled

            raise DependencyNotInstalled(
                "render_mode='human' needs pygame: pip install pygame"
            ) from exc
        if not display_available():
            raise ValueError(
                "render_mode: 'human' needs a display (DISPLAY is not set); "
                "use 'rgb_array' to record frames"
            )
        self._pg: Any = pygame
        self.fps = float(fps)
        self.title = title
        self._screen: Any = None
        self._clock: Any = None

    def show(self, frame: np.ndarray) -> None:
        """Show one (H, W, 3) frame and wait for the frame period."""
        pg = self._pg
        if self._screen is None:
            pg.init()
            pg.display.set_caption(self.title)
            self._screen = pg.display.set_mode((frame.shape[1], frame.shape[0]))
            self._clock = pg.time.Clock()
        pg.event.pump()
        surf = pg.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1)))
        self._screen.blit(surf, (0, 0))
        pg.display.flip()
        self._clock.tick(self.fps)

    def close(self) -> None:
        """Close the window (idempotent)."""
        if self._screen is not None:
            self._pg.display.quit()
            self._screen = None
