"""PX4 ULog into a :class:`~roam_mav.logs.FlightLog` (pyulog).

Topics (instance 0; names and fields that changed between PX4 versions are tried in turn):
vehicle_attitude (q, FRD -> NED; rates from rollspeed... in old logs, else
vehicle_angular_velocity), vehicle_attitude_setpoint (q_d, thrust_body[2] or thrust),
vehicle_rates_setpoint, the thrust command (vehicle_thrust_setpoint xyz[2], else
actuator_controls_0 control[3], else the rates or attitude setpoint's thrust),
vehicle_local_position (x..vz, and ax/ay/az, the estimator's kinematic acceleration; else
sensor_combined rotated by the attitude), vehicle_land_detected (landed), actuator_armed /
vehicle_status (armed, vehicle type) and the parameters. Times: the topics' own timestamps.
"""

from __future__ import annotations

import numpy as np

from roam_mav import frames

from . import FlightLog, LogError, world_accel

# vehicle_status.vehicle_type: 0 unknown, 1 rotary wing, 2 fixed wing, 3 rover, 4 airship (v1.13+)
VEHICLE_TYPES = {1: "multirotor", 2: "fixed-wing", 3: "rover", 4: "airship"}


def read_ulog(path) -> FlightLog:
    try:
        from pyulog import ULog
    except ImportError:  # pragma: no cover - a dependency
        raise LogError(f"{path}: a PX4 ULog, but pyulog is not installed (pip install pyulog)") from None
    try:
        u = ULog(str(path))
    except Exception as e:  # pyulog raises anything on a damaged file
        raise LogError(f"{path}: a PX4 ULog that pyulog cannot parse ({type(e).__name__}: {e})") from None
    log = FlightLog(path=str(path), kind="ulog", autopilot="px4")
    topics = {}
    for d in u.data_list:
        if d.multi_id == 0 or d.name not in topics:
            topics[d.name] = d.data
    if getattr(u, "dropouts", None):
        log.notes.append(f"{len(u.dropouts)} logging dropout(s), "
                         f"{sum(d.duration for d in u.dropouts)} ms in all")
    log.params = {k: float(v) for k, v in u.initial_parameters.items()
                  if isinstance(v, (int, float))}

    def ts(d):
        return d["timestamp"].astype(float) * 1e-6

    def quat_euler(d, prefix):
        q = np.column_stack([d[f"{prefix}[{i}]"] for i in range(4)]).astype(float)
        return np.array([frames.euler_from_quat(x) if np.dot(x, x) > 0.5 else (np.nan,) * 3
                         for x in q]).reshape(-1, 3)

    va = topics.get("vehicle_attitude")
    if va is not None and "q[0]" in va:
        eul = quat_euler(va, "q")
        t = ts(va)
        if "rollspeed" in va:
            rates, src = [va["rollspeed"], va["pitchspeed"], va["yawspeed"]], "vehicle_attitude"
        elif "vehicle_angular_velocity" in topics:
            av = topics["vehicle_angular_velocity"]
            rates = [np.interp(t, ts(av), av[f"xyz[{i}]"]) for i in range(3)]
            src = "vehicle_attitude + vehicle_angular_velocity"
        else:
            rates, src = [np.gradient(np.unwrap(eul[:, i]), t) for i in range(3)], \
                "vehicle_attitude (rates: Euler angle derivatives)"
        log.set("attitude", t, [eul[:, 0], eul[:, 1], eul[:, 2], *rates], src)
    else:
        log.missing["attitude"] = "no vehicle_attitude topic"

    sp = topics.get("vehicle_attitude_setpoint")
    if sp is not None and "q_d[0]" in sp:
        eul = quat_euler(sp, "q_d")
        thr = -sp["thrust_body[2]"] if "thrust_body[2]" in sp else sp.get("thrust", np.full(len(eul), np.nan))
        log.set("attitude_sp", ts(sp), [eul[:, 0], eul[:, 1], eul[:, 2], thr], "vehicle_attitude_setpoint")
    else:
        log.missing["attitude_sp"] = "no vehicle_attitude_setpoint topic"
    rs = topics.get("vehicle_rates_setpoint")
    if rs is not None and "roll" in rs:
        log.set("rates_sp", ts(rs), [rs["roll"], rs["pitch"], rs["yaw"]], "vehicle_rates_setpoint")

    for name, field, sign in (("vehicle_thrust_setpoint", "xyz[2]", -1.0),
                              ("actuator_controls_0", "control[3]", 1.0),
                              ("vehicle_rates_setpoint", "thrust_body[2]", -1.0),
                              ("vehicle_rates_setpoint", "thrust", 1.0),
                              ("vehicle_attitude_setpoint", "thrust_body[2]", -1.0),
                              ("vehicle_attitude_setpoint", "thrust", 1.0)):
        d = topics.get(name)
        if d is not None and field in d:
            log.set("thrust", ts(d), [sign * d[field].astype(float)], f"{name} {field}")
            break
    else:
        log.missing["thrust"] = "no thrust command topic (vehicle_thrust_setpoint, actuator_controls_0, ...)"

    lp = topics.get("vehicle_local_position")
    if lp is not None and "vz" in lp:
        t = ts(lp)
        log.set("position", t, [lp[k] for k in ("x", "y", "z", "vx", "vy", "vz")], "vehicle_local_position")
        if "az" in lp:
            log.set("accel", t, [lp["ax"], lp["ay"], lp["az"]], "vehicle_local_position ax, ay, az")
    else:
        log.missing["position"] = "no vehicle_local_position topic"
    sc = topics.get("sensor_combined")
    if not log.has("accel") and sc is not None and log.has("attitude"):
        t = ts(sc)
        f = np.column_stack([sc[f"accelerometer_m_s2[{i}]"] for i in range(3)]).astype(float)
        log.set("accel", t, world_accel(log.get("attitude"), t, f).T,
                "sensor_combined rotated by vehicle_attitude, plus gravity")
    if not log.has("accel"):
        log.missing["accel"] = "no vehicle_local_position ax/ay/az or sensor_combined"

    ld = topics.get("vehicle_land_detected")
    if ld is not None and "landed" in ld:
        log.set("airborne", ts(ld), [1.0 - ld["landed"].astype(float)], "vehicle_land_detected")
    aa = topics.get("actuator_armed")
    vs = topics.get("vehicle_status")
    if aa is not None and "armed" in aa:
        log.set("armed", ts(aa), [aa["armed"].astype(float)], "actuator_armed")
    elif vs is not None and "arming_state" in vs:
        log.set("armed", ts(vs), [(vs["arming_state"] == 2).astype(float)], "vehicle_status arming_state")
    if vs is not None:
        if "vehicle_type" in vs and len(vs["vehicle_type"]):
            log.vehicle = VEHICLE_TYPES.get(int(vs["vehicle_type"][-1]), "unknown")
        elif "is_rotary_wing" in vs and len(vs["is_rotary_wing"]):
            log.vehicle = "multirotor" if vs["is_rotary_wing"][-1] else "fixed-wing"
    return log
