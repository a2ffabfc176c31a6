"""From the controller's output to the autopilot's setpoint, without sockets: the service's
bridge (issue 11, deliverable 2: the transport-free core).

    bridge = SetpointBridge(cfg, scfg.setpoint, ctrl)    # checks the config's fit at once
    sp = bridge.setpoint(out.solution.U, out.x_start)     # -> setpoint.Setpoint (MAVLink's)
    bridge.neutral(yaw_enu)                               # level, hover thrust (priming)

The controller must be an attitude-input preset (``mpc.input_model = "attitude"``): the plan's
first input is the setpoint (``roam_mav.inputs.AttitudeInput.setpoint``), within the setpoint
clamps, which must hold every input the MPC may plan (checked here: a clamp that cuts the plan
flies otherwise than the model and the observer assume).

A torque preset is refused. The torque bridge that flew one (the attitude and rates of the
MPC's own prediction ``lead_steps`` ahead, stepping from that prediction instead of the measured
attitude) went in issue 11: over UDP against roam-sitl it tracked the paper's path to 0.029 m
in 30 s where the attitude preset tracks to 0.0046 m (service_demo, 2026-12-16); it flew away
(1.4 m/s off the path) when its QP bins were built while priming, for a cause never found; and
the attitude input does all it did. A torque plant flies the torque preset in process
(``roam_mav.sim``).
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
        kind = ctrl.input_model.kind
        if kind != "attitude":
            raise ConfigError("controller_preset", f"its MPC takes {kind} inputs "
                              f"(mpc.input_model = \"{kind}\"): the service flies the "
                              "autopilot's attitude loop, which needs an attitude-input preset "
                              "(mpc.input_model = \"attitude\", e.g. controller_preset = "
                              "\"attitude\")", src)
        self.thrust_max_n = spc.thrust_max_n or cfg.vehicle.thrust_max_n
        self.builder = SetpointBuilder(spc, self.thrust_max_n, cfg.vehicle.hover_thrust_n)
        check_bounds_against_clamps(cfg, spc, self.thrust_max_n, src)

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

    def setpoint(self, U: np.ndarray, xs: np.ndarray) -> Setpoint:
        """The SET_ATTITUDE_TARGET for the plan ``U`` ([T, phi_sp, theta_sp, r_sp] deviations
        from trim, the first period's first) from the state ``xs`` (the state when it takes
        effect)."""
        ctrl = self.ctrl
        return self.builder.build_target(ctrl.input_model.setpoint(U, ctrl.trim[0], xs[11]))
