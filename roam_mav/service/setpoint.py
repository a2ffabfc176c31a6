"""From the controller's output to a SET_ATTITUDE_TARGET: attitude, body rates, thrust.

* Attitude and body rates (``mpc.input_model = "attitude"``, the only input the service flies):
  roll and pitch are the MPC's input itself; yaw = measured yaw + r_sp /
  attitude_loop.attitude_p[2], so that the autopilot's yaw P gives the yaw rate the MPC chose;
  the rates (feed-forward) are the rate at which the plan moves the roll and pitch setpoints,
  and r_sp. Converted by :mod:`roam_mav.frames`.
* Thrust: the MPC's total thrust T (N) through the configured thrust model,
  linear ``T / thrust_max_n`` (what the PX4-like SITL does: normalized 1.0 = thrust_max_n) or
  hover ``hover_throttle * T / (m g)`` (a vehicle with a known hover throttle); with the online
  hover-thrust estimate (``hover_thrust.enabled``, :mod:`roam_mav.service.hover`) either
  becomes ``h_est * T / (m g)``.
* Clamps: the tilt of the attitude (roll and pitch scaled down together), each body rate, the
  normalized thrust. Anything non-finite raises :class:`NonFiniteSetpoint`: it is never sent.

type_mask (SET_ATTITUDE_TARGET bits; set = ignore): 1/2/4 body roll/pitch/yaw rate, 64 thrust,
128 attitude. We send 0 (attitude + rates + thrust), or 1|2|4 = 7 with ``send_rates = false``.
ArduPilot rejects partial rate sets, so the three rate bits always go together; bit 64 is
never set (ArduPilot rejects it, and thrust is the point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as _m

from .. import frames
from .config import SetpointConfig

IGNORE_RATES = (_m.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | _m.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | _m.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)  # 1 | 2 | 4


class NonFiniteSetpoint(ValueError):
    """A setpoint value is NaN or infinite; carries the offending values."""


@dataclass
class Setpoint:
    q: tuple[float, float, float, float]     # w, x, y, z; LOCAL_NED -> BODY_FRD
    rates_frd: tuple[float, float, float]    # rad/s
    thrust: float                            # normalized 0..1
    type_mask: int
    clamped: bool = False                    # a limit was hit


class ThrustModel:
    """Newtons -> normalized thrust, a scale either way: ``hover_norm`` (the normalized thrust
    of ``hover_thrust_n``) is the configured one until :meth:`set_hover_norm` gives another (the
    online estimate, ``roam_mav.service.hover``)."""

    def __init__(self, cfg: SetpointConfig, thrust_max_n: float, hover_thrust_n: float):
        self.kind = cfg.thrust_model
        self.hover_thrust_n = hover_thrust_n
        self.scale = (1.0 / thrust_max_n if self.kind == "linear"
                      else cfg.hover_throttle / hover_thrust_n)
        self.hover_norm_configured = hover_thrust_n * self.scale
        self.hover_norm = self.hover_norm_configured

    def set_hover_norm(self, h: float) -> None:
        """The normalized thrust that hovers is ``h`` now (a finite value in 0..1, else the
        configured one: the map never makes a NaN)."""
        if not (math.isfinite(h) and 0.0 < h <= 1.0):
            h = self.hover_norm_configured
        self.hover_norm = h
        self.scale = h / self.hover_thrust_n

    def rebase(self, h: float) -> None:
        """The configured hover thrust is ``h`` from now on (the autopilot's own, ArduPilot
        MOT_THST_HOVER: the fallback of :meth:`set_hover_norm` too); a value outside 0..1 or
        not finite is refused (ValueError)."""
        if not (math.isfinite(h) and 0.0 < h <= 1.0):
            raise ValueError(f"hover thrust {h} is not a normalized thrust in (0, 1]")
        self.hover_norm_configured = h
        self.set_hover_norm(h)

    def normalized(self, thrust_n: float) -> float:
        return thrust_n * self.scale


class SetpointBuilder:
    def __init__(self, cfg: SetpointConfig, thrust_max_n: float, hover_thrust_n: float):
        self.cfg = cfg
        self.thrust = ThrustModel(cfg, thrust_max_n, hover_thrust_n)
        self.tilt_max = math.radians(cfg.tilt_max_deg)
        self.rate_max = tuple(cfg.rate_max_rad_s)
        self.type_mask = 0 if cfg.send_rates else IGNORE_RATES

    def clamp_attitude(self, roll: float, pitch: float) -> tuple[float, float, bool]:
        tilt = frames.tilt_of(roll, pitch)
        if tilt <= self.tilt_max:
            return roll, pitch, False
        # scale both angles by the same factor until the tilt fits (bisection: monotone in s)
        lo, hi = 0.0, 1.0
        for _ in range(30):
            s = 0.5 * (lo + hi)
            if frames.tilt_of(roll * s, pitch * s) > self.tilt_max:
                hi = s
            else:
                lo = s
        return roll * lo, pitch * lo, True

    def build_target(self, target) -> Setpoint:
        """The SET_ATTITUDE_TARGET fields for a ``roam_mav.inputs.AttitudeTarget`` (ENU/FLU),
        within the clamps."""
        return self.build_from(target.roll, target.pitch, target.yaw, target.p, target.q,
                               target.r, target.thrust_n)

    def build_from(self, roll: float, pitch: float, yaw: float, p: float, q: float, r: float,
                   thrust_n: float) -> Setpoint:
        """Euler angles and body rates (ENU/FLU, rad and rad/s) and total thrust (N)."""
        vals = (roll, pitch, yaw, p, q, r, float(thrust_n))
        if not all(math.isfinite(v) for v in vals):
            raise NonFiniteSetpoint(f"non-finite setpoint (roll, pitch, yaw, p, q, r, T) = {vals}")
        roll, pitch, clamped = self.clamp_attitude(roll, pitch)
        rates = []
        for v, lim in zip((p, q, r), self.rate_max, strict=True):
            if abs(v) > lim:
                clamped = True
                v = math.copysign(lim, v)
            rates.append(v)
        t = self.thrust.normalized(float(thrust_n))
        if t < self.cfg.thrust_min or t > self.cfg.thrust_max:
            clamped = True
            t = min(max(t, self.cfg.thrust_min), self.cfg.thrust_max)
        quat, rates_frd = frames.attitude_setpoint_to_ned(roll, pitch, yaw, *rates)
        return Setpoint(quat, rates_frd, t, self.type_mask, clamped)

    def neutral(self, yaw_enu: float) -> Setpoint:
        """Level attitude at the given yaw, zero rates, hover thrust: what we stream while not
        engaged (PX4 ignores it outside OFFBOARD; it holds the vehicle roughly if applied)."""
        quat, rates = frames.attitude_setpoint_to_ned(0.0, 0.0, yaw_enu, 0.0, 0.0, 0.0)
        t = min(max(self.thrust.hover_norm, self.cfg.thrust_min), self.cfg.thrust_max)
        return Setpoint(quat, rates, t, self.type_mask, False)
