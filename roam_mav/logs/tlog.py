"""tlogs into a :class:`~roam_mav.logs.FlightLog`.

The records are read by analyze's damage-tolerant scanner (``roam_mav.analyze.reader.scan``:
CRC-checked against pymavlink's dialect, damaged spans skipped and reported, a raw MAVLink
stream without tlog time stamps refused) and decoded with pymavlink's wire formats
(``roam_mav.analyze.extract.wire_dtype``): no second codec.

What is taken, from the autopilot (the source of the vehicle's HEARTBEAT; analyze's rule:
system 1 component 1 if it is there, else the commonest vehicle source): ATTITUDE (attitude and
body rates), LOCAL_POSITION_NED (else GLOBAL_POSITION_INT, about the first fix by
roam_mav.frames' projection, PX4's), an IMU (HIGHRES_IMU, else SCALED_IMU / SCALED_IMU2, else
ArduPilot's RAW_IMU, which it sends in mG), EXTENDED_SYS_STATE (landed state), the armed flag
of HEARTBEAT and PARAM_VALUE. The attitude setpoint and thrust command: SET_ATTITUDE_TARGET as
sent to the vehicle (by the service or any companion; what the autopilot was told), else the
autopilot's ATTITUDE_TARGET echo; without either, the throttle of VFR_HUD (whole percent: a
coarse thrust command, but what an ArduCopter ground station logs). Times: the autopilot's
time_boot_ms; a record without the autopilot's clock (a sent SET_ATTITUDE_TARGET) takes the
time of the newest ATTITUDE logged at or before it, as analyze does (in lockstep the setpoint
answering a state belongs to that state's period).
"""

from __future__ import annotations

import numpy as np

from roam_mav import frames, modes
from roam_mav.analyze.extract import wire_dtype
from roam_mav.analyze.reader import TlogError, scan

from . import G0, FlightLog, LogError, world_accel

HEARTBEAT, PARAM_VALUE, SCALED_IMU, RAW_IMU, ATTITUDE = 0, 22, 26, 27, 30
LOCAL_POSITION_NED, GLOBAL_POSITION_INT = 32, 33
VFR_HUD, SET_ATTITUDE_TARGET, ATTITUDE_TARGET, HIGHRES_IMU, SCALED_IMU2 = 74, 82, 83, 105, 116
EXTENDED_SYS_STATE = 245
WANTED = (HEARTBEAT, PARAM_VALUE, SCALED_IMU, RAW_IMU, ATTITUDE, LOCAL_POSITION_NED,
          GLOBAL_POSITION_INT, VFR_HUD, SET_ATTITUDE_TARGET, ATTITUDE_TARGET, HIGHRES_IMU,
          SCALED_IMU2, EXTENDED_SYS_STATE)
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_INVALID = 3, 12, 8
NON_VEHICLE_TYPES = {6, 18, 26, 27, 30, 31}
FIXED_WING_TYPES = {1, 16, 19, 20, 21, 22, 23, 24, 25}   # fixed wing, VTOL variants (hybrid)
MULTIROTOR_TYPES = {2, 3, 4, 13, 14, 15}
ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED


def _decode(col, mid):
    c = col.get(mid)
    if c is None or not len(c):
        return None, None, None
    rec = np.frombuffer(c.payloads, dtype=wire_dtype(mid))
    t = np.frombuffer(c.t_us, dtype=np.int64).astype(float)
    src = np.frombuffer(c.src, dtype=np.uint16)
    return rec, t, src


def read_tlog(path) -> FlightLog:
    try:
        rep = scan(path, collect=WANTED)
    except TlogError as e:
        raise LogError(str(e)) from None
    except OSError as e:
        raise LogError(f"{path}: cannot read it: {e.strerror or e}") from None
    log = FlightLog(path=str(path), kind="tlog", file_bytes=rep.file_bytes, skipped=list(rep.skipped))
    if rep.skipped_regions:
        log.notes.append(f"damaged: {rep.skipped_regions} region(s), {rep.skipped_bytes} bytes "
                         f"skipped (first at offset {rep.skipped[0].offset}: {rep.skipped[0].reason})")
    col = rep.collected

    # ---- the autopilot's source, the vehicle type and the armed flag --------------------
    hb, thb, shb = _decode(col, HEARTBEAT)
    ap_src = None
    armed_log_t = engaged_v = None
    if hb is not None:
        cand = (hb["autopilot"] != MAV_AUTOPILOT_INVALID) & ~np.isin(hb["type"], list(NON_VEHICLE_TYPES))
        if np.any(cand):
            srcs, cnt = np.unique(shb[cand], return_counts=True)
            ap_src = 0x0101 if 0x0101 in srcs else int(srcs[np.argmax(cnt)])
            mine = cand & (shb == ap_src)
            vtype, ap = int(hb["type"][mine][0]), int(hb["autopilot"][mine][0])
            log.vehicle = ("fixed-wing" if vtype in FIXED_WING_TYPES else "multirotor"
                           if vtype in MULTIROTOR_TYPES else f"MAV_TYPE {vtype}")
            log.autopilot = {MAV_AUTOPILOT_PX4: "px4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}.get(
                ap, f"MAV_AUTOPILOT {ap}")
            armed_log_t = thb[mine]
            armed_v = (hb["base_mode"][mine] & ARMED_FLAG) > 0
            kind = modes.kind_of(ap)
            engaged_v = np.array([modes.is_engaged(kind, int(cm)) for cm in hb["custom_mode"][mine]]) \
                if kind in modes.KINDS else None

    def from_ap(mid):
        rec, t, src = _decode(col, mid)
        if rec is None:
            return None, None
        if ap_src is not None and np.any(src == ap_src):
            keep = src == ap_src
        else:
            s, c = np.unique(src, return_counts=True)
            keep = src == s[np.argmax(c)]
        return rec[keep], t[keep]

    # ---- the vehicle clock from ATTITUDE ---------------------------------------------------
    att, tatt = from_ap(ATTITUDE)
    clock = None  # (log t us, vehicle s) knots
    if att is not None and len(att) > 1:
        boot = att["time_boot_ms"].astype(float) * 1e-3
        if np.all(np.diff(boot) >= 0):
            clock = (tatt, boot)
        else:
            log.notes.append("ATTITUDE time_boot_ms goes backwards (an autopilot reboot?): "
                             "times are the log's clock")

    def vclock(t_log):
        if clock is None:
            return t_log * 1e-6
        i = np.clip(np.searchsorted(clock[0], t_log, side="right") - 1, 0, None)
        return clock[1][i]

    def boot_s(rec, t_log, name="time_boot_ms", scale=1e-3):
        return rec[name].astype(float) * scale if clock is not None else t_log * 1e-6

    if att is not None:
        log.set("attitude", boot_s(att, tatt), [att[k] for k in ("roll", "pitch", "yaw", "rollspeed",
                                                                 "pitchspeed", "yawspeed")], "ATTITUDE")
    else:
        log.missing["attitude"] = "no ATTITUDE in the log"

    # ---- position ------------------------------------------------------------------------
    lpn, tl = from_ap(LOCAL_POSITION_NED)
    if lpn is not None:
        log.set("position", boot_s(lpn, tl), [lpn[k] for k in ("x", "y", "z", "vx", "vy", "vz")],
                "LOCAL_POSITION_NED")
    else:
        g, tg = from_ap(GLOBAL_POSITION_INT)
        if g is not None and len(g):
            lat, lon = g["lat"] * 1e-7, g["lon"] * 1e-7
            n, e = frames.global_to_ne(lat, lon, lat[0], lon[0])
            log.set("position", boot_s(g, tg), [n, e, -g["relative_alt"] * 1e-3, g["vx"] * 0.01,
                                                g["vy"] * 0.01, g["vz"] * 0.01],
                    "GLOBAL_POSITION_INT (about the first fix, roam_mav.frames.global_to_ne)")
            log.notes.append("no LOCAL_POSITION_NED: position from GLOBAL_POSITION_INT (cm/s velocity)")
        else:
            log.missing["position"] = "no LOCAL_POSITION_NED or GLOBAL_POSITION_INT in the log"

    # ---- setpoint and thrust command ---------------------------------------------------------
    sat, tsat, ssat = _decode(col, SET_ATTITUDE_TARGET)
    at, tat = from_ap(ATTITUDE_TARGET)
    if sat is not None and ap_src is not None:
        to_ap = (sat["target_system"] == (ap_src >> 8)) | (sat["target_system"] == 0)
        sat, tsat = sat[to_ap], tsat[to_ap]
    if sat is not None and len(sat) > 1 and armed_log_t is not None and engaged_v is not None:
        # a setpoint sent is what the vehicle flies only in its offboard mode (OFFBOARD, GUIDED):
        # before it (the neutral stream that makes the mode available, a takeoff in the
        # autopilot's own mode) the autopilot flies something else
        i = np.searchsorted(armed_log_t, tsat, side="right") - 1
        flown = (i >= 0) & engaged_v[np.clip(i, 0, None)]
        if not np.all(flown):
            log.notes.append(f"{int((~flown).sum())} of {len(sat)} SET_ATTITUDE_TARGET sent outside the "
                             "autopilot's offboard mode: not what it flew, left out")
        sat, tsat = sat[flown], tsat[flown]
    if sat is not None and len(sat) > 1:
        rec, t, what = sat, vclock(tsat), "SET_ATTITUDE_TARGET (sent to the vehicle, in its offboard mode)"
    elif at is not None and len(at) > 1:
        rec, t, what = at, boot_s(at, tat), "ATTITUDE_TARGET (the autopilot's echo)"
    else:
        rec = None
        log.missing["attitude_sp"] = "no SET_ATTITUDE_TARGET or ATTITUDE_TARGET in the log"
        log.missing["thrust"] = "no thrust command (SET_ATTITUDE_TARGET / ATTITUDE_TARGET) in the log"
    if rec is not None:
        ignore_att = (rec["type_mask"] & 128) > 0
        eul = np.array([frames.euler_from_quat(q) if np.all(np.isfinite(q)) and np.dot(q, q) > 0.5
                        else (np.nan,) * 3 for q in rec["q"].astype(float)]).reshape(-1, 3)
        eul[ignore_att] = np.nan
        thrust = rec["thrust"].astype(float)
        thrust[(rec["type_mask"] & 64) > 0] = np.nan
        log.set("attitude_sp", t, [eul[:, 0], eul[:, 1], eul[:, 2], thrust], what)
        log.set("thrust", t, [thrust], what)
        rates = np.column_stack([rec["body_roll_rate"], rec["body_pitch_rate"], rec["body_yaw_rate"]])
        if what.startswith("ATTITUDE_TARGET"):
            log.set("rates_sp", t, rates.T, "ATTITUDE_TARGET body rates (the rate setpoint)")
        if not log.has("attitude_sp"):
            log.missing["attitude_sp"] = f"{what}: the attitude is ignored (type_mask) or invalid"
        if not log.has("thrust"):
            log.missing["thrust"] = f"{what}: no valid thrust"
    if not log.has("thrust"):
        hud, thud = from_ap(VFR_HUD)
        if hud is not None and len(hud) > 1:
            log.set("thrust", vclock(thud), [hud["throttle"].astype(float) * 0.01],
                    "VFR_HUD throttle (whole percent)")
            log.notes.append("thrust command from VFR_HUD throttle (whole percent, at "
                             f"{len(hud) / max(log.duration_s(), 1e-9):.1f} Hz): coarse")

    # ---- acceleration from an IMU ---------------------------------------------------------------
    imu = None
    for mid, name, scale in ((HIGHRES_IMU, "HIGHRES_IMU", 1.0), (SCALED_IMU, "SCALED_IMU", G0 * 1e-3),
                             (SCALED_IMU2, "SCALED_IMU2", G0 * 1e-3),
                             (RAW_IMU, "RAW_IMU (ArduPilot: mG)", G0 * 1e-3)):
        if mid == RAW_IMU and log.autopilot != "ardupilot":
            continue
        r, ti = from_ap(mid)
        if r is not None and len(r):
            imu = (r, ti, name, scale)
            break
    if imu is not None and log.has("attitude"):
        r, ti, name, scale = imu
        f_body = np.column_stack([r["xacc"], r["yacc"], r["zacc"]]).astype(float) * scale
        log.set("accel", vclock(ti), world_accel(log.get("attitude"), vclock(ti), f_body).T,
                f"{name} rotated by ATTITUDE, plus gravity")
    else:
        log.missing["accel"] = "no IMU message (HIGHRES_IMU / SCALED_IMU / RAW_IMU)"

    # ---- on the ground, armed, parameters -----------------------------------------------------------
    ess, tess = from_ap(EXTENDED_SYS_STATE)
    if ess is not None and len(ess) and np.any(ess["landed_state"] > 0):
        known = ess["landed_state"] > 0
        log.set("airborne", vclock(tess[known]), [(ess["landed_state"][known] >= 2).astype(float)],
                "EXTENDED_SYS_STATE landed_state")
    if armed_log_t is not None:
        log.set("armed", vclock(armed_log_t), [armed_v.astype(float)], "HEARTBEAT base_mode")
    pv, _ = from_ap(PARAM_VALUE)
    if pv is not None:
        for name, value in zip(pv["param_id"], pv["param_value"], strict=True):
            log.params[name.split(b"\0", 1)[0].decode("ascii", "replace")] = float(value)
    return log

