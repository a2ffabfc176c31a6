"""``roam-mav analyze`` on every public log nobody here wrote (../shared/logs): each tlog
analyzed, anything else refused in one line naming the file and why; never a traceback."""

from __future__ import annotations

import json

import pytest
from conftest import public_logs

from roam_mav.analyze import main

REFUSED = {  # not tlogs: what the one line says (analyze reads tlogs only, issue 12 item 4)
    "mcconachie_cubeorange.tlog.raw": "raw MAVLink strea",
    "pyulog_sample_appended_multiple.ulg": "not a tlog",
    "pyulog_sample_log_small.ulg": "not a tlog",
    "uav_sysid_00000002.BIN": "DataFlash",
    "uav_sysid_00000002_head256k.BIN": "DataFlash",
}


def test_every_public_log(tmp_path, capsys):
    logs = public_logs()
    assert len(logs) >= 10
    for p in logs:
        out = tmp_path / f"{p.name}.json"
        rc = main([str(p), "--json", str(out)])
        cap = capsys.readouterr()
        assert "Traceback" not in cap.err + cap.out, p.name
        if p.name in REFUSED:
            assert rc == 2, p.name
            lines = cap.err.strip().splitlines()
            assert len(lines) == 1 and str(p) in lines[0] and REFUSED[p.name] in lines[0], lines
        else:
            assert rc == 0, (p.name, cap.err[-500:])
            doc = json.loads(out.read_text())
            assert doc["records"] > 0
            assert doc["duration_log_s"] is None or doc["duration_log_s"] > 0
            assert doc["vehicle"] is not None, p.name


@pytest.mark.parametrize("name, autopilot, vtype", [("dronekit_flight_replay.tlog", 3, 2),
                                                    ("jordinaa_supervisor_px4.tlog", 12, 1)])
def test_the_vehicle_is_named(tmp_path, capsys, name, autopilot, vtype):
    """MAV_AUTOPILOT (3 ArduPilot, 12 PX4) and MAV_TYPE (2 quadrotor, 1 fixed wing), as the
    logs' READMEs say."""
    p = next((q for q in public_logs() if q.name == name), None)
    if p is None:
        pytest.skip(f"{name} is not among the public logs")
    out = tmp_path / "a.json"
    assert main([str(p), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert (doc["vehicle"]["autopilot"], doc["vehicle"]["type"]) == (autopilot, vtype)
