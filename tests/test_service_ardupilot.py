"""End to end on ArduPilot: roam-sitl --autopilot ardupilot (lockstep) and roam-mav run with
autopilot.kind = "ardupilot" as two processes over loopback UDP, this test the ground station
on the SITL's second link (roam_mav.harness.demo.Flight). Children are always stopped."""

from __future__ import annotations

import math
import signal
from pathlib import Path

import pytest
from pymavlink import mavutil

from roam_mav.analyze.core import analyze_tlog
from roam_mav.harness.demo import Flight, fly
from sitl.config import load_sitl_config

FLIGHT_S = 15.0
LOITER, GUIDED_NOGPS = 5, 20
FAST = ["--set", "timing.lockstep_timeout_s=0.01"]  # sim time runs fast while nobody streams


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    out = tmp_path_factory.mktemp("apm")
    r = {name: fly(name, FLIGHT_S, out / "apm", quiet=True, autopilot="ardupilot")
         for name in ("roam", "baseline")}
    r["px4"] = fly("roam", FLIGHT_S, out / "px4", quiet=True)
    return r


def tlog_records(path):
    """(record bytes, message) of every record of a tlog."""
    data = path.read_bytes()
    i, out = 0, []
    while i + 8 < len(data):
        magic, n = data[i + 8], data[i + 9]
        size = 8 + (12 + n + (13 if data[i + 10] & 1 else 0) if magic == 0xFD else 8 + n)
        out.append(data[i:i + size])
        i += size
    return out


def messages(path):
    m = mavutil.mavlink_connection(str(path))
    out = []
    while (msg := m.recv_msg()) is not None:
        out.append(msg)
    return out


def test_paper_path_on_ardupilot_as_on_px4_and_better_than_baseline(flights):
    roam, base, px4 = flights["roam"], flights["baseline"], flights["px4"]
    assert roam["npe_avg_m"] <= 1.5 * px4["npe_avg_m"], (roam["npe_avg_m"], px4["npe_avg_m"])
    assert roam["npe_avg_m"] < base["npe_avg_m"]
    for r in (roam, base):
        assert r["engaged_samples"] >= FLIGHT_S / 0.02 * 0.9
        assert r["setpoint_rate_hz"] == pytest.approx(50.0, rel=0.05)
        c = r["service_counters"]
        assert c.get("step_errors", 0) == 0 and c.get("nonfinite_setpoints", 0) == 0
    # what it sent: attitude and thrust, no body rates (ArduPilot adds them as feed-forward)
    sent = [m for m in messages(roam["tlog"]) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert sent and all(m.type_mask == 7 for m in sent)


def without_rm_fs(src: Path, dst: Path) -> Path:
    recs = tlog_records(src)
    kept = []
    for rec in recs:
        m = mavutil.mavlink.MAVLink(None).parse_char(rec[8:])
        if m is not None and m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "RM_FS":
            continue
        kept.append(rec)
    assert len(kept) < len(recs)
    dst.write_bytes(b"".join(kept))
    return dst


def test_analyze_counts_guided_nogps_as_engaged(flights, tmp_path):
    """Without the service's own RM_FS, analyze takes the engagement from the autopilot's
    mode: GUIDED_NOGPS, not the GUIDED the autopilot flew its takeoff in (no setpoint of
    ours in it); the window then starts at the 1 Hz heartbeat that shows the mode, up to a
    second after RM_FS's, on either autopilot."""
    for name in ("roam", "px4"):
        src = Path(flights[name]["tlog"])
        full = analyze_tlog(src)
        by_mode = analyze_tlog(without_rm_fs(src, tmp_path / f"{name}.tlog"))
        assert full.engaged_source == "RM_FS == engaged"
        assert "GUIDED_NOGPS" in by_mode.engaged_source
        assert full.engaged_samples - 55 <= by_mode.engaged_samples <= full.engaged_samples
        assert by_mode.npe_avg_m <= 1.2 * full.npe_avg_m, (name, by_mode.npe_avg_m, full.npe_avg_m)
        assert by_mode.npe_avg_m >= 0.7 * full.npe_avg_m, (name, by_mode.npe_avg_m, full.npe_avg_m)


def test_no_engage_without_guid_options_bit_3_then_it_flies_once_set(tmp_path):
    with Flight("roam", tmp_path / "opt", autopilot="ardupilot",
                extra_sitl=["--set", "autopilot.guid_options=0", *FAST]) as f:
        f.start()
        f.takeoff()
        gcs = f.gcs
        t0 = gcs.sim_t
        gcs.wait(lambda: gcs.sim_t > t0 + 4.0, 60, "4 s in LOITER")
        assert gcs.mode().name == "LOITER" and not gcs.offboard()
        log = f.svc.output()
        assert "not engaging: GUID_OPTIONS 0 lacks bit 3 (8): thrust would be a climb rate" in log
        assert "-> priming" not in log and "set mode GUIDED_NOGPS" not in log
        # a ground station sets it: ArduPilot tells every link, the service follows
        gcs.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8.0, mavutil.mavlink.MAV_PARAM_TYPE_INT32)
        f.wait_engaged(60)
        f.fly(1.0)
        # cleared in flight: the stream stops at once and the service asks for BRAKE
        gcs.mav.param_set_send(1, 1, b"GUID_OPTIONS", 0.0, mavutil.mavlink.MAV_PARAM_TYPE_INT32)
        gcs.wait(lambda: gcs.mode().name == "BRAKE", 30, "BRAKE after GUID_OPTIONS was cleared")
        assert f.stop_service() == 0
        log = f.svc.output()
        tlog = f.tlog()
    assert "GUID_OPTIONS: thrust is read as thrust" in log
    assert "engaged -> idle: not flying: GUID_OPTIONS 0 lacks bit 3" in log
    texts = [m.text for m in messages(tlog) if m.get_type() == "STATUSTEXT"
             and m.get_srcComponent() == 191]
    assert any("not engaging: GUID_OPTIONS 0" in t for t in texts), texts


def test_pilot_switch_to_loiter_stops_the_service_at_once(tmp_path):
    with Flight("roam", tmp_path / "override", autopilot="ardupilot", extra_sitl=FAST) as f:
        f.start()
        f.takeoff()
        f.wait_engaged()
        f.fly(2.0)
        f.set_mode("LOITER")
        gcs = f.gcs
        t0 = gcs.sim_t
        gcs.wait(lambda: gcs.sim_t > t0 + 6.0, 60, "6 s after the switch")
        assert gcs.mode().name == "LOITER"   # and it did not re-engage by itself
        assert f.stop_service() == 0
        log = f.svc.output()
        tlog = f.tlog()
    assert "phase engaged -> pilot_override: pilot switched to LOITER, setpoints stopped" in log
    assert log.count("-> engaged") == 1
    # in the tlog: from the first HEARTBEAT showing LOITER after the engagement, no setpoint
    # for the override hold-off (2 s), and then only level ones (the ready stream)
    msgs = messages(tlog)
    i_eng = next(i for i, m in enumerate(msgs) if m.get_type() == "HEARTBEAT"
                 and m.get_srcComponent() == 1 and m.custom_mode == GUIDED_NOGPS)
    i_sw = next(i for i, m in enumerate(msgs) if i > i_eng and m.get_type() == "HEARTBEAT"
                and m.get_srcComponent() == 1 and m.custom_mode == LOITER)
    t_sw = msgs[i_sw]._timestamp
    after = [m for m in msgs[i_sw:] if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert all(m._timestamp - t_sw >= 1.9 for m in after)
    assert after and all(abs(m.q[1]) < 1e-6 and abs(m.q[2]) < 1e-6 for m in after)


def test_stream_loss_guid_timeout_levels_and_holds_the_altitude(tmp_path):
    with Flight("roam", tmp_path / "loss", autopilot="ardupilot", extra_sitl=FAST) as f:
        f.start()
        f.takeoff()
        f.wait_engaged()
        f.fly(2.0)
        gcs = f.gcs
        gcs.command(mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    mavutil.mavlink.MAVLINK_MSG_ID_ATTITUDE, 1e5)
        f.stop_service(signal.SIGKILL)
        t_kill = gcs.sim_t
        seen, vz = [], []
        gcs.handlers["ATTITUDE"] = lambda m: seen.append(
            (m.time_boot_ms / 1000.0 - t_kill, m.roll, m.pitch, gcs.pos[2]))
        on_position = gcs.handlers["LOCAL_POSITION_NED"]

        def on_lpn(m):
            on_position(m)
            vz.append((m.time_boot_ms / 1000.0 - t_kill, m.vz))

        gcs.handlers["LOCAL_POSITION_NED"] = on_lpn
        gcs.wait(lambda: gcs.sim_t > t_kill + 7.0, 90, "7 s without setpoints")
        assert gcs.mode().name == "GUIDED_NOGPS" and gcs.hb.base_mode & 128
    # until GUID_TIMEOUT (3 s) it flies the last setpoint (its thrust held: under the paper's
    # disturbance it climbs or sinks at up to ~2.5 m/s by then, how fast depends on the
    # disturbance's phase at the kill), then it levels and holds the altitude it has
    late = [s for s in seen if s[0] > 3.5]
    assert len(late) > 20
    assert all(abs(r) < 0.05 and abs(p) < 0.05 for _, r, p, _ in late)   # level
    # it stops: within the stopping distance of its altitude loop from the speed it had at the
    # timeout (v / omega_n, omega_n = sqrt(vel_p pos_p), which bounds the overshoot of any
    # damping; measured 0.16-0.29 v) plus the hold's wander under the disturbance (+-0.1 m)
    loop = load_sitl_config().position_loop
    z_timeout = next(z for t, _, _, z in seen if t >= 3.0)
    v_timeout = abs(next(v for t, v in vz if t >= 3.0))
    stop_m = v_timeout / math.sqrt(loop.vel_p[2] * loop.pos_p[2]) + 0.15
    assert max(abs(z - z_timeout) for *_, z in late) < stop_m, (v_timeout, stop_m)
    assert max(abs(v) for t, v in vz if t > 4.5) < 0.4                    # stopped
    held = [z for t, *_, z in seen if t > 4.5]
    assert max(held) - min(held) < 0.3                                    # and holds


def test_state_loss_asks_for_brake_then_reengages_guided_nogps(tmp_path):
    """The service's own stale failsafe on ArduPilot: the stream stops, BRAKE is asked for
    (engage.on_stale = "hold"), and once the state is back it engages GUIDED_NOGPS again by
    itself (auto_engage, after reengage_holdoff_s), no priming needed."""
    extra = ["--set", "faults.telemetry_dropout_start_s=[9.0]",
             "--set", "faults.telemetry_dropout_duration_s=[2.0]"]
    with Flight("roam", tmp_path / "dropout", autopilot="ardupilot", extra_sitl=extra) as f:
        f.start()
        f.takeoff()
        assert f.wait_engaged() < 9.0
        gcs = f.gcs
        gcs.wait(lambda: gcs.sim_t > 9.0 and gcs.mode() is not None and gcs.mode().name == "BRAKE",
                 60, "BRAKE after the service stopped streaming")
        gcs.wait(lambda: gcs.sim_t > 11.0 and gcs.offboard(), 60, "the re-engagement")
        f.fly(1.0)
        assert f.stop_service() == 0
        log = f.svc.output()
    assert "engaged -> stale_state: state stale" in log
    assert "command set mode hold (failsafe): accepted" in log
    assert log.count("-> engaged") == 2 and "mission continues" in log


def test_mot_thst_hover_starts_the_thrust_map_unless_the_config_fixes_one(tmp_path):
    """A vehicle 20 % heavier than the service's model: ArduPilot's MOT_THST_HOVER (0.60) is
    the thrust map's hover, and the baseline (no disturbance estimate to absorb a wrong map)
    flies the path closer than with the hover thrust the config fixes (0.50): 0.037-0.040
    against 0.043 m in three runs on 2026-12-16."""
    heavy = ["--set", "vehicle.mass_kg=0.78"]
    fixed = tmp_path / "fixed.toml"
    fixed.write_text('base = "service_demo"\n\n[setpoint]\nthrust_model = "hover"\n'
                     'hover_throttle = 0.5001\n')
    taken = fly("baseline", 8.0, tmp_path / "taken", quiet=True, autopilot="ardupilot",
                extra_sitl=heavy)
    kept = fly("baseline", 8.0, tmp_path / "kept", quiet=True, autopilot="ardupilot",
               extra_sitl=heavy, service_config=str(fixed))
    log_taken = Path(taken["service_log"]).read_text()
    assert "hover thrust 0.6001 from MOT_THST_HOVER (the thrust map's was 0.5001)" in log_taken
    assert "from MOT_THST_HOVER" not in Path(kept["service_log"]).read_text()
    # the ready stream's level setpoint carries the thrust map's hover thrust
    for r, hover in ((taken, 0.6001), (kept, 0.5001)):
        first = next(m for m in messages(r["tlog"]) if m.get_type() == "SET_ATTITUDE_TARGET")
        assert first.thrust == pytest.approx(hover, abs=1e-3)
    assert taken["npe_avg_m"] < kept["npe_avg_m"], (taken["npe_avg_m"], kept["npe_avg_m"])


def test_a_px4_heartbeat_under_autopilot_kind_ardupilot_is_never_engaged(tmp_path):
    """The mode numbers mean other modes: the service says so and never streams."""
    cfg = tmp_path / "apm.toml"
    cfg.write_text('base = "service_demo"\n\n[autopilot]\nkind = "ardupilot"\n')
    with Flight("roam", tmp_path / "kind", service_config=str(cfg), extra_sitl=FAST) as f:
        f.start()
        f.takeoff()                                   # PX4: arm, takeoff, HOLD
        gcs = f.gcs
        t0 = gcs.sim_t
        gcs.wait(lambda: gcs.sim_t > t0 + 5.0, 60, "5 s in HOLD")
        assert not gcs.offboard()
        log = f.svc.output()
    assert "not engaging: autopilot.kind is ardupilot, the autopilot says px4" in log
    assert "-> priming" not in log and "set mode" not in log
