"""The ``cbf`` safety filter: a control-barrier-function QP over a nominal planner.

For each other vehicle O (L and F of the target lane; an own-lane leader is one more
:class:`Barrier` with its lane centre), safety is the union of two sets, each a
relative-degree-one barrier of the ego's double integrator:

- lateral: the ego can still stop laterally before overlapping O's lane,
  h_lat = |y_O − p_y| − w_v − max(v_t, 0)² / (2·b_y), with v_t = sign(y_O − p_y)·v_y
  the lateral speed towards O and b_y = a_y_evasion;
- longitudinal (the stopping-distance barrier of Ames et al. 2014's adaptive cruise
  control, both braking with b = a_x_d): with O ahead,
  h_lon = (x_O − p_x − l_v) + min((v_O² − v_x²)/(2b), 0); with O behind,
  h_lon = (p_x − x_O − l_v) + min((v_x² − v_O²)/(2b), 0) (the speed term counts
  only while the pair closes: an opening pair is not safer than its gap, and a
  pair that overlaps is never safe).

The barrier of O is h_O = max(h_lat, h_lon) (a non-smooth barrier, Glotfelter,
Cortés and Egerstedt 2017): the constraint ḣ + γ·h ≥ 0 (class-K rate α(h) = γ·h) is
imposed on the component that attains the max. While the pair opens (or both stand
still) h_lon is the gap alone, of relative degree 2 in a_x (its ḣ does not contain
a_x, so a first-order condition would leave a stopped ego free to creep into a stopped
L); there the exponential CBF condition ḧ + 2γ·ḣ + γ²·h ≥ 0 (Nguyen and Sreenath
2016) is imposed instead. ḣ uses the measured accelerations of
L and F (``obs.al``, ``obs.af``): the filter's model is that they hold them. Each
component is affine in u = (a_x, a_y): ḣ = L_f h + L_g h·u, so the filter is the QP

    min ‖u − u_nom‖²  s.t.  L_g h_O·u ≥ −L_f h_O − γ·h_O  (each O),
                            −a_x_d ≤ a_x ≤ a_x_a,  |a_y| ≤ a_y_evasion,

solved per step in closed form, vectorised over the batch: each active component
bounds one input only (h_lat depends on a_y, h_lon on a_x), so the QP separates into
a clip of a_x and of a_y to the intersection of their bounds. Where bounds contradict
each other (no feasible point), the midpoint of the contradicting bounds (the point of
least largest violation) is applied, within the box. An own-lane leader P is one more
:class:`Barrier` (its lane centre 0): its lateral component is the distance out of
P's lane, its longitudinal one the same stopping-distance barrier.

Guarantee: forward invariance of {h_O ≥ 0} for the continuous-time model with O's
acceleration held; not in sampled time with a zero-order hold, and not when O
changes its acceleration (a braking L, a reacting F). A state already outside both sets, where the
component that attains the max has no control authority (E in P's lane with v_y = 0
and h_lon below h_lat = −2.1 m, say), gets no bound from that barrier: the filter does
not steer back into its safe set from there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from safin.config import Physics
from safin.sim.state import Observation
from safin.types import FloatB, Planner, PlanStep

__all__ = ["Barrier", "CBFConfig", "CBFFilter", "barrier_rows"]


@dataclass(frozen=True, slots=True)
class CBFConfig:
    """Parameters of the CBF filter.

    Attributes:
        gamma: Class-K rate γ of α(h) = γ·h [1/s].
        b_lon: Braking of the stopping-distance barrier (both vehicles) [m/s^2];
            None: a_x_d.
        b_lat: Lateral braking of the lateral barrier [m/s^2]; None: a_y_evasion.
        a_y_max: Lateral acceleration bound of the QP [m/s^2]; None: a_y_evasion.
        margin_lat: Margin added to the lateral barrier's w_v [m]: the barrier holds
            in continuous time; with a 0.1 s zero-order hold the state would cross
            its boundary by millimetres (a collision is any overlap).
        margin_lon: Margin added to the longitudinal barrier's l_v [m] (likewise).
    """

    gamma: float = 2.0  # [1/s]
    margin_lat: float = 0.1  # [m]
    margin_lon: float = 0.5  # [m]
    b_lon: float | None = None
    b_lat: float | None = None
    a_y_max: float | None = None


@dataclass(frozen=True, slots=True)
class Barrier:
    """One other vehicle as a barrier: its state and its lane's centre.

    Attributes:
        x: (B,) its centre position [m].
        v: (B,) its speed [m/s].
        a: (B,) its current acceleration [m/s^2] (held by the filter's model).
        y_lane: Its lane's centre [m] (w_l for L and F, 0 for an own-lane leader).
    """

    x: FloatB
    v: FloatB
    a: FloatB
    y_lane: float


def barrier_rows(
    s_x: FloatB,
    s_y: FloatB,
    s_vx: FloatB,
    s_vy: FloatB,
    o: Barrier,
    phys: Physics,
    b_lon: float,
    b_lat: float,
    gamma: float,
    margin_lat: float = 0.0,
    margin_lon: float = 0.0,
) -> tuple[FloatB, FloatB, FloatB, FloatB]:
    """The active CBF constraint g_x·a_x + g_y·a_y ≥ c of one barrier (module doc).

    Returns:
        (g_x, g_y, c, h), each (B,): the constraint row and h_O = max(h_lat, h_lon).
    """
    sgn = np.where(o.y_lane >= s_y, 1.0, -1.0)  # direction from E towards O's lane
    vt = sgn * s_vy  # (B,) lateral speed towards O [m/s]
    vp = np.maximum(vt, 0.0)
    h_lat = np.abs(o.y_lane - s_y) - phys.w_v - margin_lat - vp * vp / (2.0 * b_lat)
    lat_gy = -sgn * vp / b_lat  # ∂ḣ_lat/∂a_y
    lat_f = -vt  # L_f h_lat
    ahead = o.x > s_x
    # O ahead: h = gap + min((v_O² − v²)/(2b), 0); O behind: the mirror image. The
    # speed term only counts while closing: an opening pair is not safer than its gap.
    gap = np.where(ahead, o.x - s_x, s_x - o.x) - phys.l_v - margin_lon
    s_term = np.where(ahead, o.v * o.v - s_vx * s_vx, s_vx * s_vx - o.v * o.v) / (
        2.0 * b_lon
    )
    closing = s_term < 0
    h_lon = gap + np.minimum(s_term, 0.0)
    dv = np.where(ahead, o.v - s_vx, s_vx - o.v)  # d(gap)/dt
    # closing: h = gap + s_term has relative degree 1 in a_x
    close_gx = np.where(ahead, -s_vx, s_vx) / b_lon
    close_f = dv + np.where(ahead, o.v * o.a, -o.v * o.a) / b_lon
    close_c = -(close_f + gamma * h_lon)
    # opening (or both at rest): h = gap has relative degree 2; the exponential CBF
    # condition ḧ + 2γ·ḣ + γ²·h >= 0 with ḧ = ±(a_O − a_x)
    # O ahead: a_x <= a_O + 2γ·ḣ + γ²·h; O behind: a_x >= a_O − 2γ·ḣ − γ²·h
    sgn_x = np.where(ahead, -1.0, 1.0)
    open_gx = sgn_x
    open_c = sgn_x * o.a - 2.0 * gamma * dv - gamma * gamma * gap
    lon_gx = np.where(closing, close_gx, open_gx)
    lon_c = np.where(closing, close_c, open_c)
    lat_active = h_lat >= h_lon
    h = np.maximum(h_lat, h_lon)
    gx = np.where(lat_active, 0.0, lon_gx)
    gy = np.where(lat_active, lat_gy, 0.0)
    c = np.where(lat_active, -(lat_f + gamma * h_lat), lon_c)
    return gx, gy, c, h


class CBFFilter:
    """The CBF safety filter over a nominal planner (module docstring).

    Args:
        inner: Nominal planner (``nn`` for the ``cbf`` planner).
        phys: Physical constants.
        dt: Step [s] (unused by the continuous-time barrier; kept for the registry).
        cfg: Barrier parameters.

    ``info["cbf_active"]`` (int8) is 1 where the filter changed the nominal action,
    ``info["cbf_infeasible"]`` (int8) 1 where the QP had no feasible point.
    """

    def __init__(
        self,
        inner: Planner,
        phys: Physics,
        dt: float = 0.1,
        cfg: CBFConfig | None = None,
    ) -> None:
        self.inner = inner
        self.phys = phys
        self.dt = dt
        self.cfg = cfg or CBFConfig()

    def reset(self, batch: int) -> None:
        """Reset the nominal planner."""
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            reset(batch)

    def barriers(self, obs: Observation) -> list[Barrier]:
        """The other vehicles as barriers: L and F, and P where the state has one.

        P is the own-lane leader (its lane centre is 0); rows without P get a P far
        ahead at the ego's speed, whose constraint never binds.
        """
        s, w = obs.state, self.phys.w_l
        out = [
            Barrier(s.xl, s.vxl, np.asarray(obs.al, float), w),
            Barrier(s.xf, s.vxf, np.asarray(obs.af, float), w),
        ]
        if s.xp is not None and s.vxp is not None:
            has = s.has_p if s.has_p is not None else np.ones(s.batch, bool)
            ap = np.zeros(s.batch) if obs.ap is None else np.asarray(obs.ap, float)
            out.append(
                Barrier(
                    np.where(has, s.xp, s.x + 1e6),
                    np.where(has, s.vxp, s.vx),
                    np.where(has, ap, 0.0),
                    0.0,
                )
            )
        return out

    def __call__(self, obs: Observation) -> PlanStep:
        """The minimally changed (a_x, a_y) that satisfies every barrier constraint."""
        s, p, c = obs.state, self.phys, self.cfg
        out = self.inner(obs)
        if isinstance(out, PlanStep):
            ax0, ay0 = np.asarray(out.ax, float), np.asarray(out.ay, float)
        else:
            ax0 = np.broadcast_to(np.asarray(out[0], float), (s.batch,))
            ay0 = np.broadcast_to(np.asarray(out[1], float), (s.batch,))
        b_lon = c.b_lon if c.b_lon is not None else p.a_x_d
        b_lat = c.b_lat if c.b_lat is not None else p.a_y_evasion
        ay_max = c.a_y_max if c.a_y_max is not None else p.a_y_evasion
        # every active row bounds one input (the lateral component a_y, the
        # longitudinal one a_x), so the QP separates per axis: a clip
        lo = [np.full(s.batch, -np.inf), np.full(s.batch, -np.inf)]
        hi = [np.full(s.batch, np.inf), np.full(s.batch, np.inf)]
        unctrl = np.zeros(s.batch, bool)
        for o in self.barriers(obs):
            gx, gy, cc, _ = barrier_rows(
                s.x,
                s.y,
                s.vx,
                s.vy,
                o,
                p,
                b_lon,
                b_lat,
                c.gamma,
                c.margin_lat,
                c.margin_lon,
            )
            for axis, gi in ((0, gx), (1, gy)):
                with np.errstate(divide="ignore", invalid="ignore"):
                    bound = cc / gi
                lo[axis] = np.where(gi > 0, np.maximum(lo[axis], bound), lo[axis])
                hi[axis] = np.where(gi < 0, np.minimum(hi[axis], bound), hi[axis])
            unctrl |= (gx == 0) & (gy == 0) & (cc > 1e-12)
        box = ((-p.a_x_d, p.a_x_a), (-ay_max, ay_max))
        parts: list[FloatB] = []
        feas = ~unctrl
        for axis, nominal in ((0, ax0), (1, ay0)):
            l_, h_ = lo[axis], hi[axis]
            ok = l_ <= h_
            feas &= ok & (l_ <= box[axis][1]) & (h_ >= box[axis][0])
            # contradicting bounds: the point of least largest violation
            with np.errstate(invalid="ignore"):
                mid = np.where(ok, nominal, 0.5 * (l_ + h_))
            v = np.where(ok, np.clip(nominal, l_, h_), mid)
            parts.append(np.clip(v, box[axis][0], box[axis][1]))
        u0 = np.stack(
            [np.clip(ax0, -p.a_x_d, p.a_x_a), np.clip(ay0, -ay_max, ay_max)], axis=1
        )
        u = np.stack(parts, axis=1)
        changed = np.any(np.abs(u - u0) > 1e-9, axis=1)
        info = {
            "cbf_active": changed.astype(np.int8),
            "cbf_infeasible": (~feas).astype(np.int8),
        }
        return PlanStep(ax=u[:, 0].copy(), ay=u[:, 1].copy(), info=info)
