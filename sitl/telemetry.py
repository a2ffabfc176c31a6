"""Telemetry of the SITL: what PX4 would stream, plus simulation-only ground truth.

Rates are per link and in sim time; SET_MESSAGE_INTERVAL (511) changes them on the link the
command came from. Within one sim instant messages go out in the fixed order of ``STREAMS``
(HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, GPS_RAW_INT, VFR_HUD, ODOMETRY, ATTITUDE_TARGET, HOME_POSITION,
GPS_GLOBAL_ORIGIN, DEBUG_VECT). All timestamps are sim time: time_boot_ms = t_us // 1000,
time_usec = t_us.

Global positions: the local NED origin (where the vehicle boots, home) is at
``autopilot.home_lat_deg/home_lon_deg/home_alt_m`` (GPS_GLOBAL_ORIGIN, the EKF origin), and
every global position is converted by :func:`roam_mav.frames.ned_to_global` (PX4's
projection), the inverse of what the service uses to read global mission items.

Ground truth (SIMULATION ONLY, no real autopilot sends these): DEBUG_VECT "DTRU_LIN" (x, y, z =
the true linear disturbance, world ENU, m/s^2) and "DTRU_ANG" (angular, body FLU, rad/s^2),
time_usec = sim time t, the values d(t) of the disturbance model (zero on the ground, where it
is not applied), at ``telemetry.ground_truth_hz``; names from :mod:`roam_mav.telemetry`.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from roam_mav import telemetry as names
from roam_mav.frames import ned_to_global

from .config import TelemetryConfig

M = mavlink
HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE = 0, 1, 245
ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 30, 31, 32, 33
ODOMETRY, ATTITUDE_TARGET, HOME_POSITION, DEBUG_VECT, AUTOPILOT_VERSION = 331, 83, 242, 250, 148
GPS_RAW_INT, VFR_HUD, GPS_GLOBAL_ORIGIN = 24, 74, 49

# message id -> TelemetryConfig field with its default rate, in sending order
STREAMS = {
    HEARTBEAT: "heartbeat_hz",
    SYS_STATUS: "sys_status_hz",
    EXTENDED_SYS_STATE: "extended_sys_state_hz",
    ATTITUDE: "attitude_hz",
    ATTITUDE_QUATERNION: "attitude_quaternion_hz",
    LOCAL_POSITION_NED: "local_position_ned_hz",
    GLOBAL_POSITION_INT: "global_position_int_hz",
    GPS_RAW_INT: "gps_raw_int_hz",
    VFR_HUD: "vfr_hud_hz",
    ODOMETRY: "odometry_hz",
    ATTITUDE_TARGET: "attitude_target_hz",
    HOME_POSITION: "home_position_hz",
    GPS_GLOBAL_ORIGIN: "gps_global_origin_hz",
    DEBUG_VECT: "ground_truth_hz",
}
# one-shot messages that REQUEST_MESSAGE (512) can ask for besides the streams
ON_REQUEST = (AUTOPILOT_VERSION,)

SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_AHRS
           | M.MAV_SYS_STATUS_SENSOR_BATTERY)
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
NAN_COV = [math.nan] + [0.0] * 20


class Streams:
    """Per-link stream intervals (us, 0 = off) and due times (sim us)."""

    def __init__(self, cfg: TelemetryConfig):
        self.cfg = cfg
        self.interval_us: dict[int, int] = {}
        self.next_due: dict[int, int] = {}
        for mid in STREAMS:
            self.interval_us[mid] = self.default_interval(mid)
            self.next_due[mid] = 0

    def default_interval(self, mid: int) -> int:
        hz = getattr(self.cfg, STREAMS[mid])
        return int(round(1e6 / hz)) if hz > 0 else 0

    def set_interval(self, mid: int, interval_us: float, now_us: int) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, > 0 interval. False: unknown id."""
        if mid not in STREAMS:
            return False
        if interval_us == -1:
            self.interval_us[mid] = 0
        elif interval_us == 0:
            self.interval_us[mid] = self.default_interval(mid)
        else:
            self.interval_us[mid] = max(1, int(round(interval_us)))
        self.next_due[mid] = now_us
        return True

    def due(self, now_us: int) -> list[int]:
        out = []
        for mid in STREAMS:
            iv = self.interval_us[mid]
            if iv and now_us >= self.next_due[mid]:
                out.append(mid)
                nd = self.next_due[mid] + iv
                self.next_due[mid] = nd if nd > now_us else now_us + iv
        return out


def send_message(mav, mid: int, v, sysid: int = 1) -> bool:
    """Send message ``mid`` describing vehicle ``v`` now. False: this id is not produced."""
    t_us = v.t_us
    tb = t_us // 1000
    ap = v.cfg.autopilot
    if mid == HEARTBEAT:
        mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, v.face.mav_autopilot, v.base_mode(),
                           v.mode.custom_mode, v.system_status())
        return True
    s = v.measured() if mid in (ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
                                GLOBAL_POSITION_INT, GPS_RAW_INT, VFR_HUD, ODOMETRY) else None
    if mid == ATTITUDE:
        r = s["rates"]
        mav.attitude_send(tb, s["rpy"][0], s["rpy"][1], s["rpy"][2], r[0], r[1], r[2])
    elif mid == ATTITUDE_QUATERNION:
        q, r = s["q"], s["rates"]
        mav.attitude_quaternion_send(tb, q[0], q[1], q[2], q[3], r[0], r[1], r[2])
    elif mid == LOCAL_POSITION_NED:
        p, u = s["pos"], s["vel"]
        mav.local_position_ned_send(tb, p[0], p[1], p[2], u[0], u[1], u[2])
    elif mid == GLOBAL_POSITION_INT:
        p, u = s["pos"], s["vel"]
        lat, lon, alt = ned_to_global(p[0], p[1], p[2], origin(v))
        hdg = int(round(math.degrees(s["rpy"][2]) * 100)) % 36000
        mav.global_position_int_send(tb, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                     int(round(alt * 1000)), int(round((v.home_ned[2] - p[2]) * 1000)),
                                     _i16(u[0] * 100), _i16(u[1] * 100), _i16(u[2] * 100), hdg)
    elif mid == GPS_RAW_INT:
        # a healthy 3D fix (PX4's gps driver figures: HDOP 0.5, 12 satellites, 0.3 m horizontal)
        p, u = s["pos"], s["vel"]
        lat, lon, alt = ned_to_global(p[0], p[1], p[2], origin(v))
        gs = math.hypot(u[0], u[1])
        cog = int(round(math.degrees(math.atan2(u[1], u[0])) * 100)) % 36000 if gs > 0.2 else 65535
        mav.gps_raw_int_send(t_us, M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
                             int(round(alt * 1000)), 50, 80, int(round(gs * 100)), cog, 12,
                             int(round(alt * 1000)), 300, 500, 200, 0, 0)
    elif mid == VFR_HUD:
        p, u = s["pos"], s["vel"]
        gs = math.hypot(u[0], u[1])
        hdg = int(round(math.degrees(s["rpy"][2]))) % 360
        mav.vfr_hud_send(gs, gs, hdg, int(round(100 * min(1.0, max(0.0, v.att_sp_thrust)))),
                         ap.home_alt_m - p[2], -u[2])
    elif mid == ODOMETRY:
        p, u, q, r = s["pos"], s["vel"], s["q"], s["rates"]
        if v.cfg.telemetry.odometry_velocity_frame == "ned":
            # PX4 v1.14+: child_frame_id names the velocity frame, the EKF's is local NED
            child, vel = M.MAV_FRAME_LOCAL_NED, u
        else:
            # older PX4: velocity rotated into the body frame
            w, x, y, z = q
            child = M.MAV_FRAME_BODY_FRD
            vel = ((1 - 2 * (y * y + z * z)) * u[0] + 2 * (x * y + w * z) * u[1] + 2 * (x * z - w * y) * u[2],
                   2 * (x * y - w * z) * u[0] + (1 - 2 * (x * x + z * z)) * u[1] + 2 * (y * z + w * x) * u[2],
                   2 * (x * z + w * y) * u[0] + 2 * (y * z - w * x) * u[1] + (1 - 2 * (x * x + y * y)) * u[2])
        mav.odometry_send(t_us, M.MAV_FRAME_LOCAL_NED, child, p[0], p[1], p[2], list(q),
                          vel[0], vel[1], vel[2], r[0], r[1], r[2], NAN_COV, NAN_COV, 0,
                          M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)
    elif mid == SYS_STATUS:
        scale = v.plant.thrust_scale()
        volt = int(ap.battery_cells * 4.0 * min(1.05, scale) * 1000)
        remaining = max(0, min(100, int(round(100 - v.t / 12.0))))
        current = int(sum(v.plant.f) * 50) if v.armed else 0  # cA, about 0.5 A per N
        # the geofence health bit keeps MAVProxy from reporting a breach of a fence we do not have;
        # PREARM_CHECK healthy = arming would be accepted now (MAVSDK's health.is_armable)
        pre = M.MAV_SYS_STATUS_PREARM_CHECK
        health = SENSORS | M.MAV_SYS_STATUS_GEOFENCE | (pre if v.armable() else 0)
        mav.sys_status_send(SENSORS | pre, SENSORS | pre, health, 100, volt, current,
                            remaining, 0, 0, 0, 0, 0, 0)
    elif mid == EXTENDED_SYS_STATE:
        mav.extended_sys_state_send(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state())
    elif mid == ATTITUDE_TARGET:
        q = v.att_sp_q
        r = v.inner.rate_sp
        # stamped when that setpoint was set, as PX4 does (not when it is reported)
        mav.attitude_target_send(round(v.att_sp_t * 1e6) // 1000, 0, list(q), r[0], r[1], r[2],
                                 v.att_sp_thrust)
    elif mid == HOME_POSITION:
        h = v.home_ned
        lat, lon, alt = ned_to_global(h[0], h[1], h[2], origin(v))
        mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                               h[0], h[1], h[2], [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, t_us)
    elif mid == GPS_GLOBAL_ORIGIN:
        o = origin(v)
        mav.gps_global_origin_send(int(round(o[0] * 1e7)), int(round(o[1] * 1e7)),
                                   int(round(o[2] * 1000)), t_us)
    elif mid == DEBUG_VECT:
        d = v.plant.true_disturbance()
        mav.debug_vect_send(names.DTRU_LIN.encode(), t_us, float(d[0]), float(d[1]), float(d[2]))
        mav.debug_vect_send(names.DTRU_ANG.encode(), t_us, float(d[3]), float(d[4]), float(d[5]))
    elif mid == AUTOPILOT_VERSION:
        caps = CAPABILITIES if v.face.param_bytewise else (
            CAPABILITIES & ~M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        mav.autopilot_version_send(caps, v.face.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                   0, 0, 0x524F414D2D53 + sysid)  # uid: "ROAM-S" + sysid
    else:
        return False
    return True


def origin(v) -> tuple[float, float, float]:
    """The local NED origin (the EKF origin) of vehicle ``v``: lat, lon (deg), alt (m AMSL)."""
    ap = v.cfg.autopilot
    return ap.home_lat_deg, ap.home_lon_deg, ap.home_alt_m


def _i16(x: float) -> int:
    return int(max(-32768, min(32767, round(x))))
