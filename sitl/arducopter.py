"""ArduPilot Copter's face on the same plant, inner loop and position loop as the PX4 face
(``autopilot.kind = "ardupilot"``, ``roam-sitl --autopilot ardupilot``). Transport-free, as
:mod:`sitl.vehicle`; the modes, ids and what else differs between the faces:
:data:`roam_mav.modes.FACES`.

Modes (custom_mode = the mode number): it boots in STABILIZE 0 (not flown: without RC it
stays on the ground, and a switch to it is refused) and flies GUIDED 4, GUIDED_NOGPS 20,
LOITER 5, BRAKE 17 (the hold the service asks for) and LAND 9. Any other number is refused
with MAV_RESULT_FAILED and a STATUSTEXT worded as ArduPilot's ("No such mode 99", "Mode change
to RTL failed: not in SITL").

* Arming: in STABILIZE, GUIDED, GUIDED_NOGPS or LOITER ("Arm: Mode not armable" otherwise);
  armed on the ground the motors idle until a takeoff (ArduPilot's GUIDED waits for
  MAV_CMD_NAV_TAKEOFF, LOITER for the throttle stick there is none of here).
* MAV_CMD_NAV_TAKEOFF: armed, landed and in GUIDED only; param7 is the height above home in
  metres (COMMAND_LONG, as ArduPilot reads it); it climbs there and holds in GUIDED.
* SET_ATTITUDE_TARGET, as ArduPilot's GCS_MAVLINK_Copter reads it: acted on in GUIDED and
  GUIDED_NOGPS only (else ignored, silently); ignored when the thrust is ignored (bit 64), the
  quaternion is not unit within 1e-3, or some but not all body rates are ignored. The body
  rates are feed-forward added to the attitude P's rate setpoint; with the attitude ignored
  they are flown as rates. ``thrust`` (clipped to 0..1) is thrust when GUID_OPTIONS bit 3 (8)
  is set, else a climb rate: (thrust - 0.5) * 2 * PILOT_SPEED_UP above 0.5, * PILOT_SPEED_DN
  below (0.5 holds the altitude). A target in GUIDED switches it to GUIDED's angle control
  (a takeoff under way is abandoned), as ArduPilot does.
* Entering GUIDED_NOGPS (and GUIDED's angle control) holds level at the current yaw and the
  current altitude; without a new target for GUID_TIMEOUT (3 s) it levels and holds the
  altitude (it drifts with the air), until the next target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from roam_mav import modes
from roam_mav.frames import quat_from_euler

from .config import SitlConfig
from .vehicle import ACCEPTED, DENIED, TYPE_IGNORE_ATTITUDE, TYPE_IGNORE_THRUST, R, SetpointError, Vehicle
from .vehicle import TYPE_IGNORE_PITCH_RATE as _PITCH_RATE
from .vehicle import TYPE_IGNORE_ROLL_RATE as _ROLL_RATE
from .vehicle import TYPE_IGNORE_YAW_RATE as _YAW_RATE

FACE = modes.FACES[modes.ARDUPILOT]
_by = lambda name: modes.by_name(modes.ARDUPILOT, name)  # noqa: E731
STABILIZE, GUIDED, GUIDED_NOGPS = _by("STABILIZE"), _by("GUIDED"), _by("GUIDED_NOGPS")
LOITER, BRAKE, LAND = _by("LOITER"), _by("BRAKE"), _by("LAND")
GUIDED_MODES = (GUIDED, GUIDED_NOGPS)           # SET_ATTITUDE_TARGET is acted on in these
ARMABLE = (STABILIZE, GUIDED, GUIDED_NOGPS, LOITER)
FAILED = FACE.refused


@dataclass
class GuidedTarget:
    """An attitude target as GUIDED's angle control holds it."""
    q: tuple[float, float, float, float] | None   # NED -> FRD; None: rates only
    rates: tuple[float, float, float] | None       # FRD feed-forward (None: none given)
    thrust: float                                  # 0..1: thrust, or the climb-rate stick
    is_thrust: bool
    t: float


def validate_guided_target(type_mask: int, q, rates, thrust):
    """Check a SET_ATTITUDE_TARGET as ArduPilot Copter does; (q or None, rates or None,
    thrust 0..1). :class:`sitl.vehicle.SetpointError` names what makes it ignored."""
    if type_mask & TYPE_IGNORE_THRUST:
        raise SetpointError("type_mask", f"{type_mask}: thrust ignored (bit 64), ArduPilot "
                            "needs it")
    qv = None
    if not type_mask & TYPE_IGNORE_ATTITUDE:
        if len(q) != 4 or not all(math.isfinite(c) for c in q):
            raise SetpointError("q", f"not finite: {tuple(q)}")
        n = math.sqrt(sum(c * c for c in q))
        if abs(n - 1.0) > 1e-3:
            raise SetpointError("q", f"not a unit quaternion (norm {n:.6g})")
        qv = tuple(float(c) / n for c in q)
    bits = type_mask & (_ROLL_RATE | _PITCH_RATE | _YAW_RATE)
    rv = None
    if bits == 0:
        for i, name in enumerate(("body_roll_rate", "body_pitch_rate", "body_yaw_rate")):
            if not math.isfinite(rates[i]) or abs(rates[i]) > 50.0:
                raise SetpointError(name, f"{rates[i]} rad/s is not finite or out of range")
        rv = (float(rates[0]), float(rates[1]), float(rates[2]))
    elif bits != 7:
        raise SetpointError("type_mask", f"{type_mask}: some body rates ignored, not all "
                            "(ArduPilot takes all three or none)")
    if not math.isfinite(thrust):
        raise SetpointError("thrust", f"not finite: {thrust}")
    return qv, rv, min(max(float(thrust), 0.0), 1.0)


class ArduCopter(Vehicle):
    """One simulated ArduPilot Copter (see the module's description)."""

    face = FACE
    land_mode = LAND

    def __init__(self, cfg: SitlConfig, seed: int | None = None):
        super().__init__(cfg, seed)
        self.counters["setpoints_ignored"] = 0  # well-formed, outside GUIDED / GUIDED_NOGPS

    def reset(self, seed: int | None = None, pos_ned=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> None:
        super().reset(seed, pos_ned, yaw_rad)
        self.angle = False        # GUIDED's angle control (always in GUIDED_NOGPS)
        self.target: GuidedTarget | None = None
        self.timed_out = False    # GUID_TIMEOUT passed without a target: level, hold altitude
        self.z_target = self.plant.p[2]
        self.vz_i = 0.0
        self.yaw_hold = yaw_rad

    # ------------------------------------------------------------------ setpoints
    def set_attitude_target(self, type_mask: int, q, rates, thrust) -> bool:
        """A decoded SET_ATTITUDE_TARGET. False: malformed, ignored (``last_reject`` says why);
        True: well formed (it moves lockstep time), acted on only in GUIDED / GUIDED_NOGPS."""
        try:
            qv, rv, tv = validate_guided_target(type_mask, q, rates, thrust)
        except SetpointError as e:
            self.counters["setpoints_rejected"] += 1
            self.last_reject = str(e)
            return False
        if self.mode not in GUIDED_MODES:
            self.counters["setpoints_ignored"] += 1
            return True
        if not self.angle:
            self._angle_start()
        use_thrust = bool(self.face.thrust_is_thrust(self.cfg.autopilot.guid_options))
        self.target = GuidedTarget(qv, rv, tv, use_thrust, self.t)
        self.last_sp_t = self.t
        self.timed_out = False
        self.counters["setpoints_accepted"] += 1
        return True

    def _angle_start(self) -> None:
        """GUIDED's angle control starts: level at the current yaw, climb rate 0."""
        p = self.plant
        yaw = p.euler()[2]
        self.angle = True
        self.takeoff_target = None
        self.timed_out = False
        self.target = GuidedTarget(quat_from_euler(0.0, 0.0, yaw), None, 0.5, False, self.t)
        self.z_target = p.p[2]
        self.vz_i = 0.0
        self.yaw_hold = yaw

    # ------------------------------------------------------------------ commands
    def set_mode(self, mode, reason: str = "") -> None:
        p = self.plant
        self.mode = mode
        self.angle = False
        if mode is not GUIDED:
            self.takeoff_target = None
        self.pos_sp = list(p.p)  # GUIDED, LOITER, BRAKE: hold where it is
        self.yaw_sp = p.euler()[2]
        if mode is GUIDED_NOGPS:
            self._angle_start()

    def armable(self) -> bool:
        return not self.armed and self.mode in ARMABLE

    def command_arm(self, arm: float, force: float) -> int:
        if arm != 1.0:  # disarming: as the PX4 face, a refusal answered FAILED
            res = super().command_arm(arm, force)
            return FAILED if res == DENIED else res
        if self.armed:
            return ACCEPTED
        if self.mode not in ARMABLE:
            self.event(R.MAV_SEVERITY_CRITICAL, "Arm: Mode not armable")
            return FAILED
        self.armed = True
        self.armed_at = self.t
        self.has_flown = False
        self.failsafe = False
        self.inner.reset()
        self.pos.reset()
        self.pos_sp = list(self.plant.p)
        return ACCEPTED

    def command_set_mode(self, base_mode: float, main: float, sub: float) -> int:
        if not (math.isfinite(base_mode) and int(base_mode) & R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                and math.isfinite(main)):
            self.event(R.MAV_SEVERITY_WARNING, "Mode change failed: param1 lacks custom-mode flag")
            return FAILED
        number = int(main)
        mode = modes.lookup(modes.ARDUPILOT, number)
        if mode is None:
            self.event(R.MAV_SEVERITY_WARNING, f"No such mode {number}")
            return FAILED
        if mode not in self.face.flown:
            self.event(R.MAV_SEVERITY_WARNING, f"Mode change to {mode.name} failed: not in SITL")
            return FAILED
        if mode is not self.mode:
            self.failsafe = False
            self.set_mode(mode)
        return ACCEPTED

    def command_takeoff(self, alt_rel: float) -> int:
        why = ("not armed" if not self.armed else
               "not in GUIDED" if self.mode is not GUIDED else
               "already flying" if not self.plant.on_ground else
               "bad height" if not (math.isfinite(alt_rel) and 0.5 <= alt_rel <= 100.0) else "")
        if why:
            self.event(R.MAV_SEVERITY_WARNING, f"Takeoff failed: {why}")
            return FAILED
        self.angle = False
        self._start_takeoff(float(alt_rel))
        return ACCEPTED

    # ------------------------------------------------------------------ control
    def _failsafe_check(self) -> None:
        """GUID_TIMEOUT: no target for that long, the angle control levels and holds."""
        tg = self.target
        if (self.angle and self.armed and not self.timed_out and tg is not None
                and self.t - tg.t > self.cfg.autopilot.guided_timeout_s):
            self.timed_out = True
            self.counters["failsafes"] += 1
            self.z_target = self.plant.p[2]
            self.yaw_hold = self.plant.euler()[2]

    def _climb(self, dt: float, climb_up_m_s: float, landed: bool) -> float:
        """The normalized thrust that flies a climb rate (ArduPilot's position controller on a
        moving altitude target), with the tilt's thrust boost."""
        p, pl, vh = self.plant, self.cfg.position_loop, self.cfg.vehicle
        z = p.p[2]
        self.z_target = min(max(self.z_target - climb_up_m_s * dt, z - 1.0), z + 1.0)
        v_cmd = pl.pos_p[2] * (self.z_target - z) - climb_up_m_s
        v_cmd = min(max(v_cmd, -pl.vel_max_up_m_s), pl.vel_max_down_m_s)
        e = v_cmd - p.v[2]
        if not landed:
            self.vz_i = min(max(self.vz_i + pl.vel_i[2] * e * dt, -4.0), 4.0)
        a = pl.vel_p[2] * e + self.vz_i
        fz = min(vh.mass_kg * (a - vh.gravity_m_s2), -0.1 * vh.mass_kg * vh.gravity_m_s2)
        q = p.q
        cos_tilt = max(1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]), 0.5)
        return vh.thrust_norm(-fz / cos_tilt)

    def _climb_rate(self, stick: float) -> float:
        pl = self.cfg.position_loop
        return (stick - 0.5) * 2.0 * (pl.vel_max_up_m_s if stick >= 0.5 else pl.vel_max_down_m_s)

    def _angle_control(self, dt: float, landed: bool) -> list[float]:
        p = self.plant
        tg = self.target
        if self.timed_out or tg is None:
            q_sp, ff, thr = quat_from_euler(0.0, 0.0, self.yaw_hold), None, self._climb(dt, 0.0, landed)
            t_sp = self.t
        else:
            q_sp, ff, t_sp = tg.q, tg.rates, tg.t
            thr = tg.thrust if tg.is_thrust else self._climb(dt, self._climb_rate(tg.thrust), landed)
        self.att_sp_thrust, self.att_sp_t = thr, t_sp
        if q_sp is None:  # rates only
            self.att_sp_q = p.q
            return self.inner.update(dt, p.q, p.w, thr, rates_sp=ff or (0.0, 0.0, 0.0), landed=landed)
        self.att_sp_q = q_sp
        return self.inner.update(dt, p.q, p.w, thr, q_sp=q_sp, landed=landed, rates_ff=ff)

    def _control(self, dt: float) -> list[float]:
        p = self.plant
        landed = p.on_ground
        if not self.armed or (landed and self.takeoff_target is None and not self.angle
                              and self.mode is not LAND):
            # disarmed, or armed on the ground without a takeoff: the motors idle
            self.inner.reset()
            self.att_sp_q, self.att_sp_thrust, self.att_sp_t = p.q, 0.0, self.t
            return [0.0, 0.0, 0.0, 0.0]
        if self.angle:
            return self._angle_control(dt, landed)
        return self._position_control(dt, landed, self.mode is LAND)

    # ------------------------------------------------------------------ observation
    def base_mode(self) -> int:
        """As ArduPilot Copter: stabilize and manual input always, guided while the horizontal
        position controller is active, armed."""
        b = (R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | R.MAV_MODE_FLAG_STABILIZE_ENABLED
             | R.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if self.mode in (LOITER, BRAKE, LAND) or (self.mode is GUIDED and not self.angle):
            b |= R.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            b |= R.MAV_MODE_FLAG_SAFETY_ARMED
        return b
