"""What the MPC's four inputs are, in one place, chosen once from ``mpc.input_model``:

* ``TorqueInput``: the paper's [T, tau_phi, tau_theta, tau_psi] (N, N m) of Eq. (3);
* ``AttitudeInput``: [T, phi_sp, theta_sp, r_sp] (N, rad, rad, rad/s), an attitude + thrust
  setpoint flown through the autopilot's attitude loop (``mpc.attitude_loop``), what PX4 and
  ArduPilot take from a companion computer.

Each gives its input names and units, the linear model the MPC plans with, the check of the
MPC's bounds against the vehicle (at load, naming both keys), the thrust and torques the
in-process plant's rotors are asked for, and the rotors' lag (as more delay or as states).
``AttitudeInput.setpoint`` turns a plan into the setpoint to send: a library user flying the
controller on another simulator needs only that (README, "The controller as a library").

    im = input_model(cfg.mpc)
    model = im.linearize(params, yaw=0.0)
    target = im.setpoint(out.solution.U, ctrl.trim[0], out.x_start[11])  # AttitudeInput only
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .configio import ConfigError
from .model import (
    LinearModel,
    Params,
    attitude_loop_rate_error,
    attitude_loop_torques,
    linearize,
)


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """An attitude + thrust setpoint, world ENU / body FLU (``frames`` turns it into MAVLink's
    NED/FRD): ZYX Euler angles, body-rate feed-forward and the total thrust."""
    roll: float      # rad
    pitch: float     # rad
    yaw: float       # rad
    p: float         # rad/s, body FLU
    q: float
    r: float
    thrust_n: float  # N


class InputModel:
    kind = ""
    names: tuple[str, ...] = ()
    units: tuple[str, ...] = ()

    def __init__(self, mpc_cfg):
        self.cfg = mpc_cfg
        self.ts = mpc_cfg.ts_s

    @property
    def rotor_lag_s(self) -> float:
        """The rotors' first-order lag (0: they follow at once): what the in-process plant
        flies."""
        return 0.0

    @property
    def lag_as_delay_s(self) -> float:
        """The part of the rotors' lag the controller compensates as more loop delay (0 when
        it is modelled as states, or not at all)."""
        return 0.0

    def linearize(self, params: Params, yaw: float) -> LinearModel:
        raise NotImplementedError

    def plant_wrench(self, x: np.ndarray, u: np.ndarray, params: Params, lo: np.ndarray,
                     hi: np.ndarray, integ: np.ndarray | None = None) -> np.ndarray:
        """The thrust and torques (4,) the in-process plant's rotors are asked for, within the
        vehicle's limits ``lo``..``hi``, for the input ``u`` at the state ``x``; ``integ``: the
        rate integrators' state (``integrate``), where there are any."""
        raise NotImplementedError

    @property
    def rate_i(self) -> tuple[float, float, float]:
        """The modelled rate loop's integral gains (zeros: none)."""
        return (0.0, 0.0, 0.0)

    def integrate(self, integ: np.ndarray, x: np.ndarray, u: np.ndarray, dt: float) -> None:
        """One step ``dt`` of the in-process plant's rate integrators (in place)."""

    def check_bounds(self, vehicle, bounds_on: str, source: str | None = None) -> None:
        """The MPC's bounds against the vehicle's limits: a bound the vehicle cannot give plans
        inputs that are clamped where the model does not expect it."""
        m = self.cfg
        trim = [vehicle.hover_thrust_n, 0.0, 0.0, 0.0] if bounds_on == "deviation" else [0.0] * 4
        lo = [m.u_min[i] + trim[i] for i in range(4)]
        hi = [m.u_max[i] + trim[i] for i in range(4)]
        tol = 1e-9
        what = " (deviation from hover trim)" if bounds_on == "deviation" else ""
        if hi[0] > vehicle.thrust_max_n + tol:
            raise ConfigError("mpc.u_max[0]", f"a thrust bound of {hi[0]:g} N{what} exceeds "
                              f"vehicle.thrust_max_n = {vehicle.thrust_max_n:g} N", source)
        if lo[0] < vehicle.thrust_min_n - tol:
            raise ConfigError("mpc.u_min[0]", f"a thrust bound of {lo[0]:g} N{what} is below "
                              f"vehicle.thrust_min_n = {vehicle.thrust_min_n:g} N", source)
        self._check_rest(vehicle, lo, hi, source)

    def _check_rest(self, vehicle, lo, hi, source) -> None:
        raise NotImplementedError


class TorqueInput(InputModel):
    kind = "torque"
    names = ("T", "tau_phi", "tau_theta", "tau_psi")
    units = ("N", "N m", "N m", "N m")

    def linearize(self, params: Params, yaw: float) -> LinearModel:
        return linearize(params, yaw, self.ts)

    def plant_wrench(self, x, u, params, lo, hi, integ=None):
        return np.clip(u, lo, hi)

    def _check_rest(self, vehicle, lo, hi, source) -> None:
        for i in range(1, 4):
            lim = vehicle.torque_max_n_m[i - 1]
            for key, b in ((f"mpc.u_min[{i}]", lo[i]), (f"mpc.u_max[{i}]", hi[i])):
                if abs(b) > lim + 1e-9:
                    raise ConfigError(key, f"a torque bound of {b:g} N m exceeds "
                                      f"vehicle.torque_max_n_m[{i - 1}] = {lim:g} N m", source)


class AttitudeInput(InputModel):
    kind = "attitude"
    names = ("T", "phi_sp", "theta_sp", "r_sp")
    units = ("N", "rad", "rad", "rad/s")
    TILT_MODEL_MAX_RAD = 1.5  # a roll or pitch setpoint beyond this is no small angle at all

    def __init__(self, mpc_cfg):
        super().__init__(mpc_cfg)
        self.loop = mpc_cfg.attitude_loop
        self.yaw_p = self.loop.attitude_p[2]

    @property
    def rotor_lag_s(self) -> float:
        return self.loop.rotor_lag_s

    @property
    def lag_as_delay_s(self) -> float:
        return self.loop.rotor_lag_s if self.loop.rotor_model == "delay" else 0.0

    def linearize(self, params: Params, yaw: float) -> LinearModel:
        lag = self.loop.rotor_lag_s if self.loop.rotor_model == "state" else 0.0
        return linearize(params, yaw, self.ts, self.loop, lag)

    def plant_wrench(self, x, u, params, lo, hi, integ=None):
        out = np.empty(4)
        out[0] = min(max(u[0], lo[0]), hi[0])
        tau = attitude_loop_torques(x, u, params, self.loop)
        if integ is not None:
            tau += np.array([params.Ixx, params.Iyy, params.Izz]) * integ
        out[1:] = np.clip(tau, lo[1:], hi[1:])
        return out

    @property
    def rate_i(self) -> tuple[float, float, float]:
        return tuple(self.loop.rate_i)

    def integrate(self, integ, x, u, dt):
        integ += dt * np.asarray(self.loop.rate_i) * attitude_loop_rate_error(x, u, self.loop)

    def _check_rest(self, vehicle, lo, hi, source) -> None:
        for i, name in ((1, "roll"), (2, "pitch")):
            for key, b in ((f"mpc.u_min[{i}]", lo[i]), (f"mpc.u_max[{i}]", hi[i])):
                if abs(b) >= self.TILT_MODEL_MAX_RAD:
                    raise ConfigError(key, f"a {name} setpoint bound of {b:g} rad is beyond what "
                                      f"the linear model holds ({self.TILT_MODEL_MAX_RAD} rad)",
                                      source)

    def setpoint(self, U: np.ndarray, thrust_trim_n: float, yaw_now: float) -> AttitudeTarget:
        """The setpoint for a plan ``U`` = [T, phi_sp, theta_sp, r_sp, ...] (deviations from
        trim, the first period's input first): the thrust plus its trim, the attitude, the yaw
        that the autopilot's yaw P turns into r_sp from ``yaw_now`` (the yaw when it takes
        effect: ``ControlOutput.x_start[11]``), and as feed-forward the rate at which the plan
        moves the attitude (what ArduPilot takes the rates for; PX4 ignores them beside an
        attitude) and r_sp."""
        phi, theta, r_sp = float(U[1]), float(U[2]), float(U[3])
        if len(U) >= 8:
            p_ff, q_ff = (float(U[5]) - phi) / self.ts, (float(U[6]) - theta) / self.ts
        else:
            p_ff = q_ff = 0.0
        return AttitudeTarget(phi, theta, float(yaw_now) + r_sp / self.yaw_p, p_ff, q_ff, r_sp,
                              float(U[0]) + float(thrust_trim_n))


def input_model(mpc_cfg) -> InputModel:
    """The input model ``mpc.input_model`` names."""
    kind = mpc_cfg.input_model
    if kind == "torque":
        return TorqueInput(mpc_cfg)
    if kind == "attitude":
        return AttitudeInput(mpc_cfg)
    raise ConfigError("mpc.input_model", f"unknown input model {kind!r} (torque or attitude)")
