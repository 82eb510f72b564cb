"""Struct-of-arrays state of a batch of three-vehicle lane-change scenarios.

Shape convention: every array field has shape ``(B,)`` for a batch of B scenarios,
dtype float64. The frame is the paper's (docs/method.md §1): x along the road, y lateral with the
original lane's centre at y = 0 and the target lane's centre at y = w_l. Positions are
vehicle centres.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Self

import numpy as np

from safin.types import BoolB, FloatB

__all__ = ["OWN_LEADER_FIELDS", "STATE_FIELDS", "Observation", "TrafficState"]

STATE_FIELDS = ("x", "y", "vx", "vy", "xl", "vxl", "xf", "vxf")
"""Field order of :class:`TrafficState`, also the column order of ``safin check``."""

OWN_LEADER_FIELDS = ("xp", "vxp", "has_p")
"""The optional fields of the own-lane leader P (see :class:`TrafficState`)."""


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
        xp: Position of the own-lane leader P, the optional vehicle ahead of E in
            E's original lane (its centre at y = 0) [m]; None when no row has one.
        vxp: P's speed [m/s]; None when no row has one.
        has_p: (B,) bool, which rows have a P (the others' ``xp``, ``vxp`` are
            placeholders that nothing reads); None when no row has one.

    The three P fields are all None or all set. A state without P behaves exactly
    as before P existed (every function takes its P-free path).
    """

    x: FloatB
    y: FloatB
    vx: FloatB
    vy: FloatB
    xl: FloatB
    vxl: FloatB
    xf: FloatB
    vxf: FloatB
    xp: FloatB | None = None
    vxp: FloatB | None = None
    has_p: BoolB | None = None

    @property
    def p_present(self) -> bool:
        """Whether the batch carries P fields (some row may still have none)."""
        return self.xp is not None

    def p_mask(self) -> BoolB:
        """(B,) rows with an own-lane leader P (all False without P fields)."""
        if self.has_p is None:
            return np.zeros(self.batch, dtype=bool)
        return self.has_p

    def with_own_leader(
        self,
        xp: np.typing.ArrayLike,
        vxp: np.typing.ArrayLike,
        has_p: np.typing.ArrayLike | None = None,
    ) -> TrafficState:
        """A copy with an own-lane leader P at ``xp`` driving at ``vxp``.

        Args:
            xp: (B,) or scalar P position [m].
            vxp: (B,) or scalar P speed [m/s].
            has_p: (B,) or scalar mask of the rows that have P; all rows when None.
        """  # fmt: skip
        b = self.batch
        xp_a = np.ascontiguousarray(np.broadcast_to(np.asarray(xp, np.float64), (b,)))
        vp_a = np.ascontiguousarray(np.broadcast_to(np.asarray(vxp, np.float64), (b,)))
        hp = np.ones(b, dtype=bool) if has_p is None else has_p
        hp_a = np.ascontiguousarray(np.broadcast_to(np.asarray(hp, dtype=bool), (b,)))
        return dataclasses.replace(self, xp=xp_a, vxp=vp_a, has_p=hp_a)

    def without_own_leader(self) -> TrafficState:
        """A copy without the P fields."""
        return dataclasses.replace(self, xp=None, vxp=None, has_p=None)

    def _p_map(self, fn: Callable[[np.ndarray], np.ndarray]) -> TrafficState:
        """A state with ``fn`` applied to every field (P's too, where present)."""
        x, y, vx, vy, xl, vxl, xf, vxf = (fn(getattr(self, f)) for f in STATE_FIELDS)
        if self.xp is None:
            return TrafficState(x, y, vx, vy, xl, vxl, xf, vxf)
        assert self.vxp is not None
        assert self.has_p is not None
        return TrafficState(
            x, y, vx, vy, xl, vxl, xf, vxf, fn(self.xp), fn(self.vxp), fn(self.has_p)
        )

    def tile(self, k: int) -> TrafficState:
        """The batch repeated k times (row i of copy j is row j·B + i)."""
        return self._p_map(lambda a: np.tile(a, k))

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
        """Build a state from array-likes, broadcasting scalars to a common batch.

        ``xp`` and ``vxp`` (and optionally ``has_p``, default all rows) add the
        own-lane leader P.
        """
        missing = [f for f in STATE_FIELDS if f not in arrays]
        if missing:
            raise ValueError(f"missing state fields: {', '.join(missing)}")
        extra = [k for k in arrays if k not in STATE_FIELDS + OWN_LEADER_FIELDS]
        if extra:
            raise ValueError(f"unknown state fields: {', '.join(extra)}")
        with_p = "xp" in arrays or "vxp" in arrays
        if with_p and not ("xp" in arrays and "vxp" in arrays):
            raise ValueError("missing state fields: xp and vxp go together")
        names = (*STATE_FIELDS, "xp", "vxp") if with_p else STATE_FIELDS
        parts = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(arrays[f], dtype=np.float64)) for f in names)
        )
        x, y, vx, vy, xl, vxl, xf, vxf = (
            np.ascontiguousarray(p) for p in parts[: len(STATE_FIELDS)]
        )
        out = cls(x, y, vx, vy, xl, vxl, xf, vxf)
        if with_p:
            hp = arrays.get("has_p")
            return out.with_own_leader(parts[-2], parts[-1], hp)  # type: ignore[return-value]
        return out

    @classmethod
    def from_matrix(cls, m: np.typing.ArrayLike) -> Self:
        """Build a state from a ``(B, 8)`` matrix with columns :data:`STATE_FIELDS`."""
        a = np.asarray(m, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != len(STATE_FIELDS):
            raise ValueError(f"expected a (B, 8) matrix, got shape {a.shape}")
        x, y, vx, vy, xl, vxl, xf, vxf = (
            np.ascontiguousarray(a[:, i]) for i in range(len(STATE_FIELDS))
        )
        return cls(x, y, vx, vy, xl, vxl, xf, vxf)

    def to_matrix(self) -> np.ndarray:
        """The state as a ``(B, 8)`` matrix with columns :data:`STATE_FIELDS`."""
        return np.stack([getattr(self, f) for f in STATE_FIELDS], axis=1)

    def replace(self, **changes: FloatB) -> TrafficState:
        """A copy with some fields replaced (states are never mutated)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def take(self, idx: np.ndarray | slice) -> TrafficState:
        """The sub-batch at ``idx``."""
        return self._p_map(lambda a: a[idx])

    def where(self, mask: np.ndarray, other: TrafficState) -> TrafficState:
        """``self`` where ``mask`` is true, else ``other`` (brax-style masked update).

        P's fields follow the same rule; both states must carry them or neither.
        """
        p: dict[str, np.ndarray] = {}
        if self.xp is not None or other.xp is not None:
            if self.xp is None or other.xp is None:
                raise ValueError("where: both states must have the P fields or neither")
            p = {
                f: np.where(mask, getattr(self, f), getattr(other, f))
                for f in OWN_LEADER_FIELDS
            }
        return TrafficState(
            *(
                np.where(mask, getattr(self, f), getattr(other, f))
                for f in STATE_FIELDS
            ),
            **p,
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
        p_set = [f for f in OWN_LEADER_FIELDS if getattr(self, f) is not None]
        if p_set and len(p_set) != len(OWN_LEADER_FIELDS):
            raise ValueError("state.xp: xp, vxp and has_p must be set together")
        if p_set:
            hp = self.has_p
            if not isinstance(hp, np.ndarray) or hp.shape != b or hp.dtype != bool:
                raise ValueError(f"state.has_p: expected a bool array of shape {b}")
        fields = (*STATE_FIELDS, "xp", "vxp") if p_set else STATE_FIELDS
        for f in fields:
            a = getattr(self, f)
            if not isinstance(a, np.ndarray) or a.shape != b or a.ndim != 1:
                raise ValueError(f"state.{f}: expected shape {b}, got {np.shape(a)}")
            if a.dtype != np.float64:
                raise ValueError(f"state.{f}: expected float64, got {a.dtype}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"state.{f}: contains non-finite values")
        for f in ("vx", "vxl", "vxf", "vxp") if p_set else ("vx", "vxl", "vxf"):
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
        ap: The own-lane leader P's current acceleration [m/s^2] (0 on rows without
            P); None when the state has no P fields.
        side_ymax: The largest p_y [m] that keeps E clear of traffic beyond the
            target lane (+inf on rows with none); None in the paper's world. The
            supervisor caps a_y so that E stays below it
            (:mod:`safin.safety.side`).
        side_ymin: The smallest p_y [m] that keeps E clear of traffic beside or
            behind it in the original lane once E has left that traffic's lateral
            extent (−inf on rows with none); None in the paper's world. The
            supervisor keeps E above it (:mod:`safin.safety.side`).
        ids: (B, 3) integer identities of the vehicles in the L, F and P slots (any
            integer that stays the same while the vehicle does; −1: none), or None
            when the slots always hold the same vehicles (the paper's world). The
            robust supervisor's interval observer carries a vehicle's bounds from
            one step to the next only while its identity stays the same.
        own_follower: (B, 2) position [m] and speed [m/s] of B, the nearest
            vehicle behind (or level with) E in E's original lane (NaN rows:
            none), or None in the paper's world. The supervisor keeps every
            evasion clear of it while E straddles the lane border
            (:mod:`safin.safety.own_follower`); the robust supervisor moves it to
            its worst corner at t + τ first.
        ego_length: E's body length [m] where the world draws E's body along its
            velocity (heading :func:`safin.safety.tilt.ego_heading`), or None where
            the body stays aligned with the road (the paper's world). The
            supervisor then vets its candidates also for the body's tilt
            (:mod:`safin.safety.tilt`).
    """

    state: TrafficState
    t: float
    af: FloatB
    al: FloatB
    f_mode: np.ndarray
    ap: FloatB | None = None
    side_ymax: FloatB | None = None
    side_ymin: FloatB | None = None
    ids: np.ndarray | None = None
    own_follower: np.ndarray | None = None
    ego_length: float | None = None

    def features(self) -> np.ndarray:
        """The 7 independent NN inputs of docs/method.md §3.1 (see :meth:`TrafficState.features`)."""
        return self.state.features()
