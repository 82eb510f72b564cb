"""Scenario batches: the paper's sampler (docs/method.md §8.1) and scenario files (docs/formats.md §1).

A :class:`ScenarioBatch` is everything a rollout needs: initial states, the driver
models of L and F (and of the optional own-lane leader P), and the simulation config
shared by the batch. Class 5 (:data:`OWN_LEADER_CLASSES`) is class 4 plus a P that
brakes.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from safin.config import IDMConfig, Physics, SimConfig, physics_from_overrides
from safin.safety.own_leader import p_safe_gap
from safin.sim.behavior import Behavior, Kind
from safin.sim.idm import AGGRESSIVE, CAUTIOUS, H_S_RANGE, T_G_RANGE, min_standstill_gap
from safin.sim.state import STATE_FIELDS, TrafficState
from safin.types import IntB

__all__ = [
    "CLASSES",
    "OWN_LEADER_CLASSES",
    "SAMPLE_BLOCK",
    "ClassSpec",
    "OwnLeaderSpec",
    "ScenarioBatch",
    "ScenarioError",
    "follower_accel_bounds",
    "load_scenario_file",
    "load_scenario_lines",
    "paper_class",
    "parse_scenario",
    "sample_class",
    "scenario_to_dict",
]


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the field."""


@dataclass(frozen=True, slots=True)
class ClassSpec:
    """One experimental class of Table 1 (docs/method.md §8.1).

    Attributes:
        a_l: Range of L's constant acceleration [m/s^2].
        dp: Range of the initial L-E centre distance p_{x,l} − p_x [m].
        dp_f: Range of the initial E-F centre distance p_x − p_{x,f} [m] (docs/method.md §8.1: same as dp).
        v: Range of the three initial speeds [m/s].
        h_s: Range of F's IDM standstill gap [m].
        t_g: Range of F's IDM time gap [s].
        p_aggressive: Probability that F is aggressive.
    """

    a_l: tuple[float, float]
    dp: tuple[float, float]
    dp_f: tuple[float, float]
    v: tuple[float, float] = (25.0, 35.0)
    h_s: tuple[float, float] = H_S_RANGE
    t_g: tuple[float, float] = T_G_RANGE
    p_aggressive: float = 0.5


CLASSES: dict[int, ClassSpec] = {
    1: ClassSpec(a_l=(-6.0, 4.0), dp=(7.0, 37.0), dp_f=(7.0, 37.0)),
    2: ClassSpec(a_l=(-6.0, 0.0), dp=(7.0, 37.0), dp_f=(7.0, 37.0)),
    3: ClassSpec(a_l=(-6.0, 4.0), dp=(7.0, 17.0), dp_f=(7.0, 17.0)),
    4: ClassSpec(a_l=(-6.0, 0.0), dp=(7.0, 17.0), dp_f=(7.0, 17.0)),
}
"""The four experimental classes of the paper's Table 1 (docs/method.md §8.1)."""


def paper_class(cls: int, phys: Physics) -> ClassSpec:
    """Class ``cls`` of Table 1 under the constants ``phys``.

    The paper's L accelerations [−6, 4] and [−6, 0] m/s² are [−a_x_d, a_x_a] and
    [−a_x_d, 0] (L is bound by the limits the supervisor assumes), so they follow
    the constants; with the defaults this is :data:`CLASSES` exactly.
    """
    spec = CLASSES[cls]
    hi = float(phys.a_x_a) if spec.a_l[1] > 0.0 else 0.0
    return dataclasses.replace(spec, a_l=(-float(phys.a_x_d), hi))


@dataclass(frozen=True, slots=True)
class OwnLeaderSpec:
    """The own-lane leader P of an experimental class (class 5: class 4's traffic + P).

    P starts ahead of E in E's lane at speed v_P = v + dv (clipped at 0) and the
    initial gap g_0 + extra, where g_0 = p_m + max(0, v² − v_P²)/(2 a_x_d) is the
    smallest gap from which E, braking at once, keeps p_m to a P that brakes at
    a_x_d at once (every run starts P-safe; with a latency or error bounds g_0 is
    :func:`~safin.safety.own_leader.p_safe_gap`, which is this at τ = 0 and no
    errors). P drives at constant speed, then brakes
    at ``decel`` from ``onset`` for ``duration`` seconds (a schedule; speed clipped
    at 0), then holds its speed. Why these ranges: README, "Class 5".

    Attributes:
        base: The class whose L and F (the same draws) the class reuses.
        dv: Range of v_P − v [m/s].
        extra: Range of the initial gap above g_0 [m].
        onset: Range of the time P starts braking [s].
        decel: Range of P's braking acceleration (negative) [m/s^2].
        duration: Range of the braking duration [s].
    """

    base: int = 4
    dv: tuple[float, float] = (-5.0, 5.0)
    extra: tuple[float, float] = (0.5, 30.0)
    onset: tuple[float, float] = (0.0, 6.0)
    decel: tuple[float, float] = (-6.0, -2.0)
    duration: tuple[float, float] = (1.0, 5.0)


OWN_LEADER_CLASSES: dict[int, OwnLeaderSpec] = {5: OwnLeaderSpec()}
"""Experimental classes with an own-lane leader P (class 5: class 4 + a braking P)."""

SAMPLE_BLOCK = 10_000
"""Scenarios are drawn in blocks of this size, each from its own seed, so that the first
n scenarios of a class are the same whatever n is and however a run is chunked."""


@dataclass(frozen=True, slots=True)
class ScenarioBatch:
    """Initial states and driver models of B scenarios sharing one :class:`SimConfig`.

    Attributes:
        state0: Initial states, (B,) fields.
        leader: L's driver model.
        follower: F's driver model.
        cfg: Simulation config (dt, horizon, physics) of the whole batch.
        cls: (B,) experimental class (1-5), 0 for other scenarios.
        names: Optional scenario names, one per row.
        own_leader: Driver model of the own-lane leader P, the optional vehicle
            ahead of E in E's original lane (scenario files: ``"own_leader"``); None
            when no row has one. Its initial state is ``state0.xp``, ``state0.vxp``
            and the rows that have it ``state0.has_p`` (the others carry a
            placeholder behaviour that is never used).
    """

    state0: TrafficState
    leader: Behavior
    follower: Behavior
    cfg: SimConfig
    cls: IntB
    names: tuple[str, ...] | None = None
    own_leader: Behavior | None = None

    def __post_init__(self) -> None:
        if (self.own_leader is None) != (self.state0.xp is None):
            raise ValueError(
                "own_leader: the behaviour and the state's P fields go together"
            )

    @property
    def batch(self) -> int:
        """Batch size B."""
        return self.state0.batch

    def take(self, idx: np.ndarray | slice) -> ScenarioBatch:
        """The sub-batch at ``idx``."""
        names = None
        if self.names is not None:
            names = tuple(np.asarray(self.names, dtype=object)[idx].tolist())
        return ScenarioBatch(
            self.state0.take(idx),
            self.leader.take(idx),
            self.follower.take(idx),
            self.cfg,
            self.cls[idx],
            names,
            None if self.own_leader is None else self.own_leader.take(idx),
        )

    @staticmethod
    def concat(parts: Sequence[ScenarioBatch]) -> ScenarioBatch:
        """Stack batches that share the same config."""
        if not parts:
            raise ValueError("concat of no scenario batches")
        cfg = parts[0].cfg
        if any(p.cfg != cfg for p in parts):
            raise ValueError(
                "cannot concatenate scenario batches with different configs"
            )
        state = TrafficState(
            *(
                np.concatenate([getattr(p.state0, f) for p in parts])
                for f in STATE_FIELDS
            )
        )
        own: Behavior | None = None
        if any(p.own_leader is not None for p in parts):
            # Parts without P get placeholder rows (has_p false).
            filled = [_with_placeholder_p(p) for p in parts]
            state = state.with_own_leader(
                np.concatenate([p.state0.xp for p in filled]),
                np.concatenate([p.state0.vxp for p in filled]),
                np.concatenate([p.state0.has_p for p in filled]),
            )
            own = Behavior.concat([p.own_leader for p in filled])  # type: ignore[misc]
        names = None
        if all(p.names is not None for p in parts):
            names = tuple(n for p in parts for n in (p.names or ()))
        return ScenarioBatch(
            state,
            Behavior.concat([p.leader for p in parts]),
            Behavior.concat([p.follower for p in parts]),
            cfg,
            np.concatenate([p.cls for p in parts]),
            names,
            own,
        )


def _with_placeholder_p(batch: ScenarioBatch) -> ScenarioBatch:
    """``batch`` itself if it has P fields, else with a placeholder P on no row."""
    if batch.own_leader is not None:
        return batch
    b = batch.batch
    s = batch.state0.with_own_leader(np.zeros(b), np.zeros(b), np.zeros(b, bool))
    return dataclasses.replace(
        batch, state0=s, own_leader=Behavior.constant(np.zeros(b))
    )


def _sample_block(
    cls: int, spec: ClassSpec, seed: int, block: int
) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence([seed, cls, block]))
    n = SAMPLE_BLOCK
    # The draw order is part of the reproducibility contract: do not reorder.
    return {
        "a_l": rng.uniform(*spec.a_l, n),
        "dp": rng.uniform(*spec.dp, n),
        "dp_f": rng.uniform(*spec.dp_f, n),
        "vx": rng.uniform(*spec.v, n),
        "vxl": rng.uniform(*spec.v, n),
        "vxf": rng.uniform(*spec.v, n),
        "aggr": rng.random(n) < spec.p_aggressive,
        "h_s": rng.uniform(*spec.h_s, n),
        "t_g": rng.uniform(*spec.t_g, n),
    }


def sample_class(
    cls: int,
    n: int,
    seed: int,
    cfg: SimConfig | None = None,
    *,
    start: int = 0,
    spec: ClassSpec | None = None,
) -> ScenarioBatch:
    """Scenarios ``start .. start+n-1`` of experimental class ``cls`` (docs/method.md §8.1).

    E starts at p_x = 0 in its lane centre with v_y = 0; L ahead at δp with a constant
    acceleration; F behind at δp_f, an IDM driver that is aggressive with probability
    0.5, with h_s and t_g uniform. The same (cls, seed) always gives the same
    scenarios, for every method and however the run is split into chunks.

    Args:
        cls: Class 1-4 of Table 1 (or any id when ``spec`` is given).
        n: Number of scenarios.
        seed: Seed of the class's scenario stream.
        cfg: Simulation config; the defaults (docs/method.md §1) when None.
        start: Index of the first scenario in the stream.
        spec: Ranges to use instead of :func:`paper_class` ``(cls, cfg.physics)``.
    """
    cfg = cfg or SimConfig()
    if spec is None and cls in OWN_LEADER_CLASSES:
        return _sample_own_leader_class(cls, n, seed, cfg, start)
    if spec is None:
        if cls not in CLASSES:
            raise ValueError(f"class: expected one of 1, 2, 3, 4, 5, got {cls}")
        spec = paper_class(cls, cfg.physics)
    if n < 0 or start < 0:
        raise ValueError(f"n and start must be >= 0, got n={n}, start={start}")
    first, last = start // SAMPLE_BLOCK, (start + n - 1) // SAMPLE_BLOCK
    blocks = (
        [_sample_block(cls, spec, seed, b) for b in range(first, last + 1)] if n else []
    )
    off = start - first * SAMPLE_BLOCK
    cols = {
        k: np.concatenate([b[k] for b in blocks])[off : off + n]
        if blocks
        else np.zeros(0)
        for k in ("a_l", "dp", "dp_f", "vx", "vxl", "vxf", "aggr", "h_s", "t_g")
    }
    zeros = np.zeros(n)
    state = TrafficState(
        x=zeros.copy(),
        y=zeros.copy(),
        vx=cols["vx"],
        vy=zeros.copy(),
        xl=cols["dp"],
        vxl=cols["vxl"],
        xf=-cols["dp_f"],
        vxf=cols["vxf"],
    )
    mode = np.where(cols["aggr"].astype(bool), AGGRESSIVE, CAUTIOUS).astype(np.int8)
    return ScenarioBatch(
        state0=state,
        leader=Behavior.constant(cols["a_l"]),
        follower=Behavior.idm(mode, cols["h_s"], cols["t_g"]),
        cfg=cfg,
        cls=np.full(n, cls, dtype=np.int8),
    )


def _sample_own_leader_block(
    cls: int, spec: OwnLeaderSpec, seed: int, block: int
) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(np.random.SeedSequence([seed, cls, block]))
    n = SAMPLE_BLOCK
    # The draw order is part of the reproducibility contract: do not reorder.
    return {
        "dv": rng.uniform(*spec.dv, n),
        "extra": rng.uniform(*spec.extra, n),
        "onset": rng.uniform(*spec.onset, n),
        "decel": rng.uniform(*spec.decel, n),
        "duration": rng.uniform(*spec.duration, n),
    }


def _sample_own_leader_class(
    cls: int, n: int, seed: int, cfg: SimConfig | None, start: int
) -> ScenarioBatch:
    """Class ``cls`` of :data:`OWN_LEADER_CLASSES`: its base class's draws plus P."""
    spec = OWN_LEADER_CLASSES[cls]
    base = sample_class(spec.base, n, seed, cfg, start=start)
    phys = base.cfg.physics
    if n < 0 or start < 0:
        raise ValueError(f"n and start must be >= 0, got n={n}, start={start}")
    first, last = start // SAMPLE_BLOCK, (start + n - 1) // SAMPLE_BLOCK
    blocks = (
        [_sample_own_leader_block(cls, spec, seed, b) for b in range(first, last + 1)]
        if n
        else []
    )
    off = start - first * SAMPLE_BLOCK
    cols = {
        k: np.concatenate([b[k] for b in blocks])[off : off + n]
        if blocks
        else np.zeros(0)
        for k in ("dv", "extra", "onset", "decel", "duration")
    }
    s = base.state0
    vxp = np.maximum(s.vx + cols["dv"], 0.0)
    g0 = p_safe_gap(s.vx, vxp, phys)  # P-safe in this world (latency, errors)
    xp = s.x + g0 + cols["extra"]
    times = np.stack([cols["onset"], cols["onset"] + cols["duration"]], axis=1)
    # P brakes within the limit the supervisor assumes of it (the same as L's).
    decel = np.maximum(cols["decel"], -phys.a_x_d)
    accels = np.stack([decel, np.zeros(n)], axis=1)
    own = (
        Behavior.schedule(list(times), list(accels))
        if n
        else Behavior.constant(np.zeros(0))
    )
    return dataclasses.replace(
        base,
        state0=s.with_own_leader(xp, vxp),
        own_leader=own,
        cls=np.full(n, cls, dtype=np.int8),
    )


# ------------------------------------------------------------------- scenario files


_TOP_KEYS = {
    "name", "dt", "horizon", "ego", "leader", "follower", "own_leader", "params"
}  # fmt: skip
_EGO_KEYS = {"x", "y", "vx", "vy"}
_VEH_KEYS = {"x", "vx", "behavior"}
_BEHAVIOR_KEYS = {
    "constant": ({"accel"}, set()),
    "idm": ({"mode", "h_s", "t_g"}, {"v_m"}),
    "schedule": ({"times", "accels"}, set()),
    "trajectory": ({"t", "x", "vx"}, set()),
}


def _keys(
    obj: Any, where: str, required: set[str], optional: set[str] | None = None
) -> None:
    if not isinstance(obj, Mapping):
        raise ScenarioError(
            f"{where or 'scenario'}: expected an object, got {type(obj).__name__}"
        )
    for k in obj:
        if k not in required and k not in (optional or set()):
            allowed = ", ".join(sorted(required | (optional or set())))
            raise ScenarioError(
                f"{where + '.' if where else ''}{k}: unknown key (allowed: {allowed})"
            )
    for k in sorted(required):
        if k not in obj:
            raise ScenarioError(
                f"{where + '.' if where else ''}{k}: missing required field"
            )


def _num(
    obj: Mapping[str, Any],
    key: str,
    where: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    strict_lo: bool = False,
) -> float:
    name = f"{where}.{key}" if where else key
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ScenarioError(f"{name}: expected a number, got {json.dumps(v)}")
    v = float(v)
    if not math.isfinite(v):
        raise ScenarioError(f"{name}: must be finite, got {v}")
    if lo is not None and (v <= lo if strict_lo else v < lo):
        raise ScenarioError(
            f"{name}: must be {'>' if strict_lo else '>='} {lo:g}, got {v:g}"
        )
    if hi is not None and v > hi:
        raise ScenarioError(f"{name}: must be <= {hi:g}, got {v:g}")
    return v


def _num_list(
    obj: Mapping[str, Any],
    key: str,
    where: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    min_len: int = 1,
) -> np.ndarray:
    name = f"{where}.{key}"
    v = obj[key]
    if not isinstance(v, list):
        raise ScenarioError(
            f"{name}: expected a list of numbers, got {type(v).__name__}"
        )
    if len(v) < min_len:
        raise ScenarioError(f"{name}: needs at least {min_len} value(s), got {len(v)}")
    out = np.empty(len(v))
    for i, e in enumerate(v):
        if isinstance(e, bool) or not isinstance(e, (int, float)):
            raise ScenarioError(f"{name}[{i}]: expected a number, got {json.dumps(e)}")
        if not math.isfinite(float(e)):
            raise ScenarioError(f"{name}[{i}]: must be finite, got {e}")
        if lo is not None and e < lo:
            raise ScenarioError(f"{name}[{i}]: must be >= {lo:g}, got {e:g}")
        if hi is not None and e > hi:
            raise ScenarioError(f"{name}[{i}]: must be <= {hi:g}, got {e:g}")
        out[i] = float(e)
    return out


def _increasing(a: np.ndarray, name: str) -> None:
    if np.any(np.diff(a) <= 0):
        i = int(np.argmax(np.diff(a) <= 0)) + 1
        raise ScenarioError(f"{name}[{i}]: times must be strictly increasing")


def follower_accel_bounds(phys: Physics) -> tuple[float, float]:
    """F's acceleration range [m/s^2]: [−a_x_d, min(a_x_a, a_x_f_a)].

    a_x_f_a is what the analysis assumes an aggressive F accelerates at most (paper
    Eq. 4), so no driver model of F may exceed it (nor a_x_a, every vehicle's limit).
    """
    return -float(phys.a_x_d), float(min(phys.a_x_a, phys.a_x_f_a))


def _parse_behavior(
    obj: Any, where: str, x0: float, v0: float, phys: Physics
) -> Behavior:
    if not isinstance(obj, Mapping):
        raise ScenarioError(f"{where}: expected an object, got {type(obj).__name__}")
    if "type" not in obj:
        raise ScenarioError(f"{where}.type: missing required field")
    kind = obj["type"]
    if kind not in _BEHAVIOR_KEYS:
        raise ScenarioError(
            f"{where}.type: unknown behaviour {json.dumps(kind)} "
            f"(expected one of {', '.join(_BEHAVIOR_KEYS)})"
        )
    req, opt = _BEHAVIOR_KEYS[kind]
    _keys(obj, where, req | {"type"}, opt)
    a_lo, a_hi = (
        follower_accel_bounds(phys)
        if where.startswith("follower")
        else (-phys.a_x_d, phys.a_x_a)
    )
    if kind == "constant":
        return Behavior.constant([_num(obj, "accel", where, lo=a_lo, hi=a_hi)])
    if kind == "idm":
        mode = obj["mode"]
        if mode not in ("cautious", "aggressive"):
            raise ScenarioError(
                f'{where}.mode: expected "cautious" or "aggressive", got {json.dumps(mode)}'
            )
        h_s = _num(obj, "h_s", where, lo=0.0, strict_lo=True)
        h_min = min_standstill_gap(phys, IDMConfig())
        if mode == "cautious" and where.startswith("follower") and h_s < h_min:
            raise ScenarioError(
                f"{where}.h_s: must be >= {h_min:.3g} m for a cautious F (below it F "
                f"brakes more weakly than the cautious model assumes), got {h_s:g}"
            )
        t_g = _num(obj, "t_g", where, lo=0.0, strict_lo=True)
        v_m = (
            _num(obj, "v_m", where, lo=0.0, strict_lo=True) if "v_m" in obj else np.nan
        )
        code = AGGRESSIVE if mode == "aggressive" else CAUTIOUS
        return Behavior.idm([code], [h_s], [t_g], [v_m])
    if kind == "schedule":
        times = _num_list(obj, "times", where, lo=0.0)
        accels = _num_list(obj, "accels", where, lo=a_lo, hi=a_hi)
        if times.shape != accels.shape:
            raise ScenarioError(
                f"{where}.accels: expected {times.shape[0]} values (one per time), "
                f"got {accels.shape[0]}"
            )
        _increasing(times, f"{where}.times")
        return Behavior.schedule([times], [accels])
    t = _num_list(obj, "t", where, min_len=2)
    x = _num_list(obj, "x", where, min_len=2)
    vx = _num_list(obj, "vx", where, lo=0.0, min_len=2)
    if not (t.shape == x.shape == vx.shape):
        raise ScenarioError(f"{where}: t, x and vx must have the same length")
    _increasing(t, f"{where}.t")
    if abs(t[0]) > 1e-9:
        raise ScenarioError(
            f"{where}.t[0]: a trajectory must start at t = 0, got {t[0]:g}"
        )
    if abs(x[0] - x0) > 1e-6 or abs(vx[0] - v0) > 1e-6:
        raise ScenarioError(
            f"{where}.x[0]: the trajectory must start at the vehicle's x and vx "
            f"({x0:g}, {v0:g}), got ({x[0]:g}, {vx[0]:g})"
        )
    return Behavior.trajectory([t], [x], [vx])


def _check_magnitudes(
    ex: float, vehicles: Sequence[tuple[str, float, Behavior]], phys: Physics
) -> None:
    """Positions float64 holds to tol/4 (:func:`safin.safety.frame.max_position`)."""
    from safin.safety.frame import check_positions

    try:
        check_positions(np.array([ex]), phys, "ego.x")
        for role, x0, b in vehicles:
            check_positions(np.array([x0]), phys, f"{role}.x")
            if b.kind[0] == Kind.TRAJECTORY:
                check_positions(b.traj_x[0], phys, f"{role}.behavior.x")
    except ValueError as e:
        raise ScenarioError(str(e)) from None


def parse_scenario(obj: Any) -> ScenarioBatch:
    """Validate one scenario object (docs/formats.md §1) and build a one-row batch.

    The optional ``"own_leader"`` (same fields and behaviours as ``"leader"``) adds
    the own-lane leader P, ahead of the ego (by at least l_v) in its original lane.

    Raises:
        ScenarioError: On unknown keys, missing fields, wrong types, non-finite or
            impossible values; the one-line message names the field.
    """
    _keys(
        obj,
        "",
        {"ego", "leader", "follower"},
        _TOP_KEYS - {"ego", "leader", "follower"},
    )
    name = obj.get("name", "scenario")
    if not isinstance(name, str):
        raise ScenarioError(f"name: expected a string, got {json.dumps(name)}")
    params = obj.get("params", {})
    if not isinstance(params, Mapping):
        raise ScenarioError(f"params: expected an object, got {type(params).__name__}")
    try:
        phys = physics_from_overrides(dict(params))
    except (ValueError, TypeError) as e:
        raise ScenarioError(str(e).splitlines()[0]) from None
    dt = _num(obj, "dt", "", lo=0.0, strict_lo=True, hi=10.0) if "dt" in obj else 0.1
    horizon = (
        _num(obj, "horizon", "", lo=0.0, strict_lo=True, hi=3600.0)
        if "horizon" in obj
        else 10.0
    )
    if abs(horizon / dt - round(horizon / dt)) > 1e-6:
        raise ScenarioError(
            f"horizon: must be a whole number of steps of dt={dt:g}, got {horizon:g}"
        )
    cfg = SimConfig(dt=dt, horizon=horizon, physics=phys)

    ego = obj["ego"]
    _keys(ego, "ego", _EGO_KEYS)
    ex = _num(ego, "x", "ego")
    ey = _num(ego, "y", "ego")
    evx = _num(ego, "vx", "ego", lo=0.0)
    evy = _num(ego, "vy", "ego")
    vehicles = {}
    for role in ("leader", "follower"):
        v = obj[role]
        _keys(v, role, _VEH_KEYS)
        x = _num(v, "x", role)
        vx = _num(v, "vx", role, lo=0.0)
        vehicles[role] = (
            x,
            vx,
            _parse_behavior(v["behavior"], f"{role}.behavior", x, vx, phys),
        )
    (xl, vxl, bl), (xf, vxf, bf) = vehicles["leader"], vehicles["follower"]
    _check_magnitudes(ex, [("leader", xl, bl), ("follower", xf, bf)], phys)
    if xl - xf < phys.l_v:
        raise ScenarioError(
            f"leader.x: L must be at least l_v = {phys.l_v:g} m ahead of F in the same lane "
            f"(got x_l - x_f = {xl - xf:g})"
        )
    if bl.kind[0] == Kind.IDM and bl.mode[0] == CAUTIOUS:
        raise ScenarioError(
            'leader.behavior.mode: an IDM leader drives on a free road; use "aggressive"'
        )
    state = TrafficState.from_arrays(
        x=ex, y=ey, vx=evx, vy=evy, xl=xl, vxl=vxl, xf=xf, vxf=vxf
    )
    own: Behavior | None = None
    if "own_leader" in obj:
        v = obj["own_leader"]
        _keys(v, "own_leader", _VEH_KEYS)
        xp = _num(v, "x", "own_leader")
        vxp = _num(v, "vx", "own_leader", lo=0.0)
        own = _parse_behavior(v["behavior"], "own_leader.behavior", xp, vxp, phys)
        _check_magnitudes(ex, [("own_leader", xp, own)], phys)
        if xp - ex < phys.l_v:
            raise ScenarioError(
                f"own_leader.x: P must be at least l_v = {phys.l_v:g} m ahead of the "
                f"ego in its original lane (got x_p - x = {xp - ex:g})"
            )
        if own.kind[0] == Kind.IDM and own.mode[0] == CAUTIOUS:
            raise ScenarioError(
                "own_leader.behavior.mode: an IDM own-lane leader drives on a free "
                'road; use "aggressive"'
            )
        state = state.with_own_leader([xp], [vxp])
    return ScenarioBatch(state, bl, bf, cfg, np.zeros(1, dtype=np.int8), (name,), own)


def _read_json(text: str, where: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ScenarioError(
            f"{where}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})"
        ) from None


def load_scenario_file(path: str | Path) -> ScenarioBatch:
    """Read and validate one scenario file (docs/formats.md §1); errors name the file and field."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p}: cannot read ({e.__class__.__name__}: {e})") from None
    try:
        return parse_scenario(_read_json(text, str(p)))
    except ScenarioError as e:
        msg = str(e)
        raise ScenarioError(msg if msg.startswith(str(p)) else f"{p}: {msg}") from None


def load_scenario_lines(path: str | Path) -> list[ScenarioBatch]:
    """Read a JSON-lines file of scenarios, one object a line (blank lines skipped)."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p}: cannot read ({e.__class__.__name__}: {e})") from None
    out = []
    for i, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"{p}:{i}"
        try:
            out.append(parse_scenario(_read_json(line, where)))
        except ScenarioError as e:
            msg = str(e)
            raise ScenarioError(
                msg if msg.startswith(where) else f"{where}: {msg}"
            ) from None
    if not out:
        raise ScenarioError(f"{p}: no scenarios in file")
    return out


def group_by_config(
    batches: Iterable[ScenarioBatch],
) -> list[tuple[list[int], ScenarioBatch]]:
    """Group one-row batches by config; returns (original indices, stacked batch) pairs."""
    groups: dict[SimConfig, list[tuple[int, ScenarioBatch]]] = {}
    for i, b in enumerate(batches):
        groups.setdefault(b.cfg, []).append((i, b))
    return [
        ([i for i, _ in g], ScenarioBatch.concat([b for _, b in g]))
        for g in groups.values()
    ]


def _behavior_to_dict(b: Behavior, i: int) -> dict[str, Any]:
    kind = Kind(int(b.kind[i]))
    if kind == Kind.CONSTANT:
        return {"type": "constant", "accel": float(b.sched_a[i, 0])}
    if kind == Kind.IDM:
        d: dict[str, Any] = {
            "type": "idm",
            "mode": "aggressive" if b.mode[i] == AGGRESSIVE else "cautious",
            "h_s": float(b.h_s[i]),
            "t_g": float(b.t_g[i]),
        }
        if np.isfinite(b.v_m[i]):
            d["v_m"] = float(b.v_m[i])
        return d
    if kind == Kind.SCHEDULE:
        n = int(np.sum(np.isfinite(b.sched_t[i])))
        return {
            "type": "schedule",
            "times": [float(v) for v in b.sched_t[i, :n]],
            "accels": [float(v) for v in b.sched_a[i, :n]],
        }
    n = int(np.sum(np.isfinite(b.traj_t[i])))
    return {
        "type": "trajectory",
        "t": [float(v) for v in b.traj_t[i, :n]],
        "x": [float(v) for v in b.traj_x[i, :n]],
        "vx": [float(v) for v in b.traj_vx[i, :n]],
    }


def scenario_to_dict(
    batch: ScenarioBatch, i: int, name: str | None = None
) -> dict[str, Any]:
    """Row ``i`` of a batch as a docs/formats.md §1 scenario object (inverse of parse_scenario)."""
    s = batch.state0
    defaults = Physics().to_dict()
    params = {k: v for k, v in batch.cfg.physics.to_dict().items() if v != defaults[k]}
    nm = name or (batch.names[i] if batch.names is not None else f"scenario-{i}")
    out: dict[str, Any] = {
        "name": nm,
        "dt": batch.cfg.dt,
        "horizon": batch.cfg.horizon,
        "ego": {
            "x": float(s.x[i]),
            "y": float(s.y[i]),
            "vx": float(s.vx[i]),
            "vy": float(s.vy[i]),
        },
        "leader": {
            "x": float(s.xl[i]),
            "vx": float(s.vxl[i]),
            "behavior": _behavior_to_dict(batch.leader, i),
        },
        "follower": {
            "x": float(s.xf[i]),
            "vx": float(s.vxf[i]),
            "behavior": _behavior_to_dict(batch.follower, i),
        },
    }
    if batch.own_leader is not None and bool(s.p_mask()[i]):
        assert s.xp is not None
        assert s.vxp is not None
        out["own_leader"] = {
            "x": float(s.xp[i]),
            "vx": float(s.vxp[i]),
            "behavior": _behavior_to_dict(batch.own_leader, i),
        }
    if params:
        out["params"] = params
    return out


def with_physics(batch: ScenarioBatch, **changes: float) -> ScenarioBatch:
    """The same scenarios under changed physical constants."""
    phys = dataclasses.replace(batch.cfg.physics, **changes)
    return dataclasses.replace(batch, cfg=dataclasses.replace(batch.cfg, physics=phys))
