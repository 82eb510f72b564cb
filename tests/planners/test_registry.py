"""The planner registry: the a_x search grid follows the physical constants."""

from __future__ import annotations

import pytest

from safin.config import Physics
from safin.planners.registry import AX_SEARCH, ax_search_grid, make_planner


def test_default_grid_is_unchanged() -> None:
    assert ax_search_grid(Physics()) == AX_SEARCH == (
        -6.0, -4.0, -2.0, -1.0, 0.0, 1.0, 2.0, 4.0,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("a_x_a", "a_x_d"), [(4.0, 4.0), (2.0, 6.0), (1.5, 3.0), (6.0, 9.0)]
)
def test_safin_accepts_every_valid_limit(a_x_a: float, a_x_d: float) -> None:
    """a_x_d < 6 or a_x_a < 4 used to exit 2 ("ax_search: values must lie in ...")."""
    phys = Physics(a_x_a=a_x_a, a_x_d=a_x_d)
    grid = ax_search_grid(phys)
    assert grid[0] == -a_x_d and grid[-1] == a_x_a and 0.0 in grid
    assert list(grid) == sorted(set(grid))
    for name in ("safin", "safin:lane-keep"):
        sup = make_planner(name, phys, assess="aggressive")
        assert sup.ax_search == grid  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    "name", ["nn", "nn-paper", "safin", "safin-paper", "rss", "cbf"]
)
def test_neural_planners_are_built_for_the_worlds_lane_width(name):
    import dataclasses

    from safin.config import Physics
    from safin.planners.neural import NNPlanner
    from safin.planners.registry import make_planner

    phys = dataclasses.replace(Physics(), w_l=3.3)
    p = make_planner(name, phys)
    nets = [v for v in (p, *vars(p).values()) if isinstance(v, NNPlanner)]
    assert nets, f"{name}: no NNPlanner found"
    assert all(n.lane_width == 3.3 for n in nets)
