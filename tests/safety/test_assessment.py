"""The aggressiveness assessment (paper Eq. 'behavior', docs/method.md §3.2)."""

from __future__ import annotations

import numpy as np
import pytest

from safin.safety.assessment import (
    AlwaysAggressive,
    AlwaysCautious,
    Assessed,
    Learned,
    Oracle,
    classify,
    follower_features,
)
from safin.sim.state import Observation, TrafficState


def _obs(
    n: int = 3, af: float | np.ndarray = 0.0, f_mode: np.ndarray | None = None
) -> Observation:
    s = TrafficState.from_arrays(
        x=np.arange(n, dtype=float),
        y=0.0,
        vx=20.0,
        vy=0.0,
        xl=30.0,
        vxl=25.0,
        xf=-10.0,
        vxf=22.0,
    )
    fm = np.ones(n, dtype=np.int8) if f_mode is None else f_mode
    return Observation(
        s,
        0.0,
        np.broadcast_to(np.asarray(af, dtype=float), (n,)).copy(),
        np.zeros(n),
        fm,
    )


def test_classify_threshold_rule() -> None:
    af = np.array([0.0, 0.0, 0.0, 0.0, np.nan, 1.0])
    a1 = np.array([0.1, 2.0, 0.4, 0.0, 0.0, 1.0])
    a0 = np.array([2.0, 0.1, -0.4, 0.0, 1.0, 1.0])
    got = classify(af, a1, a0, 0.5)
    want = [
        Assessed.CAUTIOUS,
        Assessed.AGGRESSIVE,
        Assessed.UNCERTAIN,
        Assessed.UNCERTAIN,
        Assessed.UNCERTAIN,
        Assessed.UNCERTAIN,
    ]
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.int8
    # With a_th = 0 only exact ties are uncertain.
    np.testing.assert_array_equal(
        classify(
            np.zeros(3), np.array([0.1, 0.3, 0.2]), np.array([0.3, 0.1, 0.2]), 0.0
        ),
        [Assessed.CAUTIOUS, Assessed.AGGRESSIVE, Assessed.UNCERTAIN],
    )
    # The boundary |d0 − d1| = a_th is uncertain (paper: −a_th <= ... <= a_th).
    assert (
        classify(np.zeros(1), np.array([1.0]), np.array([1.5]), 0.5)[0]
        == Assessed.UNCERTAIN
    )
    with pytest.raises(ValueError, match="a_th"):
        classify(np.zeros(1), np.zeros(1), np.zeros(1), -0.1)


def test_fixed_assessments() -> None:
    obs = _obs(f_mode=np.array([1, 0, -1], dtype=np.int8))
    np.testing.assert_array_equal(AlwaysAggressive()(obs), [True, True, True])
    np.testing.assert_array_equal(AlwaysCautious()(obs), [False, False, False])
    np.testing.assert_array_equal(Oracle()(obs), [True, False, True])


def test_learned_assessment_uses_the_threshold_rule() -> None:
    seen: list[np.ndarray] = []

    def predictor(feat: np.ndarray) -> np.ndarray:
        seen.append(feat)
        n = feat.shape[0]
        return np.stack([np.full(n, -2.0), np.full(n, 1.0)], axis=1)  # (a1, a0)

    obs = _obs(af=np.array([-1.9, 0.9, -0.5]))
    lrn = Learned(predictor, a_th=0.5)
    np.testing.assert_array_equal(
        lrn.codes(obs), [Assessed.CAUTIOUS, Assessed.AGGRESSIVE, Assessed.UNCERTAIN]
    )
    np.testing.assert_array_equal(
        lrn(obs), [False, True, True]
    )  # uncertain -> aggressive
    np.testing.assert_allclose(seen[0], follower_features(obs))
    np.testing.assert_allclose(
        follower_features(obs)[0], [30.0, 10.0, 20.0, 25.0, 22.0]
    )
    # A predictor may also return a pair.
    pair = Learned(lambda f: (np.full(f.shape[0], -2.0), np.full(f.shape[0], 1.0)))
    np.testing.assert_array_equal(pair(obs), lrn(obs))
    with pytest.raises(ValueError, match="predictor"):
        Learned(lambda f: np.zeros((f.shape[0], 3)))(obs)
    with pytest.raises(ValueError, match="a_th"):
        Learned(predictor, a_th=-1.0)


def test_make_assessment_by_name() -> None:
    from safin.config import Physics
    from safin.planners.registry import make_assessment as cli_assessment
    from safin.safety import assessment as a

    phys = Physics()
    assert isinstance(a.make_assessment("aggressive", phys), a.AlwaysAggressive)
    assert isinstance(a.make_assessment("oracle", phys), a.Oracle)
    assert isinstance(a.make_assessment("cautious", phys), a.AlwaysCautious)
    learned = a.make_assessment("learned", phys)
    assert isinstance(learned, a.Learned) and learned.a_th == phys.a_th
    with pytest.raises(ValueError, match="assess: expected one of"):
        a.make_assessment("psychic", phys)
    # the command line offers a subset ('cautious' is unsound against a real F)
    assert isinstance(cli_assessment("learned", phys), a.Learned)
    with pytest.raises(ValueError, match="--assess: expected one of"):
        cli_assessment("cautious", phys)
