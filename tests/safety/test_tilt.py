"""E's body tilt (safin.safety.tilt) and the supervisor's tilt guard."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from safin.config import Physics
from safin.safety.assessment import AlwaysAggressive
from safin.safety.supervisor import Decision, Supervisor
from safin.safety.tilt import (
    HEADING_SPEED_FLOOR,
    ego_heading,
    tilt_reach,
    tilt_reach_scalar,
)
from safin.sim.state import Observation, TrafficState
from tests.helpers import uniform_states

DT = 0.1


def test_ego_heading_near_standstill() -> None:
    """Below 1 m/s E's box heading is taken at 1 m/s: a stopped E with a little
    lateral speed does not lie across the road."""
    h = ego_heading(np.array([0.0, 0.5, 10.0]), np.array([0.09, 0.09, 1.0]))
    np.testing.assert_allclose(
        h,
        [
            math.atan2(0.09, HEADING_SPEED_FLOOR),
            math.atan2(0.09, 1.0),
            math.atan2(1.0, 10.0),
        ],
    )


@settings(max_examples=300, deadline=None)
@given(
    vx=st.floats(0.0, 40.0),
    vy=st.floats(-3.0, 3.0),
    length=st.floats(2.0, 15.0),
    width=st.floats(1.0, 2.6),
)
def test_tilt_reach_equals_the_turned_box(
    vx: float, vy: float, length: float, width: float
) -> None:
    """The closed form equals the scalar corner reference and a brute-force scan of
    the turned box's outline; it is >= 0 for a box longer than wide."""
    got = float(tilt_reach(np.array([vx]), np.array([vy]), length, width)[0])
    ref = tilt_reach_scalar(vx, vy, length, width)
    assert math.isclose(got, ref, abs_tol=1e-12)
    psi = math.atan2(vy, max(vx, HEADING_SPEED_FLOOR))
    u = np.linspace(-0.5, 0.5, 201)
    edge = np.concatenate(
        [
            np.stack([u * length, np.full_like(u, s * 0.5 * width)], axis=1)
            for s in (-1.0, 1.0)
        ]
        + [
            np.stack([np.full_like(u, s * 0.5 * length), u * width], axis=1)
            for s in (-1.0, 1.0)
        ]
    )
    top = float(np.max(edge[:, 0] * math.sin(psi) + edge[:, 1] * math.cos(psi)))
    assert math.isclose(got, top - 0.5 * width, abs_tol=1e-9)
    if length >= width:
        assert got >= -1e-12


def _low_speed_beside_f(phys: Physics) -> TrafficState:
    """E crawling at 0.5 m/s just below y_s, F passing level with it at 12 m/s."""
    return TrafficState.from_arrays(
        x=0.0,
        y=phys.y_s - 0.05,
        vx=0.5,
        vy=0.0,
        xl=40.0,
        vxl=12.0,
        xf=0.0,
        vxf=12.0,
    )


def test_tilt_guard_stops_a_low_speed_swing_into_a_passing_f() -> None:
    """Near standstill a lateral step of 0.09 m/s turns E's 5 m body by 0.09 rad:
    its corner reaches 0.23 m higher, into F passing beside it. The point mass
    proceeds; with the body's length in the observation the supervisor hesitates
    (v_y -> 0, no tilt), and its body stays in its lane where the proceed's
    enters the target lane beside F. Without the guard the test fails at the first assertion on 'tilted'."""
    phys = dataclasses.replace(Physics(), w_l=3.5, w_v=1.95, l_v=5.2, p_m=5.2)
    s = _low_speed_beside_f(phys)
    length = 5.0

    def planner(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(obs.state.batch), np.full(obs.state.batch, 0.9)

    def obs(ego_length: float | None) -> Observation:
        z = np.zeros(1)
        return Observation(s, 0.0, z, z, np.ones(1, np.int8), ego_length=ego_length)

    point = Supervisor(planner, phys, AlwaysAggressive(), DT)(obs(None))
    assert point.info["decision"][0] == Decision.PROCEED
    tilted = Supervisor(planner, phys, AlwaysAggressive(), DT)(obs(length))
    assert tilted.info["decision"][0] == Decision.HESITATE
    assert tilted.ay[0] == 0.0

    def body_top(ay: float) -> float:
        """The highest corner of E's box after the step (brute force: its corners)."""
        vy1 = s.vy[0] + ay * DT
        y1 = s.y[0] + 0.5 * (s.vy[0] + vy1) * DT
        h = float(ego_heading(s.vx, np.array([vy1]))[0])
        return y1 + max(
            a * 0.5 * length * math.sin(h) + c * 0.5 * phys.w_v * math.cos(h)
            for a in (-1.0, 1.0)
            for c in (-1.0, 1.0)
        )

    # the proceed's body enters the target lane beside F, the hesitation's does not
    assert body_top(float(point.ay[0])) > phys.y_border
    assert body_top(float(tilted.ay[0])) <= phys.y_border


def test_tilt_guard_only_makes_rows_more_cautious() -> None:
    """On a random batch the guard turns some proceeds into hesitations or aborts
    and never the other way (it only adds a second check on lifted states)."""
    rng = np.random.default_rng(3)
    n = 400
    phys = Physics()
    # low speeds included: there the tilt is large
    s = uniform_states(rng, n, y=(0.0, phys.w_l), v=(0.0, 30.0), gap=(5.0, 60.0))
    ay = rng.uniform(-1.0, 1.0, n)

    def planner(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(n), ay

    z = np.zeros(n)
    base = Observation(s, 0.0, z, z, np.ones(n, np.int8))
    plain = Supervisor(planner, phys, AlwaysAggressive(), DT)(base)
    lifted = Supervisor(planner, phys, AlwaysAggressive(), DT)(
        dataclasses.replace(base, ego_length=phys.l_v)
    )
    d0, d1 = plain.info["decision"], lifted.info["decision"]
    # the guard only ever makes a row more cautious
    assert np.all(d1 >= d0)
    assert np.any(d1 > d0)  # and on this batch it does bite somewhere
