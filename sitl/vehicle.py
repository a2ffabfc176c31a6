"""The simulated autopilot: plant + controllers + PX4-like modes, arming, offboard and failsafe.

This module is transport-free: :class:`Vehicle` takes decoded setpoints and commands and
returns results; :mod:`sitl.server` moves them over MAVLink. All times are sim time.

PX4 modes (custom_mode = main << 16 | sub << 24, as in PX4's px4_custom_mode.h; names and ids
from the one table, :mod:`roam_mav.modes`):
  POSCTL 3, ALTCTL 2 (flown like POSCTL), OFFBOARD 6, AUTO 4 with sub-modes TAKEOFF 2,
  LOITER 3 ("Hold"), LAND 6. Other PX4 modes are refused (DENIED): there is no RC to fly them.

Simplifications with respect to PX4, all documented in sitl/README.md:
  * Arming in POSCTL, ALTCTL or HOLD climbs to ``autopilot.takeoff_alt_m`` and holds (PX4
    would need stick input); MAV_CMD_NAV_TAKEOFF (22) does the same through AUTO.TAKEOFF and
    then switches to HOLD, as PX4 does.
  * The offboard-loss failsafe stays engaged until the next accepted mode change or disarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from roam_mav import modes
from roam_mav.frames import euler_from_quat
from roam_mav.modes import FlightMode

from .config import SitlConfig
from .control import InnerLoop, PositionLoop
from .plant import Plant

# the modes flown here, from the one table of PX4's modes (roam_mav.modes); the ArduPilot
# face: sitl.arducopter
Mode = FlightMode
FACE = modes.FACES[modes.PX4]
POSCTL = modes.by_name(modes.PX4, "POSCTL")
ALTCTL = modes.by_name(modes.PX4, "ALTCTL")
OFFBOARD = modes.by_name(modes.PX4, "OFFBOARD")
TAKEOFF = modes.by_name(modes.PX4, "AUTO.TAKEOFF")
HOLD = modes.by_name(modes.PX4, "AUTO.LOITER")
LAND = modes.by_name(modes.PX4, "AUTO.LAND")
MODES = {(m.main, m.sub): m for m in FACE.flown}
MAIN_WITHOUT_SUB = (POSCTL.main, ALTCTL.main, OFFBOARD.main)  # a sub-mode given is ignored
POSITION_MODES = (POSCTL, ALTCTL, HOLD)

R = mavlink  # constants
ACCEPTED = R.MAV_RESULT_ACCEPTED
DENIED = R.MAV_RESULT_DENIED
UNSUPPORTED = R.MAV_RESULT_UNSUPPORTED
FAILED = R.MAV_RESULT_FAILED
TEMPORARILY_REJECTED = R.MAV_RESULT_TEMPORARILY_REJECTED

TYPE_IGNORE_ROLL_RATE = R.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE     # 1
TYPE_IGNORE_PITCH_RATE = R.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE   # 2
TYPE_IGNORE_YAW_RATE = R.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE       # 4
TYPE_IGNORE_THRUST = R.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE              # 64
TYPE_IGNORE_ATTITUDE = R.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE            # 128
FORCE_DISARM_MAGIC = 21196


def mode_from_params(main: float, sub: float) -> Mode | None:
    try:
        key = (int(main), int(sub))
    except (ValueError, OverflowError):
        return None
    if key[0] in MAIN_WITHOUT_SUB:
        key = (key[0], 0)
    return MODES.get(key)


class SetpointError(ValueError):
    """A SET_ATTITUDE_TARGET that must not be applied; ``field`` names the offending field."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"SET_ATTITUDE_TARGET.{field}: {message}")


@dataclass
class AttitudeSetpoint:
    q: tuple[float, float, float, float] | None   # NED -> FRD, None: rates mode
    rates: tuple[float, float, float]
    thrust: float
    t: float


def validate_attitude_target(type_mask: int, q, rates, thrust) -> tuple:
    """Check a SET_ATTITUDE_TARGET's fields; returns (q or None, rates, thrust or None)."""
    ign_att = bool(type_mask & TYPE_IGNORE_ATTITUDE)
    ign_thr = bool(type_mask & TYPE_IGNORE_THRUST)
    ign_rate = (bool(type_mask & TYPE_IGNORE_ROLL_RATE), bool(type_mask & TYPE_IGNORE_PITCH_RATE),
                bool(type_mask & TYPE_IGNORE_YAW_RATE))
    qv = None
    if not ign_att:
        if len(q) != 4 or not all(math.isfinite(c) for c in q):
            raise SetpointError("q", f"not finite: {tuple(q)}")
        n = math.sqrt(sum(c * c for c in q))
        if abs(n - 1.0) > 1e-3:
            raise SetpointError("q", f"not a unit quaternion (norm {n:.6g})")
        qv = tuple(c / n for c in q)
    rv = [0.0, 0.0, 0.0]
    for i, name in enumerate(("body_roll_rate", "body_pitch_rate", "body_yaw_rate")):
        if not ign_rate[i]:
            if not math.isfinite(rates[i]):
                raise SetpointError(name, f"not finite: {rates[i]}")
            if abs(rates[i]) > 50.0:
                raise SetpointError(name, f"{rates[i]} rad/s is out of range (|rate| <= 50)")
            rv[i] = float(rates[i])
    tv = None
    if not ign_thr:
        if not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
            raise SetpointError("thrust", f"{thrust} is outside 0..1")
        tv = float(thrust)
    if ign_att and all(ign_rate) and ign_thr:
        raise SetpointError("type_mask", f"{type_mask}: everything ignored, nothing to apply")
    return qv, tuple(rv), tv


class Vehicle:
    """One simulated PX4 multicopter. Call :meth:`advance` to run physics and control."""

    # events waiting to go out as STATUSTEXT; the server drains them at once, in-process users
    # (QuadrotorEnv, the bench) never do, so only the newest are kept
    MAX_EVENTS = 100
    face = FACE
    land_mode = LAND

    def __init__(self, cfg: SitlConfig, seed: int | None = None):
        if cfg.autopilot.kind != self.face.kind:
            raise ValueError(f"autopilot.kind {cfg.autopilot.kind!r}: this is the {self.face.kind} "
                             "vehicle (sitl.vehicle.make_vehicle picks the face)")
        self.cfg = cfg
        self.plant = Plant(cfg, seed)
        self.inner = InnerLoop(cfg, self.plant.frame)
        self.pos = PositionLoop(cfg)
        self.dt_us = int(round(1e6 / cfg.timing.physics_rate_hz))
        self.events: list[tuple[int, str]] = []
        self.counters = {"setpoints_accepted": 0, "setpoints_rejected": 0, "foreign_messages": 0,
                         "commands": 0, "failsafes": 0, "bad_data": 0,
                         # lockstep (sitl.server): answers to a period already answered, and
                         # periods that passed on the timeout without a setpoint
                         "setpoints_same_period": 0, "lockstep_timeouts": 0}
        self.last_reject: str = ""
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self, seed: int | None = None, pos_ned=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        self.plant.reset(pos_ned=pos_ned, yaw_rad=yaw_rad, seed=seed)
        s = self.plant.seed
        self.noise_rng = np.random.default_rng([s, 2])
        self.inner.reset()
        self.pos.reset()
        self.armed = False
        self.mode: Mode = self.face.boot
        self.failsafe = False
        self.sp: AttitudeSetpoint | None = None
        self.stream_start: float | None = None
        self.last_sp_t: float | None = None
        self.pos_sp = list(self.plant.p)
        self.yaw_sp = yaw_rad
        self.takeoff_target: float | None = None
        self.has_flown = False
        self.armed_at = 0.0
        self.landed_since: float | None = 0.0
        self.att_sp_q = self.plant.q
        self.att_sp_thrust = 0.0
        # when the attitude setpoint flown was set, as PX4 stamps ATTITUDE_TARGET (the
        # vehicle_attitude_setpoint's timestamp): an offboard setpoint's arrival, else the
        # inner loop's last step (the position loop publishes one at each)
        self.att_sp_t = 0.0
        self.rotor_cmd = [0.0] * 4
        self.home_ned = tuple(self.plant.p)
        self._meas = None

    @property
    def t(self) -> float:
        return self.plant.t

    @property
    def t_us(self) -> int:
        return self.plant.t_us

    def event(self, severity: int, text: str) -> None:
        if len(self.events) >= self.MAX_EVENTS:
            del self.events[0]
        self.events.append((severity, text[:50]))

    # ------------------------------------------------------------------ offboard stream
    def stream_ok(self, now: float | None = None) -> bool:
        """A setpoint stream above offboard_min_rate_hz for more than offboard_min_stream_s."""
        now = self.t if now is None else now
        a = self.cfg.autopilot
        if self.last_sp_t is None or self.stream_start is None:
            return False
        gap = 1.0 / a.offboard_min_rate_hz
        return (now - self.last_sp_t) < gap and (self.last_sp_t - self.stream_start) > a.offboard_min_stream_s

    def set_attitude_target(self, type_mask: int, q, rates, thrust) -> bool:
        """Apply a decoded SET_ATTITUDE_TARGET (already addressed to us). False: rejected."""
        try:
            qv, rv, tv = validate_attitude_target(type_mask, q, rates, thrust)
        except SetpointError as e:
            self.counters["setpoints_rejected"] += 1
            self.last_reject = str(e)
            return False
        now = self.t
        gap = 1.0 / self.cfg.autopilot.offboard_min_rate_hz
        if self.last_sp_t is None or now - self.last_sp_t >= gap:
            self.stream_start = now
        self.last_sp_t = now
        prev = self.sp
        if qv is None and prev is not None and (type_mask & 7) == 7:
            qv = prev.q  # thrust-only update keeps the previous attitude
        if tv is None:
            tv = prev.thrust if prev is not None else 0.0
        self.sp = AttitudeSetpoint(q=qv, rates=rv, thrust=tv, t=now)
        self.counters["setpoints_accepted"] += 1
        return True

    # ------------------------------------------------------------------ commands
    def set_mode(self, mode: Mode, reason: str = "") -> None:
        if mode != self.mode:
            self.event(R.MAV_SEVERITY_INFO, f"Mode {mode.name}{(' (' + reason + ')') if reason else ''}")
        self.mode = mode
        p = self.plant
        if mode in POSITION_MODES or mode is LAND:
            if self.takeoff_target is None:
                self.pos_sp = list(p.p)  # hold where it is
            self.yaw_sp = p.euler()[2]
        if mode is TAKEOFF and self.armed:
            self._start_takeoff(None)
        kick = self.cfg.faults.offboard_entry_velocity_ned_m_s
        if mode is OFFBOARD and any(kick) and not getattr(self, "_kicked", False):
            # faults: engaged in motion, once: the velocity held (as a pilot's stick would)
            # until the companion's first control setpoint after the switch (told from its
            # constant neutral stream by a thrust that differs), so it engages at that speed
            self._kicked = True
            self._kick_hold = [float(c) for c in kick]
            self._kick_thrust = None if self.sp is None else self.sp.thrust

    def _start_takeoff(self, alt_m: float | None) -> None:
        p = self.plant
        h = self.cfg.autopilot.takeoff_alt_m if alt_m is None else alt_m
        self.takeoff_target = self.home_ned[2] - h
        self.pos_sp = [p.p[0], p.p[1], self.takeoff_target]
        self.yaw_sp = p.euler()[2]
        self.pos.reset()

    def armable(self) -> bool:
        """Would an arm command be accepted now (the pre-arm check of SYS_STATUS)?"""
        return not self.armed and self.mode is not LAND and (self.mode is not OFFBOARD or self.stream_ok())

    def command_arm(self, arm: float, force: float) -> int:
        if arm == 1.0:
            if self.armed:
                return ACCEPTED
            if self.mode is LAND:
                self.event(R.MAV_SEVERITY_CRITICAL, "Arming denied: LAND mode")
                return DENIED
            if self.mode is OFFBOARD and not self.stream_ok():
                self.event(R.MAV_SEVERITY_CRITICAL, "Arming denied: no offboard signal")
                return DENIED
            self.armed = True
            self.armed_at = self.t
            self.has_flown = False
            self.failsafe = False
            self.inner.reset()
            self.event(R.MAV_SEVERITY_INFO, "Armed by external command")
            if self.mode in POSITION_MODES or self.mode is TAKEOFF:
                self._start_takeoff(None)
            return ACCEPTED
        if arm == 0.0:
            if not self.armed:
                return ACCEPTED
            forced = math.isfinite(force) and int(force) == FORCE_DISARM_MAGIC
            if not self.plant.on_ground and not forced:
                self.event(R.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
                return DENIED
            self.disarm("external command")
            return ACCEPTED
        return DENIED

    def disarm(self, why: str) -> None:
        self.armed = False
        self.failsafe = False
        self.takeoff_target = None
        self.event(R.MAV_SEVERITY_INFO, f"Disarmed by {why}")

    def command_set_mode(self, base_mode: float, main: float, sub: float) -> int:
        if not (math.isfinite(base_mode) and int(base_mode) & R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            self.event(R.MAV_SEVERITY_WARNING, "Mode change denied: param1 lacks custom-mode flag")
            return DENIED
        if not (math.isfinite(main) and math.isfinite(sub)):
            return DENIED
        mode = mode_from_params(main, sub)
        if mode is None:
            self.event(R.MAV_SEVERITY_WARNING, f"Mode {int(main)}/{int(sub)} not available in SITL")
            return DENIED
        if mode is OFFBOARD and not self.stream_ok():
            # PX4's commander answers a refused transition TEMPORARILY_REJECTED: the switch may
            # succeed once the setpoint stream is there
            self.event(R.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return TEMPORARILY_REJECTED
        if mode is TAKEOFF and not self.armed:
            self.takeoff_target = None
        self.failsafe = False
        self.set_mode(mode)
        return ACCEPTED

    def command_takeoff(self, alt_amsl: float) -> int:
        if not self.armed:
            self.event(R.MAV_SEVERITY_CRITICAL, "Takeoff denied: disarmed")
            return DENIED
        a = self.cfg.autopilot
        h = (alt_amsl - a.home_alt_m) if math.isfinite(alt_amsl) else a.takeoff_alt_m
        if h > 100.0:
            self.event(R.MAV_SEVERITY_CRITICAL, f"Takeoff denied: height {h:.1f} m")
            return DENIED
        if h < a.takeoff_alt_m:
            # PX4's navigator (takeoff.cpp): a takeoff below MIS_TAKEOFF_ALT is raised to it
            self.event(R.MAV_SEVERITY_CRITICAL, f"Using minimum takeoff altitude: {a.takeoff_alt_m:.2f} m")
            h = a.takeoff_alt_m
        self.failsafe = False
        self.set_mode(TAKEOFF)
        self._start_takeoff(h)
        return ACCEPTED

    def command_land(self) -> int:
        self.failsafe = False
        self.takeoff_target = None
        self.set_mode(LAND)
        return ACCEPTED

    # ------------------------------------------------------------------ control and physics
    def _failsafe_check(self) -> None:
        a = self.cfg.autopilot
        if (self.mode is OFFBOARD and self.armed and
                (self.last_sp_t is None or self.t - self.last_sp_t > a.offboard_loss_timeout_s)):
            self.counters["failsafes"] += 1
            action = HOLD if a.offboard_loss_action == "hold" else LAND
            self.event(R.MAV_SEVERITY_CRITICAL, "Failsafe: offboard lost, "
                       + ("holding position" if action is HOLD else "landing"))
            self.takeoff_target = None
            self.set_mode(action, "failsafe")
            self.failsafe = True

    def _control(self, dt: float) -> list[float]:
        p = self.plant
        if not self.armed:
            self.inner.reset()
            self.att_sp_q, self.att_sp_thrust, self.att_sp_t = p.q, 0.0, self.t
            return [0.0, 0.0, 0.0, 0.0]
        landed = p.on_ground
        if self.mode is OFFBOARD and self.sp is not None:
            sp = self.sp
            self.att_sp_thrust, self.att_sp_t = sp.thrust, sp.t
            if sp.q is not None:
                self.att_sp_q = sp.q
                return self.inner.update(dt, p.q, p.w, sp.thrust, q_sp=sp.q, landed=landed)
            self.att_sp_q = p.q
            return self.inner.update(dt, p.q, p.w, sp.thrust, rates_sp=sp.rates, landed=landed)
        return self._position_control(dt, landed, self.mode is LAND)

    def _position_control(self, dt: float, landed: bool, landing: bool) -> list[float]:
        """The autopilot's own position loop onto ``pos_sp`` (descending at the land speed
        when ``landing``, the thrust cut on touchdown) through the inner loop; both faces."""
        p = self.plant
        vz = self.cfg.position_loop.land_speed_m_s if landing else None
        q_sp, thr = self.pos.update(dt, p.p, p.v, self.pos_sp, self.yaw_sp, vz_sp=vz, landed=landed)
        if landed and landing:
            thr = 0.0
        self.att_sp_q, self.att_sp_thrust, self.att_sp_t = q_sp, thr, self.t
        return self.inner.update(dt, p.q, p.w, thr, q_sp=q_sp, landed=landed)

    def _housekeeping(self) -> None:
        p = self.plant
        if not p.on_ground:
            self.has_flown = True
            self.landed_since = None
        elif self.landed_since is None:
            self.landed_since = self.t
        if self.takeoff_target is not None and abs(p.p[2] - self.takeoff_target) < 0.15:
            target = self.takeoff_target
            self.takeoff_target = None
            if self.mode is TAKEOFF:
                self.set_mode(HOLD, "takeoff complete")
                self.pos_sp[2] = target  # hold at the takeoff height, not where it was reached
        if (self.armed and p.on_ground and self.landed_since is not None
                and (self.has_flown or self.mode is self.land_mode)
                and self.t - self.landed_since >= self.cfg.autopilot.auto_disarm_s):
            self.disarm("auto disarm on land")
        pre = self.cfg.autopilot.disarm_preflight_s
        if self.armed and not self.has_flown and pre > 0 and self.t - self.armed_at >= pre:
            self.disarm("auto disarm: no takeoff")

    def step(self) -> None:
        """One physics step (1 / physics_rate_hz) with the inner loop."""
        dt = self.dt_us * 1e-6
        self._failsafe_check()
        self.rotor_cmd = self._control(dt)
        self.plant.step(dt, self.rotor_cmd)
        hold = getattr(self, "_kick_hold", None)
        if hold is not None:  # faults.offboard_entry_velocity_ned_m_s
            if self.mode is OFFBOARD and (self.sp is None or self._kick_thrust is None
                                          or abs(self.sp.thrust - self._kick_thrust) < 1e-6):
                self.plant.v = list(hold)
            else:
                self._kick_hold = None
        self._housekeeping()

    def advance(self, duration_s: float) -> None:
        n = max(1, int(round(duration_s * 1e6 / self.dt_us)))
        for _ in range(n):
            self.step()

    # ------------------------------------------------------------------ observation
    def measured(self) -> dict:
        """The published state (with the configured sensor noise), NED/FRD.

        One noise draw per sim instant: every message sent at the same time shows the same
        measured state."""
        if self._meas is not None and self._meas[0] == self.plant.t_us:
            return self._meas[1]
        out = self._measure()
        self._meas = (self.plant.t_us, out)
        return out

    def _measure(self) -> dict:
        p = self.plant
        sc = self.cfg.sensors
        pos, vel, rates = list(p.p), list(p.v), list(p.w)
        rpy = list(euler_from_quat(p.q))
        q = p.q
        if sc.position_std_m or sc.velocity_std_m_s or sc.attitude_std_rad or sc.rate_std_rad_s:
            n = self.noise_rng.standard_normal(12)
            pos = [pos[i] + sc.position_std_m * n[i] for i in range(3)]
            vel = [vel[i] + sc.velocity_std_m_s * n[3 + i] for i in range(3)]
            rpy = [rpy[i] + sc.attitude_std_rad * n[6 + i] for i in range(3)]
            rates = [rates[i] + sc.rate_std_rad_s * n[9 + i] for i in range(3)]
            from roam_mav.frames import quat_from_euler
            q = quat_from_euler(*rpy)
        return {"pos": pos, "vel": vel, "rates": rates, "rpy": rpy, "q": q, "acc": list(p.accel_ned)}

    def landed_state(self) -> int:
        p = self.plant
        if p.on_ground:
            return R.MAV_LANDED_STATE_ON_GROUND
        if self.mode is self.land_mode:
            return R.MAV_LANDED_STATE_LANDING
        if self.takeoff_target is not None:
            return R.MAV_LANDED_STATE_TAKEOFF
        return R.MAV_LANDED_STATE_IN_AIR

    def base_mode(self) -> int:
        b = R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode in (POSCTL, ALTCTL):
            b |= R.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | R.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.mode is POSCTL:
                b |= R.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.mode is OFFBOARD:
            b |= R.MAV_MODE_FLAG_STABILIZE_ENABLED | R.MAV_MODE_FLAG_GUIDED_ENABLED
        else:
            b |= (R.MAV_MODE_FLAG_STABILIZE_ENABLED | R.MAV_MODE_FLAG_GUIDED_ENABLED
                  | R.MAV_MODE_FLAG_AUTO_ENABLED)
        if self.armed:
            b |= R.MAV_MODE_FLAG_SAFETY_ARMED
        return b

    def system_status(self) -> int:
        if self.failsafe:
            return R.MAV_STATE_CRITICAL
        return R.MAV_STATE_ACTIVE if self.armed else R.MAV_STATE_STANDBY


def make_vehicle(cfg: SitlConfig, seed: int | None = None) -> Vehicle:
    """The vehicle of the face ``cfg.autopilot.kind``: PX4's (:class:`Vehicle`) or ArduPilot
    Copter's (:class:`sitl.arducopter.ArduCopter`)."""
    if cfg.autopilot.kind == modes.ARDUPILOT:
        from .arducopter import ArduCopter
        return ArduCopter(cfg, seed)
    return Vehicle(cfg, seed)
