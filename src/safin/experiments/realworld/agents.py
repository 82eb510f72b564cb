"""Reactive agents for the real-world evaluation: IDM with per-vehicle parameters.

The other vehicles of the ``reactive`` and ``challenging`` modes drive by the
Intelligent Driver Model (Treiber, Hennecke and Helbing 2000),

    a = a_max · [1 − (v / v_0)^δ − (s* / s)²],
    s* = s_0 + max(0, v·T + v·Δv / (2·sqrt(a_max·b))),

with s the bumper gap to the vehicle ahead in the same lane, Δv = v − v_ahead, δ = 4,
and the result clipped to the paper's physical bounds [−a_{x,d}, a_{x,a}] =
[−6, 4] m/s². Unlike :func:`safin.sim.idm.idm_accel` (the paper's F, with the
paper's a = 4, b = 6 and v_m = v_lead), every vehicle has its own (s_0, T, a_max, b,
v_0).

**Fitting** (:func:`fit_idm`): a vehicle's parameters are calibrated to its recorded
car following, the "global" calibration of Treiber and Kesting (Traffic Flow
Dynamics, 2013, section 16.2): the vehicle is simulated by IDM from its recorded
state at the window start behind the *recorded* motion of whichever vehicle was
ahead of it in its lane at each step, and the parameters minimise the RMS error of
its simulated position against its recorded position over the window. The search is
an exhaustive grid (:data:`FIT_GRID`, 2,160 points, simulated as one batch); v_0 is
not identifiable in congested traffic and is set to 1.2 times the largest speed the
vehicle recorded in the window (at least 10 m/s). A vehicle with less than
``min_follow`` seconds of recorded leader gets :data:`DEFAULT_IDM`.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from safin.experiments.realworld.recording import FloatN

__all__ = [
    "A_MAX",
    "A_MIN",
    "DEFAULT_IDM",
    "FIT_GRID",
    "IdmFit",
    "IdmParams",
    "fit_idm",
    "idm_accel_params",
]

A_MIN = -6.0
"""Lower clip of every agent's acceleration: the paper's −a_{x,d} [m/s²]."""
A_MAX = 4.0
"""Upper clip: the paper's a_{x,a} [m/s²]."""


@dataclass(frozen=True, slots=True)
class IdmParams:
    """IDM parameters of one vehicle.

    Attributes:
        s0: Standstill gap s_0 [m].
        t_gap: Time gap T [s].
        a: Maximum acceleration a_max [m/s²].
        b: Comfortable deceleration b [m/s²].
        v0: Desired speed v_0 [m/s].
    """

    s0: float = 2.0
    t_gap: float = 1.0
    a: float = 1.5
    b: float = 2.0
    v0: float = 30.0


DEFAULT_IDM = IdmParams()
"""Parameters of a vehicle without enough recorded car following (typical highway
values of Treiber and Kesting, 2013, Table 11.2, with v_0 set per vehicle)."""

FIT_GRID = {
    "s0": (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0),
    "t_gap": (0.4, 0.6, 0.8, 1.0, 1.2, 1.5, 1.8, 2.1, 2.4),
    "a": (0.5, 1.0, 1.5, 2.0, 3.0, 4.0),
    "b": (1.0, 2.0, 3.0, 4.5, 6.0),
}
"""The calibration grid of :func:`fit_idm` (8 x 9 x 6 x 5 = 2,160 points)."""


def idm_accel_params(
    gap: FloatN,
    v: FloatN,
    v_lead: FloatN,
    v0: FloatN,
    s0: FloatN,
    t_gap: FloatN,
    a: FloatN,
    b: FloatN,
) -> FloatN:
    """IDM acceleration with per-vehicle parameters (module docstring), any shape.

    Args:
        gap: Bumper gap s [m]; +inf for a free road (floored at 0.1 m).
        v: Own speed [m/s].
        v_lead: Speed of the vehicle ahead [m/s] (ignored on a free road).
        v0: Desired speed [m/s] (floored at 1 m/s).
        s0: Standstill gap [m].
        t_gap: Time gap [s].
        a: Maximum acceleration [m/s²].
        b: Comfortable deceleration [m/s²].

    Returns:
        The acceleration, clipped to [:data:`A_MIN`, :data:`A_MAX`] [m/s²].
    """
    s = np.maximum(gap, 0.1)
    free = np.isinf(s)
    dv = np.where(free, 0.0, v - v_lead)
    s_star = s0 + np.maximum(v * t_gap + v * dv / (2.0 * np.sqrt(a * b)), 0.0)
    inter = np.where(free, 0.0, (s_star / np.where(free, 1.0, s)) ** 2)
    acc = a * (1.0 - (v / np.maximum(v0, 1.0)) ** 4 - inter)
    return np.asarray(np.clip(acc, A_MIN, A_MAX), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class IdmFit:
    """Result of :func:`fit_idm`.

    Attributes:
        params: Best parameters (:data:`DEFAULT_IDM` with v_0 set when not fitted).
        rmse: RMS position error of the fitted IDM against the recording [m]
            (nan when not fitted).
        rmse_default: The same error with :data:`DEFAULT_IDM` [m].
        fitted: Whether the vehicle had enough recorded car following.
        follow_s: Seconds of the window with a recorded vehicle ahead [s].
    """

    params: IdmParams
    rmse: float
    rmse_default: float
    fitted: bool
    follow_s: float


def _simulate_follow(
    x0: float,
    v0_: float,
    lead_x: FloatN,
    lead_v: FloatN,
    lead_len: FloatN,
    own_len: float,
    dt: float,
    params: dict[str, FloatN],
) -> FloatN:
    """(G, N) positions of G IDM parameter sets following a recorded leader."""
    n = lead_x.shape[0]
    g = params["s0"].shape[0]
    x = np.full(g, x0)
    v = np.full(g, v0_)
    out = np.empty((g, n))
    out[:, 0] = x
    for k in range(n - 1):
        gap = lead_x[k] - x - 0.5 * (lead_len[k] + own_len)
        gap = np.where(np.isfinite(gap), gap, np.inf)
        acc = idm_accel_params(
            gap,
            v,
            np.full(g, lead_v[k] if np.isfinite(lead_v[k]) else 0.0),
            params["v0"],
            params["s0"],
            params["t_gap"],
            params["a"],
            params["b"],
        )
        v_new = np.maximum(v + acc * dt, 0.0)
        x = x + 0.5 * (v + v_new) * dt
        v = v_new
        out[:, k + 1] = x
    return out


def fit_idm(
    x: FloatN,
    v: FloatN,
    lead_x: FloatN,
    lead_v: FloatN,
    lead_len: FloatN,
    own_len: float,
    dt: float,
    *,
    min_follow: float = 2.0,
) -> IdmFit:
    """Calibrate IDM to a recorded car following (module docstring).

    Args:
        x: (N,) the vehicle's recorded positions [m] (finite).
        v: (N,) its recorded speeds [m/s].
        lead_x: (N,) position of the vehicle recorded ahead of it at each step
            (NaN where none) [m].
        lead_v: (N,) that vehicle's speed [m/s].
        lead_len: (N,) that vehicle's length [m].
        own_len: The vehicle's length [m].
        dt: Sample time [s].
        min_follow: Seconds with a vehicle ahead needed to fit.
    """
    v_des = max(10.0, 1.2 * float(np.nanmax(v)))
    follow_s = float(np.sum(np.isfinite(lead_x))) * dt
    default = IdmParams(
        DEFAULT_IDM.s0, DEFAULT_IDM.t_gap, DEFAULT_IDM.a, DEFAULT_IDM.b, v_des
    )
    one = {k: np.asarray([getattr(default, k)]) for k in ("s0", "t_gap", "a", "b")}
    one["v0"] = np.asarray([v_des])
    rmse_def = float(
        np.sqrt(
            np.mean(
                (
                    _simulate_follow(
                        float(x[0]),
                        float(v[0]),
                        lead_x,
                        lead_v,
                        lead_len,
                        own_len,
                        dt,
                        one,
                    )[0]
                    - x
                )
                ** 2
            )
        )
    )
    if follow_s < min_follow or x.shape[0] < 3:
        return IdmFit(default, float("nan"), rmse_def, False, follow_s)
    combos = np.asarray(list(itertools.product(*FIT_GRID.values())), dtype=np.float64)
    grid = {k: combos[:, i] for i, k in enumerate(FIT_GRID)}
    grid["v0"] = np.full(combos.shape[0], v_des)
    sim = _simulate_follow(
        float(x[0]), float(v[0]), lead_x, lead_v, lead_len, own_len, dt, grid
    )
    err = np.sqrt(np.mean((sim - x[None, :]) ** 2, axis=1))
    i = int(np.argmin(err))
    best = IdmParams(
        float(grid["s0"][i]),
        float(grid["t_gap"][i]),
        float(grid["a"][i]),
        float(grid["b"][i]),
        v_des,
    )
    return IdmFit(best, float(err[i]), rmse_def, True, follow_s)
