"""Translation invariance of the analysis, and the coordinates float64 can hold."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from safin.cli import main
from safin.config import Physics
from safin.safety.evasion import robust_margin, safe_evasion, step_min_gap
from safin.safety.frame import POSITION_FIELDS, check_positions, max_position
from safin.safety.supervisor import candidate_safe
from safin.safety.verify import sample_states
from safin.sim.state import TrafficState

PHYS = Physics()
OFFSETS = (1.0, -37.25, 12345.5, 1e6, -1e6, 1e9, -1e9)
FIELDS = ("safe", "t_yf", "t_in", "t2_best", "margin", "reason", "margin_follower")


def _boundary_states(n: int) -> TrafficState:
    """Near-boundary states (±1 µm) with E at 0 and positions on a 2^-20 m grid, so
    that they are exactly representable after any of the :data:`OFFSETS`."""
    s, _ = sample_states(
        n, np.random.default_rng(4), PHYS, near_fraction=1.0, band=1e-6
    )
    q = 2.0**-20
    return s.replace(xl=np.round(s.xl / q) * q, xf=np.round(s.xf / q) * q)


def _shift(s: TrafficState, off: float) -> TrafficState:
    out = s.replace(**{f: getattr(s, f) + off for f in POSITION_FIELDS})
    for f in POSITION_FIELDS:  # the shift itself is exact
        np.testing.assert_array_equal(getattr(out, f) - off, getattr(s, f))
    return out


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


@pytest.mark.parametrize("off", OFFSETS)
def test_verdicts_are_translation_invariant_bit_for_bit(off: float) -> None:
    s = _boundary_states(3000)
    moved = _shift(s, off)
    for aggressive in (True, False):
        for take in (slice(None), slice(0, 3)):  # vectorised and scalar paths
            a = safe_evasion(s.take(take), aggressive, PHYS)
            b = safe_evasion(moved.take(take), aggressive, PHYS)
            for f in FIELDS:
                assert _same(getattr(a, f), getattr(b, f)), (f, aggressive, take)
        assert _same(
            robust_margin(s.take(slice(0, 500)), aggressive, PHYS),
            robust_margin(moved.take(slice(0, 500)), aggressive, PHYS),
        )


@pytest.mark.parametrize("off", [1e6, -1e9, 1e9])
def test_supervisor_checks_are_translation_invariant(off: float) -> None:
    rng = np.random.default_rng(8)
    s = _boundary_states(1200)
    moved = _shift(s, off)
    n = s.batch
    ax, ay = rng.uniform(-7, 5, n), rng.uniform(-2.5, 2.5, n)
    aggr = rng.random(n) < 0.5
    for rows in (slice(None), slice(0, 4)):
        for within in (True, False):
            a = candidate_safe(
                s.take(rows), ax[rows], ay[rows], aggr[rows], 0.1, PHYS,
                within_step=within,
            )  # fmt: skip
            b = candidate_safe(
                moved.take(rows), ax[rows], ay[rows], aggr[rows], 0.1, PHYS,
                within_step=within,
            )  # fmt: skip
            np.testing.assert_array_equal(a, b)
    assert _same(
        step_min_gap(s, ax, ay, aggr, 0.1, PHYS),
        step_min_gap(moved, ax, ay, aggr, 0.1, PHYS),
    )


def test_the_limit_follows_the_tolerance() -> None:
    lim = max_position(PHYS)
    assert lim == 2.0**31
    assert np.spacing(np.nextafter(lim, 0.0)) <= PHYS.tol / 4 < np.spacing(lim)
    assert max_position(Physics(tol=1e-3)) > 1e12
    check_positions(np.array([-1e9, 1e9]), PHYS, "x")
    with pytest.raises(ValueError, match=r"column x: .*too far from the origin"):
        check_positions(np.array([0.0, 1e16]), PHYS, "column x")


def test_check_refuses_coordinates_float64_cannot_hold(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """x = 1e16 used to be judged safe with margin 1.0 where the same gaps at x = 0
    are unsafe by 0.85 m."""
    st = tmp_path / "s.csv"
    out = tmp_path / "o.csv"
    row = "{x},2.5,30,0,{xl},30,{xf},30\n"
    body = "x,y,vx,vy,xl,vxl,xf,vxf\n"
    st.write_text(body + row.format(x=1e16, xl=1e16 + 5.15, xf=1e16 - 30))
    args = ["check", str(st), "--mode", "cautious", "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "too far from the origin" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    st.write_text(body + row.format(x=1e9, xl=1e9 + 5.15, xf=1e9 - 30))
    assert main(args) == 0


def test_scenario_files_refuse_coordinates_float64_cannot_hold() -> None:
    from safin.sim.scenario import ScenarioError, parse_scenario

    def obj(x: float) -> dict[str, object]:
        return {
            "ego": {"x": x, "y": 0.0, "vx": 20.0, "vy": 0.0},
            "leader": {"x": x + 30, "vx": 20.0, "behavior": {"type": "constant", "accel": 0}},
            "follower": {"x": x - 30, "vx": 20.0, "behavior": {"type": "constant", "accel": 0}},
        }  # fmt: skip

    parse_scenario(obj(1e9))
    with pytest.raises(ScenarioError, match=r"ego\.x: .*too far from the origin"):
        parse_scenario(obj(1e16))


@pytest.mark.parametrize("off", [12345.5, -1e9])
def test_own_leader_verdicts_are_translation_invariant(off: float) -> None:
    s = _boundary_states(1000)
    rng = np.random.default_rng(2)
    q = 2.0**-20
    xp = np.round(rng.uniform(5.0, 60.0, s.batch) / q) * q
    s = s.with_own_leader(
        xp, rng.uniform(0.0, 35.0, s.batch), rng.random(s.batch) < 0.7
    )
    moved = _shift(s, off)
    assert moved.xp is not None
    moved = moved.replace(xp=moved.xp + off)
    for aggressive in (True, False):
        for take in (slice(None), slice(0, 3)):
            a = safe_evasion(s.take(take), aggressive, PHYS)
            b = safe_evasion(moved.take(take), aggressive, PHYS)
            for f in FIELDS:
                assert _same(getattr(a, f), getattr(b, f)), (f, aggressive, take)
