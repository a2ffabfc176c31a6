"""``roam-mav bench --suite faults`` (roam_mav/harness/faultbench.py): the saturation figure on
hand-made setpoints and a hand-made tlog, the command line's refusals, and the real suite (SITL
+ service processes over loopback UDP) on clean + 20 % loss for ROAM, a few seconds each."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from pymavlink import mavutil

from roam_mav import frames
from roam_mav.harness import bench
from roam_mav.harness import faultbench as fb
from roam_mav.service.config import load_service_config
from roam_mav.tlog import TlogWriter

ml = mavutil.mavlink
LIM = fb.Limits(tilt_max_rad=math.radians(35.0), roll_rad=(-0.43, 0.43), pitch_rad=(-0.43, 0.43),
                thrust=(0.05, 0.95), ts_s=0.02)


def test_limits_come_from_the_service_config_and_its_preset():
    lim = fb.limits_from_config()
    scfg = load_service_config(str(fb.DEFAULT_SERVICE_CONFIG))
    cfg = scfg.controller_config()
    assert lim.tilt_max_rad == pytest.approx(math.radians(scfg.setpoint.tilt_max_deg))
    assert lim.roll_rad == (cfg.mpc.u_min[1], cfg.mpc.u_max[1])
    assert lim.pitch_rad == (cfg.mpc.u_min[2], cfg.mpc.u_max[2])
    # linear thrust model: normalized = T / thrust_max_n, within the service's clamp
    tmax = scfg.setpoint.thrust_max_n or cfg.vehicle.thrust_max_n
    assert lim.thrust[0] == pytest.approx(max(scfg.setpoint.thrust_min, cfg.mpc.u_min[0] / tmax))
    assert lim.thrust[1] == pytest.approx(min(scfg.setpoint.thrust_max, cfg.mpc.u_max[0] / tmax))
    assert lim.ts_s == cfg.mpc.ts_s


def test_saturation_runs_on_a_hand_made_sequence():
    t = np.round(np.arange(16) * 0.02, 3)
    roll = np.zeros(16)
    pitch = np.zeros(16)
    thrust = np.full(16, 0.5)
    roll[2:4] = 0.4295        # within 1e-3 rad of the 0.43 bound: at the limit
    roll[5] = 0.428           # 2e-3 inside: not at the limit
    pitch[7] = -0.5           # beyond the bound (a clamp would bring it back): at the limit
    thrust[8:10] = 0.9495     # within 1e-3 of the upper thrust bound: 7..9 one run of three
    thrust[11] = 0.0505       # within 1e-3 of the lower bound
    roll[12], pitch[12] = 0.42, 0.42   # each inside its bound, the tilt 33.6 deg: not saturated
    roll[14:] = 0.45          # beyond the roll bound to the end of the log
    s = fb.saturation(t, roll, pitch, thrust, LIM)
    # 7 (pitch), 8-9 (thrust): from 0.14 to the first free setpoint at 0.20
    assert s["max_saturation_run_s"] == pytest.approx(0.06)
    assert s["max_saturation_run_start_s"] == pytest.approx(0.14)
    assert s["max_tilt_run_s"] == pytest.approx(0.04)        # 2-3: 0.04 .. 0.08; 14-15: 0.28 .. 0.32
    assert s["max_thrust_run_s"] == pytest.approx(0.04)      # 8-9: 0.16 .. 0.20
    assert s["tilt_limit_setpoints"] == 2 + 1 + 2
    assert s["thrust_limit_setpoints"] == 3
    # the service's tilt clamp (35 deg), with no per-axis bound: 0.45, 0.45 is 35.9 deg
    tilt_only = fb.Limits(tilt_max_rad=math.radians(35.0), roll_rad=None, pitch_rad=None,
                          thrust=(0.05, 0.95), ts_s=0.02)
    tilt, thr = fb.at_limit([0.45, 0.42, 0.6108], [0.45, 0.42, 0.0], [0.5] * 3, tilt_only)
    assert tilt.tolist() == [True, False, True] and not thr.any()
    # the log ends saturated: the run lasts one period past the last setpoint
    run, t0 = fb.longest_run(t, np.r_[np.zeros(10, bool), np.ones(6, bool)], 0.02)
    assert (run, t0) == (pytest.approx(0.12), pytest.approx(0.2))
    # a gap in the stream (lost states): the held setpoint counts until the next one
    run, _ = fb.longest_run([0.0, 0.02, 0.5, 0.52], [False, True, False, False], 0.02)
    assert run == pytest.approx(0.48)
    assert fb.longest_run([], [], 0.02) == (0.0, None)


def _frame(sysid, compid, msg) -> bytes:
    return msg.pack(ml.MAVLink(io.BytesIO(), srcSystem=sysid, srcComponent=compid))


def test_setpoints_are_read_back_from_a_tlog_in_vehicle_time(tmp_path):
    """States from the autopilot (1/1), setpoints from the service (1/191) with an attitude
    made by the service's own conversion; a foreign setpoint (1/190) is not counted."""
    w = TlogWriter(tmp_path, prefix="hand")
    t_us = 1_765_600_000_000_000
    att = [(0.0, 0.0, 0.5), (0.43, 0.0, 0.5), (0.1, -0.43, 0.5), (0.0, 0.0, 0.9495), (0.2, 0.1, 0.6)]
    for k, (r, p, thr) in enumerate(att):
        boot = 1000 + 20 * k
        w.write(_frame(1, 1, ml.MAVLink_local_position_ned_message(boot, 0, 0, -2, 0, 0, 0)), t_us)
        q, rates = frames.attitude_setpoint_to_ned(r, p, 1.0, 0.0, 0.0, 0.0)
        t_us += 300
        w.write(_frame(1, 191, ml.MAVLink_set_attitude_target_message(
            7, 1, 1, 0, q, *rates, thr)), t_us)
        w.write(_frame(1, 190, ml.MAVLink_set_attitude_target_message(
            7, 1, 1, 0, (1, 0, 0, 0), 0, 0, 0, 0.99)), t_us)
        t_us += 1000  # the log clock runs on faster than the vehicle's: lockstep
    w.close()
    sp = fb.setpoints_from_tlog(w.path)
    assert sp["t_s"].tolist() == pytest.approx([1.0, 1.02, 1.04, 1.06, 1.08])
    assert sp["roll"] == pytest.approx([a[0] for a in att], abs=1e-6)
    assert sp["pitch"] == pytest.approx([a[1] for a in att], abs=1e-6)
    assert sp["thrust"] == pytest.approx([a[2] for a in att], abs=1e-6)
    s = fb.saturation(sp["t_s"], sp["roll"], sp["pitch"], sp["thrust"], LIM)
    assert s["max_saturation_run_s"] == pytest.approx(0.06)  # 1.02 .. 1.08
    assert fb.state_delivery(sp["t_pos_s"], 0.02) == 1.0
    assert fb.state_delivery([1.0, 1.04, 1.06, 1.08], 0.02) == pytest.approx(0.8)


def test_bad_command_lines_are_refused_with_the_known_names(capsys):
    with pytest.raises(SystemExit) as e:
        bench.main(["--suite", "faults", "--faults", "loss30"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "unknown fault loss30" in err and "known: clean, loss10, loss20, loss40" in err
    with pytest.raises(SystemExit):
        bench.main(["--suite", "faults", "--controllers", "pid"])
    assert "known: roam, baseline" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--suite", "faults", "--duration", "0"])
    with pytest.raises(SystemExit):
        bench.main(["--faults", "loss20"])  # the controller benchmark takes none of them
    assert "need --suite faults" in capsys.readouterr().err
    assert fb.parse_faults("delay50ms,loss20,clean") == ["clean", "delay50ms", "loss20"]


FIGURES = ("npe_avg_m", "npe_max_m", "ratio_to_clean", "engaged_s", "max_saturation_run_s",
           "state_delivery")


def test_the_real_suite_clean_and_20_percent_loss(tmp_path, capsys):
    """The instrument, not the service: the clean flight must fly and give finite figures; the
    lossy one either flies (finite figures) or is a failed row with its reason (the service may
    not engage under loss), and in both cases the fault must be seen to act."""
    out = tmp_path / "json" / "faults.json"
    rc = bench.main(["--suite", "faults", "--faults", "loss20", "--controllers", "roam",
                     "--duration", "4", "--seed", "3", "--engage-timeout", "20",
                     "--out", str(tmp_path / "run"), "--json", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "roam avg (m)" in printed and "loss20" in printed
    doc = json.loads(out.read_text())
    assert doc["seed"] == 3 and doc["duration_s"] == 4
    assert list(doc["faults"]) == ["clean", "loss20"]
    assert doc["fault_links"] == [0]  # the ground station's link stays clean
    clean, loss = doc["faults"]["clean"]["roam"], doc["faults"]["loss20"]["roam"]
    assert loss["sitl_args"] == ["--set", "faults.link.loss=0.2", "--set", "faults.link.links=[0]"]
    assert clean["sitl_args"] == []
    assert clean["status"] == "ok", clean["reason"]
    for r in (clean, loss) if loss["status"] == "ok" else (clean,):
        for k in FIGURES:
            assert r[k] is not None and math.isfinite(r[k]), (k, r[k])
        assert isinstance(r["stale_events"], int)
        assert r["phases"]["engaged"] >= 1
        assert 0.0 < r["engaged_s"] <= 4.5  # under loss the service may be engaged for less
        assert r["npe_max_m"] >= r["npe_avg_m"] > 0
    if loss["status"] != "ok":
        assert loss["reason"]
        assert loss["ratio_to_clean"] is None or math.isfinite(loss["ratio_to_clean"])
        assert f"roam FAILED: {fb.short_reason(loss['reason'])}" in printed
    else:
        assert loss["ratio_to_clean"] == pytest.approx(loss["npe_avg_m"] / clean["npe_avg_m"])
    assert clean["ratio_to_clean"] == 1.0
    assert 3.5 <= clean["engaged_s"] <= 4.5
    # the fault acted: the service logged every state of the clean flight and about 80 % of
    # them under 20 % loss (LOCAL_POSITION_NED is a packet of its own)
    assert clean["state_delivery"] == 1.0
    assert 0.7 < loss["state_delivery"] < 0.9
    assert doc["checks"]["loss20"]["roam_ratio_max"] == 2.0


def test_a_long_delay_is_compensated_from_the_first_engaged_step(tmp_path):
    """Issue 10: the loop delay was measured only from the echoes of engaged setpoints, so the
    first 0.3 s of a flight on a 100 ms (each way) link were compensated as no delay: the
    observer took the delay for a disturbance (20 rad/s^2 angular, 4.8 m/s^2 vertical within
    0.16 s) and the vehicle went 1.4 m off its path. The TIMESYNC round trip, measured from
    the start, is compensated until the echoes come."""
    from pymavlink import mavutil

    out = tmp_path / "faults.json"
    rc = bench.main(["--suite", "faults", "--faults", "delay100ms", "--controllers", "roam",
                     "--duration", "3", "--realtime", "--engage-timeout", "30",
                     "--out", str(tmp_path / "run"), "--json", str(out)])
    assert rc == 0
    r = json.loads(out.read_text())["faults"]["delay100ms"]["roam"]
    assert r["status"] == "ok", r["reason"]
    tlog = next((tmp_path / "run" / "roam" / "delay100ms" / "tlogs").glob("*.tlog"))
    summary = json.loads(tlog.with_suffix(".summary.json").read_text())
    assert 180.0 <= summary["timesync_rtt_ms"] <= 260.0, summary["timesync_rtt_ms"]
    m = mavutil.mavlink_connection(str(tlog))
    t_engaged, t_v, worst = None, None, {"DHAT_LIN": 0.0, "DHAT_ANG": 0.0}
    while (msg := m.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT", "DEBUG_VECT"])) is not None:
        if msg.get_type() == "LOCAL_POSITION_NED":
            t_v = msg.time_boot_ms
        elif msg.get_type() == "STATUSTEXT" and "engaged" in msg.text and t_engaged is None:
            t_engaged = t_v
        elif (msg.get_type() == "DEBUG_VECT" and t_engaged is not None and t_v is not None
              and t_v - t_engaged <= 1000 and msg.name in worst):
            worst[msg.name] = max(worst[msg.name], abs(msg.x), abs(msg.y), abs(msg.z))
    assert t_engaged is not None
    print(f"round trip {summary['timesync_rtt_ms']:.0f} ms; over the first second |d_hat| max "
          f"{worst['DHAT_LIN']:.2f} m/s^2 linear (fed to the MPC), {worst['DHAT_ANG']:.2f} "
          f"rad/s^2 angular; NPE avg {r['npe_avg_m']:.4f} m, max {r['npe_max_m']:.3f} m")
    # the paper's disturbance is 0.75 m/s^2 and 0.5 rad/s^2 at most; the angular channels (not
    # fed: the autopilot's rate loop rejects them) carry the model's own error under the delay
    assert worst["DHAT_LIN"] < 2.0
    assert worst["DHAT_ANG"] < 10.0
    assert r["npe_max_m"] < 0.5
