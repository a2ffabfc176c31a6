"""The service over a serial link: ``roam-mav run --connect /dev/pts/N,115200`` on a real
pseudo-terminal pair.

The service process opens the slave's path as a serial device (pymavlink's ``mavserial``, which
needs pyserial); the test is the autopilot on the master fd, writing MAVLink frames packed by
pymavlink (HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE, COMMAND_ACK) and reading what the service
sends back: its HEARTBEAT, SET_MESSAGE_INTERVAL requests and SET_ATTITUDE_TARGET setpoints.
"""

from __future__ import annotations

import math
import os
import select
import signal
import subprocess
import sys
import termios
import time
import tty
from pathlib import Path

import pytest
from pymavlink import mavutil

from roam_mav import modes
from roam_mav.service.endpoint import check_connect

ML = mavutil.mavlink
ROOT = Path(__file__).resolve().parent.parent
POSCTL = modes.by_name(modes.PX4, "POSCTL").custom_mode


def test_pyserial_is_installed():
    """pymavlink imports pyserial only when it opens a serial device: a missing dependency
    shows only there, as ModuleNotFoundError."""
    import serial

    assert hasattr(serial, "Serial")


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo or line editing of our frames before the service opens it
    yield master, slave, os.ttyname(slave)
    os.close(master)
    os.close(slave)


def test_service_flies_over_a_serial_pty(pty_pair, tmp_path):
    master, slave, path = pty_pair
    url = f"{path},115200"
    ep = check_connect(url)
    assert (ep.kind, ep.device, ep.baud) == ("serial", path, 115200)

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("NOTIFY_SOCKET", None)
    p = subprocess.Popen([sys.executable, "-m", "roam_mav.cli", "run", "--connect", url,
                          "--log-dir", str(tmp_path / "tlogs"), "--max-wall-s", "60"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         cwd=tmp_path)
    mav = ML.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    got = []
    t_ms = 10_000

    def send(msg):
        os.write(master, msg.pack(mav))

    def pump(timeout):
        r, _, _ = select.select([master], [], [], timeout)
        if r:
            for m in mav.parse_buffer(os.read(master, 65536)) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                got.append(m)
                if m.get_type() == "COMMAND_LONG":
                    send(ML.MAVLink_command_ack_message(m.command, ML.MAV_RESULT_ACCEPTED, 0, 0,
                                                       m.get_srcSystem(), m.get_srcComponent()))

    def of(kind):
        return [m for m in got if m.get_type() == kind]

    try:
        deadline = time.monotonic() + 60
        def asked_intervals():
            return {int(c.param1) for c in of("COMMAND_LONG")
                    if c.command == ML.MAV_CMD_SET_MESSAGE_INTERVAL}

        want = {ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, ML.MAVLINK_MSG_ID_ATTITUDE}
        # until both the stream and the interval requests came (the request queue runs in the
        # periodic work, on its own clock: stopping at 20 setpoints alone raced it under load)
        while time.monotonic() < deadline and (len(of("SET_ATTITUDE_TARGET")) < 20
                                               or not want <= asked_intervals()):
            assert p.poll() is None, p.stdout.read()
            send(ML.MAVLink_heartbeat_message(
                ML.MAV_TYPE_QUADROTOR, ML.MAV_AUTOPILOT_PX4,
                ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | ML.MAV_MODE_FLAG_SAFETY_ARMED, POSCTL,
                ML.MAV_STATE_ACTIVE, 3))
            for _ in range(10):  # 50 Hz state, as the service asks for
                send(ML.MAVLink_local_position_ned_message(t_ms, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0))
                send(ML.MAVLink_attitude_message(t_ms, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0))
                t_ms += 20
                pump(0.02)
        ispeed, ospeed = termios.tcgetattr(slave)[4:6]
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0, out
    assert "Traceback" not in out
    # the baud rate of the connection string was applied to the device
    assert ispeed == ospeed == termios.B115200
    ours = [m for m in got if (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)]
    assert len(ours) == len(got), "everything on the line comes from system 1, component 191"
    hb = of("HEARTBEAT")
    assert hb and hb[0].type == ML.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb[0].autopilot == ML.MAV_AUTOPILOT_INVALID
    asked = {int(c.param1) for c in of("COMMAND_LONG") if c.command == ML.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert {ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED, ML.MAVLINK_MSG_ID_ATTITUDE} <= asked
    sps = of("SET_ATTITUDE_TARGET")
    assert len(sps) >= 20
    # armed, not in OFFBOARD: the neutral stream (level, the measured yaw, hover thrust)
    sp = sps[-1]
    assert (sp.target_system, sp.target_component) == (1, 1)
    w, x, y, z = sp.q
    assert abs(x) < 1e-3 and abs(y) < 1e-3
    assert abs(2 * math.atan2(z, w) - 0.1) < 1e-3  # the measured yaw, NED
    assert 0.2 < sp.thrust < 0.8
    tlogs = list((tmp_path / "tlogs").glob("*.tlog"))
    assert len(tlogs) == 1 and tlogs[0].stat().st_size > 0
