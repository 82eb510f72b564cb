"""Hypothesis properties of the own-lane leader P in the analysis and the supervisor."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from safin.config import Physics
from safin.safety.evasion import safe_evasion, safe_evasion_vectorized
from safin.safety.oracle import oracle_safe
from safin.safety.own_leader import own_lane_entry_time, own_leader_min_gap
from safin.safety.reference import safe_evasion_reference
from safin.safety.supervisor import Decision, Supervisor
from safin.safety.worst_case import predict_worst
from safin.sim.state import Observation, TrafficState

PHYS = Physics()
TOL = PHYS.tol

speed = st.floats(0.0, 40.0, allow_nan=False)
gap = st.floats(-5.0, 60.0, allow_nan=False)


@st.composite
def p_states(draw: st.DrawFn) -> TrafficState:
    return TrafficState.from_arrays(
        x=0.0,
        y=draw(st.floats(-0.5, 4.0, allow_nan=False)),
        vx=draw(speed),
        vy=draw(st.floats(-2.0, 2.0, allow_nan=False)),
        xl=draw(gap),
        vxl=draw(speed),
        xf=-draw(gap),
        vxf=draw(speed),
        xp=draw(st.floats(0.0, 90.0, allow_nan=False)),
        vxp=draw(speed),
    )


def _tie(margin: float) -> bool:
    return abs(margin - TOL) < 1e-8 or abs(margin) < 1e-8


@settings(max_examples=300, deadline=None)
@given(s=p_states(), aggressive=st.booleans(), dx=st.floats(0, 30), dv=st.floats(0, 20))
def test_more_room_to_p_never_makes_a_state_unsafe(
    s: TrafficState, aggressive: bool, dx: float, dv: float
) -> None:
    assert s.xp is not None
    assert s.vxp is not None
    better = s.replace(xp=s.xp + dx, vxp=s.vxp + dv)
    a, b = safe_evasion(s, aggressive, PHYS), safe_evasion(better, aggressive, PHYS)
    if a.safe[0] and not b.safe[0]:
        assert _tie(float(a.margin[0])) or _tie(float(b.margin[0]))
    # P only ever removes safe states.
    c = safe_evasion(s.without_own_leader(), aggressive, PHYS)
    if a.safe[0]:
        assert c.safe[0] or _tie(float(a.margin[0]))


@settings(max_examples=200, deadline=None)
@given(s=p_states(), aggressive=st.booleans())
def test_batched_scalar_reference_and_oracle_agree(
    s: TrafficState, aggressive: bool
) -> None:
    a = safe_evasion_vectorized(s, aggressive, PHYS)
    r = safe_evasion_reference(s, aggressive, PHYS)
    if not _tie(float(r.margin[0])):
        assert a.safe[0] == r.safe[0]
    if a.safe[0]:
        o = oracle_safe(s, PHYS, dt_max=0.001, n_t2=1, extra_t2=[a.t2_best])
        assert o.safe(aggressive)[0]


# most random states with P have no safe evasion to start from: the assume() below
# rejects them, so Hypothesis's filter health check is not a meaningful signal here
@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much]
)
@given(s=p_states(), ax=st.floats(-10, 8), ay=st.floats(-4, 4))
def test_supervisor_keeps_a_p_safe_prediction(
    s: TrafficState, ax: float, ay: float
) -> None:
    """Unless it aborts, the supervisor's action leads (P braking at D) to a state
    whose evasion keeps the P gap; an abort out of the target lane brakes."""
    res0 = safe_evasion(s, True, PHYS)
    assume(res0.safe[0])
    sup = Supervisor(lambda o: (np.array([ax]), np.array([ay])), PHYS)
    out = sup(Observation(s, 0.0, np.zeros(1), np.zeros(1), np.ones(1, np.int8)))
    if int(out.info["decision"][0]) == Decision.ABORT:
        if res0.t_yf[0] == 0:
            assert out.ax[0] <= 0.0
        return
    nxt = predict_worst(s, out.ax, out.ay, np.ones(1, bool), 0.1, PHYS)
    r = safe_evasion(nxt, True, PHYS)
    assert r.safe[0]
    t_p = own_lane_entry_time(nxt.y, nxt.vy, PHYS)
    g = own_leader_min_gap(nxt, t_p, r.t2_best, PHYS)
    assert g[0] >= PHYS.p_m + 0.999 * TOL - 1e-9
