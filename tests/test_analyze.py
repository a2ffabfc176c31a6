"""roam-mav analyze against hand-made tlogs whose errors are known by construction."""

import json
import math

import numpy as np
import pytest
from pymavlink import mavutil

from roam_mav import telemetry as tm
from roam_mav.analyze import analyze_tlog, main, npe_from_samples
from roam_mav.harness.synth import ARMED, DISARMED, PX4_OFFBOARD, PX4_POSCTL, FlightLog, circle_flight
from roam_mav.metrics import PathDistance

FS = tm.FAILSAFE_CODES
WARNING = mavutil.mavlink.MAV_SEVERITY_WARNING

# engaged samples k = 0..9 at t = 0.3 + 0.1 k; reference (0.5 k, 0, -2) logged with each sample
ENGAGED_POS = [(0.0, 0.3, -2.0), (0.5, -0.4, -2.0), (1.0, 0.3, -2.4), (1.5, 0.0, -2.0),
               (2.0, 0.1, -2.0), (2.5, 0.1, -2.0), (3.0, 0.1, -2.0), (3.5, 0.1, -2.0),
               (4.0, 0.1, -2.0), (4.5, 0.0, -1.8)]
ENGAGED_NPE = [0.3, 0.4, 0.5, 0.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.2]


def known_flight(tmp_path, mavlink1=False, with_fs=True):
    """3 priming samples far off the path, 10 engaged samples with known errors, 2 tail samples
    far off; the reference polyline also runs on to N = 10 after the engaged part."""
    fl = FlightLog(tmp_path, prefix="known", mavlink1=mavlink1)
    fl.heartbeat_ap(0.0, PX4_POSCTL, ARMED)
    t = 0.0
    samples = [("priming", (0.0, 5.0, -2.0), (0.0, 0.0, -2.0))] * 3
    samples += [("engaged", p, (0.5 * k, 0.0, -2.0)) for k, p in enumerate(ENGAGED_POS)]
    samples += [("stopped", (20.0, 20.0, 0.0), (5.0 + k, 0.0, -2.0)) for k in range(2)]
    for i, (phase, pos, ref) in enumerate(samples):
        t = 0.1 * i
        if i == 3:
            fl.heartbeat_ap(t - 0.01, PX4_OFFBOARD, ARMED)
        if i == 13:
            fl.heartbeat_ap(t - 0.01, PX4_POSCTL, ARMED)
        fl.lpn(t, pos)
        fl.debug_vect(t, tm.REF_NED, ref)  # same log time as the sample
        if with_fs:
            fl.nvf(t + 0.001, tm.FAILSAFE, FS[phase])
        if i != 8:  # one setpoint missing -> a 200 ms gap
            fl.set_attitude_target(t + 0.002)
        if i == 5:
            fl.statustext(t + 0.003, "hello from the autopilot", severity=WARNING)
    for k in range(6, 11):  # the reference continues to N = 10
        fl.debug_vect(t + 0.01 * k, tm.REF_NED, (float(k), 0.0, -2.0))
    fl.heartbeat_ap(1.45, PX4_POSCTL, DISARMED)
    return fl.close()


def test_known_positions_give_known_errors(tmp_path):
    fa = analyze_tlog(known_flight(tmp_path), converge_threshold_m=0.25)
    assert fa.engaged_source.startswith("RM_FS")
    assert fa.engaged_samples == 10 and fa.position_samples == 15
    assert fa.series.npe == pytest.approx(ENGAGED_NPE, abs=2e-6)
    assert fa.npe_avg_m == pytest.approx(0.19, abs=2e-6)
    assert fa.npe_terminal_m == pytest.approx(0.2, abs=2e-6)
    assert fa.npe_summary_m["max"] == pytest.approx(0.5, abs=2e-6)
    # per-axis RMSE against the reference at the sample's time
    assert fa.rmse_m["n"] == pytest.approx(0.0, abs=2e-6)
    assert fa.rmse_m["e"] == pytest.approx(math.sqrt(0.39 / 10), abs=2e-6)
    assert fa.rmse_m["d"] == pytest.approx(math.sqrt(0.20 / 10), abs=2e-6)
    # above 0.25 m at k = 0, 1, 2 only -> converged at k = 3, 0.3 s after engagement
    assert fa.time_to_converge_s == pytest.approx(0.3, abs=1e-9)
    assert fa.reference_points == 3 + 10 + 2 + 5
    # setpoints: 14 over 0.002 .. 1.402 s, one 200 ms gap, 2 ms after each state
    assert fa.setpoints == 14
    assert fa.setpoint_rate_hz == pytest.approx(13 / 1.4, rel=1e-9)
    assert fa.setpoint_max_gap_ms == pytest.approx(200.0, abs=1e-6)
    assert [g["gap_ms"] for g in fa.setpoint_gaps] == pytest.approx([200.0])
    assert fa.latency_ms["median"] == pytest.approx(2.0, abs=1e-6)
    assert fa.latency_ms["max"] == pytest.approx(2.0, abs=1e-6)
    assert fa.duration_s == pytest.approx(1.45, abs=1e-9)
    assert fa.state_rate_hz == pytest.approx(10.0) and fa.state_max_gap_ms == pytest.approx(100.0)


def test_events_modes_arming_service_statustext(tmp_path):
    fa = analyze_tlog(known_flight(tmp_path))
    got = [(round(e["t_s"], 3), e["type"], e["text"]) for e in fa.events]
    assert got == [
        (0.0, "mode", "POSCTL"), (0.0, "arming", "armed"), (0.001, "service", "service: priming"),
        (0.29, "mode", "POSCTL -> OFFBOARD"), (0.301, "service", "service: priming -> engaged"),
        (0.503, "statustext", "hello from the autopilot"),
        (1.29, "mode", "OFFBOARD -> POSCTL"), (1.301, "service", "service: engaged -> stopped"),
        (1.45, "arming", "disarmed")]
    st = [e for e in fa.events if e["type"] == "statustext"][0]
    assert st["severity"] == "WARNING" and st["source"] == "1:1"


def test_without_rm_fs_the_offboard_mode_decides(tmp_path):
    fa = analyze_tlog(known_flight(tmp_path, with_fs=False), converge_threshold_m=0.25)
    assert fa.engaged_source.startswith("autopilot mode")
    # OFFBOARD from t = 0.29 to 1.29: samples 3..12, the same ten samples
    assert fa.engaged_samples == 10
    assert fa.npe_avg_m == pytest.approx(0.19, abs=2e-6)


def test_mavlink1_frames(tmp_path):
    fa = analyze_tlog(known_flight(tmp_path, mavlink1=True), converge_threshold_m=0.25)
    assert fa.npe_avg_m == pytest.approx(0.19, abs=2e-6)
    assert fa.skipped_regions == 0


def test_decoding_agrees_with_pymavlink(tmp_path):
    path = circle_flight(tmp_path, duration_s=3.0)
    fa = analyze_tlog(path)
    conn = mavutil.mavlink_connection(str(path))
    ts, xs, rpy, n = [], [], [], 0
    while (m := conn.recv_match()) is not None:
        n += 1
        if m.get_type() == "LOCAL_POSITION_NED":
            ts.append(m._timestamp)
            xs.append((m.x, m.y, m.z))
        if m.get_type() == "ATTITUDE":
            rpy.append((m.roll, m.pitch, m.yaw))
    conn.close()
    assert fa.records == n
    assert fa.series.pos == pytest.approx(np.array(xs), abs=0)
    assert fa.series.att == pytest.approx(np.array(rpy), abs=0) and fa.attitude_samples == len(rpy)
    with open(path, "rb") as f:
        t0 = int.from_bytes(f.read(8), "big") * 1e-6
    assert fa.series.t_pos == pytest.approx(np.array(ts) - t0, abs=1e-6)


def test_npe_from_samples_is_the_metrics_path_distance():
    rng = np.random.default_rng(1)
    ref = np.cumsum(rng.normal(size=(50, 3)), axis=0)
    pos = ref[::2] + rng.normal(scale=0.3, size=(25, 3))
    r = npe_from_samples(pos, ref)
    e = PathDistance(ref)(pos)
    assert r.errors == pytest.approx(e)
    assert r.avg_m == pytest.approx(float(e.mean()))
    assert r.terminal_m == pytest.approx(float(e[-1]))
    # straight line: distance is the perpendicular offset
    line = np.array([[0, 0, 0], [10, 0, 0]], float)
    r = npe_from_samples([[1, 0.3, 0], [5, 0, -0.4], [12, 0, 0]], line)
    assert r.errors == pytest.approx([0.3, 0.4, 2.0])
    empty = npe_from_samples(np.zeros((0, 3)), line)
    assert empty.avg_m is None and empty.terminal_m is None


def test_sitl_flight_observer_and_solver(tmp_path):
    path = circle_flight(tmp_path, duration_s=10.0, offset_e=0.25)
    fa = analyze_tlog(path)
    assert fa.npe_avg_m == pytest.approx(0.25, abs=1e-5)
    assert fa.live_npe_last_m == pytest.approx(0.25, abs=1e-6)
    assert abs(fa.npe_avg_m - fa.live_npe_avg_m) / fa.live_npe_avg_m < 0.05
    assert fa.setpoint_rate_hz == pytest.approx(50.0, rel=1e-6)
    assert fa.solve_us["max"] <= 1000.0 + 1e-3 and fa.solve_us["median"] > 600
    assert fa.iterations["median"] == pytest.approx(6.5)
    assert set(fa.warm_start) == {"policy", "shift"} and fa.qp_status == {"solved": 600}
    assert fa.step_latency_us["median"] == pytest.approx(1200.0)
    # the estimate equals the truth except the 0.05 sin(7 a) ripple on the u channel
    lin = fa.observer_rmse["lin"]["per_channel"]
    assert lin[0] == pytest.approx(0.05 / math.sqrt(2), rel=0.05)
    assert lin[1] == pytest.approx(0.0, abs=1e-6)
    assert fa.observer_rmse["ang"]["per_channel"][1] == pytest.approx(0.002, abs=1e-6)
    assert fa.sitl_truth_present and fa.service_present


def test_standard_messages_only(tmp_path):
    path = circle_flight(tmp_path, duration_s=5.0, standard_only=True)
    fa = analyze_tlog(path)
    assert not fa.service_present and not fa.sitl_truth_present
    assert fa.position_samples == 350 and fa.engaged_source.startswith("autopilot mode")
    assert fa.npe_avg_m is None and fa.npe_terminal_m is None
    for key in ("npe", "observer_rmse", "solve_time", "live_npe"):
        assert key in fa.unavailable
    assert fa.setpoint_rate_hz == pytest.approx(50.0, rel=1e-6)
    assert [e["text"] for e in fa.events if e["type"] == "mode"] == ["POSCTL", "POSCTL -> OFFBOARD",
                                                                     "OFFBOARD -> POSCTL"]
    d = json.loads(fa.to_json())
    assert d["npe_avg_m"] is None and d["observer_rmse"] is None
    assert d["setpoint_rate_hz"] == pytest.approx(50.0)


def test_cli_json_plots_report_and_compare(tmp_path, capsys):
    a = circle_flight(tmp_path / "a", duration_s=4.0, offset_e=0.1)
    b = circle_flight(tmp_path / "b", duration_s=4.0, offset_e=0.3)
    c = circle_flight(tmp_path / "c", duration_s=4.0, standard_only=True)
    out = tmp_path / "out"
    js = tmp_path / "a.json"
    rc = main([str(a), "--out", str(out), "--json", str(js), "--compare", str(b), str(c), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "NPE avg 0.1000 m" in text and "comparison:" in text
    d = json.loads(js.read_text())
    for key in ("npe_avg_m", "npe_terminal_m", "setpoint_rate_hz", "setpoint_max_gap_ms", "duration_s",
                "events"):
        assert key in d
    assert d["npe_avg_m"] == pytest.approx(0.1, abs=1e-5)
    assert [x["npe_avg_m"] for x in d["compare"]] == [pytest.approx(0.3, abs=1e-5), None]
    for name in ("trajectory_3d", "error", "disturbance", "solve_time", "setpoint_rate"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:4] == b"\x89PNG"
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 5
    md = (out / "report.md").read_text()
    assert "![3-D trajectory against the reference](trajectory_3d.png)" in md and "## Comparison" in md


def test_cli_standard_only_reports_missing_figures(tmp_path, capsys):
    c = circle_flight(tmp_path, duration_s=2.0, standard_only=True)
    out = tmp_path / "out"
    assert main([str(c), "--out", str(out), "--json", "-", "--no-progress"]) == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)  # stdout is only the JSON with --json -
    assert d["npe_avg_m"] is None and "npe" in d["unavailable"]
    assert "tracking: unavailable" in cap.err
    assert (out / "trajectory_3d.png").exists() and (out / "setpoint_rate.png").exists()
    assert not (out / "disturbance.png").exists() and not (out / "solve_time.png").exists()
    md = (out / "report.md").read_text()
    assert "Disturbance estimate against truth: unavailable" in md


def test_signed_mavlink2_frames(tmp_path):
    fl = FlightLog(tmp_path, prefix="signed")
    s = fl.ap.signing
    s.secret_key, s.link_id, s.timestamp, s.sign_outgoing = bytes(range(32)), 1, 1000, True
    for k in range(20):
        fl.lpn(0.02 * k, (0.1 * k, 0.0, -1.0))
    path = fl.close()
    raw = path.read_bytes()
    assert raw[8] == 0xFD and raw[10] & 1  # signed: 13 more bytes after the CRC
    fa = analyze_tlog(path)
    assert fa.records == 20 and fa.skipped == []
    assert fa.series.pos[:, 0] == pytest.approx([0.1 * k for k in range(20)], abs=1e-6)


@pytest.mark.parametrize("mode_id, name", [(4, "GUIDED"), (20, "GUIDED_NOGPS")])
def test_ardupilot_guided_modes_count_as_engaged(tmp_path, mode_id, name):
    """Defect 2 (issue 11): an ArduPilot tlog without our internals (no RM_FS) flown in
    GUIDED_NOGPS, the mode the service asks ArduPilot for, had no engaged samples."""
    ml = mavutil.mavlink
    fl = FlightLog(tmp_path, prefix=f"apm{mode_id}")
    for k in range(30):
        t = 0.1 * k
        mode = mode_id if 10 <= k < 20 else 5  # copter GUIDED or GUIDED_NOGPS / LOITER
        if k % 5 == 0:
            fl._put(t, ml.MAVLink_heartbeat_message(ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                    ARMED, mode, ml.MAV_STATE_ACTIVE, 3), fl.ap)
        fl.lpn(t + 0.001, (0.0, 0.2 if mode == mode_id else 3.0, -1.0))
        fl.debug_vect(t + 0.002, tm.REF_NED, (0.1 * k, 0.0, -1.0))
    fa = analyze_tlog(fl.close())
    assert [e["text"] for e in fa.events if e["type"] == "mode"] == [
        "LOITER", f"LOITER -> {name}", f"{name} -> LOITER"]
    assert fa.engaged_samples == 10
    assert fa.npe_avg_m == pytest.approx(0.2, abs=1e-6)


def test_global_position_only_still_gives_a_trajectory(tmp_path):
    ml = mavutil.mavlink
    fl = FlightLog(tmp_path, prefix="gpi")
    fl.heartbeat_ap(0.0, PX4_POSCTL, ARMED)
    for k in range(50):  # 1e-5 deg of latitude per step = 1.1132 m at the equator
        fl._put(0.1 * k, ml.MAVLink_global_position_int_message(100 * k, 1000 * k, 0, 10000, 5000 + 100 * k,
                                                                0, 0, 0, 0), fl.ap)
    fa = analyze_tlog(fl.close())
    assert fa.position_source.startswith("GLOBAL_POSITION_INT") and fa.position_samples == 50
    n = fa.series.pos[:, 0]
    # along a meridian PX4's projection (roam_mav.frames, its sphere) is the arc itself
    from roam_mav.frames import EARTH_RADIUS_M
    assert n[-1] == pytest.approx(49 * 1e-4 * math.pi / 180 * EARTH_RADIUS_M, rel=1e-9)
    assert fa.series.pos[-1, 2] == pytest.approx(-(5.0 + 4.9))
    assert fa.npe_avg_m is None and "npe" in fa.unavailable and fa.setpoint_rate_hz is None


def test_lockstep_clock_ratio_is_noted(tmp_path):
    fl = FlightLog(tmp_path, prefix="lock")
    for k in range(100):  # the vehicle clock runs 4x the log clock
        fl.lpn(0.01 * k, (0.0, 0.0, -1.0), boot_ms=40 * k)
        if k != 50:
            fl.set_attitude_target(0.01 * k + 0.002)
    fa = analyze_tlog(fl.close(), progress=True)
    assert fa.clock_ratio == pytest.approx(4.0)
    assert any("4.00x the log clock" in n for n in fa.notes)
    assert fa.time_base == "vehicle"
    assert fa.duration_log_s == pytest.approx(0.992) and fa.duration_s == pytest.approx(3.96)
    assert fa.setpoint_rate_log_hz == pytest.approx(98 / 0.99)
    assert fa.setpoint_rate_hz == pytest.approx(98 / 3.96)  # one every 40 ms of vehicle time
    assert fa.setpoint_max_gap_ms == pytest.approx(80.0)
    assert fa.latency_ms["median"] == pytest.approx(2.0, abs=1e-6)  # latency: log clock
    assert fa.series.t_pos[-1] == pytest.approx(3.96)
    assert fa.state_rate_hz == pytest.approx(25.0) and fa.state_max_gap_ms == pytest.approx(40.0)
    assert fa.state_max_gap_log_ms == pytest.approx(10.0)


def test_bench_runs_and_reports_time_and_rss(tmp_path, capsys):
    from roam_mav.harness import analyzebench as bench

    assert bench.main(["--minutes", "0.05", "--dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "analysis wall time:" in out and "peak RSS:" in out
    assert "npe_avg_m 0.1200 (built with 0.12), setpoint_rate_hz 50.00" in out


def _brute_polyline_distance(p, v):
    a, b = v[:-1], v[1:]
    ab = b - a
    L2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    s = np.clip(np.einsum("kij,ij->ki", p[:, None, :] - a[None], ab) / L2, 0, 1)
    d = p[:, None, :] - (a[None] + s[..., None] * ab[None])
    return np.sqrt(np.min(np.einsum("kij,kij->ki", d, d), axis=1))


def test_repeated_laps_collapse_to_one_chain_with_the_same_errors():
    from roam_mav.analyze.core import reference_chains

    a = 2 * np.pi * np.arange(100) / 100
    lap = np.c_[2 * np.cos(a), 2 * np.sin(a), -2 * np.ones(100)].astype(np.float32).astype(float)
    ref = np.vstack([lap] * 30 + [lap[:37]])  # 30 laps and a bit, exactly repeated (float32)
    chains = reference_chains(ref)
    # one lap and its closing segment, split in two where it closes: distinct vertices in each
    assert len(chains) == 2 and sum(len(c) - 1 for c in chains) == 100
    assert all(len(np.unique(c, axis=0)) == len(c) for c in chains)
    rng = np.random.default_rng(3)
    p = ref[rng.integers(0, len(ref), 400)] + rng.normal(scale=0.2, size=(400, 3))
    r = npe_from_samples(p, ref)
    assert np.all(r.errors <= PathDistance(ref)(p) + 1e-12)  # never worse than the whole sequence
    assert r.errors == pytest.approx(_brute_polyline_distance(p, ref), abs=1e-12)
    # a path that revisits part of itself, then goes elsewhere: several chains, same point set
    ref2 = np.vstack([lap[:60], lap[20:50], np.c_[np.linspace(0, 5, 40), np.zeros(40), -3 * np.ones(40)]])
    assert len(reference_chains(ref2)) > 1
    p2 = rng.normal(scale=2.0, size=(300, 3))
    assert npe_from_samples(p2, ref2).errors == pytest.approx(_brute_polyline_distance(p2, ref2), abs=1e-9)


def test_long_statustext_chunks_are_joined(tmp_path):
    ml = mavutil.mavlink
    fl = FlightLog(tmp_path, prefix="st")
    long = "roam-mav: stale_state: state stale 102 ms, setpoints stopped, waiting"
    a, b = long[:50].encode(), long[50:].encode()
    fl._put(0.1, ml.MAVLink_statustext_message(ml.MAV_SEVERITY_WARNING, a, 7, 0), fl.svc)
    fl._put(0.2, ml.MAVLink_statustext_message(ml.MAV_SEVERITY_INFO, b"short one", 0, 0), fl.ap)
    fl._put(0.3, ml.MAVLink_statustext_message(ml.MAV_SEVERITY_WARNING, b, 7, 1), fl.svc)
    fl._put(0.4, ml.MAVLink_statustext_message(ml.MAV_SEVERITY_WARNING, b"next", 8, 0), fl.svc)
    fa = analyze_tlog(fl.close())
    texts = [(round(e["t_s"], 1), e["text"]) for e in fa.events if e["type"] == "statustext"]
    assert texts == [(0.0, long), (0.1, "short one"), (0.3, "next")]


def test_odometry_state_source(tmp_path):
    ml = mavutil.mavlink
    fl = FlightLog(tmp_path, prefix="odom")
    nan21 = [float("nan")] * 21
    for k in range(20):
        t = 0.02 * k
        frame = ml.MAV_FRAME_LOCAL_NED if k != 7 else ml.MAV_FRAME_BODY_FRD  # k = 7: not a local frame
        m = ml.MAVLink_odometry_message(int(t * 1e6), frame, ml.MAV_FRAME_BODY_FRD, 0.1 * k, 0.25, -2.0,
                                        [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, nan21, nan21, 0, 0, 100)
        fl._put(t, m, fl.ap)
        fl.debug_vect(t + 0.001, tm.REF_NED, (0.1 * k, 0.0, -2.0))
        fl.nvf(t + 0.001, tm.FAILSAFE, FS["engaged"])
    fa = analyze_tlog(fl.close())
    assert fa.position_source == "ODOMETRY from 1:1" and fa.position_samples == 19
    assert fa.npe_avg_m == pytest.approx(0.25, abs=1e-6)
    assert fa.state_rate_hz == pytest.approx(18 / 0.38)


def test_lockstep_wall_time_before_the_first_state_is_no_vehicle_time(tmp_path):
    """Issue 11, defect 8: the service's start-up (here 0.5 s of its heartbeats) was
    extrapolated with the clock ratio into vehicle time: a flight's duration grew by 4 x 0.5 s
    and every event moved with it."""
    fl = FlightLog(tmp_path, prefix="lockstart")
    for k in range(5):
        fl.heartbeat_svc(0.1 * k)
    for k in range(100):  # the vehicle clock runs 4x the log clock, from log time 0.5 s
        fl.lpn(0.5 + 0.01 * k, (0.0, 0.0, -1.0), boot_ms=40 * k)
        if k == 50:
            fl.statustext(0.5 + 0.01 * k + 0.001, "halfway")
        fl.set_attitude_target(0.5 + 0.01 * k + 0.002)
    fa = analyze_tlog(fl.close())
    assert fa.time_base == "vehicle"
    assert fa.duration_s == pytest.approx(3.96)  # the vehicle's time_boot_ms span
    ev = next(e for e in fa.events if e["text"] == "halfway")
    assert ev["t_s"] == pytest.approx(2.0)  # at the state before it: boot 2000 ms


def test_a_log_clock_that_steps_back_is_noted_not_a_negative_duration(tmp_path):
    fl = FlightLog(tmp_path, prefix="back")
    for k in range(50):
        fl.lpn(0.02 * k, (0.0, 0.0, -1.0), boot_ms=20 * k)
    fl.heartbeat_svc(-3.0)  # the host clock stepped back 4 s before the last record
    fa = analyze_tlog(fl.close())
    assert fa.duration_log_s is None and fa.duration_s is None
    assert "stepped back" in fa.unavailable["duration_log"]
    assert any("stepped back" in n for n in fa.notes)


def test_a_pilot_override_is_an_override_event_not_a_failsafe(tmp_path):
    fl = FlightLog(tmp_path, prefix="override")
    for k in range(20):
        fl.lpn(0.02 * k, (0.0, 0.0, -1.0), boot_ms=20 * k)
        code = tm.FAILSAFE_CODES["engaged"] if k < 10 else tm.FAILSAFE_CODES["pilot_override"]
        fl.nvf(0.02 * k + 0.001, tm.FAILSAFE, float(code))
    fa = analyze_tlog(fl.close())
    kinds = {e["type"] for e in fa.events if "pilot_override" in e["text"]}
    assert kinds == {"override"}


def _switch_flight(tmp_path, prefix, foreign_until_end=True):
    """Engaged by RM_FS for 2 s; the autopilot echoes our setpoints at 10 Hz until the pilot's
    switch at 1.3 s, its own after; RM_FS says pilot_override only at 2.0 s (the heartbeat)."""
    fl = FlightLog(tmp_path, prefix=prefix)
    for k in range(125):
        t = 0.02 * k
        fl.lpn(t, (0.0, 0.0, -1.0), boot_ms=20 * k)
        code = "engaged" if t < 2.0 else "pilot_override"
        fl.nvf(t + 0.001, tm.FAILSAFE, float(tm.FAILSAFE_CODES[code]))
        thrust = 0.5 + 1e-4 * k
        fl.set_attitude_target(t + 0.002, thrust=thrust)
        if k % 5 == 0:
            switched = t >= 1.3 and (foreign_until_end or abs(t - 1.4) < 1e-9)
            fl.attitude_target(t + 0.003, 0.42 if switched else 0.5 + 1e-4 * (k - 1))
    return analyze_tlog(fl.close())


def test_the_engaged_window_ends_at_the_first_echo_that_is_not_ours(tmp_path):
    """Issue 11, defect 8: the window ran until the heartbeat that showed the pilot's switch
    (1 Hz), so samples flown by the autopilot's own loop counted as ours."""
    fa = _switch_flight(tmp_path, "switch")
    assert fa.engaged_samples == 66  # t = 0 .. 1.30 s (the first foreign echo: 1.303 s), not 100
    assert any("not ours" in n and "0.70 s before" in n for n in fa.notes)


def test_one_stray_echo_does_not_end_the_engagement(tmp_path):
    fa = _switch_flight(tmp_path, "stray", foreign_until_end=False)
    assert fa.engaged_samples == 100
    assert not any("not ours" in n for n in fa.notes)
