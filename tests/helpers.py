"""Helpers shared by the tests (not fixtures)."""

from __future__ import annotations

import numpy as np

from safin.sim.state import TrafficState


def uniform_states(
    rng: np.random.Generator,
    n: int,
    *,
    y: tuple[float, float] = (0.0, 3.5),
    v: tuple[float, float] = (5.0, 35.0),
    vy: tuple[float, float] = (-1.0, 1.0),
    gap: tuple[float, float] = (5.0, 40.0),
) -> TrafficState:
    """Random three-vehicle states with E at x = 0: p_y, the three speeds, v_y and the
    centre gaps to L and F uniform in the given ranges (drawn in the order y, v_x, v_y,
    Δp_l, v_{x,l}, Δp_f, v_{x,f})."""
    return TrafficState.from_arrays(
        x=np.zeros(n),
        y=rng.uniform(*y, n),
        vx=rng.uniform(*v, n),
        vy=rng.uniform(*vy, n),
        xl=rng.uniform(*gap, n),
        vxl=rng.uniform(*v, n),
        xf=-rng.uniform(*gap, n),
        vxf=rng.uniform(*v, n),
    )


def idm_paper(gap: float, v: float, v_lead: float, h_s: float, t_g: float) -> float:
    """The paper's IDM written with literals, to pin the model's constants.

    a = a_{x,a} = 4, b = a_{x,d} = 6 (paper, section 3.2), δ = 4, the output clipped to
    [−6, 4], v_m = v_lead; safin's floors: bumper gap ≥ 0.1 m, v_m ≥ 1 m/s.
    """
    s = max(gap, 0.1)
    vm = max(v_lead, 1.0)
    s_star = h_s + max(0.0, v * t_g + v * (v - v_lead) / (2.0 * np.sqrt(4.0 * 6.0)))
    acc = 4.0 * (1.0 - (v / vm) ** 4 - (s_star / s) ** 2)
    return float(min(max(acc, -6.0), 4.0))
