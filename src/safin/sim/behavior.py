"""Driver models of the leader L and the follower F, as data (docs/method.md §2.2, 2.3, 11.1).

A :class:`Behavior` describes one role (L or F) over a batch of B scenarios; the four
kinds of docs/formats.md §1 can be mixed row by row in one batch:

- ``constant``: one acceleration held for the whole run (speed clipped at 0);
- ``idm``: the Intelligent Driver Model; F follows E when cautious and L when
  aggressive (docs/method.md §2.3); an IDM leader drives on a free road towards ``v_m``;
- ``schedule``: piecewise-constant accelerations, each from its time on;
- ``trajectory``: a logged vehicle replayed (positions and speeds interpolated
  linearly in time, extrapolated at the last speed after the log ends), not reactive.

Shape convention: ``(B,)`` per-scenario fields, ``(B, K)`` schedule knots, ``(B, M)``
trajectory samples; padding is +inf for times and repeats of the last value otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from safin.sim.idm import NOT_IDM
from safin.types import FloatB, IntB

__all__ = ["Behavior", "Kind"]


class Kind(IntEnum):
    """Kinds of driver model (docs/formats.md §1 ``behavior.type``)."""

    CONSTANT = 0
    IDM = 1
    SCHEDULE = 2
    TRAJECTORY = 3


def _pad(rows: Sequence[np.ndarray], width: int, fill: str | float) -> np.ndarray:
    out = np.empty((len(rows), width), dtype=np.float64)
    for i, r in enumerate(rows):
        n = r.shape[0]
        out[i, :n] = r
        out[i, n:] = r[-1] if fill == "last" else fill
    return out


@dataclass(frozen=True, slots=True)
class Behavior:
    """Driver model of one role over a batch (see the module docstring).

    Attributes:
        kind: (B,) :class:`Kind` codes.
        mode: (B,) IDM mode (1 aggressive, 0 cautious), -1 where not IDM.
        h_s: (B,) IDM standstill gap [m] (nan where not IDM).
        t_g: (B,) IDM time gap [s] (nan where not IDM).
        v_m: (B,) desired speed of a free-road IDM leader [m/s]; nan means its
            initial speed.
        sched_t: (B, K) knot times of the schedule [s] (+inf padding); a constant
            behaviour is one knot at t = 0.
        sched_a: (B, K) accelerations from each knot on [m/s^2].
        traj_t: (B, M) log times [s] (+inf padding), (B, 1) when no row replays.
        traj_x: (B, M) logged positions [m].
        traj_vx: (B, M) logged speeds [m/s].
    """

    kind: IntB
    mode: IntB
    h_s: FloatB
    t_g: FloatB
    v_m: FloatB
    sched_t: FloatB
    sched_a: FloatB
    traj_t: FloatB
    traj_x: FloatB
    traj_vx: FloatB

    @property
    def batch(self) -> int:
        """Batch size B."""
        return int(self.kind.shape[0])

    @staticmethod
    def _make(
        kind: int,
        b: int,
        *,
        mode: np.ndarray | None = None,
        h_s: np.ndarray | None = None,
        t_g: np.ndarray | None = None,
        v_m: np.ndarray | None = None,
        sched_t: np.ndarray | None = None,
        sched_a: np.ndarray | None = None,
        traj: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> Behavior:
        nan = np.full(b, np.nan)
        st = sched_t if sched_t is not None else np.zeros((b, 1))
        sa = sched_a if sched_a is not None else np.zeros((b, 1))
        if traj is None:
            traj = (np.full((b, 1), np.inf), np.zeros((b, 1)), np.zeros((b, 1)))
        return Behavior(
            kind=np.full(b, kind, dtype=np.int8),
            mode=np.full(b, NOT_IDM, dtype=np.int8) if mode is None else mode,
            h_s=nan.copy() if h_s is None else h_s,
            t_g=nan.copy() if t_g is None else t_g,
            v_m=nan.copy() if v_m is None else v_m,
            sched_t=st,
            sched_a=sa,
            traj_t=traj[0],
            traj_x=traj[1],
            traj_vx=traj[2],
        )

    @classmethod
    def constant(cls, accel: np.typing.ArrayLike) -> Behavior:
        """Constant acceleration ``accel`` (B,) [m/s^2] for the whole run."""
        a = np.atleast_1d(np.asarray(accel, dtype=np.float64))
        return cls._make(Kind.CONSTANT, a.shape[0], sched_a=a.reshape(-1, 1).copy())

    @classmethod
    def idm(
        cls,
        mode: np.typing.ArrayLike,
        h_s: np.typing.ArrayLike,
        t_g: np.typing.ArrayLike,
        v_m: np.typing.ArrayLike | None = None,
    ) -> Behavior:
        """IDM drivers with per-row mode (1 aggressive, 0 cautious), h_s [m], t_g [s].

        ``v_m`` [m/s] is used only by an IDM *leader* (free road); nan or None means
        its initial speed.
        """
        m, hs, tg = np.broadcast_arrays(
            np.atleast_1d(np.asarray(mode, dtype=np.int8)),
            np.atleast_1d(np.asarray(h_s, dtype=np.float64)),
            np.atleast_1d(np.asarray(t_g, dtype=np.float64)),
        )
        b = m.shape[0]
        vm = (
            np.full(b, np.nan)
            if v_m is None
            else np.broadcast_to(np.asarray(v_m, dtype=np.float64), (b,)).copy()
        )
        return cls._make(
            Kind.IDM, b, mode=m.astype(np.int8), h_s=hs.copy(), t_g=tg.copy(), v_m=vm
        )

    @classmethod
    def schedule(
        cls,
        times: Sequence[np.ndarray] | np.ndarray,
        accels: Sequence[np.ndarray] | np.ndarray,
    ) -> Behavior:
        """Piecewise-constant accelerations: ``accels[i][k]`` from ``times[i][k]`` on.

        Before the first knot the acceleration is 0. Rows may have different numbers of
        knots (pass lists of arrays).
        """
        t_rows = [np.asarray(t, dtype=np.float64).ravel() for t in times]
        a_rows = [np.asarray(a, dtype=np.float64).ravel() for a in accels]
        width = max(r.shape[0] for r in t_rows)
        return cls._make(
            Kind.SCHEDULE,
            len(t_rows),
            sched_t=_pad(t_rows, width, np.inf),
            sched_a=_pad(a_rows, width, "last"),
        )

    @classmethod
    def trajectory(
        cls,
        t: Sequence[np.ndarray] | np.ndarray,
        x: Sequence[np.ndarray] | np.ndarray,
        vx: Sequence[np.ndarray] | np.ndarray,
    ) -> Behavior:
        """Replay of logged vehicles: times [s], positions [m], speeds [m/s] per row."""
        t_rows = [np.asarray(r, dtype=np.float64).ravel() for r in t]
        x_rows = [np.asarray(r, dtype=np.float64).ravel() for r in x]
        v_rows = [np.asarray(r, dtype=np.float64).ravel() for r in vx]
        width = max(r.shape[0] for r in t_rows)
        traj = (
            _pad(t_rows, width, np.inf),
            _pad(x_rows, width, "last"),
            _pad(v_rows, width, "last"),
        )
        return cls._make(Kind.TRAJECTORY, len(t_rows), traj=traj)

    @staticmethod
    def concat(parts: Sequence[Behavior]) -> Behavior:
        """Stack behaviours of several batches (kinds may differ) into one batch."""
        if not parts:
            raise ValueError("concat of no behaviours")

        def cat2(name: str, fill: str | float) -> np.ndarray:
            arrs = [getattr(p, name) for p in parts]
            width = max(a.shape[1] for a in arrs)
            rows: list[np.ndarray] = []
            for a in arrs:
                if a.shape[1] < width:
                    pad = np.empty((a.shape[0], width - a.shape[1]))
                    pad[:] = a[:, -1:] if fill == "last" else fill
                    a = np.concatenate([a, pad], axis=1)
                rows.append(a)
            return np.concatenate(rows, axis=0)

        return Behavior(
            kind=np.concatenate([p.kind for p in parts]),
            mode=np.concatenate([p.mode for p in parts]),
            h_s=np.concatenate([p.h_s for p in parts]),
            t_g=np.concatenate([p.t_g for p in parts]),
            v_m=np.concatenate([p.v_m for p in parts]),
            sched_t=cat2("sched_t", np.inf),
            sched_a=cat2("sched_a", "last"),
            traj_t=cat2("traj_t", np.inf),
            traj_x=cat2("traj_x", "last"),
            traj_vx=cat2("traj_vx", "last"),
        )

    def take(self, idx: np.ndarray | slice) -> Behavior:
        """The sub-batch at ``idx``."""
        return Behavior(
            kind=self.kind[idx],
            mode=self.mode[idx],
            h_s=self.h_s[idx],
            t_g=self.t_g[idx],
            v_m=self.v_m[idx],
            sched_t=self.sched_t[idx],
            sched_a=self.sched_a[idx],
            traj_t=self.traj_t[idx],
            traj_x=self.traj_x[idx],
            traj_vx=self.traj_vx[idx],
        )

    def schedule_accel(self, t: float) -> FloatB:
        """(B,) acceleration of the constant/schedule rows at time ``t`` [m/s^2].

        The knot in force is the last one with time <= t (with a 1e-9 s guard against
        round-off of step times); before the first knot the acceleration is 0.
        """
        if self.sched_t.shape[1] == 1:
            return np.where(self.sched_t[:, 0] <= t + 1e-9, self.sched_a[:, 0], 0.0)
        idx = np.sum(self.sched_t <= t + 1e-9, axis=1) - 1  # (B,)
        a = np.take_along_axis(self.sched_a, np.maximum(idx, 0)[:, None], axis=1)[:, 0]
        return np.where(idx >= 0, a, 0.0)

    def replay(self, t: float) -> tuple[FloatB, FloatB, FloatB]:
        """(x, vx, a) of the trajectory rows at time ``t``; other rows give garbage.

        Linear interpolation between samples; before the first sample the first one
        is held back at its speed; after the last the vehicle keeps its last speed.
        The acceleration is the slope of the speed between the two samples around t.
        """
        tt, xx, vv = self.traj_t, self.traj_x, self.traj_vx
        m = tt.shape[1]
        b = tt.shape[0]
        if m == 1:
            return xx[:, 0].copy(), vv[:, 0].copy(), np.zeros(b)
        with np.errstate(invalid="ignore"):  # rows that do not replay are all +inf
            return self._replay(t, tt, xx, vv)

    @staticmethod
    def _replay(
        t: float, tt: FloatB, xx: FloatB, vv: FloatB
    ) -> tuple[FloatB, FloatB, FloatB]:
        rows = np.arange(tt.shape[0])
        n_valid = np.sum(np.isfinite(tt), axis=1)  # (B,)
        i = np.sum(tt <= t + 1e-9, axis=1) - 1  # (B,) last sample at or before t
        i0 = np.clip(i, 0, np.maximum(n_valid - 2, 0))
        i1 = np.minimum(i0 + 1, n_valid - 1)
        t0, t1 = tt[rows, i0], tt[rows, i1]
        x0, x1 = xx[rows, i0], xx[rows, i1]
        v0, v1 = vv[rows, i0], vv[rows, i1]
        span = np.where(t1 > t0, t1 - t0, 1.0)
        w = np.clip((t - t0) / span, 0.0, 1.0)
        x = x0 + w * (x1 - x0)
        v = v0 + w * (v1 - v0)
        a = np.where(t1 > t0, (v1 - v0) / span, 0.0)
        # Outside the log: constant speed extrapolation.
        last = n_valid - 1
        t_last = tt[rows, last]
        after = t > t_last + 1e-9
        x = np.where(after, xx[rows, last] + vv[rows, last] * (t - t_last), x)
        v = np.where(after, vv[rows, last], v)
        a = np.where(after, 0.0, a)
        before = t < tt[:, 0] - 1e-9
        x = np.where(before, xx[:, 0] + vv[:, 0] * (t - tt[:, 0]), x)
        v = np.where(before, vv[:, 0], v)
        a = np.where(before, 0.0, a)
        return x, np.maximum(v, 0.0), a
