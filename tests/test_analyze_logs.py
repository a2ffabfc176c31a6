"""``roam-mav analyze`` on PX4 ULogs and ArduPilot DataFlash logs built by hand (known offsets
from a known reference), whole and damaged: the same sections and figures as for a tlog."""

import json

import numpy as np
import pytest
from logwriters import DataFlashWriter, ULogWriter

from roam_mav import telemetry as tm
from roam_mav.analyze import analyze_file, main, npe_from_samples
from roam_mav.logs import read_log
from roam_mav.metrics import PathDistance

N, T0, DT = 100, 1_000_000, 100_000  # samples, first time stamp (us), 10 Hz
ENGAGED = range(20, 80)              # OFFBOARD / GUIDED from 2 s to 8 s after the first record
FS = tm.FAILSAFE_CODES


def ulog(path, offset=0.2, debug_ref=False, internals=False):
    u = ULogWriter()
    u.topic("vehicle_local_position", [("float", k) for k in ("x", "y", "z", "vx", "vy", "vz")])
    u.topic("vehicle_attitude", [("float[4]", "q")])
    u.topic("vehicle_status", [("uint8_t", "nav_state"), ("uint8_t", "arming_state")])
    u.topic("trajectory_setpoint", [("float", "x"), ("float", "y"), ("float", "z")])
    if debug_ref:
        u.topic("debug_vect", [("char[10]", "name"), ("float", "x"), ("float", "y"), ("float", "z")])
    if internals:
        u.topic("debug_key_value", [("char[10]", "key"), ("float", "value")])
    for k in range(N):
        t = T0 + DT * k
        if k % 10 == 0:
            u.data("vehicle_status", t, 14 if k in ENGAGED else 2, 2)  # OFFBOARD / POSCTL, armed
        u.data("vehicle_local_position", t + 10, 0.05 * k, offset if k in ENGAGED else 1.0, -2.0, 0.5, 0, 0)
        u.data("vehicle_attitude", t + 20, [1.0, 0.0, 0.0, 0.0])
        u.data("trajectory_setpoint", t + 5, 0.05 * k, 5.0 if debug_ref else 0.0, -2.0)
        if debug_ref:
            u.data("debug_vect", t + 6, b"REF_NED", 0.05 * k, 0.0, -2.0)
        if internals:  # the service engaged from 3 s only (the autopilot in OFFBOARD from 2 s)
            fs = FS["engaged" if 30 <= k < 80 else "priming"]
            u.data("debug_key_value", t + 15, tm.FAILSAFE.encode(), fs)
            u.data("debug_key_value", t + 16, tm.SOLVE_US.encode(), 800.0 + k)
    u.log(T0 + 20 * DT, 4, "Offboard engaged")
    u.write(path)
    return path


def dataflash(path, offset=0.3, guip=False):
    d = DataFlashWriter()
    d.fmt(129, "ATT", "Qffffff", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw")
    d.fmt(130, "XKF1", "QBffffff", "TimeUS,C,PN,PE,PD,VN,VE,VD")
    d.fmt(131, "MODE", "QBB", "TimeUS,Mode,ModeNum")
    d.fmt(135, "MSG", "QZ", "TimeUS,Message")
    d.fmt(136, "ARM", "QB", "TimeUS,ArmState")
    if guip:
        d.fmt(137, "GUIP", "QBfffffffff", "TimeUS,Type,pX,pY,pZ,vX,vY,vZ,aX,aY,aZ")
    else:
        for mtype, axis in ((132, "N"), (133, "E"), (134, "D")):
            d.fmt(mtype, f"PSC{axis}", "Qff", f"TimeUS,TP{axis},P{axis}")
    d.rec("MSG", T0, "ArduCopter V4.5.0 (hand-built)")
    d.rec("ARM", T0, 1)
    for k in range(N):
        t = T0 + DT * k
        if k in (0, 20, 80):
            d.rec("MODE", t, {0: 0, 20: 4, 80: 5}[k], 0)  # STABILIZE, GUIDED, LOITER
        n, e = 0.05 * k, offset if k in ENGAGED else 1.0
        d.rec("ATT", t, 0, 0, 0, 0, 0, 0)
        d.rec("XKF1", t, 0, n, e, -2.0, 0.5, 0, 0)
        if guip:  # cm, z up; Type 2: a position target (6: an attitude, not a position)
            d.rec("GUIP", t, 2 if k % 2 == 0 else 6, 100 * n, 0.0, 200.0, 0, 0, 0, 0, 0, 0)
        else:
            d.rec("PSCN", t, n, n)
            d.rec("PSCE", t, 0.0, e)
            d.rec("PSCD", t, -2.0, -2.0)
    d.write(path)
    return path


def _npe_by_metrics(path):
    """The NPE straight from roam_mav.metrics.PathDistance on the log's own series."""
    log = read_log(path)
    pos, ref = log.get("position"), log.get("reference")
    eng = pos[20:80, 1:4]
    return float(np.mean(PathDistance(ref[:, 1:4])(eng)))


@pytest.mark.parametrize("make, offset, source, fmt", [
    (ulog, 0.2, "trajectory_setpoint position", "ulog"),
    (dataflash, 0.3, "PSCN/PSCE/PSCD", "dataflash"),
])
def test_known_offsets_give_known_errors(tmp_path, make, offset, source, fmt):
    p = make(tmp_path / f"f.{fmt}", offset)
    fa = analyze_file(p, converge_threshold_m=0.5)
    assert fa.log_format == fmt and fa.reference_source.startswith(source)
    assert fa.engaged_samples == 60 and fa.engaged_s == pytest.approx(5.9)
    assert fa.npe_avg_m == pytest.approx(offset, abs=1e-6)
    assert fa.npe_terminal_m == pytest.approx(offset, abs=1e-6)
    assert fa.npe_avg_m == pytest.approx(_npe_by_metrics(p), abs=1e-9)
    ser = fa.series
    assert fa.npe_avg_m == pytest.approx(npe_from_samples(ser.pos[ser.engaged], ser.ref).avg_m)
    assert fa.rmse_m["e"] == pytest.approx(offset, abs=1e-6)
    assert fa.rmse_m["n"] == pytest.approx(0, abs=1e-5)  # the reference 5 us apart, at 0.5 m/s
    assert fa.time_to_converge_s == pytest.approx(0.0)
    assert fa.duration_s == pytest.approx(9.9, abs=1e-3) and fa.start_utc is None
    assert fa.skipped_regions == 0 and not fa.service_present
    modes = [e["text"] for e in fa.events if e["type"] == "mode"]
    assert modes == (["POSCTL", "POSCTL -> OFFBOARD", "OFFBOARD -> POSCTL"] if fmt == "ulog"
                     else ["STABILIZE", "STABILIZE -> GUIDED", "GUIDED -> LOITER"])
    assert any(e["type"] == "arming" and e["text"] == "armed" for e in fa.events)
    for key in ("setpoint_rate", "latency", "solve_time", "start_utc"):
        assert key in fa.unavailable
    assert "companion" in fa.unavailable["setpoint_rate"]


def test_our_own_reference_wins_over_trajectory_setpoint(tmp_path):
    fa = analyze_file(ulog(tmp_path / "d.ulg", debug_ref=True))
    assert fa.reference_source.startswith("debug_vect REF_NED") and fa.service_present
    assert fa.npe_avg_m == pytest.approx(0.2, abs=1e-6)  # trajectory_setpoint is 5 m off: not used


def test_our_own_values_in_a_ulog_feed_the_service_sections(tmp_path):
    """RM_FS and RM_SOLVEUS sent to PX4 as NAMED_VALUE_FLOAT, logged as debug_key_value."""
    fa = analyze_file(ulog(tmp_path / "i.ulg", debug_ref=True, internals=True))
    assert fa.engaged_source == "RM_FS == engaged" and fa.engaged_samples == 50
    assert fa.solve_us["n"] == N and fa.solve_us["median"] == pytest.approx(849.5)
    assert "solve_time" not in fa.unavailable and fa.unavailable["iterations"] == "no RM_ITERS in the log"
    assert [e["text"] for e in fa.events if e["type"] == "service"] == ["service: priming",
                                                                      "service: priming -> engaged",
                                                                      "service: engaged -> priming"]


def test_guip_in_cm_z_up_position_targets_only(tmp_path):
    fa = analyze_file(dataflash(tmp_path / "g.BIN", guip=True))
    assert fa.reference_source.startswith("GUIP") and fa.reference_points == 50
    assert fa.npe_avg_m == pytest.approx(0.3, abs=1e-5)
    assert fa.series.ref[:, 2] == pytest.approx(-2.0)  # 200 cm up is 2 m down negative


def test_cli_report_and_plots_as_for_a_tlog(tmp_path, capsys):
    u, b = ulog(tmp_path / "f.ulg"), dataflash(tmp_path / "f.BIN")
    out, js = tmp_path / "out", tmp_path / "f.json"
    assert main([str(u), "--compare", str(b), "--out", str(out), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "tracking: NPE avg 0.2000 m" in text and "tracking: NPE avg 0.3000 m" in text
    assert "(reference: 100 trajectory_setpoint position points)" in text
    d = json.loads(js.read_text())
    assert d["log_format"] == "ulog" and d["compare"][0]["log_format"] == "dataflash"
    assert d["message_counts"]["vehicle_local_position"] == N
    assert d["compare"][0]["message_counts"]["XKF1"] == N
    for name in ("trajectory_3d", "error"):
        assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert "Flight analysis: f.ulg" in (out / "report.md").read_text()


@pytest.mark.parametrize("make, name", [(ulog, "f.ulg"), (dataflash, "f.BIN")])
def test_truncated_and_overwritten_logs_are_reported(tmp_path, capfd, make, name):
    raw = make(tmp_path / name).read_bytes()
    cut = tmp_path / f"cut_{name}"
    cut.write_bytes(raw[: len(raw) * 3 // 4 + 7])
    bad = bytearray(raw)
    for o in range(len(raw) // 3, len(raw) // 3 + 200, 41):
        bad[o : o + 5] = b"\xff\xfe\x00\x13\x37"
    over = tmp_path / f"over_{name}"
    over.write_bytes(bytes(bad))
    for p in (cut, over):
        js = tmp_path / f"{p.name}.json"
        assert main([str(p), "--json", str(js)]) == 0
        cap = capfd.readouterr()
        assert "Traceback" not in cap.out + cap.err
        assert "bad header 0x" not in cap.out + cap.err and "File corruption" not in cap.out + cap.err
        d = json.loads(js.read_text())
        assert d["skipped_regions"] >= 1 and d["skipped_bytes"] > 0, p.name
        assert any("damaged bytes" in n for n in d["notes"]) and "DAMAGED" in cap.out
        assert d["npe_avg_m"] is not None  # the intact part still gives the figures
    d = json.loads((tmp_path / f"cut_{name}.json").read_text())
    assert "cut off" in d["skipped"][-1]["reason"] and d["position_samples"] < N
