"""Struct-of-arrays state of a batch of three-vehicle lane-change scenarios.

Shape convention: every array field has shape ``(B,)`` for a batch of B scenarios,
dtype float64. The frame is the paper's (docs/method.md §1): x along the road, y lateral with the
original lane's centre at y = 0 and the target lane's centre at y = w_l. Positions are
vehicle centres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Self

import numpy as np

from safin.types import FloatB

__all__ = ["STATE_FIELDS", "Observation", "TrafficState"]

STATE_FIELDS = ("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf")
"""Field order of :class:`TrafficState`, also the column order of ``safin check``."""


@dataclass(frozen=True, slots=True)
class TrafficState:
    """State of E, L and F for a batch of scenarios; every field is ``(B,)``.

    Attributes:
        x: Ego longitudinal position [m].
        y: Ego lateral position [m].
        vx: Ego longitudinal speed [m/s].
        vy: Ego lateral speed [m/s].
        xl: Leader longitudinal position [m].
        vxl: Leader speed [m/s].
        xf: Follower longitudinal position [m].
        vxf: Follower speed [m/s].
    """

    x: FloatB
    y: FloatB
    vx: FloatB
    vy: FloatB
    xl: FloatB
    vxl: FloatB
    xf: FloatB
    vxf: FloatB

    @property
    def batch(self) -> int:
        """Batch size B."""
        return int(self.x.shape[0])

    @property
    def gap_leader(self) -> FloatB:
        """Centre distance from E to L, p_{x,l} − p_x [m]."""
        return self.xl - self.x

    @property
    def gap_follower(self) -> FloatB:
        """Centre distance from F to E, p_x − p_{x,f} [m]."""
        return self.x - self.xf

    @classmethod
    def from_arrays(cls, **arrays: np.typing.ArrayLike) -> Self:
        """Build a state from array-likes, broadcasting scalars to a common batch."""
        missing = [f for f in STATE_FIELDS if f not in arrays]
        if missing:
            raise ValueError(f"missing state fields: {', '.join(missing)}")
        extra = [k for k in arrays if k not in STATE_FIELDS]
        if extra:
            raise ValueError(f"unknown state fields: {', '.join(extra)}")
        parts = np.broadcast_arrays(
            *(
                np.atleast_1d(np.asarray(arrays[f], dtype=np.float64))
                for f in STATE_FIELDS
            )
        )
        return cls(*(np.ascontiguousarray(p) for p in parts))

    @classmethod
    def from_matrix(cls, m: np.typing.ArrayLike) -> Self:
        """Build a state from a ``(B, 8)`` matrix with columns :data:`STATE_FIELDS`."""
        a = np.asarray(m, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != len(STATE_FIELDS):
            raise ValueError(f"expected a (B, 8) matrix, got shape {a.shape}")
        return cls(*(np.ascontiguousarray(a[:, i]) for i in range(len(STATE_FIELDS))))

    def to_matrix(self) -> np.ndarray:
        """The state as a ``(B, 8)`` matrix with columns :data:`STATE_FIELDS`."""
        return np.stack([getattr(self, f) for f in STATE_FIELDS], axis=1)

    def replace(self, **changes: FloatB) -> TrafficState:
        """A copy with some fields replaced (states are never mutated)."""
        return dataclasses.replace(self, **changes)

    def take(self, idx: np.ndarray | slice) -> TrafficState:
        """The sub-batch at ``idx``."""
        return TrafficState(*(getattr(self, f)[idx] for f in STATE_FIELDS))

    def where(self, mask: np.ndarray, other: TrafficState) -> TrafficState:
        """``self`` where ``mask`` is true, else ``other`` (brax-style masked update)."""
        return TrafficState(
            *(np.where(mask, getattr(self, f), getattr(other, f)) for f in STATE_FIELDS)
        )

    def features(self) -> np.ndarray:
        """The 7 independent NN inputs of docs/method.md §3.1 as a ``(B, 7)`` float64 matrix.

        Columns: (p_y, v_x, v_y, Δp_l = p_{x,l} − p_x, v_{x,l}, Δp_f = p_x − p_{x,f},
        v_{x,f}).
        """
        return np.stack(
            [
                self.y,
                self.vx,
                self.vy,
                self.xl - self.x,
                self.vxl,
                self.x - self.xf,
                self.vxf,
            ],
            axis=1,
        )

    def validate(self) -> None:
        """Check shapes, dtypes and finiteness; raise ValueError naming the field."""
        b = self.x.shape
        for f in STATE_FIELDS:
            a = getattr(self, f)
            if not isinstance(a, np.ndarray) or a.shape != b or a.ndim != 1:
                raise ValueError(f"state.{f}: expected shape {b}, got {np.shape(a)}")
            if a.dtype != np.float64:
                raise ValueError(f"state.{f}: expected float64, got {a.dtype}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"state.{f}: contains non-finite values")
        for f in ("vx", "vxl", "vxf"):
            if np.any(getattr(self, f) < 0):
                raise ValueError(f"state.{f}: longitudinal speeds must be >= 0")


@dataclass(frozen=True, slots=True)
class Observation:
    """What a planner sees at one step; every array is ``(B,)``.

    Attributes:
        state: The current traffic state.
        t: Current time [s] (scalar, shared by the batch).
        af: F's current acceleration a*_{x,f} as measured (the assessment compares it
            with the predicted a_1 and a_0, paper Eq. 'behavior') [m/s^2].
        al: L's current acceleration [m/s^2].
        f_mode: F's true mode when known to the simulator (1 aggressive, 0 cautious,
            -1 not an IDM driver); only the ``oracle`` assessment may read it.
    """

    state: TrafficState
    t: float
    af: FloatB
    al: FloatB
    f_mode: np.ndarray

    def features(self) -> np.ndarray:
        """The 7 independent NN inputs of docs/method.md §3.1 (see :meth:`TrafficState.features`)."""
        return self.state.features()
