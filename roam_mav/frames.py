"""The one place where MAVLink's frames (local NED, body FRD) meet the controller's (ENU, FLU).

NED -> ENU swaps the first two axes and flips the third; FRD -> FLU flips y and z.
ZYX Euler angles: roll_flu = roll_frd, pitch_flu = -pitch_frd, yaw_enu = pi/2 - yaw_ned
(pinned against the rotation-matrix definition in tests/test_frames.py).
Quaternions are (w, x, y, z); MAVLink's rotates LOCAL_NED into BODY_FRD (i.e. maps body
vectors to NED: v_ned = R(q) v_frd).
"""

from __future__ import annotations

import math

import numpy as np

NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def ned_to_enu(v) -> np.ndarray:
    v = np.asarray(v, float)
    return np.array([v[1], v[0], -v[2]])


def ned_rows_to_enu(v) -> np.ndarray:
    """(N, 3) NED rows -> ENU rows (NaN stays NaN); the same swap undoes it."""
    v = np.asarray(v, float)
    return np.column_stack([v[:, 1], v[:, 0], -v[:, 2]])


enu_rows_to_ned = ned_rows_to_enu  # the same swap


enu_to_ned = ned_to_enu  # the map is its own inverse


def frd_to_flu(v) -> np.ndarray:
    v = np.asarray(v, float)
    return np.array([v[0], -v[1], -v[2]])


def euler_ned_to_enu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    return roll, -pitch, wrap_pi(math.pi / 2 - yaw)


def euler_enu_to_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    return roll, -pitch, wrap_pi(math.pi / 2 - yaw)


def rot_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): body vectors to world vectors."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def euler_from_rot(R: np.ndarray) -> tuple[float, float, float]:
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_from_quat(q) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def rot_from_quat(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def disturbance_ned_frd_to_enu_flu(d) -> np.ndarray:
    """6-channel disturbance: linear part world NED -> ENU, angular part body FRD -> FLU."""
    d = np.asarray(d, float)
    return np.concatenate([ned_to_enu(d[:3]), frd_to_flu(d[3:6])])


disturbance_enu_flu_to_ned_frd = disturbance_ned_frd_to_enu_flu


def state_from_ned(pos_ned, vel_ned, rates_frd, roll, pitch, yaw) -> np.ndarray:
    """The controller's 12-state from MAVLink LOCAL_POSITION_NED + ATTITUDE fields."""
    x = np.empty(12)
    x[0], x[1], x[2] = pos_ned[1], pos_ned[0], -pos_ned[2]
    x[3], x[4], x[5] = vel_ned[1], vel_ned[0], -vel_ned[2]
    x[6], x[7], x[8] = rates_frd[0], -rates_frd[1], -rates_frd[2]
    x[9], x[10], x[11] = euler_ned_to_enu(roll, pitch, yaw)
    return x


# -- the setpoint direction (controller -> MAVLink) and ODOMETRY -----------------------------

def attitude_setpoint_to_ned(roll: float, pitch: float, yaw: float, p: float, q: float, r: float
                             ) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    """Controller attitude (ZYX Euler, world ENU / body FLU, rad) and body rates (FLU, rad/s)
    -> SET_ATTITUDE_TARGET's q (w, x, y, z; rotates LOCAL_NED into BODY_FRD, i.e.
    v_ned = R(q) v_frd) and body rates (FRD, rad/s). The inverse of :func:`state_from_ned`'s
    attitude and rate part."""
    r_n, p_n, y_n = euler_enu_to_ned(roll, pitch, yaw)
    return quat_from_euler(r_n, p_n, y_n), (p, -q, -r)


def state_from_odometry_ned(pos_ned, q_ned_frd, vel, rates_frd, vel_in_body: bool) -> np.ndarray:
    """The 12-state from ODOMETRY (frame_id LOCAL_NED): position NED, q (w, x, y, z) NED->FRD,
    velocity either in LOCAL_NED or (``vel_in_body``, child_frame_id BODY_FRD) in body FRD."""
    v = np.asarray(vel, float)
    if vel_in_body:
        v = rot_from_quat(q_ned_frd) @ v
    roll, pitch, yaw = euler_from_quat(q_ned_frd)
    return state_from_ned(pos_ned, v, rates_frd, roll, pitch, yaw)


def tilt_of(roll: float, pitch: float) -> float:
    """Angle between body z and world z for ZYX Euler roll, pitch (rad); the same in both frames."""
    return math.acos(max(-1.0, min(1.0, math.cos(roll) * math.cos(pitch))))


# -- global (WGS-84 latitude, longitude, altitude AMSL) <-> local NED ------------------------

EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH (lib/geo), the sphere below


def global_to_ned(lat_deg: float, lon_deg: float, alt_m: float, origin) -> tuple[float, float, float]:
    """A global position (degrees, m AMSL) in the local NED frame (m) whose origin is
    ``origin`` = (lat_deg, lon_deg, alt_m): PX4's azimuthal equidistant projection on a sphere
    of :data:`EARTH_RADIUS_M` (lib/geo map_projection_project), so local positions agree with
    the autopilot's own; the distance from the origin is the great-circle distance. Down is
    the origin's altitude minus ``alt_m``. The SITL's global telemetry and the service's
    mission items both convert here."""
    lat0, lon0, alt0 = (float(c) for c in origin)
    north, east = global_to_ne(lat_deg, lon_deg, lat0, lon0)
    return float(north), float(east), alt0 - float(alt_m)


def global_to_ne(lat_deg, lon_deg, lat0_deg: float, lon0_deg: float):
    """North and east (m) of latitudes and longitudes (degrees, scalars or arrays) about the
    origin (lat0_deg, lon0_deg): the projection of :func:`global_to_ned`, the one the flight
    logs' GLOBAL_POSITION_INT is placed with too (roam_mav.logs, roam_mav.analyze)."""
    la, lo = np.radians(np.asarray(lat_deg, float)), np.radians(np.asarray(lon_deg, float))
    la0, lo0 = math.radians(float(lat0_deg)), math.radians(float(lon0_deg))
    s0, c0 = math.sin(la0), math.cos(la0)
    s, c = np.sin(la), np.cos(la)
    cdl = np.cos(lo - lo0)
    ang = np.arccos(np.clip(s0 * s + c0 * c * cdl, -1.0, 1.0))
    sin_ang = np.sin(ang)
    k = np.divide(ang, sin_ang, out=np.ones_like(ang), where=ang > 0.0)
    return k * (c0 * s - s0 * c * cdl) * EARTH_RADIUS_M, k * c * np.sin(lo - lo0) * EARTH_RADIUS_M


def ned_to_global(north_m: float, east_m: float, down_m: float, origin) -> tuple[float, float, float]:
    """The inverse of :func:`global_to_ned`: (lat_deg, lon_deg, alt_m AMSL) of a local NED
    position (PX4's map_projection_reproject)."""
    lat0, lon0, alt0 = (float(c) for c in origin)
    la0, lo0 = math.radians(lat0), math.radians(lon0)
    x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    ang = math.hypot(x, y)
    if ang > 0.0:
        sa, ca = math.sin(ang), math.cos(ang)
        la = math.asin(max(-1.0, min(1.0, ca * math.sin(la0) + x * sa * math.cos(la0) / ang)))
        lo = lo0 + math.atan2(y * sa, ang * math.cos(la0) * ca - x * math.sin(la0) * sa)
    else:
        la, lo = la0, lo0
    return math.degrees(la), (math.degrees(lo) + 180.0) % 360.0 - 180.0, alt0 - float(down_m)
