"""Standard MAVLink tools treat roam-sitl as the vehicle it poses as (real process, real UDP,
real time): pymavlink's mavutil and MAVSDK-Python (``mavsdk`` >= 4) a PX4, MAVProxy the
ArduPilot face an ArduCopter (both tools in the dev extra).
"""

from __future__ import annotations

import asyncio
import time

import pytest
from pymavlink import mavutil

from roam_mav.harness.sitlproc import Client, SitlProcess

HOVER = 0.65 * 9.81 / 12.75


@pytest.fixture
def realtime_sitl():
    made = []

    def _start(*args):
        c = Client()          # only to reserve a free UDP port; the tool binds it after us
        port = c.port
        c.close()
        p = SitlProcess(c, *args, lockstep=False)
        made.append(p)
        return port, p

    yield _start
    for p in made:
        p.close()


def test_pymavlink_mavutil_sees_a_px4_vehicle_and_flies_it_offboard(realtime_sitl):
    port, p = realtime_sitl("--speed", "2", "--set", "autopilot.takeoff_alt_m=1.0")
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        hb = m.wait_heartbeat(timeout=15)
        assert hb is not None and hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        assert m.flightmode == "POSCTL" and not m.motors_armed()
        m.target_system, m.target_component = 1, 1
        m.arducopter_arm()
        seen: dict = {}
        first = None                     # (wall, sim ms) of the first state, for the clock check
        last_sp = 0.0
        phase = "climb"
        t0 = time.monotonic()
        while time.monotonic() - t0 < 20:
            msg = m.recv_msg()
            if msg is None:
                time.sleep(0.002)
            else:
                seen[msg.get_type()] = msg
                if first is None and msg.get_type() == "LOCAL_POSITION_NED":
                    first = (time.monotonic(), msg.time_boot_ms)
            now = time.monotonic()
            if now - last_sp >= 0.05 and m.motors_armed():
                m.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, HOVER)
                last_sp = now
                if phase == "climb" and "LOCAL_POSITION_NED" in seen and seen["LOCAL_POSITION_NED"].z < -0.8:
                    phase = "wait_stream"
                    t_stream = now
                elif phase == "wait_stream" and now - t_stream > 1.0:
                    m.set_mode("OFFBOARD")
                    phase = "offboard"
            if phase == "offboard" and m.flightmode == "OFFBOARD":
                break
        assert m.motors_armed() and m.flightmode == "OFFBOARD"
        assert seen["COMMAND_ACK"].result == 0
        lpn, att = seen["LOCAL_POSITION_NED"], seen["ATTITUDE"]
        assert lpn.z == pytest.approx(-1.0, abs=0.3) and abs(att.roll) < 0.05
        # real time x2: sim time advanced twice as fast as the wall clock
        sim_s = (lpn.time_boot_ms - first[1]) / 1000
        wall_s = time.monotonic() - first[0]
        assert sim_s == pytest.approx(2 * wall_s, rel=0.25, abs=0.1)
        # mavutil's own bookkeeping of the vehicle
        assert m.messages["HEARTBEAT"].type == mavutil.mavlink.MAV_TYPE_QUADROTOR
    finally:
        m.close()
    assert p.close() == 0


async def until(get, pred, timeout=10.0):
    """Poll a MAVSDK getter until ``pred`` holds of its value."""
    t0 = time.monotonic()
    v = None
    while time.monotonic() - t0 < timeout:
        v = await get()
        if pred(v):
            return v
        await asyncio.sleep(0.05)
    raise TimeoutError(f"{get} never satisfied the condition; last {v}")


def test_mavsdk_connects_arms_and_flies_offboard_attitude(realtime_sitl):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    port, p = realtime_sitl("--set", "autopilot.takeoff_alt_m=1.5")

    async def fly():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None and await system.get_system_id() == 1
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            await until(tel.flight_mode, lambda f: f == FlightMode.POSCTL)
            assert not await tel.armed()
            await until(tel.attitude_euler, lambda a: a.roll_deg == a.roll_deg)  # not NaN: streaming
            health = await until(tel.health, lambda h: h.is_armable)    # standard MAVSDK pre-flight
            assert health.is_local_position_ok and health.is_home_position_ok
            await act.arm()
            await until(tel.armed, bool)
            pv = await until(tel.position_velocity_ned, lambda pv: pv.position.down_m < -1.3)
            assert abs(pv.position.north_m) < 0.1
            await off.set_attitude(Attitude(0.0, 0.0, 0.0, HOVER))
            await asyncio.sleep(1.3)                       # > 1 s of stream before OFFBOARD
            await off.start()
            await until(tel.flight_mode, lambda f: f == FlightMode.OFFBOARD)
            # nose up 5 deg with a little more thrust: flies south, the pitch shows in telemetry
            await off.set_attitude(Attitude(0.0, 5.0, 0.0, HOVER * 1.01))
            att = await until(tel.attitude_euler, lambda a: abs(a.pitch_deg - 5.0) < 1.0, 5)
            assert abs(att.roll_deg) < 1.0
            pv = await until(tel.position_velocity_ned, lambda pv: pv.velocity.north_m_s < -0.3, 5)
            await off.stop()                               # MAVSDK switches to HOLD
            await until(tel.flight_mode, lambda f: f == FlightMode.HOLD)
            assert await tel.armed()

    asyncio.run(asyncio.wait_for(fly(), 60))
    assert p.close() == 0
    assert "Mode OFFBOARD" in p.output and "Armed by external command" in p.output


def test_mavsdk_action_takeoff_and_land(realtime_sitl):
    """The usual MAVSDK script: takeoff altitude parameter, arm, takeoff, hold, land, auto-disarm."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    port, p = realtime_sitl("--speed", "4")

    async def fly():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=15.0)
            tel, act = TelemetryAsync(system), ActionAsync(system)
            await until(tel.health, lambda h: h.is_armable)
            await act.set_takeoff_altitude(3.0)
            assert await act.get_takeoff_altitude() == pytest.approx(3.0)
            await act.arm()
            await act.takeoff()
            await until(tel.flight_mode, lambda f: f == FlightMode.HOLD)
            pos = await until(tel.position, lambda q: abs(q.relative_altitude_m - 3.0) < 0.05, 5)
            assert await tel.in_air()
            await act.land()
            await until(tel.landed_state, lambda s: s == LandedState.ON_GROUND, 10)
            await until(tel.armed, lambda a: not a, 5)
            return pos

    asyncio.run(asyncio.wait_for(fly(), 60))
    assert p.close() == 0
    assert "Disarmed by auto disarm on land" in p.output


class MavproxyProcess:
    """``mavproxy.py`` (PyPI MAVProxy, in the dev extra) as a subprocess on ``udpin``, driven
    through its standard input as a person types at its prompt; its output read by a thread."""

    def __init__(self, port: int, state_dir):
        import subprocess
        import sys
        import threading

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}",
             f"--state-basedir={state_dir}"],
            cwd=state_dir, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1)
        self.out = ""
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            with self._lock:
                self.out += line

    def type(self, line: str) -> int:
        """Type ``line`` at the prompt; the output's length before it (``wait``'s start)."""
        with self._lock:
            n = len(self.out)
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return n

    def wait(self, pattern: str, since: int = 0, timeout: float = 20.0):
        import re

        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            with self._lock:
                m = re.search(pattern, self.out[since:])
            if m:
                return m
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise TimeoutError(f"MAVProxy never printed {pattern!r}; it printed:\n{self.out[-3000:]}")

    def close(self):
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()   # end of input: MAVProxy stops
                self.proc.wait(10)
            except Exception:  # noqa: BLE001
                self.proc.kill()
                self.proc.wait()
        self._reader.join(5)


def test_mavproxy_sees_an_arducopter_switches_to_guided_and_shows_guid_options(realtime_sitl, tmp_path):
    """MAVProxy 1.8.75 (the issue's tool), from its prompt: it sees the ArduPilot face as an
    ArduCopter (autopilot 3, quad, Copter's mode names: its prompt says STABILIZE), ``mode
    GUIDED`` switches it (the vehicle's HEARTBEAT then says custom mode 4) and ``param show
    GUID_OPTIONS`` prints the vehicle's value."""
    import importlib.util

    if importlib.util.find_spec("MAVProxy") is None:
        pytest.skip("MAVProxy is not installed (pip install MAVProxy; the dev extra has it)")
    port, p = realtime_sitl("--autopilot", "ardupilot", "--set", "autopilot.guid_options=8")
    mp = MavproxyProcess(port, tmp_path)
    try:
        mp.wait(r"Detected vehicle 1:1")
        mp.wait(r"STABILIZE>")                       # ArduCopter's mode 0 by name
        n = mp.type("status HEARTBEAT")
        hb = mp.wait(r"HEARTBEAT \{type : (\d+), autopilot : (\d+), base_mode : \d+, "
                     r"custom_mode : (\d+)", n)
        assert hb.groups() == ("2", "3", "0")        # quadrotor, ARDUPILOTMEGA, STABILIZE
        n = mp.type("mode GUIDED")
        mp.wait(r"DO_SET_MODE: ACCEPTED", n)
        mp.wait(r"Mode GUIDED", n)
        n = mp.type("status HEARTBEAT")
        assert mp.wait(r"HEARTBEAT \{[^}]*custom_mode : (\d+)", n).group(1) == "4"
        # the parameters: MAVProxy first tries MAVFTP (the SITL has none), then PARAM_REQUEST_LIST
        mp.wait(r"Received \d+ parameters", timeout=30)
        n = mp.type("param show GUID_OPTIONS")
        assert float(mp.wait(r"GUID_OPTIONS\s+(\S+)", n).group(1)) == 8.0
    finally:
        mp.close()
    assert p.close() == 0
