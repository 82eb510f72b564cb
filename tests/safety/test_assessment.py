"""The aggressiveness assessment (paper Eq. 'behavior', docs/method.md §3.2)."""

from __future__ import annotations

import numpy as np
import pytest

from safin.config import IDMConfig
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


def _random_states(rng: np.random.Generator, n: int) -> Observation:
    """States of the paper's ranges and beyond (braking leaders, close F)."""
    x = np.zeros(n)
    s = TrafficState(
        x,
        np.zeros(n),
        rng.uniform(0, 40, n),
        np.zeros(n),
        x + rng.uniform(5, 60, n),
        rng.uniform(0, 40, n),
        x - rng.uniform(5, 60, n),
        rng.uniform(0, 40, n),
    )
    return Observation(s, 0.0, np.zeros(n), np.zeros(n), np.ones(n, np.int8))


def _aggressive_accel(
    s: TrafficState,
    h_s: float | np.ndarray,
    t_g: float | np.ndarray,
    l_v: float,
    idm: IDMConfig,
) -> np.ndarray:
    """The simulator's IDM acceleration of an aggressive F (it follows L)."""
    from safin.sim.idm import follower_idm_accel

    mode = np.ones(s.batch, np.int8)
    return follower_idm_accel(
        s.x, s.vx, s.xl, s.vxl, s.xf, s.vxf, mode, h_s, t_g, l_v, idm
    )


def test_aggressive_envelope_is_the_range_over_the_parameter_box(rng) -> None:
    """Two corner evaluations give exactly the min and max of the aggressive F's IDM
    acceleration over a fine (h_s, t_g) grid (the monotonicity of docs/method.md §6.1)."""
    from safin.config import SimConfig
    from safin.safety.assessment import AggressiveEnvelope

    cfg = SimConfig()
    env = AggressiveEnvelope(cfg.idm_follower, cfg.physics.l_v)
    obs = _random_states(rng, 400)
    lo, hi = env(obs)
    s = obs.state
    grid = []
    for h in np.linspace(5.0, 8.0, 13):
        for tg in np.linspace(1.0, 2.0, 11):
            grid.append(_aggressive_accel(s, h, tg, cfg.physics.l_v, cfg.idm_follower))
    g = np.stack(grid)
    np.testing.assert_allclose(lo, g.min(axis=0), atol=1e-12)
    np.testing.assert_allclose(hi, g.max(axis=0), atol=1e-12)
    assert np.all(lo <= hi)


def test_envelope_only_removes_cautious_verdicts(rng) -> None:
    """With the envelope the learned assessment never calls cautious where the paper's
    rule does not, and never calls an aggressive F of the model cautious."""
    from safin.config import Physics, SimConfig
    from safin.safety import assessment as a

    phys = Physics()
    guarded = a.make_assessment("learned", phys)
    paper = a.make_assessment("learned", phys, paper=True)
    assert isinstance(guarded, a.Learned) and guarded.envelope is not None
    assert isinstance(paper, a.Learned) and paper.envelope is None
    n = 4000
    base = _random_states(rng, n)
    s = base.state
    h_s, t_g = rng.uniform(5, 8, n), rng.uniform(1, 2, n)
    idm = SimConfig().idm_follower
    af_aggr = _aggressive_accel(s, h_s, t_g, phys.l_v, idm)
    for af in (af_aggr, rng.uniform(-6, 4, n)):
        obs = Observation(s, 0.0, af, np.zeros(n), np.ones(n, np.int8))
        g, p = guarded.codes(obs), paper.codes(obs)
        assert not np.any((g == Assessed.CAUTIOUS) & (p != Assessed.CAUTIOUS))
    obs = Observation(s, 0.0, af_aggr, np.zeros(n), np.ones(n, np.int8))
    assert (paper.codes(obs) == Assessed.CAUTIOUS).any()  # the paper's rule errs here
    assert not (guarded.codes(obs) == Assessed.CAUTIOUS).any()  # the envelope does not


def test_class5_scenario_where_the_paper_rule_called_an_aggressive_f_cautious() -> None:
    """Class 5, scenario 17,899: F aggressive, braking at −6 m/s² at first; the network's
    mean prediction for an aggressive F (−5.1 to −1.7 m/s²) made the rule call it
    cautious for 0.6 s, SafIn proceeded, and F hit E. With the envelope it does not."""
    from safin.config import SimConfig
    from safin.planners.registry import make_planner
    from safin.sim.rollout import rollout
    from safin.sim.scenario import sample_class

    cfg = SimConfig()
    sc = sample_class(5, 1, 0, cfg, start=17_899)
    assert sc.follower.mode[0] == 1
    res = rollout(make_planner("safin", cfg.physics, dt=cfg.dt), sc)
    assert not res.outcome.collided[0]
    assert not res.outcome.occupancy_violation[0]


def test_envelope_ranges_are_the_classes_ranges() -> None:
    """One source for F's parameter ranges: the envelope, every class and the
    assessor's data read safin.sim.idm (pinned to the paper's values)."""
    from safin.config import Physics, SimConfig
    from safin.learning.assessor_data import AssessorDataConfig
    from safin.safety.assessment import AggressiveEnvelope
    from safin.sim.scenario import CLASSES

    phys = Physics()
    env = AggressiveEnvelope(SimConfig(physics=phys).idm_follower, phys.l_v)
    assert (env.h_s, env.t_g) == ((5.0, 8.0), (1.0, 2.0))
    for spec in CLASSES.values():
        assert (spec.h_s, spec.t_g) == (env.h_s, env.t_g)
    cfg = AssessorDataConfig()
    assert (cfg.h_s_range, cfg.t_g_range) == (env.h_s, env.t_g)
