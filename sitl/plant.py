"""Rigid-body quadrotor physics with a rotor model, in local NED / body FRD.

State: position p and velocity v (NED, m, m/s), attitude q = (w, x, y, z) that rotates NED
into FRD in MAVLink's sense (v_ned = R(q) v_frd, the same q as ATTITUDE_QUATERNION), body
rates omega (FRD, rad/s) and the four rotor thrusts f_i (N).

Dynamics: the paper's Eq. (3) -- translational dynamics with thrust along the body z axis and
linear drag -k v / m per world axis, Euler's equations for the body rates including the
gyroscopic terms (Iyy - Izz) q r / Ixx ... -- written in NED/FRD and with a quaternion in place
of the Euler-angle kinematics (same dynamics, no singularity at 90 deg pitch):

    p' = v
    v' = g e3 + R (F_rotor / m) - K (v - wind) / m + d_lin
    q' = 1/2 q (x) (0, omega)
    omega' = I^-1 (tau - omega x I omega) + d_ang

where d = (d_lin NED m/s^2, d_ang FRD rad/s^2) is the external disturbance.

Rotors (PX4 quad X order, FRD positions at 45 deg, l = arm / sqrt 2):
    1 front-right (+l, +l) CCW    2 rear-left (-l, -l) CCW
    3 front-left  (+l, -l) CW     4 rear-right (-l, +l) CW
Each rotor pushes along -z_body with f_i; roll torque = -y_i f_i, pitch torque = +x_i f_i,
yaw torque = s_i k f_i (s = +1 for CCW rotors, whose drag torque turns the body clockwise seen
from above, i.e. positive yaw in FRD). Each f_i follows its command with a first-order lag
(exact discretization), within per-rotor limits thrust_min/4 .. thrust_max/4, then is scaled by
the thrust scale (battery sag) and by the efficiency of a failed motor. Rotor drag (blade
flapping): a body-x/y force -c f_i v_air_body per rotor.

Ground: the ground plane is z = 0 (home). A vehicle on the ground whose thrust cannot lift it
rests there: no sinking, no sliding, no tipping (velocities and rates zeroed, levelled).

Integration: classic RK4 at ``timing.physics_rate_hz`` (500 Hz default), the rotor lag and the
disturbance held over the step. Arithmetic is on Python floats (faster than numpy for 13 states).
"""

from __future__ import annotations

import math

import numpy as np

from roam_mav.disturbance import Disturbance

from .config import SitlConfig

SQRT1_2 = math.sqrt(0.5)
# PX4 quad X: (x sign, y sign, yaw sign) per rotor 1..4
ROTOR_LAYOUT = ((1.0, 1.0, 1.0), (-1.0, -1.0, 1.0), (1.0, -1.0, -1.0), (-1.0, 1.0, -1.0))


class Airframe:
    """Geometry, allocation and mixing of the X quadrotor."""

    def __init__(self, cfg: SitlConfig):
        v = cfg.vehicle
        self.l = v.arm_length_m * SQRT1_2
        self.k = v.yaw_moment_n_m_per_n
        self.f_min = v.thrust_min_n / 4.0
        self.f_max = v.thrust_max_n / 4.0
        self.x = tuple(s[0] * self.l for s in ROTOR_LAYOUT)
        self.y = tuple(s[1] * self.l for s in ROTOR_LAYOUT)
        self.s = tuple(s[2] for s in ROTOR_LAYOUT)

    def wrench(self, f) -> tuple[float, float, float, float]:
        """Rotor thrusts (4,) -> total thrust T (N, along -z) and torques FRD (N m)."""
        T = f[0] + f[1] + f[2] + f[3]
        tx = -(self.y[0] * f[0] + self.y[1] * f[1] + self.y[2] * f[2] + self.y[3] * f[3])
        ty = self.x[0] * f[0] + self.x[1] * f[1] + self.x[2] * f[2] + self.x[3] * f[3]
        tz = self.k * (self.s[0] * f[0] + self.s[1] * f[1] + self.s[2] * f[2] + self.s[3] * f[3])
        return T, tx, ty, tz

    def mix(self, T: float, tx: float, ty: float, tz: float) -> list[float]:
        """Total thrust and torques -> rotor thrusts within limits.

        Desaturation in PX4's order of priority: roll/pitch first (scaled down only when
        their spread alone exceeds the rotor range), then the collective thrust is shifted
        to fit them (airmode-like), and yaw gets what is left.
        """
        lo, hi = self.f_min, self.f_max
        c = 1.0 / (4.0 * self.l * self.l)
        rp = [(-self.y[i] * tx + self.x[i] * ty) * c for i in range(4)]
        yw = [self.s[i] * tz / (4.0 * self.k) for i in range(4)]
        spread = max(rp) - min(rp)
        if spread > hi - lo:
            g = (hi - lo) / spread
            rp = [r * g for r in rp]
        a = T / 4.0
        a = min(max(a, lo - min(rp)), hi - max(rp))
        # yaw: the largest fraction in [0, 1] that keeps every rotor in range
        g = 1.0
        for i in range(4):
            base = a + rp[i]
            if yw[i] > 0 and base + yw[i] > hi:
                g = min(g, max(0.0, (hi - base) / yw[i]))
            elif yw[i] < 0 and base + yw[i] < lo:
                g = min(g, max(0.0, (lo - base) / yw[i]))
        return [min(max(a + rp[i] + g * yw[i], lo), hi) for i in range(4)]


def quat_mul(a, b):
    """Hamilton product of (w, x, y, z) tuples."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


class Plant:
    """The physical vehicle. ``step(dt, rotor_cmd)`` advances it; all state in NED/FRD.

    ``rotor_cmd`` is the commanded thrust of each rotor (N, PX4 order); ``None`` or a
    disarmed vehicle commands zero (the rotors spin down with their lag).
    """

    def __init__(self, cfg: SitlConfig, seed: int | None = None):
        self.cfg = cfg
        self.frame = Airframe(cfg)
        v = cfg.vehicle
        self.m = v.mass_kg
        self.g = v.gravity_m_s2
        self.I = tuple(v.inertia_kg_m2)
        self.kd = tuple(v.drag_n_s_m)
        self._kd_m = tuple(k / v.mass_kg for k in v.drag_n_s_m)
        self.c_rotor = v.rotor_drag_n_s_m
        self.tau_m = v.motor_tau_s
        self._dist_zero = not any(any(getattr(cfg.disturbance, n)) for n in
                                  ("amplitude", "noise_std", "constant", "gust"))
        # fast paths for the common constant cases (evaluated once, not per step)
        wc = cfg.wind
        self._has_turb = any(wc.turbulence_std_m_s)
        self._wind_const = None if (self._has_turb or wc.gust_duration_s > 0) else tuple(wc.mean_ned_m_s)
        ts = cfg.thrust_scale
        self._scale_const = max(ts.minimum, ts.initial) if ts.rate_per_s == 0 else None
        self._no_failure = cfg.faults.motor_failure_index == 0
        self.reset(seed=cfg.seed if seed is None else seed)

    # ------------------------------------------------------------------ state
    def reset(self, pos_ned=(0.0, 0.0, 0.0), yaw_rad: float = 0.0, vel_ned=(0.0, 0.0, 0.0),
              seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self.rng = np.random.default_rng([self.seed, 1])
        self.disturbance = Disturbance(self.cfg.disturbance, seed=self.seed)
        self.t_us = 0
        self.p = [float(x) for x in pos_ned]
        self.v = [float(x) for x in vel_ned]
        self.q = (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))
        self.w = [0.0, 0.0, 0.0]
        self.f = [0.0, 0.0, 0.0, 0.0]
        self.turb = [0.0, 0.0, 0.0]
        self.d_enu_flu = np.zeros(6)       # the true disturbance of the last step, ENU/FLU
        self.d_ned_frd = (0.0,) * 6
        self.accel_ned = [0.0, 0.0, self.g]  # last specific force... (kinematic acceleration)
        self.on_ground = self.p[2] >= 0.0
        self.p[2] = min(self.p[2], 0.0)

    @property
    def t(self) -> float:
        return self.t_us * 1e-6

    def rot(self) -> np.ndarray:
        """R (3x3): body FRD vectors to NED."""
        from roam_mav.frames import rot_from_quat
        return rot_from_quat(self.q)

    def euler(self) -> tuple[float, float, float]:
        from roam_mav.frames import euler_from_quat
        return euler_from_quat(self.q)

    def thrust_scale(self) -> float:
        c = self.cfg.thrust_scale
        return max(c.minimum, c.initial + c.rate_per_s * self.t)

    def rotor_efficiency(self) -> tuple[float, float, float, float]:
        fc = self.cfg.faults
        if fc.motor_failure_index and self.t >= fc.motor_failure_time_s:
            e = [1.0, 1.0, 1.0, 1.0]
            e[fc.motor_failure_index - 1] = fc.motor_failure_efficiency
            return tuple(e)
        return (1.0, 1.0, 1.0, 1.0)

    def true_disturbance(self) -> np.ndarray:
        """d(t) now (6, linear world ENU m/s^2, angular body FLU rad/s^2): what acts on the plant
        from this instant on; zero on the ground, where it is not applied."""
        if self._dist_zero or self.on_ground:
            return np.zeros(6)
        return np.array(self.disturbance(self.t), float)

    def wind_ned(self) -> tuple[float, float, float]:
        wc = self.cfg.wind
        w = [wc.mean_ned_m_s[i] + self.turb[i] for i in range(3)]
        if wc.gust_duration_s > 0 and wc.gust_start_s <= self.t < wc.gust_start_s + wc.gust_duration_s:
            w = [w[i] + wc.gust_ned_m_s[i] for i in range(3)]
        return tuple(w)

    # ------------------------------------------------------------------ physics
    def _deriv(self, s, fb, tb, dl, da, wind):
        """Time derivative of the 13-state s = (p, v, q, omega); fb = body force / m (FRD),
        tb = body torque (FRD, N m), dl / da = disturbance (NED m/s^2, FRD rad/s^2)."""
        _px, _py, _pz, vx, vy, vz, qw, qx, qy, qz, p_, q_, r_ = s
        fx, fy, fz = fb
        # R(q) fb: body FRD -> NED
        ax = (1 - 2 * (qy * qy + qz * qz)) * fx + 2 * (qx * qy - qw * qz) * fy + 2 * (qx * qz + qw * qy) * fz
        ay = 2 * (qx * qy + qw * qz) * fx + (1 - 2 * (qx * qx + qz * qz)) * fy + 2 * (qy * qz - qw * qx) * fz
        az = 2 * (qx * qz - qw * qy) * fx + 2 * (qy * qz + qw * qx) * fy + (1 - 2 * (qx * qx + qy * qy)) * fz
        km = self._kd_m
        Ix, Iy, Iz = self.I
        return (vx, vy, vz,
                ax - km[0] * (vx - wind[0]) + dl[0],
                ay - km[1] * (vy - wind[1]) + dl[1],
                az + self.g - km[2] * (vz - wind[2]) + dl[2],
                0.5 * (-qx * p_ - qy * q_ - qz * r_),
                0.5 * (qw * p_ + qy * r_ - qz * q_),
                0.5 * (qw * q_ - qx * r_ + qz * p_),
                0.5 * (qw * r_ + qx * q_ - qy * p_),
                (tb[0] - (Iz - Iy) * q_ * r_) / Ix + da[0],
                (tb[1] - (Ix - Iz) * p_ * r_) / Iy + da[1],
                (tb[2] - (Iy - Ix) * p_ * q_) / Iz + da[2])

    def step(self, dt: float, rotor_cmd=None) -> None:
        """Advance by dt seconds (one RK4 step) with the rotor commands held."""
        dt_us = int(round(dt * 1e6))
        dt = dt_us * 1e-6
        fr = self.frame
        # rotors: first-order lag toward the command, per-rotor limits
        alpha = 1.0 - math.exp(-dt / self.tau_m)
        cmd = rotor_cmd if rotor_cmd is not None else (0.0, 0.0, 0.0, 0.0)
        for i in range(4):
            c = cmd[i]
            c = 0.0 if not (c == c) else min(max(c, 0.0), fr.f_max)
            self.f[i] += (c - self.f[i]) * alpha
        scale = self._scale_const if self._scale_const is not None else self.thrust_scale()
        if self._no_failure:
            fa = [f * scale for f in self.f]
        else:
            eff = self.rotor_efficiency()
            fa = [self.f[i] * scale * eff[i] for i in range(4)]
        T, tx, ty, tz = fr.wrench(fa)
        # environment
        wc = self.cfg.wind
        if self._has_turb:
            a = math.exp(-dt / wc.turbulence_tau_s)
            n = self.rng.standard_normal(3)
            for i in range(3):
                self.turb[i] = a * self.turb[i] + wc.turbulence_std_m_s[i] * math.sqrt(1 - a * a) * n[i]
        wind = self._wind_const if self._wind_const is not None else self.wind_ned()
        if self._dist_zero:
            dl = da = (0.0, 0.0, 0.0)
        else:
            d = self.disturbance(self.t)
            self.d_enu_flu = d
            # ENU -> NED: (e, n, u) -> (n, e, -u); FLU -> FRD: (x, y, z) -> (x, -y, -z)
            dl = (float(d[1]), float(d[0]), -float(d[2]))
            da = (float(d[3]), -float(d[4]), -float(d[5]))
            self.d_ned_frd = dl + da
        if self.on_ground:
            dl = da = (0.0, 0.0, 0.0)
        m = self.m
        # rotor drag in the body frame (uses the airspeed at the start of the step)
        if self.c_rotor > 0:
            R = self.rot()
            va = R.T @ np.array([self.v[i] - wind[i] for i in range(3)])
            fbx = -self.c_rotor * T * va[0] / m
            fby = -self.c_rotor * T * va[1] / m
        else:
            fbx = fby = 0.0
        fb = (fbx, fby, -T / m)
        tb = (tx, ty, tz)

        s0 = (*self.p, *self.v, *self.q, *self.w)
        h = dt
        h2 = 0.5 * h
        d = self._deriv
        k1 = d(s0, fb, tb, dl, da, wind)
        k2 = d(tuple([a + h2 * b for a, b in zip(s0, k1, strict=True)]), fb, tb, dl, da, wind)
        k3 = d(tuple([a + h2 * b for a, b in zip(s0, k2, strict=True)]), fb, tb, dl, da, wind)
        k4 = d(tuple([a + h * b for a, b in zip(s0, k3, strict=True)]), fb, tb, dl, da, wind)
        h6 = h / 6.0
        s1 = [a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
              for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4, strict=True)]
        qw, qx, qy, qz = s1[6:10]
        nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        v_old = self.v
        self.p = s1[0:3]
        self.v = s1[3:6]
        self.q = (qw / nq, qx / nq, qy / nq, qz / nq)
        self.w = s1[10:13]
        self.accel_ned = [(self.v[i] - v_old[i]) / dt for i in range(3)]
        self._ground(T)
        self.t_us += dt_us

    def _ground(self, T: float) -> None:
        if self.p[2] < 0.0:
            self.on_ground = False
            return
        # at or below the ground plane: clamp, then rest unless the thrust lifts it
        self.p[2] = 0.0
        R = self.rot()
        lift = T * R[2, 2]  # upward component of the thrust (N)
        if lift > self.m * self.g:
            self.on_ground = False
            if self.v[2] > 0.0:
                self.v[2] = 0.0
            return
        self.on_ground = True
        self.v = [0.0, 0.0, 0.0]
        self.w = [0.0, 0.0, 0.0]
        self.accel_ned = [0.0, 0.0, 0.0]
        _r, _p, yaw = self.euler()
        self.q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
