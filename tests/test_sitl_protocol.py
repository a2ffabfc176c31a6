"""roam-sitl as a separate process over real UDP (lockstep): identity, commands, offboard, faults."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink import mavutil

from roam_mav import modes
from roam_mav.frames import quat_from_euler
from roam_mav.harness.sitlproc import ROOT, Client, SitlProcess
from sitl.config import LinkFaultConfig
from sitl.link import Link

HOVER = 0.65 * 9.81 / 12.75
POSCTL, OFFBOARD, HOLD, LAND = (modes.by_name(modes.PX4, n).custom_mode
                              for n in ("POSCTL", "OFFBOARD", "AUTO.LOITER", "AUTO.LAND"))
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4


@pytest.fixture
def start(sitl_start):
    return sitl_start  # tests/conftest.py


def stream(c: Client, periods: int, q=(1.0, 0.0, 0.0, 0.0), thrust=HOVER, mask=7, target=(1, 1)):
    """Lockstep driver: answer each LOCAL_POSITION_NED with one setpoint, ``periods`` times."""
    sent = {"n": 0, "t_ms": None}

    def on_lpn(m):
        if sent["n"] < periods:
            c.mav.set_attitude_target_send(m.time_boot_ms, target[0], target[1], mask, list(q),
                                           0, 0, 0, thrust)
            sent["n"] += 1
            sent["t_ms"] = m.time_boot_ms

    c.handlers["LOCAL_POSITION_NED"] = on_lpn
    # kick: the plant may be waiting for a setpoint
    c.mav.set_attitude_target_send(0, target[0], target[1], mask, list(q), 0, 0, 0, thrust)
    try:
        c.wait(lambda: sent["n"] >= periods, 10 + periods * 0.06, f"{periods} lockstep periods")
    finally:
        c.handlers.pop("LOCAL_POSITION_NED", None)
    return sent["t_ms"]


def heartbeat_after(c: Client, pred, timeout=5.0):
    n0 = c.counts["HEARTBEAT"]
    return c.wait(lambda: c.counts["HEARTBEAT"] > n0 and pred(c.last["HEARTBEAT"]) and c.last["HEARTBEAT"],
                  timeout, "a matching HEARTBEAT")


def to_offboard(c: Client):
    assert c.command(400, 1).result == ACCEPTED
    stream(c, 110)                          # 2.2 s: climbs to 1 m and establishes the stream
    assert c.command(176, 1, 6).result == ACCEPTED
    stream(c, 1)
    heartbeat_after(c, lambda h: h.custom_mode == OFFBOARD and h.base_mode & 128, 5)


def test_heartbeat_identity_and_telemetry(start):
    c, _p = start()
    c.pump(0.3)
    c.wait(lambda: c.counts["HEARTBEAT"] >= 1 and "LOCAL_POSITION_NED" in c.last, 5, "telemetry")
    hb = c.last["HEARTBEAT"]
    assert (hb.type, hb.autopilot) == (2, 12)            # MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.custom_mode == POSCTL and not hb.base_mode & 128 and hb.base_mode & 1
    assert hb.system_status == 3                          # STANDBY
    c.record = True
    stream(c, 60)
    types = {t for t, _m in c.log}
    assert {"ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "SYS_STATUS", "EXTENDED_SYS_STATE",
            "ATTITUDE_TARGET", "DEBUG_VECT", "GLOBAL_POSITION_INT"} <= types
    # one ATTITUDE and one LOCAL_POSITION_NED per period, same sim timestamps, 20 ms apart
    lpn = [m.time_boot_ms for t, m in c.log if t == "LOCAL_POSITION_NED"]
    att = [m.time_boot_ms for t, m in c.log if t == "ATTITUDE"]
    assert lpn == att and set(np.diff(lpn)) == {20}
    dv = [m for t, m in c.log if t == "DEBUG_VECT"]
    assert {m.name for m in dv} == {"DTRU_LIN", "DTRU_ANG"}
    assert {m.time_usec // 1000 for m in dv} <= set(lpn) | {lpn[0] - 20}
    assert c.last["EXTENDED_SYS_STATE"].landed_state == 1  # on ground


def test_every_command_gets_its_ack(start):
    c, _p = start()
    assert c.command(511, 331, 20000).result == ACCEPTED          # ODOMETRY at 50 Hz
    assert c.command(511, 9999, 20000).result == FAILED           # no such stream (as PX4)
    assert c.command(511, 0, 100000).result == FAILED             # HEARTBEAT stays at 1 Hz
    assert c.command(511, 30, math.nan).result == DENIED
    assert c.command(512, 148).result == ACCEPTED                 # AUTOPILOT_VERSION
    c.wait(lambda: "AUTOPILOT_VERSION" in c.last, 2, "AUTOPILOT_VERSION")
    assert c.last["AUTOPILOT_VERSION"].capabilities & (8192 | 64) == 8192 | 64  # MAVLINK2, SET_ATT._T.
    assert c.command(512, 242).result == ACCEPTED                 # HOME_POSITION
    c.wait(lambda: "HOME_POSITION" in c.last, 2, "HOME_POSITION")
    assert c.command(512, 12345).result == DENIED
    assert c.command(520, 1).result == ACCEPTED
    assert c.command(31000, 1).result == UNSUPPORTED              # unknown command
    # OFFBOARD before any stream: TEMPORARILY_REJECTED, as PX4's commander answers it
    assert c.command(176, 1, 6).result == TEMPORARILY_REJECTED
    assert any("Offboard" in t for t in c.texts)
    assert c.command(176, 0, 3).result == DENIED                  # no custom-mode flag
    assert c.command(176, 1, 1).result == DENIED                  # MANUAL: no RC in SITL
    assert c.command(176, 1, 4, 3).result == ACCEPTED             # HOLD
    heartbeat_after(c, lambda h: h.custom_mode == HOLD)
    assert c.command(176, 1, 3).result == ACCEPTED                # POSCTL
    assert c.command(22, 0, 0, 0, 0, 0, 0, math.nan).result == DENIED  # takeoff while disarmed
    assert c.command(400, 2).result == DENIED                     # neither arm nor disarm
    assert c.command(400, 1).result == ACCEPTED
    heartbeat_after(c, lambda h: h.base_mode & 128 and h.system_status == 4)
    stream(c, 30)
    assert c.command(400, 0).result == DENIED                     # in the air
    assert c.command(21).result == ACCEPTED                       # LAND
    # COMMAND_INT is handled like COMMAND_LONG
    n0 = len(c.acks)
    c.mav.command_int_send(1, 1, 1, 511, 0, 0, 32, 40000, 0, 0, 0, 0, 0)
    c.wait(lambda: any(a.command == 511 for a in c.acks[n0:]), 3, "COMMAND_INT ack")
    assert c.acks[-1].result == ACCEPTED and c.acks[-1].target_component == 191
    # NaN in every parameter: still exactly one ACK each, and the vehicle stays armed
    # (22 takes NaN as "the default takeoff altitude", as PX4)
    expect = {400: DENIED, 176: DENIED, 22: ACCEPTED, 511: DENIED, 512: DENIED, 520: ACCEPTED,
              31000: UNSUPPORTED}
    for cmd, result in expect.items():
        assert c.command(cmd, *([math.nan] * 7)).result == result, cmd
    heartbeat_after(c, lambda h: h.base_mode & 128)


def test_offboard_granted_after_stream_then_failsafe_on_loss(start):
    c, p = start("--set", "autopilot.takeoff_alt_m=1.0", "--set", "timing.lockstep_timeout_s=0.005")
    assert c.command(176, 1, 6).result == TEMPORARILY_REJECTED
    assert c.command(400, 1).result == ACCEPTED
    stream(c, 40)                                               # 0.8 s: not yet > 1 s
    assert c.command(176, 1, 6).result == TEMPORARILY_REJECTED
    stream(c, 30)
    assert c.command(176, 1, 6).result == ACCEPTED
    stream(c, 1)
    heartbeat_after(c, lambda h: h.custom_mode == OFFBOARD and h.base_mode & 128)
    # offboard attitude control flies it: nose up (pitch > 0) accelerates south (-x)
    x0 = c.last["LOCAL_POSITION_NED"].x
    stream(c, 40, q=quat_from_euler(0.0, 0.15, 0.0), thrust=HOVER / math.cos(0.15))
    assert c.last["ATTITUDE"].pitch == pytest.approx(0.15, abs=0.02)
    assert c.last["LOCAL_POSITION_NED"].vx < -0.3 and c.last["LOCAL_POSITION_NED"].x < x0
    at_text = []                                                # sim time when each text arrived
    c.handlers["STATUSTEXT"] = lambda m: at_text.append((m.text, c.last["LOCAL_POSITION_NED"].time_boot_ms))
    t_last = stream(c, 20)                                      # level again, then silence
    c.wait(lambda: any("Failsafe" in t for t, _ in at_text), 10, "the failsafe STATUSTEXT")
    t_fs = next(ms for t, ms in at_text if "Failsafe" in t)
    assert 1000 <= t_fs - t_last <= 1100                        # COM_OF_LOSS_T = 1 s of sim time
    hb = heartbeat_after(c, lambda h: h.custom_mode == HOLD)
    assert hb.system_status == 5 and hb.base_mode & 128          # CRITICAL, still armed
    z = c.last["LOCAL_POSITION_NED"].z
    c.wait(lambda: c.last["LOCAL_POSITION_NED"].time_boot_ms > t_fs + 1000, 10, "1 s of hold")
    assert c.last["LOCAL_POSITION_NED"].z == pytest.approx(z, abs=0.15)
    # the stream alone does not bring OFFBOARD back; a new mode request does
    stream(c, 60)
    assert c.last["HEARTBEAT"].custom_mode == HOLD
    assert c.command(176, 1, 6).result == ACCEPTED
    heartbeat_after(c, lambda h: h.custom_mode == OFFBOARD and h.system_status == 4)


def test_malformed_and_foreign_messages_do_not_change_the_vehicle(start):
    c, p = start("--set", "autopilot.takeoff_alt_m=1.0")
    to_offboard(c)
    tilt = quat_from_euler(0.5, 0.0, 0.0)
    bad = [dict(q=(0.9, 0.3, 0.0, 0.0), thrust=HOVER),            # not a unit quaternion
           dict(q=(math.nan, 0.0, 0.0, 0.0), thrust=HOVER),
           dict(q=tilt, thrust=math.nan),
           dict(q=tilt, thrust=1.5),
           dict(q=tilt, thrust=-0.2)]

    calls = []

    def on_lpn(m):
        calls.append(m.time_boot_ms)
        for b in bad:
            c.mav.set_attitude_target_send(m.time_boot_ms, 1, 1, 7, list(b["q"]), 0, 0, 0, b["thrust"])
        c.mav.set_attitude_target_send(m.time_boot_ms, 7, 1, 7, list(tilt), 0, 0, 0, 0.9)   # other system
        c.mav.set_attitude_target_send(m.time_boot_ms, 1, 50, 7, list(tilt), 0, 0, 0, 0.9)  # other component
    c.handlers["ATTITUDE"] = on_lpn
    stream(c, 50)
    c.handlers.pop("ATTITUDE")
    att = c.last["ATTITUDE"]
    assert abs(att.roll) < 0.01 and abs(att.pitch) < 0.01
    assert c.last["HEARTBEAT"].custom_mode == OFFBOARD
    assert any(t.startswith("Rejected") for t in c.texts)
    # commands for another system: no ACK and no effect
    n0 = len(c.acks)
    c.mav.command_long_send(7, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
    c.mav.command_long_send(1, 50, 176, 0, 1, 4, 6, 0, 0, 0, 0)
    stream(c, 10)
    c.pump(0.3)
    assert len(c.acks) == n0
    hb = heartbeat_after(c, lambda h: True)
    assert hb.custom_mode == OFFBOARD and hb.base_mode & 128
    code = p.close()
    assert code == 0
    n = len(calls)
    assert n >= 50
    assert f"setpoints_rejected {5 * n}," in p.output and f"foreign_messages {2 * n + 2}," in p.output


def test_random_bytes_are_survived_and_sigterm_stops_cleanly(start):
    c, p = start()
    rng = np.random.default_rng(0)
    addr = next(iter(c.conn.clients))
    for k in range(300):
        n = int(rng.integers(1, 300))
        junk = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        if k % 3 == 0:
            junk = b"\xfd" + junk           # looks like the start of a MAVLink 2 frame
        c.conn.port.sendto(junk, addr)
        if k % 30 == 29:
            time.sleep(0.02)                # do not overflow the socket's receive buffer
            c.pump()
    assert c.command(400, 1).result == ACCEPTED
    stream(c, 20)
    heartbeat_after(c, lambda h: h.base_mode & 128)
    assert p.proc.poll() is None
    t0 = time.monotonic()
    assert p.close() == 0
    assert time.monotonic() - t0 < 3
    assert "SIGTERM, stopping" in p.output and "stopped at sim time" in p.output
    bad = int(p.output.rsplit("bad_data on links ", 1)[1].split()[0])
    assert bad > 0


def run_scripted(seed: int):
    """Stream hover setpoints from the first state on, arm at sim time 0.5 s, take off in
    POSCTL, switch to OFFBOARD at 3 s and tilt; record the state by sim time until 5 s."""
    c = Client()
    # a long lockstep timeout: only the client's setpoints advance the plant, even on a loaded host
    p = SitlProcess(c, "--seed", str(seed), "--set", "autopilot.takeoff_alt_m=1.5",
                    "--set", "timing.lockstep_timeout_s=5.0", config="configs/sitl.toml")
    states: dict = {}
    truth: dict = {}
    att: dict = {}
    tilt = quat_from_euler(0.05, -0.05, 0.0)

    def on_lpn(m):
        t = m.time_boot_ms
        if t > 5000:
            return
        states[t] = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        if t == 500:
            c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        if t == 3000:
            c.mav.command_long_send(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        q = tilt if t >= 3000 else (1.0, 0.0, 0.0, 0.0)
        c.mav.set_attitude_target_send(t, 1, 1, 7, list(q), 0, 0, 0, HOVER)

    c.handlers["LOCAL_POSITION_NED"] = on_lpn
    c.handlers["ATTITUDE"] = lambda m: att.__setitem__(m.time_boot_ms, (m.roll, m.pitch, m.yaw))
    c.handlers["DEBUG_VECT"] = lambda m: truth.__setitem__((m.name, m.time_usec), (m.x, m.y, m.z))
    try:
        c.wait(lambda: max(states, default=0) >= 5000, 30, "5 s of sim time")
        assert c.last["HEARTBEAT"].custom_mode == OFFBOARD
        return ({t: v for t, v in states.items() if t >= 500},
                {t: v for t, v in att.items() if 500 <= t <= 5000}, truth)
    finally:
        p.close()
        c.close()


def test_lockstep_gives_the_same_result_for_the_same_seed():
    a, a_att, a_d = run_scripted(5)
    b, b_att, b_d = run_scripted(5)
    c, _c_att, _c_d = run_scripted(6)
    assert len(a) == 226 and a == b and a_att == b_att          # bit-identical, 0.5 .. 5 s
    common = set(a_d) & set(b_d)
    assert len(common) > 400 and all(a_d[k] == b_d[k] for k in common)
    assert a[5000][2] < -1.0 and a[5000] != c[5000]             # flew; another seed differs


def test_set_message_interval_and_telemetry_dropout(start):
    c, _p = start("--set", "faults.telemetry_dropout_start_s=[1.0]",
                  "--set", "faults.telemetry_dropout_duration_s=[0.5]")
    assert c.command(511, 331, 20000).result == ACCEPTED      # ODOMETRY on
    assert c.command(511, 31, -1).result == ACCEPTED          # ATTITUDE_QUATERNION off
    assert c.command(511, 30, 40000).result == ACCEPTED       # ATTITUDE at 25 Hz
    c.record = True
    c.wait(lambda: c.last["LOCAL_POSITION_NED"].time_boot_ms > 400, 10, "sim time")
    c.log.clear()
    stream(c, 100)
    c.record = False
    t_lpn = [m.time_boot_ms for t, m in c.log if t == "LOCAL_POSITION_NED"]
    t_att = [m.time_boot_ms for t, m in c.log if t == "ATTITUDE"]
    t_odo = [m.time_usec // 1000 for t, m in c.log if t == "ODOMETRY"]
    odo = [m for t, m in c.log if t == "ODOMETRY"]
    assert all((m.frame_id, m.child_frame_id) == (1, 1) for m in odo)   # LOCAL_NED, velocity NED
    assert not any(t == "ATTITUDE_QUATERNION" for t, _m in c.log)
    # ODOMETRY every period too (the first/last may fall outside the recording window)
    assert set(t_lpn[1:-1]) <= set(t_odo) and set(t_odo[1:-1]) <= set(t_lpn)
    assert set(np.diff([t for t in t_att if t < 1000])) == {40}
    assert not any(1000 <= t < 1500 for t in t_lpn)           # the dropout
    assert any(t >= 1500 for t in t_lpn) and any(t < 1000 for t in t_lpn)
    hb_during = [m for t, m in c.log if t == "HEARTBEAT"]
    assert hb_during                                           # heartbeats continue


def test_link_loss_and_duplication(start):
    c, _p = start("--set", "faults.link.duplicate=1.0", "--set", "timing.lockstep_timeout_s=0.005")
    c.record = True
    stream(c, 30)
    lpn = [m.time_boot_ms for t, m in c.log if t == "LOCAL_POSITION_NED"]
    # every packet twice (the driver answers both copies, so the plant also steps twice as often)
    assert len(set(lpn)) >= 15 and all(lpn.count(t) == 2 for t in set(lpn))
    c2, _p2 = start("--loss", "0.5", "--set", "timing.lockstep_timeout_s=0.005")
    c2.record = True
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:                          # read continuously: no overflow
        c2.pump(0.05)
    lpn = [m.time_boot_ms for t, m in c2.log if t == "LOCAL_POSITION_NED"]
    span = (lpn[-1] - lpn[0]) / 20 + 1
    assert 0.3 < len(lpn) / span < 0.7                          # about half of them lost


def test_link_delay_and_reorder_in_sim_time():
    rx = Client()
    now = {"t": 0.0}
    link = Link(f"udpout:127.0.0.1:{rx.port}", 0, 1, 1, LinkFaultConfig(delay_s=0.1), 0, lambda: now["t"])
    try:
        link.mav.heartbeat_send(2, 12, 0, 0, 3)
        link.flush()
        assert rx.pump(0.2) == 0                                # held for 0.1 s of sim time
        now["t"] = 0.1
        link.flush()
        assert rx.pump(1.0) == 1 and rx.last["HEARTBEAT"].type == 2
    finally:
        link.close()
    link = Link(f"udpout:127.0.0.1:{rx.port}", 1, 1, 1, LinkFaultConfig(reorder=1.0), 0, lambda: 0.0)
    try:
        rx.record = True
        for k in range(4):
            link.mav.named_value_int_send(k, b"SEQ", k)
        rx.wait(lambda: len(rx.log) >= 4, 2, "4 messages")
        assert [m.value for _t, m in rx.log] == [1, 0, 3, 2]    # each held behind the next
    finally:
        link.close()
        rx.close()


def test_console_script_and_bad_config_exit_with_the_key_named(tmp_path):
    from pathlib import Path
    script = Path(sys.executable).parent / "roam-sitl"   # the console script pyproject declares
    r = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and "--lockstep" in r.stdout and "--link" in r.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text('[telemetry]\nattitude_hz = -5\n')
    r = subprocess.run([sys.executable, "-m", "sitl.main", "--config", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "telemetry.attitude_hz" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "sitl.main", "--set", "faults.link.loss=2"], cwd=ROOT,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "faults.link.loss" in r.stderr


def test_parameters_and_a_land_failsafe_set_through_them(start):
    import struct
    c, _p = start("--set", "autopilot.takeoff_alt_m=1.0", "--set", "timing.lockstep_timeout_s=0.005")
    values = {}
    c.handlers["PARAM_VALUE"] = lambda m: values.__setitem__(m.param_id, m)
    from sitl.params import NAMES
    c.mav.param_request_list_send(1, 1)
    c.wait(lambda: len(values) == len(NAMES), 3, f"{len(NAMES)} PARAM_VALUEs")
    assert set(values) == set(NAMES)
    assert values["MC_PITCHRATE_I"].param_value == pytest.approx(10.0)  # the rate PID, read-only
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    # the true inner loop and hover thrust, read-only (issue 12: compared with the models)
    assert values["MC_ROLL_P"].param_value == pytest.approx(6.5)
    assert values["MC_YAW_P"].param_value == pytest.approx(2.8)
    assert values["MPC_THR_HOVER"].param_value == pytest.approx(0.65 * 9.81 / 12.75, rel=1e-6)
    assert values["THR_MDL_FAC"].param_value == 0.0
    as_int = struct.unpack("<i", struct.pack("<f", values["COM_OBL_RC_ACT"].param_value))[0]
    assert as_int == 5 and values["COM_OBL_RC_ACT"].param_type == 6      # Hold, INT32 byte-wise
    values.clear()
    c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", -3.0, 9)                 # invalid: refused
    c.wait(lambda: "COM_OF_LOSS_T" in values, 3, "PARAM_VALUE")
    assert values.pop("COM_OF_LOSS_T").param_value == pytest.approx(1.0)
    c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.3, 9)
    c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0], 6)
    c.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, 9)                 # ignored, as PX4
    c.mav.param_set_send(1, 1, b"MC_ROLL_P", 3.0, 9)                     # read-only: unchanged
    c.wait(lambda: {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MC_ROLL_P"} <= set(values), 3, "PARAM_VALUEs")
    assert values["MC_ROLL_P"].param_value == pytest.approx(6.5)
    assert values["COM_OF_LOSS_T"].param_value == pytest.approx(0.3)
    assert c.command(400, 1).result == ACCEPTED
    stream(c, 110)
    assert c.command(176, 1, 6).result == ACCEPTED
    at_text = []
    c.handlers["STATUSTEXT"] = lambda m: at_text.append((m.text, c.last["LOCAL_POSITION_NED"].time_boot_ms))
    t_last = stream(c, 5)
    c.wait(lambda: any("landing" in t for t, _ in at_text), 10, "the LAND failsafe")
    t_fs = next(ms for t, ms in at_text if "landing" in t)
    assert 300 <= t_fs - t_last <= 400
    heartbeat_after(c, lambda h: h.custom_mode == LAND and h.system_status == 5)


def test_bench_prints_plant_and_lockstep_figures():
    """Smoke test of ``python -m roam_mav.harness.sitlbench`` (the figures, not the speed: that
    is the bench's job)."""
    r = subprocess.run([sys.executable, "-m", "roam_mav.harness.sitlbench", "--sim-s", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert "plant alone: per period median" in r.stdout and "lockstep over UDP: per period median" in r.stdout
    assert "p99" in r.stdout and "targets:" in r.stdout
    assert r.returncode in (0, 1), r.stderr


def test_frames_the_autopilot_does_not_act_on_are_not_decoded():
    import socket

    from roam_mav.harness.demo import free_udp_port

    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}", 0, 1, 1, LinkFaultConfig(), 0, lambda: 0.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    src = mavutil.mavlink.MAVLink(None, 1, 191)
    try:
        nvf = bytes(src.named_value_float_encode(1, b"RM_STEPUS", 3.0).pack(src))
        sat = bytes(src.set_attitude_target_encode(1, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0,
                                                   0.5).pack(src))
        tx.sendto(nvf + sat + nvf, ("127.0.0.1", port))       # one datagram, three frames
        tx.sendto(nvf, ("127.0.0.1", port))                   # nothing the autopilot uses
        tx.sendto(b"\xfd\x05garbage", ("127.0.0.1", port))    # not whole frames: parsed as before
        tx.sendto(sat, ("127.0.0.1", port))
        got = []
        t0 = time.monotonic()
        while len(got) < 2 and time.monotonic() - t0 < 2.0:
            m = link.recv()
            if m is not None:
                got.append(m)
        assert [m.get_type() for m in got] == ["SET_ATTITUDE_TARGET", "SET_ATTITUDE_TARGET"]
        assert got[0].thrust == pytest.approx(0.5)
        assert link.stats["ignored"] == 3 and link.stats["bad_data"] == 1
    finally:
        tx.close()
        link.close()


def test_link_faults_on_one_link_from_a_start_time():
    """faults.link.links = [0], start_s = 2: link 0 loses about half of its packets (both
    directions) from 2 s of sim time on, link 1 loses none, and nothing is lost before 2 s."""
    c0, c1 = Client(), Client()
    p = SitlProcess(c0, "--link", f"udpout:127.0.0.1:{c1.port}", "--set", "faults.link.links=[0]",
                    "--set", "faults.link.start_s=2", "--set", "faults.link.loss=0.5",
                    "--set", "timing.lockstep_timeout_s=5")
    try:
        c0.record = c1.record = True
        c1.wait(lambda: "HEARTBEAT" in c1.last, 15, "the first HEARTBEAT on link 1")
        periods = {"n": 0}

        def on_lpn(m):  # link 1 drives the lockstep: one setpoint per state
            if periods["n"] < 200:
                c1.mav.set_attitude_target_send(m.time_boot_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0],
                                                0, 0, 0, HOVER)
                periods["n"] += 1

        c1.handlers["LOCAL_POSITION_NED"] = on_lpn
        c1.mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, HOVER)
        deadline = time.monotonic() + 30
        while periods["n"] < 200 or c1.last["LOCAL_POSITION_NED"].time_boot_ms < 4000:
            assert time.monotonic() < deadline, "200 lockstep periods"
            c1.pump(0.01)
            c0.pump(0.0)                      # read link 0 continuously too: no socket overflow
        # incoming faults: 40 commands on each link at sim time >= 4 s (handled without a step)
        n0, n1 = len(c0.acks), len(c1.acks)
        for c in (c0, c1):
            for _ in range(40):
                c.mav.command_long_send(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            c0.pump(0.02)
            c1.pump(0.02)

        def lpn_ms(c):
            return {m.time_boot_ms for t, m in c.log if t == "LOCAL_POSITION_NED"}

        every = set(range(0, 4001, 20))
        assert every <= lpn_ms(c1)                                    # link 1: nothing lost
        assert len(c1.acks) - n1 == 40
        got0 = lpn_ms(c0)
        assert {t for t in every if t < 2000} <= got0                 # link 0 before start_s
        after = [t for t in every if t >= 2000]
        assert 0.3 < len(got0.intersection(after)) / len(after) < 0.7  # about half lost after
        # a command and its ACK each survive with p = 0.5: about 10 of 40
        assert 2 <= len(c0.acks) - n0 <= 22
    finally:
        c1.handlers.pop("LOCAL_POSITION_NED", None)
        p.close()
        c0.close()
        c1.close()


def test_link_fault_selection_is_validated_naming_the_key():
    from roam_mav.configio import ConfigError
    from sitl.config import load_sitl_config
    from sitl.server import SitlServer

    for over, key in (({"links": [-1]}, "faults.link.links[0]"), ({"links": [2]}, "faults.link.links"),
                      ({"start_s": -1.0}, "faults.link.start_s")):
        with pytest.raises(ConfigError) as e:
            load_sitl_config("configs/sitl_calm.toml", {"faults": {"link": over}})
        assert e.value.key == key
    cfg = load_sitl_config("configs/sitl_calm.toml", {"faults": {"link": {"links": [1], "loss": 0.2}}})
    assert cfg.faults.link.applies_to(1) and not cfg.faults.link.applies_to(0)
    assert load_sitl_config("configs/sitl_calm.toml").faults.link.applies_to(1)  # default: all
    with pytest.raises(ConfigError) as e:                                         # 1 link given
        SitlServer(cfg, links=["udpout:127.0.0.1:9"], lockstep=True, log=lambda s: None)
    assert e.value.key == "faults.link.links"
    r = subprocess.run([sys.executable, "-m", "sitl.main", "--link", "udpout:127.0.0.1:9", "--set",
                        "faults.link.links=[1]"], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "faults.link.links" in r.stderr and "Traceback" not in r.stderr


def test_signed_links_sign_everything_and_refuse_unsigned_wrong_and_forged_frames():
    """[signing] with require_signed: the SITL signs with roam_mav.mavsign, a pymavlink client
    with the key accepts every frame, and commands that are unsigned, signed with another key,
    or forged a day ahead with a wrong HMAC get no ACK; the genuine one after them does."""
    import hashlib

    from roam_mav import mavsign

    ml = mavutil.mavlink
    key = hashlib.sha256(b"sitl-test").digest()
    c = Client(255, 190, signing_key=key)
    p = SitlProcess(c, "--set", 'signing.passphrase="sitl-test"', "--set", "signing.require_signed=true")
    try:
        c.wait(lambda: "HEARTBEAT" in c.last and "LOCAL_POSITION_NED" in c.last, 15, "signed telemetry")
        assert c.last["HEARTBEAT"].get_msgbuf()[2] & mavsign.SIGNED
        assert c.mav.signing.goodsig_count > 0 and c.mav.signing.badsig_count == 0
        plain = ml.MAVLink(None, 255, 190)
        other = ml.MAVLink(None, 255, 190)
        other.signing.secret_key, other.signing.sign_outgoing = bytes(31) + b"\1", True
        other.signing.timestamp = mavsign.now_timestamp()
        forged = bytearray(c.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.mav))
        ts = mavsign.frame_timestamp(bytes(forged)) + 86400 * mavsign.UNITS_PER_S
        forged[-12:-6] = ts.to_bytes(6, "little")
        forged[-6:] = bytes(6)
        for buf in (plain.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(plain),
                    other.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(other),
                    bytes(forged)):
            c.conn.write(buf)
        c.pump(0.5)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:
            c.pump(0.05)
        assert not c.acks
        ack = c.command(400, 1)  # genuine, after the forged future frame
        assert ack.result == ACCEPTED
    finally:
        p.close()
        c.close()
    assert "MAVLink 2 signing" in p.output
