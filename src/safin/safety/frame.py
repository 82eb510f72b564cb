"""E's frame: the analysis sees gaps, not absolute coordinates.

The verdict of the safe-evasion analysis depends on the state only through the
relative positions p_{x,l} − p_x and p_{x,f} − p_x (the worst cases are translation
invariant), but float64 arithmetic on absolute coordinates is not: at p_x = 1e16 m the
spacing of float64 is 2 m, and a state 0.85 m inside the unsafe set was judged safe.
Every entry point of the analysis (:func:`~safin.safety.evasion.safe_evasion` and its
scalar path, :func:`~safin.safety.evasion.robust_margin`,
:func:`~safin.safety.evasion.step_min_gap`, the supervisor's
:func:`~safin.safety.supervisor.candidate_safe`) therefore first moves the state into
E's frame (:func:`ego_frame`: p_x = 0, the others relative to it), so that two states
with the same gaps get the same verdict bit for bit, wherever they are.

What the shift cannot restore is precision the input never had: a coordinate near
1e16 m is itself rounded to 2 m. :func:`max_position` is the largest magnitude at which
float64 still holds positions to tol/4 (so the rounding of the two positions of a gap,
at most tol/4 together, stays inside the tolerance), and :func:`check_positions`
rejects inputs beyond it (``safin check``, scenario files).
"""

from __future__ import annotations

import math

import numpy as np

from safin.config import Physics
from safin.sim.state import STATE_FIELDS, TrafficState

__all__ = ["POSITION_FIELDS", "check_positions", "ego_frame", "max_position"]

POSITION_FIELDS = tuple(f for f in STATE_FIELDS if f.startswith("x"))
"""The longitudinal positions of the state (x, xl, xf): those the frame shifts (and
the own-lane leader's ``xp`` where the state has one)."""


def ego_frame(state: TrafficState) -> TrafficState:
    """The state with every longitudinal position relative to E's (p_x = 0) [m].

    Speeds and the lateral state are unchanged. The differences are exact where the
    two positions are within a factor of two of each other (Sterbenz), and otherwise
    rounded once, at the scale of the gap rather than of the coordinates.
    """
    x = state.x
    shifted = {f: getattr(state, f) - x for f in POSITION_FIELDS}
    shifted["x"] = np.zeros_like(x)
    if state.xp is not None:  # the own-lane leader P, where the state has one
        shifted["xp"] = state.xp - x
    return state.replace(**shifted)


def max_position(phys: Physics) -> float:
    """Largest |position| [m] at which float64's spacing is at most tol/4.

    For |p| in [2^k, 2^(k+1)) the spacing is 2^(k−52); it must not exceed tol/4, so
    the bound is 2^(e+52) with tol/4 = m·2^e, m in [0.5, 1). With tol = 1e-6 m it is
    2^31 m (about 2.1e9 m).
    """
    _, e = math.frexp(phys.tol / 4.0)
    return math.ldexp(1.0, e + 52)


def check_positions(values: np.ndarray, phys: Physics, name: str) -> None:
    """Raise ValueError (one line naming ``name``) if any |value| >= :func:`max_position`.

    Args:
        values: Positions [m], any shape.
        phys: Constants (tol).
        name: Field name for the message, e.g. ``"column xl"`` or ``"ego.x"``.
    """
    arr = np.abs(np.asarray(values, dtype=np.float64))
    lim = max_position(phys)
    if arr.size and not bool(np.all(arr < lim)):
        worst = float(arr.max())
        raise ValueError(
            f"{name}: |position| = {worst:g} m is too far from the origin: float64 "
            f"holds positions to tol/4 = {phys.tol / 4:g} m only below {lim:g} m; "
            f"shift the coordinates (only the gaps matter)"
        )
