"""``roam-mav analyze`` on every public log nobody here wrote (../shared/logs): each tlog, ULog
and DataFlash log analyzed, anything else refused in one line naming the file and why; damaged
copies of the ULogs and DataFlash logs give a report with the damage noted; never a traceback."""

from __future__ import annotations

import json

import pytest
from conftest import public_logs

from roam_mav.analyze import main

REFUSED = {"mcconachie_cubeorange.tlog.raw": "raw MAVLink strea"}  # MAVLink without tlog time stamps
FORMATS = {".ulg": ("ulog", 12), ".BIN": ("dataflash", 3)}  # log_format, MAV_AUTOPILOT


def _run(p, tmp_path, capfd, *extra):
    out = tmp_path / f"{p.name}.json"
    rc = main([str(p), "--json", str(out), *extra])
    cap = capfd.readouterr()
    assert "Traceback" not in cap.err + cap.out, p.name
    return rc, cap, out


def test_every_public_log(tmp_path, capfd):
    logs = public_logs()
    assert len(logs) >= 10
    for p in logs:
        rc, cap, out = _run(p, tmp_path, capfd)
        if p.name in REFUSED:
            assert rc == 2, p.name
            lines = cap.err.strip().splitlines()
            assert len(lines) == 1 and str(p) in lines[0] and REFUSED[p.name] in lines[0], lines
            continue
        assert rc == 0, (p.name, cap.err[-500:])
        assert cap.err == "", (p.name, cap.err[-500:])  # the log libraries' chatter is caught
        doc = json.loads(out.read_text())
        assert doc["records"] > 0
        assert doc["duration_log_s"] is None or doc["duration_log_s"] > 0
        assert doc["vehicle"] is not None, p.name
        fmt, autopilot = FORMATS.get(p.suffix, ("tlog", None))
        assert doc["log_format"] == fmt, p.name
        if fmt != "tlog":
            assert doc["vehicle"]["autopilot"] == autopilot and doc["position_samples"] > 0
            assert doc["duration_s"] > 0 and doc["start_utc"] is None
            if doc["npe_avg_m"] is None:  # none of these flew a reference while engaged
                assert doc["unavailable"]["npe"], p.name


@pytest.mark.parametrize("name, autopilot, vtype", [("dronekit_flight_replay.tlog", 3, 2),
                                                    ("jordinaa_supervisor_px4.tlog", 12, 1),
                                                    ("pyulog_sample_log_small.ulg", 12, 2),
                                                    ("uav_sysid_00000002.BIN", 3, 2)])
def test_the_vehicle_is_named(tmp_path, capfd, name, autopilot, vtype):
    """MAV_AUTOPILOT (3 ArduPilot, 12 PX4) and MAV_TYPE (2 quadrotor, 1 fixed wing), as the
    logs' READMEs say."""
    p = next((q for q in public_logs() if q.name == name), None)
    if p is None:
        pytest.skip(f"{name} is not among the public logs")
    rc, _, out = _run(p, tmp_path, capfd)
    assert rc == 0
    doc = json.loads(out.read_text())
    assert (doc["vehicle"]["autopilot"], doc["vehicle"]["type"]) == (autopilot, vtype)


def _damaged(raw: bytes) -> dict[str, bytes]:
    cut = raw[: len(raw) * 2 // 3 + 7]  # an odd offset: inside a record
    over = bytearray(raw)  # spans longer than a message: each hits a message's framing (a ULog
    for o in range(len(raw) // 5, len(raw) * 4 // 5, len(raw) // 4):  # has no checksums: bytes
        over[o : o + 1001] = b"\xde\xad\xbe\xef" * 250 + b"\x7f"  # changed inside one are not seen)
    return {"cut": cut, "overwritten": bytes(over)}


def test_damaged_ulogs_and_dataflash_logs_are_reported(tmp_path, capfd):
    logs = [p for p in public_logs() if p.suffix in FORMATS]
    assert len(logs) >= 3
    for p in logs:
        for how, data in _damaged(p.read_bytes()).items():
            q = tmp_path / f"{how}_{p.name}"
            q.write_bytes(data)
            rc, cap, out = _run(q, tmp_path, capfd)
            assert rc == 0, (q.name, cap.err[-500:])
            doc = json.loads(out.read_text())
            assert doc["skipped_regions"] >= 1 and doc["skipped_bytes"] > 0, q.name
            assert any("damaged bytes" in n for n in doc["notes"]), q.name
            assert "DAMAGED" in cap.out and doc["position_samples"] > 0, q.name
            if how == "cut":
                assert "cut off" in doc["skipped"][-1]["reason"], (q.name, doc["skipped"])


def test_a_log_cut_before_its_data_is_refused_in_one_line(tmp_path, capfd):
    for p in [p for p in public_logs() if p.suffix in FORMATS]:
        q = tmp_path / f"head_{p.name}"
        q.write_bytes(p.read_bytes()[:301])
        rc, cap, _ = _run(q, tmp_path, capfd)
        lines = cap.err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and str(q) in lines[0], (q.name, lines)
