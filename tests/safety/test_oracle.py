"""Soundness against brute force (docs/method.md §9): the exact analysis never says safe wrongly."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from safin.config import Physics
from safin.safety.evasion import lateral_times, robust_margin, safe_evasion_vectorized
from safin.safety.oracle import oracle_lateral, oracle_safe, overlap_interval
from safin.safety.verify import format_table, verify
from safin.sim.state import TrafficState
from tests.helpers import uniform_states

PHYS = Physics()


def test_oracle_lateral_agrees_with_the_closed_form(rng: np.random.Generator) -> None:
    n = 4000
    y = rng.uniform(-0.5, 4.0, n)
    vy = rng.uniform(-2.0, 2.0, n)
    t1, t_yf, t_in = lateral_times(y, vy, PHYS)
    o1, t_end = oracle_lateral(y, vy, PHYS)
    t_a, t_b, over = overlap_interval(y, vy, PHYS)
    regular = (t_yf > 0) & (t1 > 0)
    np.testing.assert_allclose(o1[regular], t1[regular], atol=1e-9)
    np.testing.assert_allclose(t_end[regular], t_yf[regular], atol=1e-9)
    # The overlap found by bisection is [t_in, t_yf] wherever the ego overlaps.
    np.testing.assert_array_equal(over, t_yf > 0)
    np.testing.assert_allclose(t_a[over], t_in[over], atol=1e-7)
    np.testing.assert_allclose(t_b[over], t_yf[over], atol=1e-7)


def test_oracle_on_obvious_states() -> None:
    s = TrafficState.from_arrays(
        x=0.0,
        y=[3.5, 3.5, 0.0],
        vx=30.0,
        vy=0.0,
        xl=[40.0, 3.0, 1.0],
        vxl=30.0,
        xf=[-40.0, -40.0, -1.0],
        vxf=30.0,
    )
    o = oracle_safe(s, PHYS)
    np.testing.assert_array_equal(o.safe_aggressive, [True, False, True])
    np.testing.assert_array_equal(o.safe_cautious, [True, False, True])
    assert o.margin_aggressive[2] == np.inf


def test_exact_analysis_is_witnessed_by_the_oracle(rng: np.random.Generator) -> None:
    """Every 'safe' comes with a t_2 that the oracle's fine grid confirms."""
    n = 1500
    s = uniform_states(rng, n, y=(PHYS.y_s, 3.5), v=(0, 35), gap=(3, 45))
    for aggressive in (True, False):
        r = safe_evasion_vectorized(s, aggressive, PHYS)
        # The oracle with ONLY the analysis' own t_2 (n_t2=1 adds t_2 = 0).
        o = oracle_safe(s, PHYS, dt_max=0.0005, n_t2=1, extra_t2=[r.t2_best])
        assert np.all(o.safe(aggressive)[r.safe])
        assert np.all(o.margin(aggressive)[r.safe] >= 0.999 * PHYS.tol - 1e-9)


def _check(n: int, seed: int, phys: Physics) -> None:
    t0 = time.perf_counter()
    table = verify(n, seed, phys)
    print(format_table(table), f"\n({time.perf_counter() - t0:.1f} s)")
    for mode in ("aggressive", "cautious"):
        exact = table.row("exact", mode)
        assert exact.false_safe == 0, format_table(table)
        # Conservative only by brute-force grid artefacts.
        assert exact.false_unsafe <= max(2, n // 2000), format_table(table)
    # docs/method.md §9: the naive cautious analogue of Eq. 4 is unsound, by metres.
    paper = table.row("paper-faithful", "cautious")
    assert paper.false_safe > 0
    assert paper.worst_violation < -1.0
    assert table.near_boundary > n // 5


def test_zero_false_safe_20k_per_mode() -> None:
    """20,000 random states, each judged for both modes (docs/method.md §9), a_y_evasion = 2."""
    _check(20_000, seed=2023, phys=PHYS)


def test_zero_false_safe_quick_a_y_1() -> None:
    """The a_y = 1 reading of docs/method.md §9 (longer evasions), 2,000 states."""
    _check(2_000, seed=7, phys=dataclasses.replace(PHYS, a_y_evasion=1.0))


@pytest.mark.slow
@pytest.mark.parametrize(
    "phys",
    [
        dataclasses.replace(PHYS, a_y_evasion=1.0),
        dataclasses.replace(PHYS, a_x_f_d=8.0, a_x_f_a=3.0),
        dataclasses.replace(PHYS, p_m=7.0, a_x_a=2.5, a_x_d=5.0),
    ],
    ids=["a_y_1", "other_F_limits", "other_ego_limits"],
)
def test_zero_false_safe_20k_per_mode_other_constants(phys: Physics) -> None:
    _check(20_000, seed=99, phys=phys)


def test_robust_margin_is_the_brute_force_margin(rng: np.random.Generator) -> None:
    n = 600
    s = uniform_states(rng, n, v=(0, 35), vy=(-1, 1.5), gap=(3, 45))
    o = oracle_safe(s, PHYS, dt_max=0.001, n_t2=201)
    for aggressive in (True, False):
        rm = robust_margin(s, aggressive, PHYS)
        om = o.margin(aggressive)
        fin = np.isfinite(om)
        np.testing.assert_array_equal(np.isfinite(rm), fin)
        # The brute force is a max over a grid of t_2 (spacing <= 0.025 s: it may
        # miss the crossing by ~0.3 m) of a min over a 1 ms grid of t (it may miss
        # a minimum by ~1e-4 m): below the exact value by little, above by ~nothing.
        assert np.all(om[fin] <= rm[fin] + 1e-3)
        assert np.all(om[fin] >= rm[fin] - 0.3)
        assert np.median(rm[fin] - om[fin]) < 2e-3
        r = safe_evasion_vectorized(s, aggressive, PHYS)
        np.testing.assert_array_equal(rm >= 0.999 * PHYS.tol - 1e-9, r.safe)
