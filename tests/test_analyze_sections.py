"""The sections of ``roam-mav analyze``, each fed small hand-built streams (no tlog, no socket)."""

import numpy as np
import pytest

from roam_mav import telemetry as tm
from roam_mav.analyze.core import (
    Clock,
    engagement_section,
    events_section,
    latency_section,
    observer_section,
    read_section,
    setpoints_section,
    solver_section,
    tracking_section,
    trajectory_section,
    vehicle_section,
)
from roam_mav.analyze.extract import Streams
from roam_mav.analyze.reader import ScanReport, Skip
from roam_mav.frames import EARTH_RADIUS_M
from roam_mav.harness.synth import ARMED, DISARMED, PX4_OFFBOARD, PX4_POSCTL

T0 = 1_000_000_000_000_000.0  # us since the epoch
AP, GCS, SVC = 0x0101, 0xFF00, 0x01BF
FS = tm.FAILSAFE_CODES


def hb(t_s, mode=PX4_POSCTL, base=ARMED, src=AP, vtype=2, autopilot=12, status=4):
    return [T0 + t_s * 1e6, src, mode, vtype, autopilot, base, status]


def lpn(t_s, x, y=0.0, z=-2.0, src=AP, boot_ms=None):
    return [T0 + t_s * 1e6, src, t_s * 1e3 if boot_ms is None else boot_ms, x, y, z, 0, 0, 0]


def nvf(t_s, value, src=SVC):
    return [T0 + t_s * 1e6, src, t_s * 1e3, value]


def dv(t_s, xyz, src=SVC, time_usec=None):
    return [T0 + t_s * 1e6, src, t_s * 1e6 if time_usec is None else time_usec, *xyz]


def sections(s):
    veh = vehicle_section(s)
    traj = trajectory_section(s, veh, T0)
    return veh, traj, engagement_section(s, veh, traj)


def test_vehicle_is_the_autopilot_not_the_gcs_or_the_service():
    s = Streams.of(heartbeats=[hb(0, src=GCS, vtype=6, autopilot=8), hb(0.1, src=SVC, vtype=18, autopilot=8),
                               hb(0.2), hb(1.2)])
    veh = vehicle_section(s)
    assert veh.vehicle == {"autopilot_source": "1:1", "autopilot": 12, "type": 2}
    assert veh.service_hb and len(veh.ap_hb) == 2
    other = vehicle_section(Streams.of(heartbeats=[hb(0, src=0x0201), hb(1, src=0x0201), hb(2, src=0x0301)]))
    assert other.vehicle["autopilot_source"] == "2:1"  # no 1:1: the commonest vehicle source
    none = vehicle_section(Streams.of(heartbeats=[hb(0, src=GCS, vtype=6, autopilot=8)]))
    assert none.vehicle["autopilot"] is None and not none.service_hb


def test_trajectory_source_clock_and_state_stream():
    rows = [lpn(0.02 * k, 0.1 * k) for k in range(20)] + [lpn(0.5, 9.0, src=0x0202)]
    s = Streams.of(heartbeats=[hb(0)], lpn=rows)
    traj = trajectory_section(s, vehicle_section(s), T0)
    assert traj.position_source == "LOCAL_POSITION_NED from 1:1" and traj.local_frame
    assert len(traj.pos) == 20 and any("2 sources" in n for n in traj.notes)
    assert traj.time_base == "log" and traj.clock_ratio == pytest.approx(1.0)
    assert traj.state_rate_hz == pytest.approx(50.0) and traj.state_max_gap_ms == pytest.approx(20.0)
    # the vehicle clock at 4x: vehicle time
    s4 = Streams.of(lpn=[lpn(0.01 * k, 0.0, boot_ms=40 * k) for k in range(20)])
    t4 = trajectory_section(s4, vehicle_section(s4), T0)
    assert t4.time_base == "vehicle" and t4.clock_ratio == pytest.approx(4.0)
    assert t4.clock.rel(T0 + 0.19e6) == pytest.approx(0.76)
    assert t4.state_max_gap_ms == pytest.approx(40.0) and t4.state_max_gap_log_ms == pytest.approx(10.0)


def test_trajectory_from_global_position_is_not_local():
    g = [[T0 + 1e5 * k, AP, 100 * k, 100 * k, 0, 10000, 5000] for k in range(5)]
    traj = trajectory_section(Streams.of(gpi=g), vehicle_section(Streams.of()), T0)
    assert not traj.local_frame and traj.position_source.startswith("GLOBAL_POSITION_INT")
    assert traj.pos[-1, 0] == pytest.approx(4e-5 * np.pi / 180 * EARTH_RADIUS_M)  # frames' sphere
    empty = trajectory_section(Streams.of(), vehicle_section(Streams.of()), T0)
    assert "trajectory" in empty.unavailable and empty.state_rate_hz is None


def test_engagement_by_rm_fs_then_by_mode_then_all():
    pos = [lpn(0.1 * k, 0.0) for k in range(10)]
    fs = [nvf(0.1 * k + 0.001, FS["engaged"] if 3 <= k < 7 else FS["stopped"]) for k in range(10)]
    _, _, eng = sections(Streams.of(lpn=pos, nvf={tm.FAILSAFE: fs}))
    assert eng.engaged.tolist() == [3 <= k < 7 for k in range(10)]
    assert eng.source == "RM_FS == engaged" and eng.samples == 4
    assert eng.engaged_s == pytest.approx(0.3)
    _, _, by_mode = sections(Streams.of(lpn=pos, heartbeats=[hb(0), hb(0.45, PX4_OFFBOARD)]))
    assert by_mode.engaged.tolist() == [k >= 5 for k in range(10)] and by_mode.source.startswith("autopilot")
    _, _, never = sections(Streams.of(lpn=pos, heartbeats=[hb(0)]))
    assert never.samples == 0 and any("never engaged" in n for n in never.notes)
    _, _, alls = sections(Streams.of(lpn=pos))
    assert alls.samples == 10 and alls.source.startswith("all samples")


def test_tracking_npe_rmse_convergence_and_live_npe():
    pos = [lpn(0.1 * k, 0.5 * k, y=0.3 if k < 2 else 0.1) for k in range(10)]
    ref = [dv(0.1 * k, (0.5 * k, 0.0, -2.0)) for k in range(10)]
    live = [nvf(0.1 * k + 0.002, 0.1) for k in range(10)]
    s = Streams.of(lpn=pos, dv={tm.REF_NED: ref}, nvf={tm.NPE: live})
    _, traj, eng = sections(s)
    trk = tracking_section(s, traj, eng, converge_threshold_m=0.2)
    assert trk.npe == pytest.approx([0.3, 0.3] + [0.1] * 8)
    assert trk.npe_avg_m == pytest.approx(0.14) and trk.npe_terminal_m == pytest.approx(0.1)
    assert trk.rmse_m["e"] == pytest.approx(np.sqrt((2 * 0.09 + 8 * 0.01) / 10))
    assert trk.rmse_m["n"] == pytest.approx(0.0) and trk.rmse_m["d"] == pytest.approx(0.0)
    assert trk.time_to_converge_s == pytest.approx(0.2)
    assert trk.live_npe_avg_m == pytest.approx(0.1) and trk.live_npe_last_m == pytest.approx(0.1)
    assert trk.unavailable == {}
    never = tracking_section(s, traj, eng, converge_threshold_m=0.05)
    assert never.time_to_converge_s is None
    assert "never stayed within 0.05" in never.unavailable["time_to_converge"]


def test_tracking_says_why_there_is_no_npe():
    pos = [lpn(0.1 * k, 0.0) for k in range(5)]
    s = Streams.of(lpn=pos)
    _, traj, eng = sections(s)
    trk = tracking_section(s, traj, eng)
    assert trk.npe_avg_m is None and trk.unavailable["npe"] == "no REF_NED reference in the log"
    assert trk.unavailable["rmse"] == trk.unavailable["npe"] and trk.unavailable["live_npe"]
    g = [[T0 + 1e5 * k, AP, 100 * k, 100 * k, 0, 10000, 5000] for k in range(5)]
    sg = Streams.of(gpi=g, dv={tm.REF_NED: [dv(0.1 * k, (0, 0, 0)) for k in range(5)]})
    _, traj, eng = sections(sg)
    assert "local" in tracking_section(sg, traj, eng).unavailable["npe"]


def test_setpoints_rate_gaps_and_jitter():
    ts = [0.02 * k for k in range(50) if k != 20]  # one missing: a 40 ms gap at 0.38 s
    sp = [[T0 + t * 1e6, SVC, 82, 0.5, np.nan, np.nan] for t in ts]
    sec = setpoints_section(Streams.of(setpoints=sp), Clock(T0))
    assert sec.types == {"SET_ATTITUDE_TARGET": 49}
    assert sec.rate_hz == pytest.approx(48 / 0.98) and sec.rate_log_hz == pytest.approx(sec.rate_hz)
    assert sec.max_gap_ms == pytest.approx(40.0)
    assert sec.gaps == [{"t_s": pytest.approx(0.38), "gap_ms": pytest.approx(40.0)}]
    assert sec.jitter_ms > 0 and sec.interval_ms["median"] == pytest.approx(20.0)
    one = setpoints_section(Streams.of(setpoints=sp[:1]), Clock(T0))
    assert one.rate_hz is None and "fewer than two" in one.unavailable["setpoint_rate"]
    same = setpoints_section(Streams.of(setpoints=[sp[0], sp[0]]), Clock(T0))
    assert "do not advance" in same.unavailable["setpoint_rate"]


def test_latency_is_the_age_of_the_newest_state():
    s = Streams.of(lpn=[lpn(0.02 * k, 0.0) for k in range(10)],
                   setpoints=[[T0 + (0.02 * k + 0.0015) * 1e6, SVC, 82, 0.5, 0, 0] for k in range(10)])
    _, traj, _ = sections(s)
    lat = latency_section(s, traj)
    assert lat.latency_ms["median"] == pytest.approx(1.5) and lat.latency_ms["n"] == 10
    assert "latency" in latency_section(Streams.of(lpn=s.lpn), traj).unavailable


def test_solver_summaries_and_code_names():
    s = Streams.of(nvf={tm.SOLVE_US: [nvf(0.01 * k, 800 + k) for k in range(5)],
                        tm.WARM_START: [nvf(0, tm.WARM_START_CODES["shift"]), nvf(0.01, 99)],
                        tm.QP_STATUS: [nvf(0, tm.QP_STATUS_CODES["solved"])]})
    sol = solver_section(s, vehicle_section(s))
    assert sol.solve_us["median"] == pytest.approx(802) and sol.solve_us["n"] == 5
    assert sol.warm_start == {"shift": 1, "code_99": 1} and sol.qp_status == {"solved": 1}
    assert sol.service_present and sorted(sol.unavailable) == ["iterations", "step_latency"]
    bare = solver_section(Streams.of(), vehicle_section(Streams.of()))
    assert not bare.service_present and len(bare.unavailable) == 5


def test_observer_rmse_against_truth_at_the_vehicle_time():
    h = [dv(0.1 * k, (1.1, 0.0, 0.0), time_usec=1e5 * k) for k in range(5)]
    t = [dv(0.1 * k + 0.05, (1.0, 0.0, 0.0), src=AP, time_usec=1e5 * k) for k in range(5)]
    obs = observer_section(Streams.of(dv={tm.DHAT_LIN: h, tm.DTRU_LIN: t}), Clock(T0))
    assert obs.truth_present and obs.observer_rmse["lin"]["per_channel"] == pytest.approx([0.1, 0, 0])
    assert obs.observer_rmse["lin"]["n"] == 5 and "ang" not in obs.observer_rmse
    only = observer_section(Streams.of(dv={tm.DHAT_LIN: h}), Clock(T0))
    assert only.observer_rmse is None and "ground truth" in only.unavailable["observer_rmse"]


def test_events_modes_arming_failsafe_and_text():
    beats = [hb(0, base=DISARMED), hb(1), hb(2, PX4_OFFBOARD), hb(3, PX4_OFFBOARD, status=5)]
    s = Streams.of(heartbeats=beats,
                   nvf={tm.FAILSAFE: [nvf(2.1, FS["engaged"]), nvf(2.2, FS["engaged"]),
                                      nvf(2.5, FS["stale_state"])]},
                   statustext=[(T0 + 2.6e6, AP, 4, "hello")], statustext_dropped=3)
    evs = events_section(s, vehicle_section(s), Clock(T0))
    got = [(e["t_s"], e["type"], e["text"]) for e in evs.events]
    assert got == [(0.0, "mode", "POSCTL"), (1.0, "arming", "armed"), (2.0, "mode", "POSCTL -> OFFBOARD"),
                   (pytest.approx(2.1), "service", "service: engaged"),
                   (pytest.approx(2.5), "failsafe", "service: engaged -> stale_state"),
                   (pytest.approx(2.6), "statustext", "hello"),
                   (3.0, "failsafe", "system status ACTIVE -> CRITICAL")]
    assert evs.events[5]["severity"] == "WARNING"
    assert evs.notes == ["3 further STATUSTEXT messages not listed"]


def test_read_section_damage_and_durations():
    rep = ScanReport(path="x", first_t_us=int(T0), last_t_us=int(T0 + 2.5e6), skipped_regions=1,
                     skipped_bytes=17, skipped=[Skip(100, 17, "bad CRC")], unknown_ids={290: 3})
    red = read_section(rep, Clock(T0))
    assert red.duration_s == pytest.approx(2.5) and red.duration_log_s == pytest.approx(2.5)
    assert red.start_utc == "2001-09-09T01:46:40Z"
    assert red.notes == ["skipped 17 damaged bytes in 1 region(s)",
                         "message ids unknown to the dialect: [290]"]
    back = read_section(ScanReport(path="x", first_t_us=int(T0), last_t_us=int(T0 - 1e6)), Clock(T0))
    assert back.duration_log_s is None and back.duration_s is None and "duration_log" in back.unavailable
