"""The verdict of the safe-evasion analysis and its acceptance level.

:class:`EvasionResult` (per-row verdict, times and margins), :class:`Violation` (why a
state is unsafe), and the tolerance rule every check shares: a gap is accepted when it
is >= p_m + tol − ε with the rounding guard ε = tol · :data:`ROUNDING_SLACK` (see
:mod:`safin.safety.evasion` for why the guard is needed).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntFlag

import numpy as np

from safin.config import Physics
from safin.types import BoolB, FloatB

__all__ = [
    "ROUNDING_SLACK",
    "EvasionResult",
    "Violation",
    "accept_level",
    "aggressive_mask",
]

ROUNDING_SLACK = 1e-3
"""ε / tol: accepted gaps are >= p_m + tol − ε with ε = ROUNDING_SLACK · tol."""


def accept_level(phys: Physics) -> float:
    """Smallest accepted gap p_m + tol − ε (see the module docstring) [m]."""
    return phys.p_m + phys.tol * (1.0 - ROUNDING_SLACK)


class Violation(IntFlag):
    """Why a state is unsafe (bit flags of :attr:`EvasionResult.reason`)."""

    NONE = 0
    LEADER = 1
    """No t_2 ∈ [0, t_yf] keeps the gap to L: even braking at once violates it."""
    FOLLOWER = 2
    """The gap to F is violated along the best evasion (the largest L-safe t_2)."""
    OWN_LEADER = 4
    """No t_2 keeps the gap to the own-lane leader P: even braking at once violates it."""


@dataclass(frozen=True, slots=True)
class EvasionResult:
    """Verdict of :func:`safe_evasion`; every field is ``(B,)``.

    Attributes:
        safe: A safe evasion exists (always true where ``t_yf == 0``).
        t1: End of the −a lateral phase [s]. Where ``t_yf == 0`` it is the end of
            the lateral braking phase: v_y/a if v_y > 0, else 0 (then +a brakes a
            negative v_y to rest).
        t_yf: Time at which the evasion leaves the target lane, p_y = y_s [s]; 0
            where the ego never (again) overlaps it (SPEC 5.1 special cases 1, 2).
        t_in: Time at which the evasion enters the target lane [s]: 0 unless the
            ego is entering it (p_y < y_s, v_y > 0).
        t2: The largest safe t_2 (end of the +A phase) [s] where safe, nan where
            unsafe, 0 where ``t_yf == 0``.
        t2_best: The t_2 an abort should use [s]: the largest t_2 that keeps the L
            gap (the best one for the F gap too) where one exists, else 0 (brake at
            once); 0 where ``t_yf == 0``.
        margin: Smallest gap minus p_m along the evasion with ``t2_best`` over
            [t_in, t_yf] [m]: >= 0.999 tol where safe (the L gap of an L-limited
            evasion is tol, as t_2 aims it at p_m + tol), smaller where unsafe
            (negative unless the state misses only by the tolerance); +inf where
            ``t_yf == 0``. It is min(margin_leader, margin_follower). For how far
            a state is from unsafe, use :func:`robust_margin`.
        reason: :class:`Violation` bit flags (uint8); 0 where safe.
        margin_leader: The L part of ``margin`` [m] (tol where t_2 is limited by
            L, as t_2 aims the L gap at p_m + tol).
        margin_follower: The F part of ``margin`` [m].
        margin_own_leader: The part of ``margin`` of the own-lane leader P [m]
            (smallest P gap − p_m over [t_P, ∞), :mod:`safin.safety.own_leader`);
            +inf where a row has no P, None where the state carries no P fields.
    """

    safe: BoolB
    t1: FloatB
    t_yf: FloatB
    t_in: FloatB
    t2: FloatB
    t2_best: FloatB
    margin: FloatB
    reason: np.ndarray
    margin_leader: FloatB
    margin_follower: FloatB
    margin_own_leader: FloatB | None = None

    @property
    def batch(self) -> int:
        """Batch size B."""
        return int(self.safe.shape[0])

    def take(self, idx: np.ndarray | slice) -> EvasionResult:
        """The sub-batch at ``idx``."""
        return EvasionResult(
            self.safe[idx],
            self.t1[idx],
            self.t_yf[idx],
            self.t_in[idx],
            self.t2[idx],
            self.t2_best[idx],
            self.margin[idx],
            self.reason[idx],
            self.margin_leader[idx],
            self.margin_follower[idx],
            None if self.margin_own_leader is None else self.margin_own_leader[idx],
        )


def aggressive_mask(aggressive: BoolB | bool | np.ndarray, batch: int) -> BoolB:
    """``aggressive`` as a (B,) bool array (a scalar is broadcast)."""
    arr = np.asarray(aggressive)
    if arr.ndim == 0:
        return np.full(batch, bool(arr))
    if arr.shape != (batch,):
        raise ValueError(f"aggressive: expected shape ({batch},), got {arr.shape}")
    return arr.astype(bool, copy=False)
