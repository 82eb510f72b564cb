"""The small-batch scalar path and the vectorised analysis agree bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from safin.config import Physics
from safin.safety.evasion import safe_evasion_fast_scalar, safe_evasion_vectorized
from safin.safety.evasion_scalar import _safe_evasion_small
from safin.safety.verify import sample_states
from safin.sim.state import STATE_FIELDS, TrafficState

PHYS = Physics()
FIELDS = (
    "safe", "t1", "t_yf", "t_in", "t2", "t2_best", "margin", "reason",
    "margin_leader", "margin_follower",
)  # fmt: skip


@pytest.mark.parametrize(
    "phys",
    [
        PHYS,
        dataclasses.replace(PHYS, a_y_evasion=1.0),
        dataclasses.replace(PHYS, a_x_f_a=2.5),
        dataclasses.replace(PHYS, a_x_f_d=3.0),
    ],
    ids=["default", "a_y_1", "weak_aggressive_F", "cautious_F_brakes_3"],
)
def test_scalar_path_equals_vectorised_on_boundary_states(phys: Physics) -> None:
    """Near-boundary states (within ±1 µm of the exact boundary): every field of the
    scalar path is the vectorised one, bit for bit (``np.array_equal`` with nan)."""
    rng = np.random.default_rng(19)
    s, near = sample_states(4000, rng, phys, near_fraction=1.0, band=1e-6)
    assert near.mean() > 0.5
    _assert_same(s, phys)


def test_scalar_path_equals_vectorised_on_the_boundary() -> None:
    """States on the boundary (to the 1e-12 m of the bisection): the old scalar path
    disagreed on 6 of these 40,000 verdicts (and on 2,730 t_yf); now on nothing."""
    s, _ = sample_states(
        20_000, np.random.default_rng(0), PHYS, near_fraction=1.0, band=0.0
    )
    _assert_same(s, PHYS)


def _assert_same(s: TrafficState, phys: Physics) -> None:
    for aggressive in (True, False):
        vec = safe_evasion_vectorized(s, aggressive, phys)
        small = _safe_evasion_small(s, aggressive, phys)
        for f in FIELDS:
            a, b = getattr(small, f), getattr(vec, f)
            bad = ~((a == b) | (np.isnan(a) & np.isnan(b)))
            assert not bad.any(), (f, aggressive, int(bad.sum()))


def test_scalar_function_equals_vectorised_per_row() -> None:
    rng = np.random.default_rng(7)
    s, _ = sample_states(500, rng, PHYS, near_fraction=1.0, band=1e-9)
    vec = safe_evasion_vectorized(s, False, PHYS)
    cols = [getattr(s, f).tolist() for f in STATE_FIELDS]
    for i, row in enumerate(zip(*cols, strict=True)):
        out = safe_evasion_fast_scalar(*row, False, PHYS)
        assert out[0] == vec.safe[i]
        assert out[5] == vec.t2_best[i]
        assert out[6] == vec.margin[i]
