"""The autopilot's own controllers: PX4-like inner loop and a simple position loop.

Inner loop (as PX4's mc_att_control + mc_rate_control + control allocator):
  attitude P on the quaternion error,  e = 2 sign(qe_w) qe_xyz with qe = q^-1 (x) q_sp (body FRD),
  rate_sp = attitude_p * e, limited to rate_max;
  rate PID: alpha = rate_p (rate_sp - omega) + I - rate_d d(omega)/dt, torque = J alpha;
  thrust: normalized 0..1 -> total thrust through the curve ``vehicle.thrust_n`` (linear
  thrust * thrust_max_n unless vehicle.thrust_curve_factor; see sitl/README.md);
  mixing and saturation: :meth:`sitl.plant.Airframe.mix`.
The rate integrator is held at zero while landed (PX4 resets it on the ground).

Position loop (POSCTL, HOLD, takeoff, LAND and the failsafe):
  v_sp = pos_p (p_sp - p) (+ feed-forward), limited; a_sp = vel_p (v_sp - v) + I;
  thrust vector F = m (a_sp - g e3) in NED, tilt-limited; body z = -F/|F|, heading from yaw_sp;
  thrust = the curve's inverse of |F| (|F| / thrust_max_n when linear).
"""

from __future__ import annotations

import math

from .config import SitlConfig
from .plant import Airframe, quat_mul


def quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


def quat_from_rot(R) -> tuple[float, float, float, float]:
    tr = R[0][0] + R[1][1] + R[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s)
    elif R[0][0] > R[1][1] and R[0][0] > R[2][2]:
        s = math.sqrt(1.0 + R[0][0] - R[1][1] - R[2][2]) * 2
        q = ((R[2][1] - R[1][2]) / s, 0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s)
    elif R[1][1] > R[2][2]:
        s = math.sqrt(1.0 + R[1][1] - R[0][0] - R[2][2]) * 2
        q = ((R[0][2] - R[2][0]) / s, (R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s)
    else:
        s = math.sqrt(1.0 + R[2][2] - R[0][0] - R[1][1]) * 2
        q = ((R[1][0] - R[0][1]) / s, (R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s)
    if q[0] < 0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


class InnerLoop:
    """Attitude P -> rate PID -> torques -> mixer. ``update`` returns the 4 rotor commands (N)."""

    def __init__(self, cfg: SitlConfig, frame: Airframe):
        c = cfg.inner_loop
        self.cfg = c
        self.frame = frame
        self.J = tuple(cfg.vehicle.inertia_kg_m2)
        self.thrust_n = cfg.vehicle.thrust_n  # normalized -> N: the thrust curve
        self._att_p, self._rmax = tuple(c.attitude_p), tuple(c.rate_max_rad_s)
        self._kp, self._ki, self._kd = tuple(c.rate_p), tuple(c.rate_i), tuple(c.rate_d)
        self._ilim = tuple(c.rate_i_limit)
        self.reset()

    def reset(self) -> None:
        self.integ = [0.0, 0.0, 0.0]
        self.w_prev = None
        self.rate_sp = (0.0, 0.0, 0.0)
        self.torque = (0.0, 0.0, 0.0)

    def rate_setpoint(self, q, q_sp) -> tuple[float, float, float]:
        qe = quat_mul(quat_conj(q), q_sp)
        k = 2.0 if qe[0] >= 0 else -2.0
        out = []
        for i in range(3):
            r = self._att_p[i] * k * qe[i + 1]
            lim = self._rmax[i]
            out.append(lim if r > lim else (-lim if r < -lim else r))
        return tuple(out)

    def update(self, dt: float, q, w, thrust_norm: float, q_sp=None, rates_sp=None,
               landed: bool = False, rates_ff=None) -> list[float]:
        """One inner-loop step. Either ``q_sp`` (attitude, NED->FRD) or ``rates_sp`` (FRD);
        ``rates_ff`` (FRD) is added to the attitude P's rate setpoint (ArduPilot's feed-forward
        of SET_ATTITUDE_TARGET's body rates), within the rate limits."""
        rmax = self._rmax
        if q_sp is not None:
            rs = self.rate_setpoint(q, q_sp)
            if rates_ff is not None:
                rs = tuple(min(max(rs[i] + rates_ff[i], -rmax[i]), rmax[i]) for i in range(3))
        else:
            rs = tuple(min(max(rates_sp[i], -rmax[i]), rmax[i]) for i in range(3))
        self.rate_sp = rs
        wp = self.w_prev
        self.w_prev = (w[0], w[1], w[2])
        integ = self.integ
        tau = [0.0, 0.0, 0.0]
        for i in range(3):
            e = rs[i] - w[i]
            if landed:
                integ[i] = 0.0
            else:
                lim = self._ilim[i]
                x = integ[i] + self._ki[i] * e * dt
                integ[i] = lim if x > lim else (-lim if x < -lim else x)
            alpha = self._kp[i] * e + integ[i]
            if wp is not None:
                alpha -= self._kd[i] * (w[i] - wp[i]) / dt
            tau[i] = self.J[i] * alpha
        self.torque = (tau[0], tau[1], tau[2])
        T = self.thrust_n(0.0 if thrust_norm < 0.0 else (1.0 if thrust_norm > 1.0 else thrust_norm))
        return self.frame.mix(T, tau[0], tau[1], tau[2])


class PositionLoop:
    """Cascaded position P / velocity PI giving an attitude and thrust setpoint."""

    def __init__(self, cfg: SitlConfig):
        self.cfg = cfg.position_loop
        self.m = cfg.vehicle.mass_kg
        self.g = cfg.vehicle.gravity_m_s2
        self.thrust_norm = cfg.vehicle.thrust_norm  # N -> normalized: the curve's inverse
        self.reset()

    def reset(self) -> None:
        self.integ = [0.0, 0.0, 0.0]

    def update(self, dt: float, p, v, p_sp, yaw_sp: float, vz_sp: float | None = None,
               landed: bool = False) -> tuple[tuple[float, float, float, float], float]:
        """Returns (q_sp NED->FRD, normalized thrust). ``vz_sp`` overrides the z position."""
        c = self.cfg
        vs = [c.pos_p[i] * (p_sp[i] - p[i]) for i in range(3)]
        if vz_sp is not None:
            vs[2] = vz_sp
        h = math.hypot(vs[0], vs[1])
        if h > c.vel_max_xy_m_s:
            vs[0] *= c.vel_max_xy_m_s / h
            vs[1] *= c.vel_max_xy_m_s / h
        vs[2] = min(max(vs[2], -c.vel_max_up_m_s), c.vel_max_down_m_s)
        a = []
        for i in range(3):
            e = vs[i] - v[i]
            if not landed:
                self.integ[i] = min(max(self.integ[i] + c.vel_i[i] * e * dt, -4.0), 4.0)
            a.append(c.vel_p[i] * e + self.integ[i])
        # thrust vector (NED), pointing up: F = m (a - g e3)
        F = [self.m * a[0], self.m * a[1], self.m * (a[2] - self.g)]
        F[2] = min(F[2], -0.1 * self.m * self.g)  # always some upward thrust
        hz = math.hypot(F[0], F[1])
        tmax = math.tan(c.tilt_max_rad)
        if hz > -F[2] * tmax:
            s = -F[2] * tmax / hz
            F[0] *= s
            F[1] *= s
        n = math.sqrt(F[0] ** 2 + F[1] ** 2 + F[2] ** 2)
        zb = (-F[0] / n, -F[1] / n, -F[2] / n)
        xc = (math.cos(yaw_sp), math.sin(yaw_sp), 0.0)
        yb = (zb[1] * xc[2] - zb[2] * xc[1], zb[2] * xc[0] - zb[0] * xc[2], zb[0] * xc[1] - zb[1] * xc[0])
        ny = math.sqrt(yb[0] ** 2 + yb[1] ** 2 + yb[2] ** 2)
        yb = (yb[0] / ny, yb[1] / ny, yb[2] / ny)
        xb = (yb[1] * zb[2] - yb[2] * zb[1], yb[2] * zb[0] - yb[0] * zb[2], yb[0] * zb[1] - yb[1] * zb[0])
        R = ((xb[0], yb[0], zb[0]), (xb[1], yb[1], zb[1]), (xb[2], yb[2], zb[2]))
        return quat_from_rot(R), self.thrust_norm(n)
