"""Fuzz in flight: 10,000 datagrams thrown at the engaged service, SITL and service as real
processes. Half come from fresh source ports (junk, malformed and well-formed frames with the
autopilot's ids); half are spoofed with the autopilot's own address (a raw IPv4 socket: we are
root here, as an attacker on the companion's network could be) and carry random bytes, broken
frames, and well-formed ATTITUDE / LOCAL_POSITION_NED / ODOMETRY with absurd values (1e30,
3e38, NaN, inf), plausible but wrong values (a position 5 m off) and timestamps a day away.

Must hold (issue 10): alive and engaged throughout, at least 45 setpoints in every second of
vehicle time during the fuzz, no non-finite setpoint, and NPE during the fuzz within 2x of the
NPE before it.

Not in the mix: a spoofed HEARTBEAT. One that says "disarmed" or another mode stops control at
once (the pilot's switch must, and stopping is the safe direction: the autopilot's failsafe then
holds); against a spoofer on the companion's network the answer is signing
(``signing.require_signed``), tested in tests/test_service_transport.py."""

from __future__ import annotations

import math
import os
import random
import re
import socket
import struct
import time

import numpy as np
import pytest
from pymavlink import mavutil

from roam_mav.harness.demo import Flight

ML = mavutil.mavlink
FUZZ_S = 3.0  # vehicle seconds the fuzz lasts at least
N_DATAGRAMS = 10_000


def _ip_udp(src, dst, payload: bytes) -> bytes:
    """An IPv4 + UDP datagram from ``src`` to ``dst`` (host, port); the kernel fills the IP
    checksum and length; UDP checksum 0 (none)."""
    udp = struct.pack("!HHHH", src[1], dst[1], 8 + len(payload), 0) + payload
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), random.getrandbits(16), 0, 64,
                     socket.IPPROTO_UDP, 0, socket.inet_aton(src[0]), socket.inet_aton(dst[0]))
    return ip + udp


def _frames(rng: random.Random, t_ms: int) -> list[bytes]:
    """Hostile content: random bytes, broken frames, frames with the autopilot's ids and absurd
    or wrong values, far timestamps."""
    mav = ML.MAVLink(None, srcSystem=1, srcComponent=1)
    bad = [1e30, -1e30, 3e38, -3e38, math.nan, math.inf, -math.inf]
    out = []
    v = rng.choice(bad)
    out.append(mav.local_position_ned_encode(t_ms, v, 0.0, -2.0, 0.0, 0.0, 0.0).pack(mav))
    out.append(mav.attitude_encode(t_ms, v, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav))
    far = (t_ms + rng.choice([-86_400_000, 86_400_000, -20, 20])) % 2**32  # a day away, or a period
    out.append(mav.local_position_ned_encode(far, 5.0, -5.0, -2.0, 0.0, 0.0, 0.0).pack(mav))
    out.append(mav.attitude_encode(far, 0.5, -0.5, 1.0, 0.0, 0.0, 0.0).pack(mav))
    out.append(mav.odometry_encode(t_ms * 1000, 1, 1, v, 0.0, -2.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0,
                                   0.0, 0.0, 0.0, 0.0, [math.nan] * 21, [math.nan] * 21).pack(mav))
    good = mav.attitude_encode(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
    out.append(good[: rng.randrange(1, len(good))])                       # truncated
    out.append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300))))  # noise
    flipped = bytearray(good)
    flipped[rng.randrange(len(flipped))] ^= 0xFF                         # bad CRC
    out.append(bytes(flipped))
    return out


@pytest.mark.skipif(os.geteuid() != 0, reason="spoofing the autopilot's address needs a raw socket (root)")
def test_ten_thousand_hostile_datagrams_in_flight(tmp_path):
    rng = random.Random(7)
    with Flight("roam", tmp_path / "fuzz") as f:
        f.start()
        f.takeoff()
        f.wait_engaged()
        gcs = f.gcs
        t_before = gcs.sim_t
        gcs.wait(lambda: gcs.sim_t >= t_before + 10.0, 60, "10 s of clean flight")
        m = re.search(r"autopilot 1/1 at ([\d.]+):(\d+)", f.svc.output())
        assert m, f.svc.output()
        ap_addr = (m.group(1), int(m.group(2)))
        svc_addr = ("127.0.0.1", f.port)
        raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
        plain = []
        t_fuzz0 = gcs.sim_t
        sent = spoofed = 0
        try:
            while sent < N_DATAGRAMS:
                for fr in _frames(rng, int(gcs.sim_t * 1000)):
                    if sent >= N_DATAGRAMS:
                        break
                    if sent % 2:
                        raw.sendto(_ip_udp(ap_addr, svc_addr, fr), (svc_addr[0], 0))
                        spoofed += 1
                    else:
                        if not plain or rng.random() < 0.5:  # fresh source ports, a bounded number kept
                            plain.append(socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
                            if len(plain) > 64:
                                plain.pop(0).close()
                        plain[-1].sendto(fr, svc_addr)
                    sent += 1
                if sent % 500 < 9:
                    gcs.pump(0.0)  # the flight goes on: sim time moves with the service's setpoints
                    time.sleep(0.002)
                    # spread over FUZZ_S of vehicle time at least, however fast the machine runs
                    # the service (in lockstep it sets the clock): whole seconds to count in
                    due = t_fuzz0 + FUZZ_S * sent / N_DATAGRAMS
                    gcs.wait(lambda due=due: gcs.sim_t >= due, 30, "the vehicle's clock")
        finally:
            raw.close()
            for s in plain:
                s.close()
        t_fuzz1 = gcs.sim_t
        gcs.wait(lambda: gcs.sim_t >= t_fuzz1 + 1.0, 60, "1 s after the fuzz")
        assert gcs.offboard(), gcs.texts[-5:]
        assert f.stop_service() == 0
        tlog = f.tlog()
    # the figures from the service's own tlog: setpoints per vehicle second, their values
    conn = mavutil.mavlink_connection(str(tlog))
    t_state = None
    per_s: dict = {}
    thrusts = []
    while (msg := conn.recv_msg()) is not None:
        mt = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if mt == "LOCAL_POSITION_NED" and src == (1, 1) and abs(msg.x) < 1e3:
            t_state = msg.time_boot_ms / 1000.0
        elif mt == "SET_ATTITUDE_TARGET" and src == (1, 191) and t_state is not None:
            assert all(math.isfinite(v) for v in (*msg.q, msg.thrust)), msg
            if t_fuzz0 <= t_state < t_fuzz1:
                per_s[int(t_state)] = per_s.get(int(t_state), 0) + 1
                thrusts.append(msg.thrust)
    whole = [k for k in per_s if t_fuzz0 + 1 <= k and k + 1 <= t_fuzz1]
    print(f"fuzz: {sent} datagrams ({spoofed} spoofed as the autopilot) over "
          f"{t_fuzz1 - t_fuzz0:.1f} s of vehicle time; setpoints per second "
          f"{min(per_s[k] for k in whole) if whole else '-'}..{max(per_s.values())}")
    assert t_fuzz1 - t_fuzz0 >= 1.0 and whole
    assert min(per_s[k] for k in whole) >= 45, per_s
    # NPE: the service's live figure (RM_NPE, the analyzer's definition) in vehicle time
    conn = mavutil.mavlink_connection(str(tlog))
    npe = []
    while (msg := conn.recv_msg()) is not None:
        if msg.get_type() == "NAMED_VALUE_FLOAT" and msg.name == "RM_NPE":
            npe.append((msg.time_boot_ms / 1000.0, msg.value))
    npe = np.array(npe)
    before = npe[(npe[:, 0] >= t_fuzz0 - 5.0) & (npe[:, 0] < t_fuzz0), 1]  # the 5 s before
    during = npe[(npe[:, 0] >= t_fuzz0) & (npe[:, 0] < t_fuzz1), 1]
    print(f"fuzz: NPE before {np.mean(before):.4f} m, during {np.mean(during):.4f} m")
    assert len(before) and len(during)
    assert np.mean(during) <= 2.0 * np.mean(before)
