"""The service against a scripted autopilot peer: real pymavlink on both ends, real UDP sockets.

The service runs its own loop (``Service.run``) in a thread; the peer is a pymavlink udpout
connection with the autopilot's ids that sends HEARTBEAT, LOCAL_POSITION_NED + ATTITUDE and
COMMAND_ACKs, and records everything the service sends. Nothing of the service is mocked; a
few tests inject faults into the controller library underneath it.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from roam_mav import modes
from roam_mav import telemetry as tm
from roam_mav.harness.demo import free_udp_port
from roam_mav.service.config import load_service_config
from roam_mav.service.service import Service

ML = mavutil.mavlink
POSCTL = modes.by_name(modes.PX4, "POSCTL").custom_mode
OFFBOARD = modes.by_name(modes.PX4, "OFFBOARD").custom_mode
KEY = bytes(range(32))


class Peer:
    """A scripted autopilot (or an intruder, with other ids) talking to the service's port."""

    def __init__(self, port, sysid=1, compid=1, key=None, accept_modes=True, ardupilot=False):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.mav = self.conn.mav
        self.armed = True
        self.mode = POSCTL
        self.t_ms = 10_000
        self.accept_modes = accept_modes
        self.ardupilot = ardupilot
        # the parameters it answers PARAM_REQUEST_READ for (ArduPilot: thrust as thrust)
        self.params = {"GUID_OPTIONS": 8.0, "MOT_THST_HOVER": 0.5} if ardupilot else {}
        if ardupilot:
            self.mode = 5  # LOITER
        self.ack_result = {}
        self.msgs = []      # everything received from the service, in order
        self.commands = []

    def heartbeat(self):
        base = ML.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (ML.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        ap = ML.MAV_AUTOPILOT_ARDUPILOTMEGA if self.ardupilot else ML.MAV_AUTOPILOT_PX4
        self.mav.heartbeat_send(ML.MAV_TYPE_QUADROTOR, ap, base, self.mode, ML.MAV_STATE_ACTIVE)

    def state(self, pos=(0.0, 0.0, -2.0), vel=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0),
              rates=(0.0, 0.0, 0.0)):
        self.mav.local_position_ned_send(self.t_ms, *pos, *vel)
        self.mav.attitude_send(self.t_ms, *rpy, *rates)
        self.t_ms += 20

    def pump(self, timeout=0.0):
        deadline = time.monotonic() + timeout
        while True:
            m = self.conn.recv_msg()
            if m is None:
                if time.monotonic() >= deadline:
                    return
                time.sleep(0.0005)
                continue
            if m.get_type() == "BAD_DATA":
                continue
            self.msgs.append(m)
            if m.get_type() == "PARAM_REQUEST_READ" and m.param_id in self.params:
                self.mav.param_value_send(m.param_id.encode(), self.params[m.param_id], 9,
                                          len(self.params), list(self.params).index(m.param_id))
            if m.get_type() == "COMMAND_LONG":
                self.commands.append(m)
                res = self.ack_result.get(m.command, ML.MAV_RESULT_ACCEPTED)
                if m.command == ML.MAV_CMD_DO_SET_MODE and self.accept_modes and res == 0:
                    self.mode = int(m.param2) if self.ardupilot else int(m.param2) << 16
                self.mav.command_ack_send(m.command, res, 0, 0, m.get_srcSystem(), m.get_srcComponent())

    def setpoints(self):
        return [m for m in self.msgs if m.get_type() == "SET_ATTITUDE_TARGET"]

    def texts(self):
        return [m.text for m in self.msgs if m.get_type() == "STATUSTEXT"]

    def fs(self):
        return [int(m.value) for m in self.msgs
                if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == tm.FAILSAFE]

    def step(self, timeout=1.0, **state):
        """One state; wait for the reply setpoint (None if none comes within timeout)."""
        n0 = len(self.setpoints())
        self.state(**state)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.pump(0.002)
            sps = self.setpoints()
            if len(sps) > n0:
                return sps[-1]
        return None

    def close(self):
        self.conn.close()


class Running:
    """A Service on a free port, its loop in a thread."""

    def __init__(self, tmp_path, overrides=None, controller="roam"):
        self.port = free_udp_port()
        ov = {"link": {"connect": f"udpin:127.0.0.1:{self.port}"},
              "logging": {"status_every_s": 0.0}, "engage": {"min_altitude_m": 0.0}}
        for k, v in (overrides or {}).items():
            ov.setdefault(k, {}).update(v)
        self.scfg = load_service_config(None, ov)
        self.svc = Service(self.scfg, self.scfg.controller_config(), log_dir=tmp_path / "tlogs",
                           controller=controller, env={})
        self.thread = threading.Thread(target=self.svc.run, kwargs={"max_wall_s": 60}, daemon=True)
        self.thread.start()
        self.peers: list[Peer] = []

    def new_peer(self) -> Peer:
        """An autopilot peer on the service's port, closed when the fixture ends."""
        peer = Peer(self.port)
        self.peers.append(peer)
        return peer

    def stop(self):
        self.svc.stop_requested = True
        self.thread.join(10)
        assert not self.thread.is_alive()




def connect(peer: Peer, svc: Service, timeout=5.0, streams=2):
    """Heartbeats until the service knows the autopilot and has asked for its streams."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        peer.heartbeat()
        peer.pump(0.05)
        if len([c for c in peer.commands if c.command == ML.MAV_CMD_SET_MESSAGE_INTERVAL]) >= streams:
            peer.pump(0.05)
            return
    raise TimeoutError("service never asked for the state streams")


def prime(peer: Peer, n=10):
    seed(peer)
    for _ in range(n):
        assert peer.step() is not None


def seed(peer: Peer, n=None):
    """The first states that seed the innovation gate (state.evidence, 3: two go unanswered)."""
    for _ in range(2 if n is None else n):
        peer.state()
        peer.pump(0.01)


def bring_to_engaged(peer: Peer, svc: Service) -> None:
    """Handshake, a priming stream, then OFFBOARD: the service is flying."""
    connect(peer, svc)
    prime(peer)
    engage(peer, svc)


def engage(peer: Peer, svc: Service):
    peer.mode = OFFBOARD
    peer.heartbeat()
    peer.pump(0.05)
    for _ in range(50):
        peer.step()
        if svc.phase == "engaged":
            return
    raise AssertionError(f"did not engage, phase {svc.phase}")


# ---------------------------------------------------------------------------------------------
def test_identity_heartbeat_and_stream_requests(running):
    r = running()
    peer = Peer(r.port)
    peer.ack_result[ML.MAV_CMD_SET_MESSAGE_INTERVAL] = ML.MAV_RESULT_ACCEPTED
    try:
        connect(peer, r.svc)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.2:
            peer.heartbeat()
            peer.pump(0.1)
        hbs = [m for m in peer.msgs if m.get_type() == "HEARTBEAT"]
        assert 2 <= len(hbs) <= 4  # 1 Hz
        hb = hbs[-1]
        assert hb.type == ML.MAV_TYPE_ONBOARD_CONTROLLER and hb.autopilot == ML.MAV_AUTOPILOT_INVALID
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
        reqs = [c for c in peer.commands if c.command == ML.MAV_CMD_SET_MESSAGE_INTERVAL]
        assert {int(c.param1) for c in reqs} == {ML.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                                  ML.MAVLINK_MSG_ID_ATTITUDE,
                                                  ML.MAVLINK_MSG_ID_ODOMETRY,  # state.source redundant
                                                  ML.MAVLINK_MSG_ID_ATTITUDE_TARGET}
        # the state at the control rate, the loop delay's echo at 10 Hz
        assert all(c.param2 == pytest.approx(20000.0 if c.param1 != ML.MAVLINK_MSG_ID_ATTITUDE_TARGET
                                             else 100000.0) for c in reqs)
        assert all((c.target_system, c.target_component) == (1, 1) for c in reqs)
        res = r.svc.core.commands.results
        assert sorted(res.values()) == [ML.MAV_RESULT_ACCEPTED] * 4
        # MAVLink 2 on the wire
        assert all(m.get_msgbuf()[0] == 0xFD for m in peer.msgs)
    finally:
        r.stop()
        peer.close()


def test_rejected_stream_request_is_reported(running):
    r = running()
    peer = Peer(r.port)
    peer.ack_result[ML.MAV_CMD_SET_MESSAGE_INTERVAL] = ML.MAV_RESULT_DENIED
    try:
        connect(peer, r.svc)
        t0 = time.monotonic()
        while len(r.svc.core.commands.results) < 4 and time.monotonic() - t0 < 4:
            peer.pump(0.05)
        assert list(r.svc.core.commands.results.values()) == [ML.MAV_RESULT_DENIED] * 4
    finally:
        r.stop()
        peer.close()


def test_manual_engage_fly_and_pilot_override(running):
    r = running()
    peer = r.new_peer()
    connect(peer, r.svc)
    prime(peer)
    assert r.svc.phase == "priming"
    neutral = peer.setpoints()[-1]
    assert neutral.type_mask == 0 and neutral.thrust == pytest.approx(0.65 * 9.81 / 12.75, rel=1e-5)
    engage(peer, r.svc)
    assert r.svc.core.engage_anchor is not None
    np.testing.assert_allclose(r.svc.core.engage_anchor, (0.0, 0.0, 2.0))
    for _ in range(30):
        sp = peer.step()
        assert sp is not None and all(np.isfinite(sp.q)) and 0.05 <= sp.thrust <= 0.95
    assert peer.fs()[-1] == tm.FAILSAFE_CODES["engaged"]
    # the internals are on the link: REF_NED starts at the engage position (NED)
    refs = [m for m in peer.msgs if m.get_type() == "DEBUG_VECT" and m.name == tm.REF_NED]
    assert refs and refs[0].z == pytest.approx(-2.0, abs=0.02)
    names = {m.name for m in peer.msgs if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert {tm.SOLVE_US, tm.ITERS, tm.STEP_US, tm.WARM_START, tm.QP_STATUS, tm.NPE, tm.FAILSAFE} <= names
    # the pilot switches to POSCTL: no setpoint after that heartbeat, controller reset
    peer.mode = POSCTL
    peer.heartbeat()
    t0 = time.monotonic()
    while r.svc.phase == "engaged" and time.monotonic() - t0 < 2:
        peer.pump(0.01)
    assert r.svc.phase == "pilot_override"
    peer.pump(0.1)  # the phase changes before its STATUSTEXT goes out
    assert any("pilot switched" in t for t in peer.texts()), peer.texts()
    assert r.svc.core.ctrl.plan is None and r.svc.core.ctrl.k == 0
    for _ in range(5):
        assert peer.step(timeout=0.1) is None
    # no auto re-engage was asked for
    assert not [c for c in peer.commands if c.command == ML.MAV_CMD_DO_SET_MODE]


def test_auto_engage_requests_offboard_after_priming(running):
    r = running(overrides={"engage": {"auto_engage": True, "prime_s": 0.3}})
    peer = r.new_peer()
    connect(peer, r.svc)
    t0 = time.monotonic()
    while r.svc.phase != "engaged" and time.monotonic() - t0 < 5:
        peer.step()
        peer.heartbeat()
    assert r.svc.phase == "engaged"
    mode_cmds = [c for c in peer.commands if c.command == ML.MAV_CMD_DO_SET_MODE]
    assert mode_cmds and mode_cmds[0].param1 == 1 and mode_cmds[0].param2 == 6
    # the mode was asked for only after prime_s of streaming
    first_sp = next(i for i, m in enumerate(peer.msgs) if m.get_type() == "SET_ATTITUDE_TARGET")
    n_before = sum(1 for m in peer.msgs[first_sp:peer.msgs.index(mode_cmds[0])]
                   if m.get_type() == "SET_ATTITUDE_TARGET")
    assert n_before >= 5


def test_stale_state_asks_for_the_autopilots_hold(running):
    r = running()
    peer = r.new_peer()
    bring_to_engaged(peer, r.svc)
    for _ in range(10):
        assert peer.step() is not None
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:  # telemetry stops (heartbeat goes on)
        peer.heartbeat()
        peer.pump(0.05)
    assert r.svc.phase == "stale_state"
    holds = [c for c in peer.commands if c.command == ML.MAV_CMD_DO_SET_MODE and int(c.param2) == 4]
    assert holds and int(holds[0].param3) == 3  # PX4 AUTO.LOITER
    assert not any(int(c.param2) == 4 for c in peer.commands[:peer.commands.index(holds[0])]
                   if c.command == ML.MAV_CMD_DO_SET_MODE)


def test_stale_state_stops_streaming_and_needs_reengage(running):
    # on_stale = silent: the rule "silent while the autopilot is still in the mode" alone
    r = running(overrides={"engage": {"on_stale": "silent"}})
    peer = r.new_peer()
    bring_to_engaged(peer, r.svc)
    for _ in range(10):
        assert peer.step() is not None
    n = len(peer.setpoints())
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:  # telemetry stops (heartbeat goes on)
        peer.heartbeat()
        peer.pump(0.05)
    assert r.svc.phase == "stale_state"
    assert any("stale" in t for t in peer.texts())
    # within the stale window the plan is flown on (coasted), then nothing
    coasted = len(peer.setpoints()) - n
    assert 1 <= coasted <= r.scfg.state.stale_periods, coasted
    assert r.svc.core.counters["coasted"] == coasted
    assert tm.FAILSAFE_CODES["stale_state"] in peer.fs()
    # state returns while the autopilot is still in OFFBOARD: silence, never a neutral
    # setpoint (that would keep its offboard-loss failsafe from acting), never control
    n = len(peer.setpoints())
    for _ in range(20):
        peer.step(timeout=0.05)
        time.sleep(0.01)
    assert r.svc.phase == "stale_state"
    assert len(peer.setpoints()) == n
    # the autopilot's failsafe acts (it leaves OFFBOARD): priming, then a fresh engage
    peer.mode = POSCTL
    peer.heartbeat()
    for _ in range(20):
        peer.step(timeout=0.05)
        time.sleep(0.01)
    assert r.svc.phase == "priming"
    assert r.svc.core.ctrl.k == 0
    prime(peer, 3)
    engage(peer, r.svc)
    assert peer.step() is not None and r.svc.core.ctrl.k > 0
    assert any("mission continues" in t for t in peer.texts()), peer.texts()


def _flight(r, peer, intruders=(), garbage=None, n=40, spoof=None):
    """A fixed sequence of states; returns the setpoints' (q, rates, thrust). ``garbage``
    (a socket of its own) sends junk from another address and, through the autopilot's own
    socket, junk and a broken frame; ``spoof`` has the autopilot's ids on another address."""
    connect(peer, r.svc)
    prime(peer)
    engage(peer, r.svc)
    out = []
    rng = np.random.default_rng(3)
    for k in range(n):
        for it in intruders:  # before each state: messages from others
            it.heartbeat()
            it.state(pos=(50.0, -20.0, -9.0), vel=(9.0, 9.0, 9.0), rpy=(1.0, -1.0, 2.0))
            it.mav.command_ack_send(ML.MAV_CMD_DO_SET_MODE, 0, 0, 0, 1, 191)
        if garbage is not None:
            garbage.sendto(rng.bytes(int(rng.integers(1, 280))), ("127.0.0.1", r.port))
            peer.conn.write(rng.bytes(int(rng.integers(1, 280))))
            # a valid frame with a broken CRC
            buf = bytearray(peer.mav.local_position_ned_encode(peer.t_ms, 9, 9, 9, 9, 9, 9).pack(peer.mav))
            buf[-1] ^= 0xFF
            peer.conn.write(bytes(buf))
        if spoof is not None:  # the autopilot's ids and a newer time, from another address
            spoof.t_ms = peer.t_ms + 5
            spoof.heartbeat()
            spoof.state(pos=(50.0, -20.0, -9.0), vel=(9.0, 9.0, 9.0), rpy=(1.0, -1.0, 2.0))
        z = -2.0 + 0.01 * k
        sp = peer.step(pos=(0.01 * k, -0.005 * k, z), vel=(0.3, -0.1, 0.2),
                       rpy=(0.01, -0.02, 0.1 + 0.001 * k), rates=(0.01, 0.0, -0.01))
        assert sp is not None
        out.append((tuple(sp.q), sp.body_roll_rate, sp.body_pitch_rate, sp.body_yaw_rate, sp.thrust))
    return out


def test_foreign_and_garbage_do_not_change_commands(running):
    r1 = running()
    p1 = Peer(r1.port)
    try:
        clean = _flight(r1, p1)
    finally:
        r1.stop()
        p1.close()
    r2 = running()
    p2 = Peer(r2.port)
    # other systems and components through the autopilot's address (it forwards them) ...
    intruders = [Peer(r2.port, sysid=2, compid=1), Peer(r2.port, sysid=1, compid=190)]
    for it in intruders:
        it.mav.file = p2.conn
    spoof = Peer(r2.port)  # ... and the autopilot's own ids from another address
    garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        dirty = _flight(r2, p2, intruders, garbage, spoof=spoof)
        c = r2.svc.link.counters
        assert c["foreign"] >= 40 * 4 and c["bad_data"] >= 2 * 40
        assert c["other_address"] >= 40 * 4  # junk + spoofed heartbeat, position, attitude
    finally:
        r2.stop()
        p2.close()
        for it in (*intruders, spoof):
            it.close()
        garbage.close()
    assert dirty == clean


def test_signing_required_drops_unsigned(running, tmp_path):
    keyfile = tmp_path / "key"
    keyfile.write_bytes(KEY)
    keyfile.chmod(0o600)
    ov = {"signing": {"key_file": str(keyfile), "require_signed": True}}
    r = running(overrides=ov)
    peer = Peer(r.port, key=KEY)
    # the autopilot's ids from the autopilot's address: no key, a wrong key
    unsigned = Peer(r.port)
    wrong = Peer(r.port, key=bytes(32))
    unsigned.mav.file = wrong.mav.file = peer.conn
    try:
        bring_to_engaged(peer, r.svc)
        sps = []
        for _ in range(15):
            for fake in (unsigned, wrong):
                fake.t_ms = peer.t_ms
                fake.mode = POSCTL
                fake.heartbeat()  # would be a pilot override if accepted
                fake.state(pos=(30.0, 30.0, -30.0))
            sp = peer.step()
            assert sp is not None
            sps.append(sp)
        assert r.svc.phase == "engaged"
        c = r.svc.link.counters
        assert c["unsigned_dropped"] >= 30 and c["bad_signature"] >= 30
        # everything the service sent is signed (13-byte trailer, incompat flag 1)
        assert all(m.get_msgbuf()[2] & 1 for m in peer.msgs)
        # the state the controller flew from is the signed autopilot's, never the 30 m fakes
        np.testing.assert_allclose(r.svc.core.state.x[:3], (0.0, 0.0, 2.0))
        assert len(sps) == 15
    finally:
        r.stop()
        for p in (peer, unsigned, wrong):
            p.close()


def test_the_deadline_is_the_qps_budget_and_its_fallback_is_counted_once(running):
    r = running(overrides={"setpoint": {"deadline_s": 1e-6}})
    peer = r.new_peer()
    bring_to_engaged(peer, r.svc)
    for _ in range(10):
        sp = peer.step()
        assert sp is not None and np.all(np.isfinite(sp.q))
    c = r.svc.core.counters
    assert c["deadline_miss"] >= 10 and c["fallback_shift"] >= 9, dict(c)
    # one ledger: the QP was never run (no time left), and the controller's own count of
    # what was flown is the service's
    st = r.svc.core.ctrl.mpc.stats
    assert st.status_counts.get("time_limit", 0) >= 10
    assert st.fallback_shift == c["fallback_shift"], (st, dict(c))
    codes = [m.value for m in peer.msgs if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == tm.QP_STATUS]
    assert tm.QP_STATUS_CODES["fallback_shift"] in codes


def test_step_exceptions_and_nan_never_kill_the_link(running):
    r = running()
    peer = r.new_peer()
    bring_to_engaged(peer, r.svc)
    assert peer.step() is not None
    real_step = r.svc.core.ctrl.step
    calls = {"n": 0}

    def broken(t, x, *args):  # fault injection in the controller library
        calls["n"] += 1
        out = real_step(t, x, *args)
        if calls["n"] == 1:
            raise RuntimeError("injected")
        out.solution.U[:] = np.nan  # the predicted state and the thrust become NaN
        out.u[:] = np.nan
        return out

    r.svc.core.ctrl.step = broken
    for _ in range(5):
        sp = peer.step(timeout=0.03)  # states keep coming (faster than the stale limit)
        assert sp is None or np.all(np.isfinite(sp.q)) and np.isfinite(sp.thrust)
    assert r.svc.core.counters["step_errors"] >= 3 and r.svc.core.counters["nonfinite_setpoints"] >= 2
    assert r.svc.phase == "stale_state"
    assert any("step error" in t for t in peer.texts())
    # the loop is alive: heartbeats go on
    n_hb = sum(1 for m in peer.msgs if m.get_type() == "HEARTBEAT")
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.3:
        peer.heartbeat()
        peer.pump(0.1)
    assert sum(1 for m in peer.msgs if m.get_type() == "HEARTBEAT") > n_hb
    for m in peer.setpoints():
        assert np.all(np.isfinite(m.q)) and np.isfinite(m.thrust)


def test_tlog_has_both_directions(running, tmp_path):
    r = running()
    peer = r.new_peer()
    connect(peer, r.svc)
    prime(peer)
    r.stop()  # the tlog is closed (flushed)
    tlogs = list((tmp_path / "tlogs").glob("*.tlog"))
    assert len(tlogs) == 1
    m = mavutil.mavlink_connection(str(tlogs[0]))
    seen = set()
    while True:
        msg = m.recv_msg()
        if msg is None:
            break
        seen.add((msg.get_type(), msg.get_srcComponent()))
    assert ("SET_ATTITUDE_TARGET", 191) in seen and ("HEARTBEAT", 191) in seen
    assert ("LOCAL_POSITION_NED", 1) in seen and ("ATTITUDE", 1) in seen and ("HEARTBEAT", 1) in seen


def test_ardupilot_guided_nogps(running):
    r = running(overrides={"autopilot": {"kind": "ardupilot", "read_gains": False},
                           "engage": {"auto_engage": True, "prime_s": 0.2}})
    peer = Peer(r.port, ardupilot=True)
    try:
        connect(peer, r.svc)
        t0 = time.monotonic()
        while r.svc.phase != "engaged" and time.monotonic() - t0 < 5:
            peer.step()
            peer.heartbeat()
        assert r.svc.phase == "engaged" and peer.mode == 20
        cmd = [c for c in peer.commands if c.command == ML.MAV_CMD_DO_SET_MODE][0]
        assert (cmd.param1, cmd.param2) == (1.0, 20.0)
        sp = peer.step()
        # ArduPilot: unit quaternion, all three rates ignored together (it would add them as
        # feed-forward), thrust not ignored (GUID_OPTIONS 8: it is thrust)
        assert abs(np.linalg.norm(sp.q) - 1.0) < 1e-3 and sp.type_mask & 0x47 == 7
        peer.mode = 2  # ALT_HOLD: the pilot took over
        peer.heartbeat()
        t0 = time.monotonic()
        while r.svc.phase == "engaged" and time.monotonic() - t0 < 2:
            peer.pump(0.01)
        assert r.svc.phase == "pilot_override"
    finally:
        r.stop()
        peer.close()


def test_odometry_state_source(running):
    from roam_mav import frames

    r = running(overrides={"state": {"source": "odometry"}})
    peer = r.new_peer()
    connect(peer, r.svc, streams=1)
    reqs = [int(c.param1) for c in peer.commands if c.command == ML.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert reqs[:1] == [ML.MAVLINK_MSG_ID_ODOMETRY]
    q, _ = frames.attitude_setpoint_to_ned(0.05, -0.02, 1.0, 0.0, 0.0, 0.0)
    v_ned = np.array([0.3, -0.2, 0.1])
    v_frd = frames.rot_from_quat(q).T @ v_ned
    for k in range(7):
        n0 = len(peer.setpoints())
        peer.mav.odometry_send(peer.t_ms * 1000, 1, 12, 1.0, 2.0, -3.0, q, *v_frd, 0.01, 0.02, 0.03,
                               [math.nan] * 21, [math.nan] * 21)
        peer.t_ms += 20
        t0 = time.monotonic()
        while len(peer.setpoints()) == n0 and time.monotonic() - t0 < (1 if k >= 2 else 0.1):
            peer.pump(0.005)
        assert len(peer.setpoints()) > n0 or k < 2  # the first two seed the gate
    x = r.svc.core.state.x
    np.testing.assert_allclose(x[0:3], (2.0, 1.0, 3.0), atol=1e-6)
    np.testing.assert_allclose(x[3:6], frames.ned_to_enu(v_ned), atol=1e-6)
    np.testing.assert_allclose(x[9:12], (0.05, -0.02, 1.0), atol=1e-6)


def test_a_new_tlog_per_flight(running, tmp_path):
    r = running()
    peer = r.new_peer()
    connect(peer, r.svc)
    prime(peer, 3)
    peer.armed = False
    peer.heartbeat()
    peer.pump(0.05)
    peer.armed = True
    peer.heartbeat()
    peer.pump(0.05)  # within the stale window: priming goes on
    prime(peer, 3)
    r.stop()  # the tlogs are closed (flushed)
    tlogs = sorted((tmp_path / "tlogs").glob("*.tlog"))
    assert len(tlogs) == 2 and len({p.name for p in tlogs}) == 2
    assert all(p.stat().st_size > 0 for p in tlogs)
