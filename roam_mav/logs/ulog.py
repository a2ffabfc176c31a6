"""PX4 ULog into a :class:`~roam_mav.logs.FlightLog` (pyulog).

Topics (instance 0; names and fields that changed between PX4 versions are tried in turn):
vehicle_attitude (q, FRD -> NED; rates from rollspeed... in old logs, else
vehicle_angular_velocity), vehicle_attitude_setpoint (q_d, thrust_body[2] or thrust),
vehicle_rates_setpoint, the thrust command (vehicle_thrust_setpoint xyz[2], else
actuator_controls_0 control[3], else the rates or attitude setpoint's thrust),
vehicle_local_position (x..vz, and ax/ay/az, the estimator's kinematic acceleration; else
sensor_combined rotated by the attitude), vehicle_land_detected (landed), actuator_armed /
vehicle_status (armed, vehicle type; nav_state as the mode a HEARTBEAT would report), the
position reference (our own DEBUG_VECT REF_NED as PX4 logs it, debug_vect, else
trajectory_setpoint x, y, z), every debug_vect and debug_key_value by name (a companion's
DEBUG_VECT and NAMED_VALUE_FLOAT), the logged messages and the parameters. Times: the topics' own
timestamps.

Damage: a ULog has no checksums, so bytes overwritten inside a message are not seen; what is
seen is a message framing that breaks (an unknown message type: the span up to the next sync
marker, or to the end of the file, where pyulog stops too), a last message cut off by the end
of the file, and pyulog's own corruption flag; each is a :class:`Skip` in ``skipped``.
"""

from __future__ import annotations

import numpy as np

from roam_mav import frames, modes
from roam_mav.analyze.reader import Skip

from . import FlightLog, LogError, caught_output, world_accel

HEADER_BYTES = 16
MESSAGE_TYPES = frozenset(b"BFIMPQARDLCSO")  # ULog's message types (ulog file format)
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))

# vehicle_status.vehicle_type: 0 unknown, 1 rotary wing, 2 fixed wing, 3 rover, 4 airship (v1.13+)
VEHICLE_TYPES = {1: "multirotor", 2: "fixed-wing", 3: "rover", 4: "airship"}


def read_ulog(path) -> FlightLog:
    try:
        from pyulog import ULog
    except ImportError:  # pragma: no cover - a dependency
        raise LogError(f"{path}: a PX4 ULog, but pyulog is not installed (pip install pyulog)") from None
    said: list[str] = []
    try:
        with caught_output(said):
            u = ULog(str(path))
    except Exception as e:  # pyulog raises anything on a damaged file
        raise LogError(f"{path}: a PX4 ULog that pyulog cannot parse ({type(e).__name__}: {e})") from None
    log = FlightLog(path=str(path), kind="ulog", autopilot="px4")
    with open(path, "rb") as f:
        raw = f.read()
    log.file_bytes = len(raw)
    log.skipped = framing_damage(raw)
    if u.file_corruption and not log.skipped:
        log.skipped.append(Skip(HEADER_BYTES, 0, "pyulog found corrupt data (offset not known)"))
    if log.skipped:
        log.notes.append(f"damaged: {len(log.skipped)} region(s), {sum(k.length for k in log.skipped)} "
                         f"bytes skipped (first at offset {log.skipped[0].offset}: {log.skipped[0].reason})")
    topics = {}
    for d in u.data_list:
        if d.multi_id == 0 or d.name not in topics:
            topics[d.name] = d.data
        log.counts[d.name] = log.counts.get(d.name, 0) + len(d.data["timestamp"])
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
    if vs is not None and "nav_state" in vs:
        # a nav_state the table does not name: custom_mode 0 (named MAIN0, not flown in)
        cm = np.array([modes.px4_custom_mode_of_nav_state(n) or 0 for n in vs["nav_state"]], float)
        log.set("mode", ts(vs), [cm], "vehicle_status nav_state")
    _debug_topics(log, u, ts)
    _reference(log, topics, ts)
    for m in u.logged_messages:
        lv = int(m.log_level)
        log.messages.append((m.timestamp * 1e-6, lv - 48 if 48 <= lv <= 55 else min(lv, 7), str(m.message)))
    if vs is not None:
        if "vehicle_type" in vs and len(vs["vehicle_type"]):
            log.vehicle = VEHICLE_TYPES.get(int(vs["vehicle_type"][-1]), "unknown")
        elif "is_rotary_wing" in vs and len(vs["is_rotary_wing"]):
            log.vehicle = "multirotor" if vs["is_rotary_wing"][-1] else "fixed-wing"
    return log


def _names(d, field: str) -> np.ndarray:
    """A char[10] field of every row (pyulog: ``field[0]`` ... ``field[9]``) as strings."""
    chars = np.column_stack([d[f"{field}[{i}]"] for i in range(10) if f"{field}[{i}]" in d])
    return np.array([bytes(int(c) & 0xFF for c in row).split(b"\0", 1)[0].decode("ascii", "replace")
                     for row in chars])


def _debug_topics(log: FlightLog, u, ts) -> None:
    """The DEBUG_VECT and NAMED_VALUE_FLOAT a companion sent, as PX4 logs them (debug_vect,
    debug_key_value), by name; every instance."""
    for topic, field, cols, out in (("debug_vect", "name", ("x", "y", "z"), log.named_vectors),
                                    ("debug_key_value", "key", ("value",), log.named_values)):
        for d in (x.data for x in u.data_list if x.name == topic):
            if f"{field}[0]" not in d or not all(c in d for c in cols):
                continue
            names = _names(d, field)
            for n in np.unique(names):
                sel = names == n
                rows = np.column_stack([ts(d)[sel], *[d[c][sel].astype(float) for c in cols]])
                if n in out:
                    rows = np.vstack([out[n], rows])
                out[str(n)] = rows[np.argsort(rows[:, 0], kind="stable")]


def _reference(log: FlightLog, topics, ts) -> None:
    """The position reference: our REF_NED (DEBUG_VECT, logged by PX4 as debug_vect), else
    trajectory_setpoint's position (NaN where the setpoint is a velocity: dropped)."""
    from roam_mav import telemetry as tm

    ref = log.named_vectors.get(tm.REF_NED)
    if ref is not None and len(ref):
        log.set("reference", ref[:, 0], ref[:, 1:4].T, f"debug_vect {tm.REF_NED} (the service's reference)")
        if log.has("reference"):
            return
    tsp = topics.get("trajectory_setpoint")
    if tsp is not None:
        keys = ("x", "y", "z") if "x" in tsp else ("position[0]", "position[1]", "position[2]")
        if all(k in tsp for k in keys):
            log.set("reference", ts(tsp), [tsp[k] for k in keys], "trajectory_setpoint position")
            if log.has("reference"):
                return
            log.missing["reference"] = "trajectory_setpoint holds no position (velocity setpoints only)"
            return
    log.missing["reference"] = "no debug_vect REF_NED and no trajectory_setpoint topic"


def framing_damage(raw: bytes) -> list[Skip]:
    """Where the ULog's message framing breaks: (offset, length, reason) of each span."""
    out: list[Skip] = []
    i, n = HEADER_BYTES, len(raw)
    while i < n:
        if n - i < 3:
            out.append(Skip(i, n - i, "the last message is cut off (the file ends inside its header)"))
            break
        size = raw[i] | (raw[i + 1] << 8)
        if raw[i + 2] not in MESSAGE_TYPES:
            j = raw.find(SYNC_MAGIC, i + 3)
            end = n if j < 0 else j - 3
            then = "resumed at the next sync marker" if j >= 0 else "no sync marker after it"
            out.append(Skip(i, end - i, f"no ULog message here (unknown type); {then}"))
            i = end if j >= 0 else n
            continue
        if i + 3 + size > n:
            out.append(Skip(i, n - i, f"the last message is cut off ({i + 3 + size - n} bytes missing)"))
            break
        i += 3 + size
    return out
