"""End to end: roam-sitl (lockstep) and roam-mav run as two processes over loopback UDP, with
this test as the ground station on the SITL's second link (roam_mav.harness.demo.Flight).
Children are always stopped (the Flight context)."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

from roam_mav.harness.demo import ROOT, Flight, figures_from_tlog, fly, in_process

FLIGHT_S = 15.0


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e")
    return {name: fly(name, FLIGHT_S, out, quiet=True) for name in ("roam", "baseline")}


def test_paper_path_roam_within_reproduce_and_better_than_baseline(flights):
    ip = in_process("roam", 30.0)  # the in-process 30 s figure of the preset the service flies
    assert ip["preset"] == "attitude"
    reproduce = ip["npe_avg_m"]
    roam, base = flights["roam"], flights["baseline"]
    assert roam["npe_avg_m"] <= 1.5 * reproduce, (roam["npe_avg_m"], reproduce)
    assert roam["npe_avg_m"] < base["npe_avg_m"]
    for r in (roam, base):
        assert r["engaged_samples"] >= FLIGHT_S / 0.02 * 0.9
        assert r["setpoint_rate_hz"] == pytest.approx(50.0, rel=0.05)
        assert r["loop_latency_us"]["median"] is not None
        c = r["service_counters"]
        assert c.get("step_errors", 0) == 0 and c.get("nonfinite_setpoints", 0) == 0


def test_kill_triggers_offboard_loss_and_a_restart_reengages(tmp_path):
    """Signed: SITL, service and ground station sign everything and require signed frames;
    the restarted service starts from the signing timestamps the killed one persisted."""
    with Flight("roam", tmp_path / "kill", signing_key=os.urandom(32)) as f:
        f.start()
        f.takeoff()
        f.wait_engaged()
        f.fly(2.0)
        f.stop_service(signal.SIGKILL)
        gcs = f.gcs
        gcs.wait(lambda: any("Failsafe" in t and "offboard" in t for t in gcs.texts), 30,
                 "the SITL's offboard-loss failsafe")
        gcs.wait(lambda: not gcs.offboard(), 10, "the failsafe mode")
        n_texts = len(gcs.texts)
        f.start_service()
        t0 = gcs.sim_t
        f.wait_engaged(60)
        assert any("OFFBOARD" in t for t in gcs.texts[n_texts:])
        f.fly(1.0)
        assert gcs.offboard() and gcs.sim_t > t0
        assert f.stop_service() == 0  # SIGTERM: clean exit
        log = f.svc.output()
        tlog = f.tlog()
    assert "signing timestamps:" in log and "(1 streams)" in log  # the killed run's, reloaded
    assert "MAVLink 2 signing" in f.sitl.output()
    summary = json.loads(tlog.with_name(f"{tlog.stem}.summary.json").read_text())
    assert summary["link"].get("bad_signature", 0) == 0 and summary["link"].get("unsigned_dropped", 0) == 0
    # every frame in the restarted service's tlog, both directions, is signed
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    n = 0
    while (msg := m.recv_msg()) is not None:
        assert msg.get_msgbuf()[2] & 1, msg.get_type()
        n += 1
    assert n > 100


def test_telemetry_loss_stops_the_stream_and_says_so(tmp_path):
    extra = ["--set", "faults.telemetry_dropout_start_s=[9.0]",
             "--set", "faults.telemetry_dropout_duration_s=[2.0]"]
    with Flight("roam", tmp_path / "dropout", extra_sitl=extra) as f:
        f.start()
        f.takeoff()
        t_eng = f.wait_engaged()
        assert t_eng < 9.0, "engaged after the dropout window: the test needs a later window"
        gcs = f.gcs
        # the service stops streaming and asks for the autopilot's hold (engage.on_stale)
        gcs.wait(lambda: gcs.sim_t > 9.0 and not gcs.offboard(), 60,
                 "the autopilot's hold after the service stopped streaming")
        # telemetry returns at 11 s: the service re-engages (auto) only after priming again
        gcs.wait(lambda: gcs.sim_t > 11.5 and gcs.offboard(), 60, "the re-engagement")
        time.sleep(0.2)
        assert f.stop_service() == 0
        log = f.svc.output()
        tlog = f.tlog()
    assert "engaged -> stale_state: state stale" in log
    assert "command set mode hold (failsafe): accepted" in log
    assert "stale_state -> idle: state is back" in log
    assert log.count("-> engaged") >= 2
    fig = figures_from_tlog(tlog)
    assert fig["engaged_samples"] > 0
    # and it said so to the ground station: STATUSTEXT from component 191 in its tlog
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    texts = []
    while (msg := m.recv_match(type="STATUSTEXT")) is not None:
        if msg.get_srcComponent() == 191:
            texts.append(msg.text)
    assert any("stale" in t for t in texts), texts


@pytest.mark.parametrize("sitl_config, max_drift", [("configs/sitl_calm.toml", 0.5), (None, None)])
def test_short_dropout_after_a_pilot_engage_never_flies_open_loop(tmp_path, sitl_config, max_drift):
    """Defect 1 of issue 10: with auto_engage = false, a telemetry gap shorter than the
    autopilot's COM_OF_LOSS_T left OFFBOARD under a neutral stream that nobody controlled (2.1 m
    of drift in 10 s). Now the stream stops, the service asks for the autopilot's hold at once,
    and it stays silent until the pilot engages again. The drift is pinned in calm air; under
    the paper's disturbance (configs/sitl.toml) it is printed: there the SITL's own position
    hold wanders some 0.4 m, which is the autopilot's figure, not the service's."""
    import math

    from pymavlink import mavutil

    ML = mavutil.mavlink
    cfg = tmp_path / "service.toml"
    cfg.write_text('base = "service_demo"\n\n[engage]\nauto_engage = false\n')
    t_drop = 60.0
    extra = ["--set", f"faults.telemetry_dropout_start_s=[{t_drop}]",
             "--set", "faults.telemetry_dropout_duration_s=[0.5]"]
    with Flight("roam", tmp_path / "dropout", service_config=str(cfg), extra_sitl=extra,
                sitl_config=str(ROOT / sitl_config) if sitl_config else None) as f:
        f.start()
        f.takeoff()
        gcs = f.gcs
        gcs.wait(lambda: gcs.sim_t > 6.0, 60, "the takeoff")
        # the pilot switches to OFFBOARD (the service has been priming)
        for _ in range(50):  # until the service's stream makes OFFBOARD available
            if gcs.command(ML.MAV_CMD_DO_SET_MODE, 1, 6).result == ML.MAV_RESULT_ACCEPTED:
                break
            gcs.pump(0.1)
        gcs.wait(gcs.offboard, 10, "OFFBOARD")
        assert gcs.sim_t < t_drop - 1.0, "engaged too late for the dropout window"
        gcs.wait(lambda: gcs.sim_t >= t_drop - 0.05, 30, "the dropout")
        p0 = gcs.pos
        track = []

        def on_pos(m):
            track.append((m.time_boot_ms / 1000.0, m.x, m.y, m.z))

        gcs.handlers["LOCAL_POSITION_NED"] = on_pos
        t_end = time.monotonic() + 60
        while (not track or track[-1][0] < t_drop + 10.0) and time.monotonic() < t_end:
            gcs.pump(0.1)
            if track:
                gcs.sim_t = track[-1][0]
        assert track and track[-1][0] >= t_drop + 10.0
        assert not gcs.offboard()  # in the autopilot's hold (asked for by the service)
        assert f.stop_service() == 0
        log = f.svc.output()
    drift = max(math.dist(p0, p[1:]) for p in track)
    print(f"drift over the 10 s after a 0.5 s dropout ({sitl_config or 'configs/sitl.toml'}): "
          f"{drift:.3f} m")
    if max_drift is not None:
        assert drift <= max_drift, drift
    # the service stopped streaming and never primed while the autopilot was in OFFBOARD
    assert "engaged -> stale_state: state stale" in log
    assert "command set mode hold (failsafe): accepted" in log
    after = log[log.index("engaged -> stale_state"):]
    assert "-> priming" not in after.split("stale_state -> idle")[0]


@pytest.mark.parametrize("controller, factor", [("roam", 1.3), ("baseline", 1.3), ("baseline", 0.7)])
def test_hover_thrust_estimate_converges_on_an_airframe_30_percent_off(tmp_path, controller, factor):
    """Issue 12, deliverable 3: the SITL's rotors give 1/factor of the thrust commanded, so its
    hover throttle is 0.650 (or 0.350) where the controller's config says 0.500. With the estimate on,
    the thrust map's hover thrust is within 3 % of the truth within 5 s of the engagement
    (from the configured, 30 % wrong, start) and the vehicle hovers without a steady altitude
    error: also the baseline, which has no disturbance observer to absorb the error (without
    the estimate it hovers 11.7 cm low; the roam controller's observer absorbs it either way)."""
    import numpy as np
    from hover_flights import altitude_and_hover_from_tlog, converged_at, true_hover

    calm = ROOT / "configs" / "sitl_calm.toml"
    h_true = true_hover(calm, factor)
    cfg = tmp_path / "service.toml"
    cfg.write_text('base = "service_demo"\n\n[mission]\nkind = "hover"\n\n'
                   '[hover_thrust]\nenabled = true\n')
    r = fly(controller, 12.0, tmp_path, service_config=str(cfg), sitl_config=str(calm),
            extra_sitl=["--set", f"thrust_scale.initial={1.0 / factor}"], quiet=True)
    alt, hov = altitude_and_hover_from_tlog(r["tlog"])
    assert len(hov) > 50, "no RM_HOVER in the tlog"
    used = hov[:, 2]
    assert used[0] == pytest.approx(0.5, abs=0.03)  # it starts from the configured value
    t_conv = converged_at(hov, h_true)
    late = alt[alt[:, 0] > 8.0, 1]
    print(f"{controller}: hover thrust {used[-1]:.4f} (truth {h_true:.4f}), within 3 % from "
          f"{t_conv:.2f} s after the engagement; altitude error 8-12 s mean "
          f"{late.mean() * 100:+.2f} cm, max {np.abs(late).max() * 100:.2f} cm")
    assert t_conv < 5.0, t_conv
    assert abs(late.mean()) < 0.01 and np.abs(late).max() < 0.02
    summary = json.loads(Path(r["tlog"]).with_suffix(".summary.json").read_text())
    hs = summary["hover_thrust"]
    assert hs["in_bounds"] and hs["used"] == pytest.approx(h_true, rel=0.03)
    assert hs["counters"]["fused"] > 50
    c = r["service_counters"]
    assert c.get("step_errors", 0) == 0 and c.get("hover_errors", 0) == 0
