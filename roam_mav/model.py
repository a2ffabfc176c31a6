"""The quadrotor model of the paper: nonlinear dynamics Eq. (3), linearization, discretization.

State x (12) = [x y z u v w p q r phi theta psi] (world ENU position and velocity, body FLU
rates, ZYX Euler angles); input u (4) = [T tau_phi tau_theta tau_psi]; disturbance d (6) on
the rows u, v, w, p, q, r (E = [0; I6; 0]).

The linear model is about hover at a yaw psi0: x* = (any position, 0 velocity, 0 rates,
phi = theta = 0, psi = psi0), u* = (m g, 0, 0, 0). Inputs of the linear model are deviations
from u*. A and B are the analytic Jacobian of Eq. (3) at that point; this gives
du/dt = g (sin psi0 phi + cos psi0 theta), dv/dt = g (sin psi0 theta - cos psi0 phi): at
psi0 = 0 that is +g theta and -g phi, not the -g theta that Eq. (5) prints (the paper's Eq. 5
has the sign wrong).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from .config import VehicleConfig

NX, NU, ND = 12, 4, 6
E_CONT = np.zeros((NX, ND))
E_CONT[3:9, :] = np.eye(6)


@dataclass(frozen=True)
class Params:
    m: float
    g: float
    Ixx: float
    Iyy: float
    Izz: float
    kx: float
    ky: float
    kz: float

    @classmethod
    def from_config(cls, v: VehicleConfig) -> Params:
        return cls(v.mass_kg, v.gravity_m_s2, *v.inertia_kg_m2, *v.drag_n_s_m)

    @property
    def hover_thrust(self) -> float:
        return self.m * self.g


def dynamics(x: np.ndarray, u: np.ndarray, p: Params, d: np.ndarray | None = None) -> np.ndarray:
    """Eq. (3): dx/dt for state x (12,), absolute input u (4,), disturbance d (6,)."""
    _, _, _, vx, vy, vz, pr, qr, rr, phi, th, psi = x
    T, tp, tt, ts = u
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(th), math.sin(th)
    cps, sps = math.cos(psi), math.sin(psi)
    tm = T / p.m
    f = np.empty(12)
    f[0], f[1], f[2] = vx, vy, vz
    f[3] = tm * (cps * sth * cph + sps * sph) - p.kx / p.m * vx
    f[4] = tm * (sps * sth * cph - cps * sph) - p.ky / p.m * vy
    f[5] = tm * (cth * cph) - p.g - p.kz / p.m * vz
    f[6] = (p.Iyy - p.Izz) / p.Ixx * qr * rr + tp / p.Ixx
    f[7] = (p.Izz - p.Ixx) / p.Iyy * pr * rr + tt / p.Iyy
    f[8] = (p.Ixx - p.Iyy) / p.Izz * pr * qr + ts / p.Izz
    f[9] = pr + sph * math.tan(th) * qr + cph * math.tan(th) * rr
    f[10] = cph * qr - sph * rr
    f[11] = (sph * qr + cph * rr) / cth
    if d is not None:
        f[3:9] += d
    return f


def jacobian(x: np.ndarray, u: np.ndarray, p: Params) -> tuple[np.ndarray, np.ndarray]:
    """Analytic Jacobian (A, B) of Eq. (3) at any (x, u)."""
    _, _, _, _, _, _, pr, qr, rr, phi, th, psi = x
    T = u[0]
    cph, sph = math.cos(phi), math.sin(phi)
    cth, sth = math.cos(th), math.sin(th)
    cps, sps = math.cos(psi), math.sin(psi)
    tth = math.tan(th)
    sec2 = 1.0 / cth**2
    tm = T / p.m
    A = np.zeros((12, 12))
    B = np.zeros((12, 4))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    # translational
    A[3, 3], A[4, 4], A[5, 5] = -p.kx / p.m, -p.ky / p.m, -p.kz / p.m
    A[3, 9] = tm * (-cps * sth * sph + sps * cph)
    A[3, 10] = tm * (cps * cth * cph)
    A[3, 11] = tm * (-sps * sth * cph + cps * sph)
    A[4, 9] = tm * (-sps * sth * sph - cps * cph)
    A[4, 10] = tm * (sps * cth * cph)
    A[4, 11] = tm * (cps * sth * cph + sps * sph)
    A[5, 9] = tm * (-cth * sph)
    A[5, 10] = tm * (-sth * cph)
    B[3, 0] = (cps * sth * cph + sps * sph) / p.m
    B[4, 0] = (sps * sth * cph - cps * sph) / p.m
    B[5, 0] = cth * cph / p.m
    # rotational
    A[6, 7] = (p.Iyy - p.Izz) / p.Ixx * rr
    A[6, 8] = (p.Iyy - p.Izz) / p.Ixx * qr
    A[7, 6] = (p.Izz - p.Ixx) / p.Iyy * rr
    A[7, 8] = (p.Izz - p.Ixx) / p.Iyy * pr
    A[8, 6] = (p.Ixx - p.Iyy) / p.Izz * qr
    A[8, 7] = (p.Ixx - p.Iyy) / p.Izz * pr
    B[6, 1], B[7, 2], B[8, 3] = 1.0 / p.Ixx, 1.0 / p.Iyy, 1.0 / p.Izz
    # Euler kinematics
    A[9, 6] = 1.0
    A[9, 7] = sph * tth
    A[9, 8] = cph * tth
    A[9, 9] = cph * tth * qr - sph * tth * rr
    A[9, 10] = sph * sec2 * qr + cph * sec2 * rr
    A[10, 7] = cph
    A[10, 8] = -sph
    A[10, 9] = -sph * qr - cph * rr
    A[11, 7] = sph / cth
    A[11, 8] = cph / cth
    A[11, 9] = (cph * qr - sph * rr) / cth
    A[11, 10] = (sph * qr + cph * rr) * sth / cth**2
    return A, B


def hover_point(p: Params, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    x = np.zeros(12)
    x[11] = yaw
    return x, np.array([p.hover_thrust, 0.0, 0.0, 0.0])


NW = 4  # rotor states: thrust and the three torques, deviations from hover trim
NI = 3  # rate-loop integrator states (roll, pitch, yaw), rad/s^2


@dataclass(frozen=True)
class LinearModel:
    """Continuous (Ac, Bc, Ec) and ZOH-discretized (A, B, E) model about hover at ``yaw``.

    With inner-loop states (``Aa`` not None): the same 12 states plus, with a rotor lag
    modelled, the thrust and torques the rotors give, w (4: N deviation from trim, N m), each
    following the command of the (attitude-loop) input to first order, and with a rate
    integrator modelled its three states i (rad/s^2, added to the rate loop's angular
    acceleration command); ``Aa`` (n x n, n = 15, 16 or 19), ``Ba`` (n x 4), ``Ea`` (n x 6)
    discretize it. ``A``, ``B``, ``E`` stay the
    12-state model with rotors that follow at once and no integrator."""
    Ac: np.ndarray
    Bc: np.ndarray
    Ec: np.ndarray
    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    ts: float
    yaw: float
    u_trim: np.ndarray
    Aa: np.ndarray | None = None
    Ba: np.ndarray | None = None
    Ea: np.ndarray | None = None
    Cx: np.ndarray | None = None  # (4 x 12) the rotors' command from the state ...
    Cu: np.ndarray | None = None  # (4 x 4) ... and from the input: w_cmd = Cx x + Cu u (+ J i)
    n_rotor: int = 0              # rotor states among the inner ones: 4 or 0 (rotors at once)
    n_integ: int = 0              # rate-integrator states after them: 3 or 0

    @property
    def inner_states(self) -> bool:
        return self.Aa is not None

    @property
    def n_inner(self) -> int:
        """The inner-loop states beyond the 12: rotors (4) and integrators (3), 0 to 7."""
        return self.n_rotor + self.n_integ

    def inner_settled(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The inner-loop states settled on the input ``u`` at the state ``x``, with the
        integrators empty: the thrust and torques (deviations) the rotors are asked for."""
        out = np.zeros(self.n_inner)
        if self.n_rotor:
            out[:NW] = self.Cx @ x + self.Cu @ u
        return out


def discretize(Ac: np.ndarray, Bc: np.ndarray, Ec: np.ndarray, ts: float):
    """Exact zero-order hold of [B E] via the matrix exponential of the augmented matrix."""
    n, m = Ac.shape[0], Bc.shape[1] + Ec.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n] = Ac
    M[:n, n:] = np.hstack([Bc, Ec])
    Md = expm(M * ts)
    A = Md[:n, :n]
    BE = Md[:n, n:]
    return A, BE[:, : Bc.shape[1]], BE[:, Bc.shape[1]:]


def attitude_loop_torques(x: np.ndarray, u: np.ndarray, p: Params, loop) -> np.ndarray:
    """The torques (3,) of the modelled autopilot attitude loop (``loop``: an
    AttitudeLoopConfig) for the input u = [T, phi_sp, theta_sp, r_sp]: J (rate_sp - omega) /
    rate_tau_s, rate_sp = (attitude_p (phi_sp - phi), attitude_p (theta_sp - theta), r_sp)."""
    e = attitude_loop_rate_error(x, u, loop)
    tr, tp, ty = loop.rate_tau_s
    return np.array([p.Ixx * e[0] / tr, p.Iyy * e[1] / tp, p.Izz * e[2] / ty])


def attitude_loop_rate_error(x: np.ndarray, u: np.ndarray, loop) -> np.ndarray:
    """The rate error (3,) of the modelled attitude loop, rate setpoint - rate: what its
    integrator (``loop.rate_i``, rad/s^2 per rad/s and second) integrates."""
    kr, kp, _ = loop.attitude_p
    return np.array([kr * (u[1] - x[9]) - x[6], kp * (u[2] - x[10]) - x[7], u[3] - x[8]])


def attitude_loop_map(p: Params, loop) -> tuple[np.ndarray, np.ndarray]:
    """(Kx (3, 12), Ku (3, 3)): the torques of :func:`attitude_loop_torques`, which are linear,
    as Kx x + Ku [phi_sp, theta_sp, r_sp]."""
    kr, kp, _ = loop.attitude_p
    tr, tp, ty = loop.rate_tau_s
    Kx = np.zeros((3, NX))
    Ku = np.zeros((3, 3))
    Kx[0, 6], Kx[0, 9], Ku[0, 0] = -p.Ixx / tr, -p.Ixx * kr / tr, p.Ixx * kr / tr
    Kx[1, 7], Kx[1, 10], Ku[1, 1] = -p.Iyy / tp, -p.Iyy * kp / tp, p.Iyy * kp / tp
    Kx[2, 8], Ku[2, 2] = -p.Izz / ty, p.Izz / ty
    return Kx, Ku


def linearize(p: Params, yaw: float, ts: float, attitude_loop=None,
              rotor_lag_s: float = 0.0) -> LinearModel:
    """The model about hover at ``yaw``; with ``attitude_loop`` (an AttitudeLoopConfig) the
    inputs are [T, phi_sp, theta_sp, r_sp] through that loop (chain rule: the torques of
    :func:`attitude_loop_map` substituted into Eq. (3)'s Jacobian). ``rotor_lag_s`` > 0 adds
    the rotor states (see LinearModel): dw/dt = (Cx x + Cu u - w) / rotor_lag_s, the 12 states
    driven by w instead of by the command; ``attitude_loop.rate_i`` not all 0 the rate
    integrators, di/dt = rate_i (rate setpoint - rate), J i more torque asked of the rotors."""
    x0, u0 = hover_point(p, yaw)
    A0, B0 = jacobian(x0, u0, p)
    Ac, Bc = A0, B0
    Cx, Cu = np.zeros((NW, NX)), np.eye(NW)
    if attitude_loop is not None:
        Kx, Ku = attitude_loop_map(p, attitude_loop)
        Bt = B0[:, 1:4]
        Ac = A0 + Bt @ Kx
        Bc = np.hstack([B0[:, :1], Bt @ Ku])
        Cx[1:] = Kx
        Cu[1:, 1:] = Ku
    A, B, E = discretize(Ac, Bc, E_CONT, ts)
    ri = tuple(attitude_loop.rate_i) if attitude_loop is not None else (0.0,) * NI
    nw = NW if rotor_lag_s > 0 else 0
    ni = NI if any(ri) else 0
    if not (nw or ni):
        return LinearModel(Ac, Bc, E_CONT.copy(), A, B, E, ts, yaw, u0)
    n = NX + nw + ni
    Ab, Bb = np.zeros((n, n)), np.zeros((n, NU))
    J = np.array([p.Ixx, p.Iyy, p.Izz])
    I0 = NX + nw  # the integrators' first row
    if nw:
        # the 12 states driven by w, which follows the command to first order
        W = slice(NX, NX + NW)
        Ab[:NX, :NX] = A0
        Ab[:NX, W] = B0
        Ab[W, :NX] = Cx / rotor_lag_s
        Ab[W, W] = -np.eye(NW) / rotor_lag_s
        Bb[W] = Cu / rotor_lag_s
        if ni:  # the rotors are asked for J i more torque
            Ab[NX + 1:NX + NW, I0:] = np.diag(J) / rotor_lag_s
    else:
        # rotors that follow at once: the attitude-loop model, plus J i of torque
        Ab[:NX, :NX] = Ac
        Bb[:NX] = Bc
        Ab[:NX, I0:] = B0[:, 1:4] @ np.diag(J)
    if ni:
        # i' = rate_i (rate setpoint - rate): the rate setpoint the attitude P's (roll, pitch)
        # or the input itself (yaw), as attitude_loop_rate_error
        kr, kp, _ = attitude_loop.attitude_p
        for a in range(NI):
            Ab[I0 + a, 6 + a] = -ri[a]
        Ab[I0, 9], Bb[I0, 1] = -ri[0] * kr, ri[0] * kr
        Ab[I0 + 1, 10], Bb[I0 + 1, 2] = -ri[1] * kp, ri[1] * kp
        Bb[I0 + 2, 3] = ri[2]
    Eb = np.zeros((n, ND))
    Eb[:NX] = E_CONT
    Aa, Ba, Ea = discretize(Ab, Bb, Eb, ts)
    return LinearModel(Ac, Bc, E_CONT.copy(), A, B, E, ts, yaw, u0, Aa, Ba, Ea, Cx, Cu,
                       nw, ni)


def rk4_step(x: np.ndarray, u: np.ndarray, p: Params, d: np.ndarray | None, dt: float) -> np.ndarray:
    k1 = dynamics(x, u, p, d)
    k2 = dynamics(x + 0.5 * dt * k1, u, p, d)
    k3 = dynamics(x + 0.5 * dt * k2, u, p, d)
    k4 = dynamics(x + dt * k3, u, p, d)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
