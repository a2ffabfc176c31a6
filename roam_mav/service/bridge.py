"""From the controller's output to the autopilot's setpoint, without sockets: the service's
bridge (issue 11, deliverable 2: the transport-free core).

    bridge = SetpointBridge(cfg, scfg.setpoint, ctrl)    # checks the config's fit at once
    sp = bridge.setpoint(out.solution.U, out.x_start, out) # -> setpoint.Setpoint (MAVLink's)
    bridge.neutral(yaw_enu)                               # level, hover thrust (priming)

* An attitude-input preset (``mpc.input_model = "attitude"``): the plan's first input is the
  setpoint (``roam_mav.inputs.AttitudeInput.setpoint``), within the setpoint clamps, which must
  hold every input the MPC may plan (checked here: a clamp that cuts the plan flies otherwise
  than the model and the observer assume).
* A torque preset (the torque bridge, ``setpoint.attitude_state = "model"``): the attitude and
  body rates of the MPC's own prediction ``lead_steps`` ahead, and the model's next state kept
  in ``x_model`` for the service's next step to start from.
"""

from __future__ import annotations

import math

import numpy as np

from .. import frames
from ..configio import ConfigError
from .setpoint import Setpoint, SetpointBuilder


def check_bounds_against_clamps(cfg, spc, thrust_max_n: float, src: str | None) -> None:
    """An attitude preset's MPC bounds against the setpoint clamps: a plan the clamp cuts is
    flown otherwise than the model (and the observer) assume, so the clamps must hold every
    input the MPC may plan."""
    m = cfg.mpc
    trim_t = cfg.vehicle.hover_thrust_n if m.bounds_on == "deviation" else 0.0
    roll = max(abs(m.u_min[1]), abs(m.u_max[1]))
    pitch = max(abs(m.u_min[2]), abs(m.u_max[2]))
    tilt = math.degrees(frames.tilt_of(roll, pitch))
    if tilt > spc.tilt_max_deg + 1e-6:
        raise ConfigError("setpoint.tilt_max_deg", f"{spc.tilt_max_deg:g} deg is under the tilt "
                          f"the MPC may plan ({tilt:.1f} deg: mpc.u_min/u_max roll +-{roll:g}, "
                          f"pitch +-{pitch:g} rad); raise the clamp or lower the MPC's bounds", src)
    lo_n, hi_n = m.u_min[0] + trim_t, m.u_max[0] + trim_t
    lo, hi = lo_n / thrust_max_n, hi_n / thrust_max_n
    if hi > spc.thrust_max + 1e-6 or lo < spc.thrust_min - 1e-6:
        raise ConfigError("setpoint.thrust_max" if hi > spc.thrust_max + 1e-6 else
                          "setpoint.thrust_min",
                          f"the normalized thrust clamp {spc.thrust_min:g}..{spc.thrust_max:g} "
                          f"cuts the thrust the MPC may plan (mpc.u_min/u_max[0] {lo_n:g}..{hi_n:g} "
                          f"N = {lo:.3f}..{hi:.3f} of {thrust_max_n:g} N)", src)


class SetpointBridge:
    def __init__(self, cfg, spc, ctrl, src: str | None = None):
        self.spc = spc
        self.ctrl = ctrl
        self.attitude_input = ctrl.input_model.kind == "attitude"
        if self.attitude_input and (spc.attitude_state != "measured" or spc.lead_steps != 1):
            raise ConfigError("setpoint.attitude_state", "the controller preset's MPC takes an "
                              "attitude setpoint (mpc.input_model = attitude): it steps from the "
                              "measured attitude and sends its input; set attitude_state = "
                              "\"measured\" and lead_steps = 1 (torque presets only)", src)
        if self.attitude_input and spc.mode == "rates":
            raise ConfigError("setpoint.mode", "the controller preset's MPC models the autopilot's "
                              "attitude loop (mpc.input_model = attitude): send attitudes "
                              "(mode = \"attitude\"); rates need a torque preset", src)
        self.thrust_max_n = spc.thrust_max_n or cfg.vehicle.thrust_max_n
        self.builder = SetpointBuilder(spc, self.thrust_max_n, cfg.vehicle.hover_thrust_n)
        if self.attitude_input:
            check_bounds_against_clamps(cfg, spc, self.thrust_max_n, src)
        self.x_model: np.ndarray | None = None  # the torque bridge's model state

    def reset(self) -> None:
        self.x_model = None

    @property
    def hover_norm(self) -> float:
        """The normalized thrust the thrust map gives the model's hover thrust."""
        return self.builder.thrust.hover_norm

    def set_hover_norm(self, h: float) -> None:
        """The thrust map's hover thrust (the online estimate); a bad value: the configured."""
        self.builder.thrust.set_hover_norm(h)

    def rebase_hover(self, h: float) -> None:
        """The thrust map's configured hover thrust is ``h`` (setpoint.ThrustModel.rebase)."""
        self.builder.thrust.rebase(h)

    def neutral(self, yaw_enu: float) -> Setpoint:
        return self.builder.neutral(yaw_enu)

    def setpoint(self, U: np.ndarray, xs: np.ndarray, out=None) -> Setpoint | None:
        """The SET_ATTITUDE_TARGET for the plan ``U`` from the state ``xs`` (the state when it
        takes effect). The torque bridge needs the step's output ``out`` (its model's
        prediction); None without one."""
        ctrl = self.ctrl
        if self.attitude_input:  # U = [T, phi_sp, theta_sp, r_sp] (deviations; trim 0 but T)
            return self.builder.build_target(ctrl.input_model.setpoint(U, ctrl.trim[0], xs[11]))
        if out is None:
            return None
        thrust_n = float(U[0] + ctrl.trim[0])
        prob = out.solution.problem
        x_next = out.predicted_next(xs, 1, U)
        self.x_model = x_next
        lead = self.spc.lead_steps
        x_pred = x_next if lead == 1 else out.predicted_next(xs, min(lead, prob.P), U)
        return self.builder.build(x_pred, thrust_n)
