"""ArduPilot DataFlash ``.BIN`` into a :class:`~roam_mav.logs.FlightLog` (pymavlink's DFReader).

Messages: ATT (DesRoll/Roll, DesPitch/Pitch, DesYaw/Yaw), RATE (R, P, Y and their RDes, PDes,
YDes: the rate setpoint), CTUN ThO (the throttle out, the thrust command after ArduPilot's
own MOT_THST_EXPO linearisation) and ThH (ArduPilot's hover throttle estimate, kept as the
parameter ``CTUN.ThH`` for comparison), XKF1 core 0 (else NKF1: PN, PE, PD, VN, VE, VD), IMU
instance 0 (the specific force, rotated by the attitude), ARM (armed), PARM and MSG (the
firmware's name says copter or plane; the messages with ERR), MODE (the mode number, which is
HEARTBEAT.custom_mode) and the position reference: GUIP (the guided target, of a position
sub-mode: Type 2 or 3; cm, z up) else PSCN/PSCE/PSCD TPN/TPE/TPD (the position controller's
target, m, NED). Units come from the log's FMTU (deg -> rad, cm -> m); a log without them is
taken in ArduPilot's documented units (degrees, deg/s, GUIP in cm). Times: TimeUS.
A truncated log is read up to where it ends; DFReader steps over damaged bytes. What it
skipped (it says so on stderr, from Python or from its C indexer: caught, not printed) and a
last record cut off by the end of the file are the log's ``skipped`` spans.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np

from roam_mav.analyze.reader import Skip

from . import FlightLog, LogError, caught_output, merge_offsets, world_accel

os.environ.setdefault("MAVLINK20", "1")

WANTED = ["ATT", "RATE", "CTUN", "XKF1", "NKF1", "IMU", "ARM", "PARM", "MSG", "ERR", "MODE", "GUIP",
          "PSCN", "PSCE", "PSCD"]
DEG = math.pi / 180.0
GUIDED_POSITION_TYPES = (2, 3)  # GUIP.Type: Copter's guided sub-modes Pos and PosVelAccel
BAD_HEADER = re.compile(r"bad header (?:0x[0-9a-fA-F]+ ?)+ at (\d+)")
SKIPPED = re.compile(r"Skipped (\d+) bad bytes in log at offset (\d+)")


def read_dataflash(path) -> FlightLog:
    from pymavlink import DFReader

    said: list[str] = []
    try:
        with caught_output(said):
            r = DFReader.DFReader_binary(str(path), zero_time_base=True)
    except Exception as e:  # DFReader raises anything on a file it cannot index
        raise LogError(f"{path}: an ArduPilot DataFlash log that pymavlink cannot index "
                       f"({type(e).__name__}: {e})") from None
    log = FlightLog(path=str(path), kind="dataflash", autopilot="ardupilot")
    with caught_output(said):
        _read_messages(r, log, path)
    _damage(r, log, "".join(said))
    return log


def _damage(r, log: FlightLog, said: str) -> None:
    """The spans DFReader said it skipped, and a last record the end of the file cuts off."""
    log.file_bytes = int(r.data_len)
    counts = getattr(r, "counts", None) or []
    log.counts = {r.id_to_name.get(i, f"type {i}"): int(c) for i, c in enumerate(counts) if c}
    bad = [int(o) for o in BAD_HEADER.findall(said)]
    spans = merge_offsets(bad, "no DataFlash record here (bad header)")
    for n, o in SKIPPED.findall(said):
        if not any(k.offset <= int(o) < k.offset + k.length for k in spans):
            spans.append(Skip(int(o), int(n), "no DataFlash record here (skipped by DFReader)"))
    last = max(((offs[-1], t) for t, offs in enumerate(getattr(r, "offsets", None) or []) if offs),
                default=None)
    if last is not None and last[1] in r.formats:
        end = last[0] + r.formats[last[1]].len
        if end > r.data_len:
            spans.append(Skip(int(last[0]), int(r.data_len - last[0]),
                              f"the last record is cut off ({end - r.data_len} bytes missing)"))
    log.skipped = sorted(spans, key=lambda k: k.offset)
    if log.skipped:
        log.notes.append(f"damaged: {len(log.skipped)} region(s), {sum(k.length for k in log.skipped)} "
                         f"bytes skipped (first at offset {log.skipped[0].offset}: {log.skipped[0].reason})")


def _read_messages(r, log: FlightLog, path) -> None:
    rows: dict[str, list] = {k: [] for k in WANTED}
    cols: dict[str, list[str]] = {}
    units: dict[str, dict[str, str]] = {}
    n_bad = 0
    while True:
        try:
            m = r.recv_match(type=WANTED)
        except Exception:  # a damaged record: DFReader cannot step past every kind of damage
            n_bad += 1
            if n_bad > 1000:
                break
            continue
        if m is None:
            break
        name = m.get_type()
        if name not in cols:
            fmt = m.fmt
            cols[name] = list(fmt.columns)
            units[name] = dict(zip(fmt.columns, getattr(fmt, "units", None) or [""] * len(fmt.columns),
                                   strict=False))
        if name == "PARM":
            log.params[m.Name] = float(m.Value)
        elif name == "MSG":
            text = str(m.Message)
            log.messages.append((m.TimeUS * 1e-6, 6, text))  # MSG has no severity: INFO
            if log.vehicle == "unknown":
                if "Copter" in text or "Heli" in text:
                    log.vehicle = "multirotor"
                elif "Plane" in text:
                    log.vehicle = "fixed-wing"
                elif "Rover" in text or "Sub" in text:
                    log.vehicle = text.split()[0]
        else:
            rows[name].append(m)
    if n_bad:
        log.notes.append(f"{n_bad} record(s) DFReader could not decode")
    if not any(rows.values()) and not log.params:
        raise LogError(f"{path}: starts like an ArduPilot DataFlash log but holds no readable message")

    def arr(name, fields, where=None):
        ms = rows[name]
        if where is not None:
            ms = [m for m in ms if where(m)]
        if not ms:
            return None
        a = np.array([[m.TimeUS * 1e-6] + [float(getattr(m, f)) for f in fields] for m in ms])
        for j, f in enumerate(fields, start=1):
            u = units.get(name, {}).get(f, "")
            if u.startswith("deg") or (not u and name in ("ATT", "RATE")):
                a[:, j] *= DEG
        return a

    att = arr("ATT", ["Roll", "Pitch", "Yaw", "DesRoll", "DesPitch", "DesYaw"])
    rate = arr("RATE", ["R", "P", "Y", "RDes", "PDes", "YDes"])
    if att is not None:
        t = att[:, 0]
        if rate is not None:
            rates = [np.interp(t, rate[:, 0], rate[:, k]) for k in (1, 2, 3)]
            src = "ATT + RATE"
        else:
            rates = [np.gradient(np.unwrap(att[:, k]), t) for k in (1, 2, 3)]
            src = "ATT (rates: angle derivatives)"
        yaw = (att[:, 3] + math.pi) % (2 * math.pi) - math.pi
        log.set("attitude", t, [att[:, 1], att[:, 2], yaw, *rates], src)
        ctun = arr("CTUN", ["ThO"])
        thr = np.interp(t, ctun[:, 0], ctun[:, 1]) if ctun is not None else np.full(len(t), np.nan)
        ysp = (att[:, 6] + math.pi) % (2 * math.pi) - math.pi
        log.set("attitude_sp", t, [att[:, 4], att[:, 5], ysp, thr], "ATT DesRoll/DesPitch/DesYaw, CTUN ThO")
    else:
        log.missing["attitude"] = "no ATT messages"
        log.missing["attitude_sp"] = "no ATT messages"
    if rate is not None:
        log.set("rates_sp", rate[:, 0], [rate[:, 4], rate[:, 5], rate[:, 6]], "RATE RDes/PDes/YDes")
    ctun = arr("CTUN", ["ThO", "ThH"])
    if ctun is not None:
        log.set("thrust", ctun[:, 0], [ctun[:, 1]], "CTUN ThO")
        if np.any(ctun[:, 2] > 0):
            log.params["CTUN.ThH"] = float(ctun[ctun[:, 2] > 0, 2][-1])
    else:
        log.missing["thrust"] = "no CTUN messages (throttle out)"
    for name in ("XKF1", "NKF1"):
        p = arr(name, ["PN", "PE", "PD", "VN", "VE", "VD"],
                where=lambda m: getattr(m, "C", 0) == 0)
        if p is not None:
            log.set("position", p[:, 0], p[:, 1:].T, f"{name} (EKF core 0)")
            break
    else:
        log.missing["position"] = "no XKF1/NKF1 (EKF position and velocity)"
    imu = arr("IMU", ["AccX", "AccY", "AccZ"], where=lambda m: getattr(m, "I", 0) == 0)
    if imu is not None and log.has("attitude"):
        log.set("accel", imu[:, 0], world_accel(log.get("attitude"), imu[:, 0], imu[:, 1:]).T,
                "IMU 0 rotated by ATT, plus gravity")
    else:
        log.missing["accel"] = "no IMU messages" if imu is None else "no attitude to rotate the IMU by"
    arm = rows["ARM"]
    if arm:
        log.set("armed", [m.TimeUS * 1e-6 for m in arm], [[float(m.ArmState) for m in arm]], "ARM")
    for m in rows["ERR"]:
        log.messages.append((m.TimeUS * 1e-6, 3, f"error: subsystem {m.Subsys}, code {m.ECode}"))
    log.messages.sort(key=lambda x: x[0])
    mode = rows["MODE"]
    if mode:
        log.set("mode", [m.TimeUS * 1e-6 for m in mode], [[float(m.Mode) for m in mode]], "MODE")
    guip = arr("GUIP", ["pX", "pY", "pZ", "Type"])
    if guip is not None:
        scale = {"cm": 0.01, "m": 1.0}.get(units.get("GUIP", {}).get("pX", "") or "cm")
        guip = guip[np.isin(guip[:, 4], GUIDED_POSITION_TYPES)]
        if scale is not None and len(guip):
            log.set("reference", guip[:, 0], [guip[:, 1] * scale, guip[:, 2] * scale, -guip[:, 3] * scale],
                    "GUIP (the guided position target)")
    if not log.has("reference"):
        n = arr("PSCN", ["TPN"])
        e = arr("PSCE", ["TPE"])
        d = arr("PSCD", ["TPD"])
        if n is not None and e is not None and d is not None:
            t = n[:, 0]
            log.set("reference", t, [n[:, 1], np.interp(t, e[:, 0], e[:, 1]), np.interp(t, d[:, 0], d[:, 1])],
                    "PSCN/PSCE/PSCD TPN/TPE/TPD (the position controller's target)")
        else:
            log.missing["reference"] = ("no GUIP of a position target and no PSCN/PSCE/PSCD"
                                        if guip is None or not len(guip) else "GUIP in unknown units")
