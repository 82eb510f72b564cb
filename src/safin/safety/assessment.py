"""Aggressiveness assessment of the follower F (paper section 3.2, docs/method.md §3.2).

The paper's threshold rule (Eq. 'behavior') compares F's measured acceleration
a*_{x,f} with the accelerations a_1 (if F were cautious: it follows E) and a_0 (if it
were aggressive: it follows L) predicted for the current state. Uncertain cases are
treated as aggressive, so that the worst case assumed is the conservative one.

An *assessment* is any callable ``assess(obs) -> (B,) bool`` (true: treat F as
aggressive); :class:`AlwaysAggressive`, :class:`Oracle` and :class:`Learned` are the
three used by the experiments.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol, runtime_checkable

import numpy as np

from safin.config import IDMConfig, Physics
from safin.sim.idm import CAUTIOUS, H_S_RANGE, T_G_RANGE, idm_accel
from safin.sim.state import Observation
from safin.types import BoolB, FloatB, IntB

__all__ = [
    "ASSESSMENT_NAMES",
    "AggressiveEnvelope",
    "AlwaysAggressive",
    "AlwaysCautious",
    "Assessed",
    "Assessment",
    "Learned",
    "Oracle",
    "Predictor",
    "classify",
    "follower_features",
    "make_assessment",
]


class Assessed(IntEnum):
    """Codes returned by :func:`classify` (the first two match ``safin.sim.idm``)."""

    CAUTIOUS = 0
    AGGRESSIVE = 1
    UNCERTAIN = 2


def classify(af: FloatB, a1: FloatB, a0: FloatB, a_th: float | FloatB) -> IntB:
    """The paper's threshold rule, Eq. 'behavior' (paper section 3.2, docs/method.md §3.2).

    With d_1 = |a* − a_1| and d_0 = |a* − a_0|: cautious if d_1 < d_0 − a_th,
    aggressive if d_0 < d_1 − a_th, uncertain otherwise (also where any input is
    nan).

    Args:
        af: (B,) F's measured acceleration a*_{x,f} [m/s^2].
        a1: (B,) predicted acceleration if cautious [m/s^2].
        a0: (B,) predicted acceleration if aggressive [m/s^2].
        a_th: Threshold, scalar or (B,), >= 0 [m/s^2].

    Returns:
        (B,) int8 :class:`Assessed` codes.
    """
    if np.any(np.asarray(a_th) < 0):
        raise ValueError(f"a_th: must be >= 0, got {a_th}")
    d1 = np.abs(np.asarray(af) - a1)
    d0 = np.abs(np.asarray(af) - a0)
    out = np.full(np.broadcast(d1, d0).shape, Assessed.UNCERTAIN, dtype=np.int8)
    out[d1 < d0 - a_th] = Assessed.CAUTIOUS
    out[d0 < d1 - a_th] = Assessed.AGGRESSIVE
    return out


def follower_features(obs: Observation) -> FloatB:
    """The (B, 5) inputs of the F predictor (docs/method.md §3.2).

    Columns: Δp_l = p_{x,l} − p_x, Δp_f = p_x − p_{x,f}, v_x, v_{x,l}, v_{x,f}.
    """
    s = obs.state
    return np.stack([s.xl - s.x, s.x - s.xf, s.vx, s.vxl, s.vxf], axis=1)


@runtime_checkable
class Assessment(Protocol):
    """``assess(obs) -> (B,) bool``: true where F is to be treated as aggressive."""

    def __call__(self, obs: Observation, /) -> BoolB:
        """Per-row verdict."""
        ...


@dataclass(frozen=True, slots=True)
class AlwaysAggressive:
    """Treat F as aggressive at every step: the unconditional guarantee (docs/method.md §6)."""

    def __call__(self, obs: Observation) -> BoolB:
        """All true."""
        return np.ones(obs.state.batch, dtype=bool)


@dataclass(frozen=True, slots=True)
class AlwaysCautious:
    """Treat F as cautious at every step (sound only if F really brakes at a_x_f_d)."""

    def __call__(self, obs: Observation) -> BoolB:
        """All false."""
        return np.zeros(obs.state.batch, dtype=bool)


@dataclass(frozen=True, slots=True)
class Oracle:
    """F's true mode from the simulator (``obs.f_mode``); non-IDM F is aggressive."""

    def __call__(self, obs: Observation) -> BoolB:
        """True unless F is known to be a cautious IDM driver."""
        return np.asarray(np.asarray(obs.f_mode) != CAUTIOUS, dtype=bool)


Predictor = Callable[[FloatB], "FloatB | tuple[FloatB, FloatB]"]
"""Maps the (B, 5) :func:`follower_features` to (a_1, a_0): a (B, 2) array or a pair."""


@dataclass(frozen=True, slots=True)
class AggressiveEnvelope:
    """The accelerations F could have if it were aggressive (docs/method.md §6.1).

    An aggressive F is an IDM driver following L (v_m = v_{x,l}) with h_s and t_g
    somewhere in their ranges. IDM's acceleration is non-increasing in both (the
    desired gap s* = h_s + max(0, v t_g + v Δv / (2√(ab))) grows with each, v >= 0),
    so over the parameter box it lies in [a(h_s max, t_g max), a(h_s min, t_g min)]:
    two evaluations of :func:`~safin.sim.idm.idm_accel`, exact for every F of the
    model.

    Attributes:
        idm: F's IDM constants (:meth:`safin.config.SimConfig.idm_follower`).
        l_v: Vehicle length [m] (the bumper gap is the centre gap less l_v).
        h_s: Range of F's standstill gap [m].
        t_g: Range of F's time gap [s].
    """

    idm: IDMConfig
    l_v: float
    h_s: tuple[float, float] = H_S_RANGE
    t_g: tuple[float, float] = T_G_RANGE

    def __call__(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """(lo, hi), each (B,): the aggressive F's acceleration range [m/s^2]."""
        s = obs.state
        gap = s.xl - s.xf - self.l_v
        lo = idm_accel(gap, s.vxf, s.vxl, s.vxl, self.h_s[1], self.t_g[1], self.idm)
        hi = idm_accel(gap, s.vxf, s.vxl, s.vxl, self.h_s[0], self.t_g[0], self.idm)
        return lo, hi


@dataclass(frozen=True, slots=True)
class Learned:
    """The paper's assessment: a predictor of (a_1, a_0) and the threshold rule.

    Attributes:
        predictor: (B, 5) features -> (a_1, a_0), as a (B, 2) array or a pair of (B,).
        a_th: Threshold of Eq. 'behavior' [m/s^2] (paper 4.3: 0.5).
        bounds: F's acceleration range (lo, hi) [m/s^2], or None. Where given, the
            predictions are clipped into it before the rule, as F's model clips its
            acceleration: a measured a* at a bound cannot tell apart predictions
            beyond that bound (docs/method.md §6.1). None: the paper's rule as is.
        envelope: Where given, a *cautious* verdict also needs the measured a* to lie
            outside the aggressive F's acceleration range (:class:`AggressiveEnvelope`)
            by more than ``envelope_tol``; elsewhere the verdict becomes uncertain.
            The network predicts the mean over F's IDM parameters (§10.9), and a
            particular aggressive F can differ from that mean by more than a_th.
        envelope_tol: Margin of the envelope test [m/s^2] (the bound on the error
            of the measured acceleration, err_a, in a world with perception error).
    """

    predictor: Predictor
    a_th: float = 0.5  # [m/s^2]
    bounds: tuple[float, float] | None = None
    envelope: AggressiveEnvelope | None = None
    envelope_tol: float = 1e-9  # [m/s^2]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.a_th) and self.a_th >= 0):
            raise ValueError(f"a_th: must be a finite number >= 0, got {self.a_th}")

    def predict(self, obs: Observation) -> tuple[FloatB, FloatB]:
        """(a_1, a_0), each (B,) [m/s^2]."""
        out = self.predictor(follower_features(obs))
        if isinstance(out, tuple):
            a1, a0 = out
        else:
            arr = np.asarray(out, dtype=np.float64)
            if arr.ndim != 2 or arr.shape[1] != 2:
                raise ValueError(f"predictor: expected (B, 2) output, got {arr.shape}")
            a1, a0 = arr[:, 0], arr[:, 1]
        return np.asarray(a1, dtype=np.float64), np.asarray(a0, dtype=np.float64)

    def codes(self, obs: Observation) -> IntB:
        """(B,) :class:`Assessed` codes of the threshold rule."""
        a1, a0 = self.predict(obs)
        if self.bounds is not None:
            lo, hi = self.bounds
            a1, a0 = np.clip(a1, lo, hi), np.clip(a0, lo, hi)
        codes = classify(obs.af, a1, a0, self.a_th)
        if self.envelope is not None:
            lo_a, hi_a = self.envelope(obs)
            af = np.asarray(obs.af, dtype=np.float64)
            tol = self.envelope_tol
            could = (af >= lo_a - tol) & (af <= hi_a + tol)
            codes = np.where(
                (codes == Assessed.CAUTIOUS) & could, Assessed.UNCERTAIN, codes
            ).astype(np.int8)
        return codes

    def __call__(self, obs: Observation) -> BoolB:
        """Aggressive unless classified cautious (uncertain -> aggressive)."""
        return np.asarray(self.codes(obs) != Assessed.CAUTIOUS, dtype=bool)


ASSESSMENT_NAMES = ("aggressive", "oracle", "cautious", "learned")
"""Names accepted by :func:`make_assessment`."""


def make_assessment(
    name: str,
    phys: Physics,
    predictor: Predictor | None = None,
    *,
    paper: bool = False,
) -> Assessment:
    """F's assessment by name (docs/method.md §3.2, 6): the one constructor every layer uses.

    ``aggressive``: F always treated as aggressive (the unconditional guarantee);
    ``oracle``: F's true mode from the simulator; ``cautious``: always cautious (sound
    only if F really brakes at a_x_f_d); ``learned``: the paper's threshold rule with
    a_th = ``phys.a_th`` (uncertain counts as aggressive) over ``predictor``, by
    default the shipped wide-range assessor (``assessor_wide``, trained on Δp in
    [0, 120] m and speeds in [0, 50] m/s: the paper-range one extrapolates with errors
    of several m/s² at the low speeds that braking leaders produce in classes 2 and 4;
    README, 'Choices'), with the predictions clipped to F's acceleration range and a
    cautious verdict only where F's measured acceleration lies outside the aggressive
    envelope (:class:`AggressiveEnvelope`; docs/method.md §6.1). ``paper=True``:
    the paper's rule as written (the ``safin-paper`` planners).

    Raises:
        ValueError: Unknown name, or the shipped assessor is missing.
    """
    if name == "aggressive":
        return AlwaysAggressive()
    if name == "oracle":
        return Oracle()
    if name == "cautious":
        return AlwaysCautious()
    if name == "learned":
        if predictor is None:
            from safin.planners.neural import ASSESSOR_WIDE_FILE, shipped_assessor

            predictor = shipped_assessor(ASSESSOR_WIDE_FILE)
        if paper:  # the paper's rule as written
            return Learned(predictor, a_th=phys.a_th)
        from safin.config import SimConfig
        from safin.sim.scenario import follower_accel_bounds

        envelope = AggressiveEnvelope(SimConfig(physics=phys).idm_follower, phys.l_v)
        return Learned(
            predictor,
            a_th=phys.a_th,
            bounds=follower_accel_bounds(phys),
            envelope=envelope,
            envelope_tol=max(float(phys.err_a), 1e-9),
        )
    raise ValueError(
        f"assess: expected one of {', '.join(ASSESSMENT_NAMES)}, got {name!r}"
    )
