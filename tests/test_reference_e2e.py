"""Issue 13 end to end: roam-sitl (lockstep) and roam-mav run as processes over loopback UDP,
this test the ground station (roam_mav.harness.demo.Flight; helpers in
tests/reference_flights.py). The pilot engaging in motion (the governor), a 5 m step of a
streamed position target, the stream stopping, and refused targets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from reference_flights import (
    engage_in_motion,
    figures,
    send_target,
    series,
    statustexts,
    stream,
    stream_config,
)

from roam_mav.harness.demo import Flight
from roam_mav.harness.faultbench import limits_from_config, saturation, setpoints_from_tlog


@pytest.mark.parametrize("velocity_ned", [(0.0, 2.0, 0.0), (0.0, 0.0, -1.0), (0.0, 0.0, 1.0)])
def test_pilot_engaging_in_motion_is_captured_without_thrust_cycling(tmp_path, velocity_ned):
    """Must hold (issue 13, deliverable 4): engaged at 2 m/s lateral speed, captured onto the
    reference with no thrust limit cycling, the observer's error back under 0.5 m/s^2 within
    1 s. Climbing or sinking at 1 m/s too: without the governor those gave 5-7 setpoints at the
    thrust limit in runs of 0.10-0.14 s and an observer error of up to 1.8-3.9 m/s^2
    (tests/reference_flights.py)."""
    r = engage_in_motion(tmp_path, governor=True, velocity_ned=velocity_ned)
    print(f"engaged at {velocity_ned} m/s NED ({r['engage_speed_m_s']:.2f} m/s at the engagement): "
          f"max deviation {r['max_deviation_m']:.3f} m, "
          f"excursion {r['max_excursion_m']:.2f} m, observer error max "
          f"{r['observer_error_max_m_s2']:.2f} m/s^2, under 0.5 after {r['observer_settled_s']:.2f} s, "
          f"thrust-limit setpoints {r['thrust_limit_setpoints']}, longest saturation "
          f"{r['max_saturation_run_s']:.2f} s")
    assert r["thrust_limit_setpoints"] <= 2, r
    assert r["max_thrust_run_s"] <= 0.1
    assert r["max_saturation_run_s"] <= 0.2
    assert r["observer_settled_s"] <= 1.0
    assert r["max_deviation_m"] < 0.1
    # braking within the governor's 1.5 m/s^2 and 5 m/s^3 from the speed at the engagement
    v = r["engage_speed_m_s"]
    assert v == pytest.approx(math.hypot(*velocity_ned), abs=0.05), r
    assert r["max_excursion_m"] < v * v / (2 * 1.5) + v * 1.5 / (2 * 5.0) + 0.5, r


def test_a_5_m_step_of_the_streamed_target_and_the_stream_lost(tmp_path):
    """Must hold: a 5 m step of the target: overshoot under 10 %, within tilt and speed
    limits, no saturated thrust > 0.1 s; the target echoed as POSITION_TARGET_LOCAL_NED; the
    stream stopping: a STATUSTEXT and a hold within 0.5 m of the last target."""
    # lockstep runs as fast as the service answers, whatever this process does: a timeout of
    # 2 s of vehicle time keeps a starved test process (2 shared cores) from tripping it
    cfg = stream_config(tmp_path, "timeout_s = 2.0\n")
    with Flight("roam", tmp_path / "step", service_config=str(cfg)) as f:
        f.start()
        f.takeoff()
        gcs = f.gcs
        gcs.wait(lambda: gcs.sim_t > 5.0 and gcs.pos is not None, 60, "the takeoff")
        p0 = np.array(gcs.pos)
        goal = p0 + [5.0, 0.0, 0.0]
        # the stream starts before OFFBOARD (as PX4 wants); the service auto-engages
        stream(gcs, lambda t: send_target(gcs, p0), gcs.sim_t + 1.0, 10.0)
        f.wait_engaged(30)
        t_eng = gcs.sim_t
        stream(gcs, lambda t: send_target(gcs, p0), t_eng + 3.0, 10.0)
        t_step = gcs.sim_t
        stream(gcs, lambda t: send_target(gcs, goal), t_step + 8.0, 10.0)
        t_stop = gcs.sim_t
        gcs.wait(lambda: gcs.sim_t > t_stop + 6.0, 60, "the hold")
        assert gcs.offboard()
        assert f.stop_service() == 0
        tlog = f.tlog()
    s = series(tlog)
    pos = s["pos"]
    after = pos[(pos[:, 0] >= t_step) & (pos[:, 0] <= t_stop)]
    overshoot = (after[:, 1].max() - goal[0]) / 5.0
    lim = limits_from_config(cfg)
    sps = setpoints_from_tlog(tlog)
    k = (sps["t_s"] >= t_step) & (sps["t_s"] <= t_stop)
    sat = saturation(sps["t_s"][k], sps["roll"][k], sps["pitch"][k], sps["thrust"][k], lim)
    tilt = np.arccos(np.cos(sps["roll"][k]) * np.cos(sps["pitch"][k])).max()
    v = np.diff(after[:, 1:], axis=0) / np.diff(after[:, 0])[:, None]
    speed = np.linalg.norm(v, axis=1).max()
    print(f"5 m step: overshoot {overshoot * 100:.1f} %, max speed {speed:.2f} m/s, max tilt "
          f"{math.degrees(tilt):.1f} deg, longest thrust-limit run {sat['max_thrust_run_s']:.2f} s, "
          f"saturation {sat['max_saturation_run_s']:.2f} s")
    assert overshoot < 0.10
    assert speed <= 2.0 * 1.1   # reference.speed_max_m_s
    assert tilt <= lim.tilt_max_rad
    assert sat["max_thrust_run_s"] <= 0.1
    assert abs(after[-1, 1] - goal[0]) < 0.1
    # the stream stopped: a smooth stop and a hold at the last target, said
    hold = pos[pos[:, 0] >= t_stop + 3.5]
    dist = np.linalg.norm(hold[:, 1:] - goal, axis=1).max()
    print(f"stream stopped: within {dist:.3f} m of the last target")
    assert dist < 0.5
    texts = [t for sysid, comp, t in statustexts(tlog) if (sysid, comp) == (1, 191)]
    assert any("lost" in t for t in texts), texts
    echo = s["echo"]
    assert len(echo) > 50, len(echo)
    e = echo[(echo[:, 0] > t_step + 0.5) & (echo[:, 0] < t_stop)]
    np.testing.assert_allclose(e[:, 1:], np.tile(goal, (len(e), 1)), atol=1e-3)
    summ = json.loads((tlog.parent / f"{tlog.stem}.summary.json").read_text())
    assert summ["reference"]["timeouts"] == 1, summ["reference"]
    assert summ["counters"].get("step_errors", 0) == 0, summ["counters"]


def test_refused_targets_are_said_and_counted_and_the_vehicle_holds(tmp_path):
    """A frame the service does not take, a broadcast, a target for another component, a
    non-finite one and one from a system not in reference.sources: none moves the vehicle;
    one outside the fence moves it to the fence only."""
    cfg = stream_config(tmp_path, "fence = \"cylinder\"\nfence_radius_m = 1.0\n")
    with Flight("roam", tmp_path / "refused", service_config=str(cfg)) as f:
        f.start()
        f.takeoff()
        gcs = f.gcs
        f.wait_engaged(60)
        p0 = np.array(gcs.pos)
        t0 = gcs.sim_t
        from pymavlink import mavutil

        # another system on the ground station's link (not in reference.sources)
        alien = mavutil.mavlink.MAVLink(gcs.conn, srcSystem=42, srcComponent=1)

        def bad(t):
            n, e, d = (float(c) for c in p0 + [3, 0, 0])
            alien.set_position_target_local_ned_send(0, 1, 191, 1, 2048 | 1024 | 448, n, e, d,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
            send_target(gcs, p0 + [3, 0, 0], frame=7)                # LOCAL_OFFSET_NED
            send_target(gcs, p0 + [3, 0, 0], target=(0, 0))          # broadcast
            send_target(gcs, p0 + [3, 0, 0], target=(1, 1))          # the autopilot's
            send_target(gcs, [math.nan, 0.0, 0.0])
            send_target(gcs, p0 + [0, 3, 0])                         # outside the fence: clamped

        stream(gcs, bad, t0 + 3.0, 5.0)
        assert gcs.offboard()
        assert f.stop_service() == 0
        tlog = f.tlog()
    s = series(tlog)
    pos = s["pos"][s["pos"][:, 0] >= t0]
    # only the fenced target moved it: 1 m east at most (the cylinder about the engage point)
    d = np.linalg.norm(pos[:, 1:3] - p0[:2], axis=1).max()
    assert d < 1.2, d
    summ = json.loads((tlog.parent / f"{tlog.stem}.summary.json").read_text())
    c = summ["reference"]
    assert c["frame"] >= 10 and c["broadcast"] >= 10 and c["not_addressed"] >= 10
    assert c["nonfinite"] >= 10 and c["fence_clamped"] >= 10 and c["foreign_source"] >= 10, c
    texts = " | ".join(t for sysid, comp, t in statustexts(tlog) if (sysid, comp) == (1, 191))
    assert "frame 7 unsupported" in texts and "fence" in texts and "not finite" in texts
    fig = figures(tlog, cfg)
    assert fig["max_thrust_run_s"] <= 0.1


def test_demo_stream_figure_eight_from_a_planner_process_flies_like_the_config(tmp_path):
    """Issue 13, deliverable 7 (shortened): a separate planner process streams the figure-eight
    at 10 Hz (pos, vel, acc); ROAM's NPE is within 1.5x of the same figure from config; at
    2 Hz position only no thrust-limit run over 0.1 s; the stream stopped, the vehicle holds
    within 0.5 m of the last target and the service says so."""
    from roam_mav.harness.streamdemo import FLIGHTS, checks, fly_one

    rows = {}
    for name, ctrl, source, rate, fields in FLIGHTS:
        if ctrl == "baseline":
            continue
        rows[name] = fly_one(name, ctrl, source, rate, fields, 12.0, tmp_path)
    ok = checks(rows)
    print({n: (r["npe_avg_m"], r.get("hold_distance_m"), r["max_thrust_run_s"]) for n, r in rows.items()})
    assert ok and all(ok.values()), ok
    for r in rows.values():
        if r["source"] == "stream":
            assert r["planner_targets"] >= 0.9 * 12 * r["rate_hz"], r
            c = r["reference_counters"]
            assert c.get("timeouts") == 1 and c.get("jumps", 0) == 0, c
        if r["source"] == "trajectory":  # TRAJECTORY_REPRESENTATION_WAYPOINTS, 2 a tick
            c = r["reference_counters"]
            tc = c["trajectory"]
            print("trajectory counters:", c, "sent:", r["planner_targets"])
            assert r["planner_targets"] >= 0.9 * 12 * r["rate_hz"] * 2, r
            # (a planner that lags the lockstep clock under load would send stale ones,
            # refused, or ones that start before the queue, replacing it: a few allowed)
            assert tc["received"] >= r["planner_targets"] - 4, tc
            assert tc["accepted"] >= 0.95 * tc["received"], tc
            assert tc["spliced"] == tc["accepted"] - tc["replaced"], tc
            assert tc["spliced"] >= 0.95 * tc["accepted"], tc
            assert tc.get("ended", 0) >= 1 and c.get("jumps", 0) == 0, c


def test_trajectory_file_is_flown_from_the_engage_position_and_its_end_held(tmp_path):
    """reference.input = "trajectory" with a CSV file (t, NED p, v, a, yaw; 0.25 s points of
    6 s of the figure-eight, from the engage position): the reference the MPC tracks (REF_NED)
    is the file's interpolation once the governor is on it (from ~4 s: the file starts in
    motion, the governor at rest), the vehicle follows it, and after the last point it stops
    smoothly (passing it by 0.3 m) and holds it, said once."""
    from roam_mav.paths import Figure8Path
    from roam_mav.reference.trajectory import TrajectoryPath, load_csv

    fig = Figure8Path((0.0, 0.0, 0.0), (1.0, 0.5), 12.0)
    ts = np.arange(0.0, 6.0 + 1e-9, 0.25)
    p, v, a, _ = fig.eval(ts)
    ned = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])  # ENU -> NED
    lines = ["t,x,y,z,vx,vy,vz,ax,ay,az,yaw"]
    for k, t in enumerate(ts):
        pn, vn, an = ned @ p[k], ned @ v[k], ned @ a[k]
        lines.append(",".join(f"{c:.9f}" for c in (t, *pn, *vn, *an, 0.0)))
    (tmp_path / "fig8.csv").write_text("\n".join(lines) + "\n")
    cfg = tmp_path / "service_traj.toml"
    cfg.write_text('base = "service_demo"\n\n[reference]\ninput = "trajectory"\n'
                   'trajectory_file = "fig8.csv"\n')
    with Flight("roam", tmp_path / "file", service_config=str(cfg)) as f:
        f.start()
        f.takeoff()
        f.wait_engaged(60)
        f.fly(11.0)
        assert f.stop_service() == 0
        tlog = f.tlog()
    s = series(tlog)
    ref, pos = s["ref"], s["pos"]
    t0 = ref[0, 0]
    anchor = ref[0, 1:]  # the governor starts at the engage state: the file's origin
    truth = TrajectoryPath(load_csv(tmp_path / "fig8.csv"))
    tt = ref[:, 0] - t0
    ned_truth = truth.eval(tt)[0][:, [1, 0, 2]] * [1, 1, -1] + anchor
    # the governor on the file from ~4 s (it starts at rest where the vehicle is, the file at
    # 0.74 m/s), through the last point (6 s) and its stop (to 9 s)
    on = (tt > 4.0) & (tt < 9.5)
    ref_err = np.linalg.norm(ref[on, 1:] - ned_truth[on], axis=1).max()
    pos = pos[(pos[:, 0] >= t0 + 4.0) & (pos[:, 0] <= t0 + 9.5)]
    pos = pos[np.unique(pos[:, 0], return_index=True)[1]]
    tr_at = truth.eval(pos[:, 0] - t0)[0][:, [1, 0, 2]] * [1, 1, -1] + anchor
    track = np.linalg.norm(pos[:, 1:] - tr_at, axis=1)
    last = ned @ p[-1] + anchor
    end = s["pos"][s["pos"][:, 0] >= t0 + 10.0]
    hold = np.linalg.norm(end[:, 1:] - last, axis=1).max()
    fg = figures(tlog, cfg, window_s=11.0)
    print(f"trajectory file: REF_NED from the file's interpolation max {ref_err:.4f} m; vehicle "
          f"from the file mean {track.mean():.4f} max {track.max():.4f} m; hold at the last point "
          f"{hold:.3f} m; thrust-limit run {fg['max_thrust_run_s']:.2f} s")
    assert ref_err < 0.01, ref_err
    assert track.max() < 0.1, track.max()
    assert hold < 0.05, hold
    assert fg["max_thrust_run_s"] <= 0.1
    summ = json.loads((tlog.parent / f"{tlog.stem}.summary.json").read_text())
    tc = summ["reference"]["trajectory"]
    assert tc["file_queued"] == 1 and tc["ended"] == 1, tc
    texts = [t for sysid, comp, t in statustexts(tlog) if (sysid, comp) == (1, 191)]
    assert sum("trajectory ended" in t for t in texts) == 1, texts
    assert summ["counters"].get("step_errors", 0) == 0, summ["counters"]
