"""The service's UDP transport answers only its autopilot, and its signing survives forgeries
and restarts. Real UDP sockets throughout: the service in a thread against the scripted
autopilot of tests/test_service_link.py, or a :class:`roam_mav.service.link.Link` alone.

``python tests/test_service_transport.py [N]`` prints the junk-flood figures (the step latency
median before, during and after N junk datagrams from fresh source ports, default 6000).
"""

from __future__ import annotations

import logging
import os
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pymavlink import mavutil
from test_service_link import KEY, ML, Peer, Running, bring_to_engaged, connect

from roam_mav import mavsign
from roam_mav import telemetry as tm
from roam_mav.harness.demo import free_udp_port
from roam_mav.service.config import LinkConfig, SigningConfig
from roam_mav.service.link import Link

HOME = (0.0, 0.0, -2.0)


def addr_of(peer: Peer) -> tuple[str, int]:
    """The loopback address a Peer sends from."""
    return ("127.0.0.1", peer.conn.port.getsockname()[1])


def step_us(peer: Peer, i0: int) -> list[float]:
    """The RM_STEPUS values (state read -> setpoint written, the service's own measure) the
    peer received since message ``i0``."""
    return [m.value for m in peer.msgs[i0:]
            if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == tm.STEP_US]


def _junk(k: int, ap: Peer, t_ms: int) -> bytes:
    """Datagram k of a flood: random bytes, or the autopilot's ids (heartbeat, state far away
    at a newer time) from an address that is not the autopilot's."""
    kind = k % 4
    if kind == 0:
        return os.urandom(1 + k % 200)
    m = ap.mav
    if kind == 1:
        msg = m.heartbeat_encode(ML.MAV_TYPE_QUADROTOR, ML.MAV_AUTOPILOT_PX4, 0, 0, 0)
    elif kind == 2:
        msg = m.local_position_ned_encode(t_ms, 50.0, -20.0, -9.0, 9.0, 9.0, 9.0)
    else:
        msg = m.attitude_encode(t_ms, 1.0, -1.0, 2.0, 0.0, 0.0, 0.0)
    return bytes(msg.pack(m))


def flood(tmp_path: Path, n_junk: int = 6000, per_step: int = 30, quiet: bool = False) -> dict:
    """The service engaged on a hover; 100 steps, then ``n_junk`` datagrams from fresh source
    ports (``per_step`` before each state), then 100 more steps. The step latency median of
    each phase from the service's own figures (the RM_STEPUS it sends), and what the junk
    ports received. The junk sockets are opened before the first phase (the test runs in the
    service's process: its own work must be the same in every phase) and each sends once."""
    r = Running(tmp_path)
    peer = Peer(r.port)
    spoofer = Peer(r.port)  # only packs frames: they go out through the junk sockets
    socks: list[socket.socket] = []
    missed = 0
    wrong_state = 0
    try:
        for _ in range(n_junk):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            socks.append(s)
        bring_to_engaged(peer, r.svc)
        for _ in range(20):
            peer.step(pos=HOME)
        sent = 0

        def phase(n, junk):
            nonlocal missed, wrong_state, sent
            lat = []
            for _ in range(n):
                for _ in range(min(junk, n_junk - sent)):
                    socks[sent].sendto(_junk(sent, spoofer, peer.t_ms + 10), ("127.0.0.1", r.port))
                    sent += 1
                if peer.step(pos=HOME) is None:
                    missed += 1
                if not np.allclose(r.svc.core.state.x[:3], (0.0, 0.0, 2.0)):  # ENU of HOME
                    wrong_state += 1
                lat += step_us(peer, 0)
                peer.msgs.clear()  # (the peer scans its messages on every pump)
            peer.pump(0.05)
            lat += step_us(peer, 0)
            peer.msgs.clear()
            return float(np.median(lat))

        before = phase(100, 0)
        during = phase(max(1, n_junk // per_step), per_step)
        after = phase(100, 0)
        final_phase = r.svc.phase
        time.sleep(0.2)
        received = 0
        for s in socks:
            try:
                received += len(s.recv(65536))
            except BlockingIOError:
                pass
        out = {"latency_median_us": {"before": before, "during": during, "after": after},
               "junk_datagrams": sent, "bytes_to_junk_ports": received,
               "missed_setpoints": missed, "steps_from_a_wrong_state": wrong_state,
               "phase": final_phase, "link": dict(r.svc.link.counters),
               "other_addresses_kept": len(r.svc.link.other_addresses)}
    finally:
        r.stop()
        peer.close()
        spoofer.close()
        for s in socks:
            s.close()
    if not quiet:
        lat = out["latency_median_us"]
        print(f"\njunk flood: {out['junk_datagrams']} datagrams from fresh ports; step latency "
              f"median before {lat['before']:.0f} us, during {lat['during']:.0f} us, after "
              f"{lat['after']:.0f} us; bytes to junk ports {received}; missed setpoints {missed}; "
              f"other_address {out['link'].get('other_address', 0)}")
    return out


def test_junk_from_fresh_ports_costs_little_and_never_becomes_a_destination(tmp_path):
    f = flood(tmp_path)
    assert f["bytes_to_junk_ports"] == 0
    assert f["junk_datagrams"] == 6000 and f["link"]["other_address"] >= 6000
    assert f["other_addresses_kept"] <= 64
    assert f["missed_setpoints"] == 0 and f["steps_from_a_wrong_state"] == 0
    assert f["phase"] == "engaged"
    lat = f["latency_median_us"]
    assert lat["during"] < 3 * lat["before"] and lat["after"] < 3 * lat["before"], lat  # loose


def _recv_all(sock: socket.socket, wait_s: float = 0.0) -> bytes:
    deadline = time.monotonic() + wait_s
    got = b""
    while True:
        try:
            got += sock.recv(65536)
        except BlockingIOError:
            if time.monotonic() >= deadline:
                return got
            time.sleep(0.01)


def test_nothing_is_sent_before_the_autopilot_is_heard_then_only_to_it(running):
    r = running()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.setblocking(False)
    intruder = Peer(r.port, sysid=7)  # a valid heartbeat, not the autopilot's ids
    try:
        other.sendto(os.urandom(50), ("127.0.0.1", r.port))
        intruder.heartbeat()
        time.sleep(1.2)  # the service's 1 Hz heartbeat is due: it has nobody to send it to
        assert r.svc.link.peer is None and r.svc.link.counters["unsent_no_peer"] >= 1
        assert intruder.conn.recv_msg() is None
        peer = r.new_peer()
        connect(peer, r.svc)
        assert r.svc.link.peer == addr_of(peer)
        intruder.heartbeat()
        other.sendto(os.urandom(50), ("127.0.0.1", r.port))
        for _ in range(3):
            peer.heartbeat()
            peer.pump(0.4)
        assert _recv_all(other, 0.2) == b"" and intruder.conn.recv_msg() is None
        assert r.svc.link.counters["other_address"] >= 3
    finally:
        other.close()
        intruder.close()


def test_the_peer_moves_only_after_it_went_silent(running, caplog):
    caplog.set_level(logging.INFO, logger="roam_mav.service")
    r = running(overrides={"link": {"heartbeat_timeout_s": 0.6}})
    a = r.new_peer()
    b = r.new_peer()  # the autopilot restarted on a new port
    connect(a, r.svc)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:  # a alive: b's heartbeats do not move the link
        a.heartbeat()
        b.heartbeat()
        a.pump(0.05)
        b.pump(0.05)
    assert r.svc.link.peer == addr_of(a)
    assert not b.msgs
    time.sleep(0.7)  # a silent beyond heartbeat_timeout_s
    b.heartbeat()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5 and not b.msgs:
        b.pump(0.05)
        b.heartbeat()
    assert r.svc.link.peer == addr_of(b) and b.msgs
    assert r.svc.link.counters["peer_moves"] == 1
    assert "moved from" in caplog.text
    a.pump(0.1)  # what was sent before the move
    n_a, n_b = len(a.msgs), len(b.msgs)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.2:  # the service's heartbeat is due in this time
        b.heartbeat()
        b.pump(0.1)
    a.pump(0.05)
    assert len(a.msgs) == n_a and len(b.msgs) > n_b  # nothing more goes to the old address


def test_a_configured_peer_is_the_only_one(running):
    peer_port = free_udp_port()
    r = running(overrides={"link": {"peer": f"127.0.0.1:{peer_port}"}})
    impostor = r.new_peer()  # the autopilot's ids from another address, first
    impostor.heartbeat()
    peer = Peer(r.port)
    peer.conn.close()  # the autopilot at the configured address
    peer.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{r.port}", source_system=1,
                                           source_component=1)
    peer.conn.port.bind(("127.0.0.1", peer_port))
    peer.mav = peer.conn.mav
    r.peers.append(peer)
    # the configured peer hears the service's heartbeat before it has sent anything
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.5 and not any(m.get_type() == "HEARTBEAT" for m in peer.msgs):
        peer.pump(0.1)
    assert any(m.get_type() == "HEARTBEAT" for m in peer.msgs)
    connect(peer, r.svc)
    impostor.heartbeat()
    impostor.pump(0.3)
    assert not impostor.msgs and r.svc.link.counters["other_address"] >= 2


def test_udpout_answers_only_its_address(running):
    ap = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
    ap_port = ap.port.getsockname()[1]
    r = running(overrides={"link": {"connect": f"udpout:127.0.0.1:{ap_port}"}})
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.setblocking(False)
    try:
        t0 = time.monotonic()
        hb = None
        while time.monotonic() - t0 < 3 and hb is None:
            m = ap.recv_msg()
            if m is not None and m.get_type() == "HEARTBEAT":
                hb = m
            time.sleep(0.01)
        assert hb is not None and (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
        svc_addr = ("127.0.0.1", r.svc.link.udp.sock.getsockname()[1])
        ap.mav.heartbeat_send(ML.MAV_TYPE_QUADROTOR, ML.MAV_AUTOPILOT_PX4, 0, 0, 0)
        other.sendto(bytes(ap.mav.heartbeat_encode(2, 12, 0, 0, 0).pack(ap.mav)), svc_addr)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2 and not r.svc.link.counters["accepted"]:
            time.sleep(0.02)
        assert r.svc.link.counters["accepted"] == 1  # the autopilot's heartbeat, not the other
        assert r.svc.link.counters["other_address"] >= 1 and _recv_all(other, 0.3) == b""
    finally:
        other.close()
        ap.close()


def test_signed_link_locks_only_on_a_signed_heartbeat_and_survives_a_forged_future_frame(running, tmp_path):
    keyfile = tmp_path / "key"
    keyfile.write_bytes(KEY)
    keyfile.chmod(0o600)
    r = running(overrides={"signing": {"key_file": str(keyfile), "require_signed": True}})
    unsigned = r.new_peer()         # the autopilot's ids without a key, first
    wrong = Peer(r.port, key=bytes(31) + b"\1")
    r.peers.append(wrong)
    unsigned.heartbeat()
    wrong.heartbeat()
    time.sleep(0.3)
    assert r.svc.link.peer is None
    assert r.svc.link.counters["unsigned_dropped"] >= 1 and r.svc.link.counters["bad_signature"] >= 1
    peer = Peer(r.port, key=KEY)
    r.peers.append(peer)
    bring_to_engaged(peer, r.svc)
    assert r.svc.link.peer == addr_of(peer)
    # from the autopilot's own address: a frame with a wrong HMAC and a timestamp a day ahead
    frame = bytearray(peer.mav.attitude_encode(peer.t_ms, 0, 0, 0, 0, 0, 0).pack(peer.mav))
    ts = mavsign.frame_timestamp(bytes(frame)) + 86400 * mavsign.UNITS_PER_S
    frame[-12:-6] = ts.to_bytes(6, "little")
    frame[-6:] = bytes(6)
    bad0 = r.svc.link.counters["bad_signature"]
    peer.conn.write(bytes(frame))
    answered = sum(peer.step(pos=HOME) is not None for _ in range(100))
    assert answered == 100 and r.svc.phase == "engaged"
    assert r.svc.link.counters["bad_signature"] == bad0 + 1
    assert r.svc.link.counters["old_timestamp"] == 0
    assert not unsigned.msgs and not wrong.msgs  # they never became destinations


def test_signed_link_logs_only_verified_frames(running, tmp_path):
    """Frames of a type the service does not use, from the autopilot's ids and address, go to
    the tlog only when their signature checks out; the others are counted."""
    keyfile = tmp_path / "key"
    keyfile.write_bytes(KEY)
    keyfile.chmod(0o600)
    r = running(overrides={"signing": {"key_file": str(keyfile), "require_signed": True}})
    peer = Peer(r.port, key=KEY)
    r.peers.append(peer)
    unsigned = Peer(r.port)
    wrong = Peer(r.port, key=bytes(31) + b"\1")
    r.peers += [unsigned, wrong]
    unsigned.mav.file = wrong.mav.file = peer.conn  # from the autopilot's address
    connect(peer, r.svc)
    for _ in range(5):
        peer.mav.statustext_send(6, b"GENUINE")
        unsigned.mav.statustext_send(6, b"UNSIGNED")
        wrong.mav.statustext_send(6, b"WRONGKEY")
    peer.pump(0.3)
    r.stop()
    c = r.svc.link.counters
    assert c["unsigned_dropped"] >= 5 and c["bad_signature"] >= 5
    texts = []
    for path in (tmp_path / "tlogs").glob("*.tlog"):
        m = mavutil.mavlink_connection(str(path))
        while (msg := m.recv_msg()) is not None:
            if msg.get_type() == "STATUSTEXT" and msg.get_srcComponent() == 1:
                texts.append(msg.text)
    assert texts == ["GENUINE"] * 5


# --- a Link alone: persistence of the signing timestamps across a restart ---------------------
def _signed_link(port: int, log_dir: Path, peer: str = "") -> Link:
    return Link(LinkConfig(peer=peer), SigningConfig(passphrase="p", require_signed=True),
                mavsign_key("p"), f"udpin:127.0.0.1:{port}", env={}, log_dir=log_dir)


def mavsign_key(passphrase: str) -> bytes:
    import hashlib

    return hashlib.sha256(passphrase.encode()).digest()


def _read_for(link: Link, seconds: float) -> list:
    out = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        got = link.read()
        if got is None:
            link.wait(0.01)
        else:
            out.extend(got[0])
    return out


@pytest.mark.parametrize("clean", [True, False])
def test_replays_after_a_restart_are_refused_and_our_timestamps_go_on_rising(tmp_path, clean):
    port = free_udp_port()
    key = mavsign_key("p")
    ap = Peer(port, key=key)
    try:
        link = _signed_link(port, tmp_path)
        sent = []
        for k in range(20):
            msg = ap.mav.heartbeat_encode(2, 12, 0, 0, 4) if k % 5 == 0 else \
                ap.mav.attitude_encode(1000 + k, 0, 0, 0, 0, 0, 0)
            buf = bytes(msg.pack(ap.mav))
            ap.mav.seq = (ap.mav.seq + 1) % 256
            sent.append(buf)
            ap.conn.write(buf)
        assert len(_read_for(link, 0.3)) == 20
        for _ in range(5):
            link.mav.heartbeat_send(18, 8, 0, 0, 4)
        ap.pump(0.3)
        ours = [mavsign.frame_timestamp(bytes(m.get_msgbuf())) for m in ap.msgs]
        assert len(ours) == 5
        if clean:
            link.close()
        else:  # a crash: no save at exit (the last save is the one for the new stream)
            link.udp.close()
        path = tmp_path / "signing-timestamps.json"
        assert path.exists()
        ap_addr = "{}:{}".format(*addr_of(ap))  # a fixed peer: every frame is checked
        link = _signed_link(port, tmp_path, peer=ap_addr)
        try:
            for buf in sent:  # the captured frames, replayed from the autopilot's address
                ap.conn.write(buf)
            assert _read_for(link, 0.3) == []
            assert link.counters["old_timestamp"] == 20
            ap.mav.signing.timestamp = mavsign.now_timestamp() + 3 * mavsign.UNITS_PER_S  # later frames
            ap.heartbeat()
            assert [m.get_type() for m in _read_for(link, 0.3)] == ["HEARTBEAT"]
            n0 = len(ap.msgs)
            link.mav.heartbeat_send(18, 8, 0, 0, 4)
            ap.pump(0.3)
            after = [mavsign.frame_timestamp(bytes(m.get_msgbuf())) for m in ap.msgs[n0:]]
            assert after and min(after) > max(ours)
        finally:
            link.close()
    finally:
        ap.close()


if __name__ == "__main__":
    import json
    import tempfile

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 6000
    print(json.dumps(flood(Path(tempfile.mkdtemp()), n_junk=n), indent=1))
