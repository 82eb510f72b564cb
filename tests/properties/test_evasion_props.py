"""Hypothesis properties of the safe-evasion analysis and the supervisor (STYLE 2.7)."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from safin.config import Physics
from safin.safety.assessment import AlwaysAggressive, AlwaysCautious
from safin.safety.evasion import (
    evasion_command,
    evasion_state,
    predict_worst,
    safe_evasion,
    safe_evasion_vectorized,
    step_min_gap,
)
from safin.safety.oracle import oracle_safe
from safin.safety.supervisor import Decision, Supervisor
from safin.sim.dynamics import integrate_command
from safin.sim.state import Observation, TrafficState

PHYS = Physics()
TOL = PHYS.tol

y_ = st.floats(-0.5, 4.0, allow_nan=False)
vy_ = st.floats(-2.0, 2.0, allow_nan=False)
speed = st.floats(0.0, 40.0, allow_nan=False)
gap = st.floats(-5.0, 60.0, allow_nan=False)
mode = st.booleans()


@st.composite
def states(draw: st.DrawFn) -> TrafficState:
    return TrafficState.from_arrays(
        x=0.0,
        y=draw(y_),
        vx=draw(speed),
        vy=draw(vy_),
        xl=draw(gap),
        vxl=draw(speed),
        xf=-draw(gap),
        vxf=draw(speed),
    )


def _both(s: TrafficState, aggressive: bool) -> list:
    # The vectorized path and the scalar path (B <= 4) must agree on every property.
    return [
        safe_evasion_vectorized(s, aggressive, PHYS),
        safe_evasion(s, aggressive, PHYS),
    ]


def _tie(margin: float) -> bool:
    """Within rounding of the acceptance level: monotonicity may flip there."""
    return abs(margin - TOL) < 1e-8 or abs(margin) < 1e-8


@settings(max_examples=300, deadline=None)
@given(
    s=states(),
    aggressive=mode,
    dxl=st.floats(0, 30),
    dvl=st.floats(0, 20),
    dxf=st.floats(0, 30),
    dvf=st.floats(0, 20),
)
def test_safety_is_monotone_in_the_traffic(
    s: TrafficState, aggressive: bool, dxl: float, dvl: float, dxf: float, dvf: float
) -> None:
    """More room to L (further, faster) or to F (further back, slower) never makes a
    safe state unsafe: the property the supervisor's one-step prediction relies on."""
    better = s.replace(
        xl=s.xl + dxl,
        vxl=s.vxl + dvl,
        xf=s.xf - dxf,
        vxf=np.maximum(s.vxf - dvf, 0.0),
    )
    for before, after in zip(
        _both(s, aggressive), _both(better, aggressive), strict=True
    ):
        if before.safe[0] and not after.safe[0]:
            assert _tie(float(before.margin[0])) or _tie(float(after.margin[0]))


@settings(max_examples=300, deadline=None)
@given(s=states(), d=st.floats(0, 50))
def test_aggressive_follower_is_the_harder_case(s: TrafficState, d: float) -> None:
    """A state safe against an aggressive F (+4 for ever) is safe against a cautious
    one (a_x_f_d = 6 braking): the cautious worst case is pointwise behind."""
    del d
    for agg, cau in zip(_both(s, True), _both(s, False), strict=True):
        if agg.safe[0]:
            assert cau.safe[0] or _tie(float(agg.margin[0]))


@settings(max_examples=200, deadline=None)
@given(
    s=states(),
    aggressive=mode,
    dt=st.floats(0.01, 1.0),
    ax_free=st.floats(-8, 6),
)
def test_evasion_command_integrates_to_evasion_state(
    s: TrafficState, aggressive: bool, dt: float, ax_free: float
) -> None:
    res = safe_evasion(s, aggressive, PHYS)
    cmd = evasion_command(s, res, dt, PHYS, ax_free=ax_free)
    got = integrate_command(s.x, s.vx, s.y, s.vy, cmd)
    want = evasion_state(s, dt, res.t1, res.t_yf, res.t2_best, PHYS, ax_free=ax_free)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, atol=1e-9, rtol=1e-12)


@settings(max_examples=150, deadline=None)
@given(
    s=states(),
    aggressive=mode,
    ax=st.floats(-10, 8),
    ay=st.floats(-4, 4),
)
def test_supervisor_accepts_only_safe_predictions(
    s: TrafficState, aggressive: bool, ax: float, ay: float
) -> None:
    """Unless it aborts, the supervisor's action leads (against the worst case) to a
    state with a safe evasion, and the gaps hold inside the step too."""
    assess = AlwaysAggressive() if aggressive else AlwaysCautious()
    sup = Supervisor(lambda o: (np.array([ax]), np.array([ay])), PHYS, assess)
    obs = Observation(s, 0.0, np.zeros(1), np.zeros(1), np.zeros(1, dtype=np.int8))
    out = sup(obs)
    dec = int(out.info["decision"][0])
    aggr = np.array([aggressive])
    if dec == Decision.ABORT:
        assert out.command is not None
        return
    assert out.command is None
    nxt = predict_worst(s, out.ax, out.ay, aggr, 0.1, PHYS)
    assert safe_evasion(nxt, aggressive, PHYS).safe[0]
    m = step_min_gap(s, out.ax, out.ay, aggr, 0.1, PHYS)[0]
    in_now = s.y[0] > PHYS.y_s
    # Inside the step the gaps stay up, except what the current state already lacked.
    if not in_now or min(s.xl[0] - s.x[0], s.x[0] - s.xf[0]) >= PHYS.p_m + TOL:
        assert m >= 0.999 * TOL - 1e-9
    if dec == Decision.PROCEED:
        assert out.ax[0] == ax and out.ay[0] == ay
    else:
        assert out.ay[0] == np.clip(-s.vy[0] / 0.1, -PHYS.a_y_plan, PHYS.a_y_plan)


@settings(max_examples=60, deadline=None)
@given(s=states(), aggressive=mode)
def test_a_safe_verdict_comes_with_a_working_evasion(
    s: TrafficState, aggressive: bool
) -> None:
    """Checked on a 0.5 ms brute-force grid with only the analysis' own t_2."""
    res = safe_evasion(s, aggressive, PHYS)
    assume(res.t_yf[0] > 0)
    o = oracle_safe(s, PHYS, dt_max=0.0005, n_t2=1, extra_t2=[res.t2_best])
    if res.safe[0]:
        assert o.safe(aggressive)[0]
        assert o.margin(aggressive)[0] >= 0.999 * TOL - 1e-9
