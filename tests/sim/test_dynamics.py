"""Exact integration (docs/method.md §2.1)."""

from __future__ import annotations

import numpy as np
import pytest

from safin.sim.dynamics import (
    hold_command,
    integrate,
    integrate_clipped,
    integrate_command,
)
from safin.types import EgoCommand


def test_constant_speed_step_covers_v_dt() -> None:
    p, v = integrate_clipped(np.array([3.0]), np.array([30.0]), np.array([0.0]), 0.1)
    assert p[0] == pytest.approx(6.0)
    assert v[0] == 30.0


def test_braking_stops_inside_the_step() -> None:
    # 0.3 m/s braking at 6 m/s^2 stops after 0.05 s having covered 0.0075 m.
    p, v = integrate_clipped(np.array([0.0]), np.array([0.3]), np.array([-6.0]), 0.1)
    assert v[0] == 0.0
    assert p[0] == pytest.approx(0.3**2 / 12)
    p2, v2 = integrate_clipped(p, v, np.array([-6.0]), 0.1)
    assert (p2[0], v2[0]) == (p[0], 0.0)


def test_many_small_steps_equal_one_big(rng: np.random.Generator) -> None:
    p0, v0, a = rng.uniform(-5, 5, 50), rng.uniform(0, 30, 50), rng.uniform(-6, 4, 50)
    p1, v1 = integrate_clipped(p0, v0, a, 1.0)
    p, v = p0, v0
    for _ in range(100):
        p, v = integrate_clipped(p, v, a, 0.01)
    np.testing.assert_allclose(p, p1, atol=1e-9)
    np.testing.assert_allclose(v, v1, atol=1e-9)


def test_piecewise_command_is_exact(rng: np.random.Generator) -> None:
    b = 40
    x, vx, y, vy = (
        rng.uniform(0, 1, b),
        rng.uniform(0, 3, b),
        rng.uniform(0, 3, b),
        rng.uniform(-1, 1, b),
    )
    s1 = rng.uniform(0, 0.1, b)
    cmd = EgoCommand(
        ax=np.stack([np.full(b, 4.0), np.full(b, -6.0)], 1),
        tx=np.stack([s1, np.full(b, 0.1)], 1),
        ay=np.stack([np.full(b, -2.0), np.full(b, 2.0)], 1),
        ty=np.stack([s1, np.full(b, 0.1)], 1),
    )
    got = integrate_command(x, vx, y, vy, cmd)
    xa, va = integrate_clipped(x, vx, np.full(b, 4.0), s1)
    xb, vb = integrate_clipped(xa, va, np.full(b, -6.0), 0.1 - s1)
    ya, wa = integrate(y, vy, np.full(b, -2.0), s1)
    yb, wb = integrate(ya, wa, np.full(b, 2.0), 0.1 - s1)
    for g, w in zip(got, (xb, vb, yb, wb), strict=True):
        np.testing.assert_allclose(g, w, atol=1e-12)
    held = integrate_command(
        x, vx, y, vy, hold_command(np.full(b, 1.0), np.full(b, 0.5), 0.1)
    )
    np.testing.assert_allclose(held[0], x + vx * 0.1 + 0.005)
