"""Hypothesis properties of the robust verdict (latency, perception box) against the
brute force: a state judged safe is safe for the brute force at every true state of
its box (a corner or any point inside), with the committed commands acting first."""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from safin.config import Physics
from safin.safety.oracle import oracle_safe_delayed
from safin.safety.robust import robust_safe_evasion
from safin.sim.state import TrafficState

speed = st.floats(0.0, 35.0, allow_nan=False)
gap = st.floats(5.0, 40.0, allow_nan=False)
unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def cases(draw: st.DrawFn) -> tuple:
    n = draw(st.integers(0, 3))
    phys = dataclasses.replace(
        Physics(),
        latency=0.1 * n,
        err_x=draw(st.sampled_from([0.0, 0.25, 0.5, 1.0])),
        err_v=draw(st.sampled_from([0.0, 0.25, 0.5, 1.0])),
    )
    s = TrafficState.from_arrays(
        x=0.0,
        y=draw(st.floats(0.0, 3.5, allow_nan=False)),
        vx=draw(speed),
        vy=draw(st.floats(-1.0, 1.5, allow_nan=False)),
        xl=draw(gap),
        vxl=draw(speed),
        xf=-draw(gap),
        vxf=draw(speed),
    )
    cax = np.array([[draw(st.floats(-6.0, 4.0)) for _ in range(n)]])
    cay = np.array([[draw(st.floats(-1.0, 1.0)) for _ in range(n)]])
    # a true state inside the box (each coordinate anywhere within its bound)
    u = [draw(unit) for _ in range(4)]
    truth = s.replace(
        xl=s.xl + u[0] * phys.err_x,
        vxl=np.maximum(s.vxl + u[1] * phys.err_v, 0.0),
        xf=s.xf + u[2] * phys.err_x,
        vxf=np.maximum(s.vxf + u[3] * phys.err_v, 0.0),
    )
    return phys, s, truth, cax.reshape(1, n), cay.reshape(1, n), draw(st.booleans())


@settings(max_examples=60, deadline=None)
@given(cases())
def test_robust_safe_implies_brute_force_safe_at_any_truth(case: tuple) -> None:
    phys, s, truth, cax, cay, aggressive = case
    v = robust_safe_evasion(s, aggressive, phys, committed_ax=cax, committed_ay=cay)
    if not v.safe[0]:
        return
    o = oracle_safe_delayed(
        truth, phys, cax, cay, 0.1, extra_t2=[v.evasion.t2_best], n_t2=15
    )
    assert o.safe(aggressive)[0]
