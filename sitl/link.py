"""A MAVLink link of the SITL (any pymavlink connection string) with fault injection.

Faults (``[faults.link]``) act per packet in both directions, decided by a seeded generator:
loss, duplication, reordering (a packet is held back and goes out right after the next one)
and delay (constant + uniform jitter, in sim time, so lockstep runs stay reproducible).
Outgoing packets are intercepted below pymavlink's packing (``mav.file``), incoming ones after
parsing, so faults never corrupt the byte stream. ``faults.links`` limits them to some links
(by index; empty = all) and ``faults.start_s`` to sim time from then on.
"""

from __future__ import annotations

import heapq

import numpy as np
from pymavlink import mavutil

from roam_mav import mavsign, mavwire
from roam_mav.mavwire import split_frames

from .config import LinkFaultConfig
from .mission import HANDLED as MISSION_MESSAGES

# what another component sends that goes on to every other link, as PX4's `mavlink start ... -f`
# forwarding does (PX4 forwards everything not addressed to it; these are what a ground
# station shows of a companion, and a planner's or ground station's target for it)
FORWARDED = ("SET_POSITION_TARGET_LOCAL_NED", "TRAJECTORY_REPRESENTATION_WAYPOINTS", "STATUSTEXT",
             "MISSION_CURRENT", "MISSION_ITEM_REACHED")
# what the autopilot acts on itself (sitl.server.Server.dispatch; TIMESYNC answered)
DISPATCHED = ("HEARTBEAT", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET", "COMMAND_INT",
              "COMMAND_LONG", "SET_ATTITUDE_TARGET", "TIMESYNC")
# every message decoded: those, the mission protocol (sitl/mission.py) and the forwarded ones;
# any other frame of a well-formed datagram is counted ("ignored") and not decoded
HANDLED_IDS = frozenset(getattr(mavutil.mavlink, "MAVLINK_MSG_ID_" + name)
                        for name in (*DISPATCHED, *MISSION_MESSAGES, *FORWARDED))


class _FaultyWriter:
    """Stands in for ``mav.file``: pymavlink's ``send`` writes packed bytes here."""

    def __init__(self, link: Link):
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link._out(bytes(buf))


class _SigningWriter:
    """Stands in for ``mav.file`` on a signed link: signs each packed frame
    (:mod:`roam_mav.mavsign`), then hands it on (to the faults, or the connection)."""

    def __init__(self, inner, signer: mavsign.Signer):
        self.inner = inner
        self.signer = signer

    def write(self, buf: bytes) -> None:
        frame = bytes(buf)
        self.inner.write(self.signer.sign(frame) if frame[0] == mavwire.MAGIC_V2 else frame)


class Link:
    def __init__(self, url: str, index: int, system_id: int, component_id: int,
                 faults: LinkFaultConfig, seed: int, clock, signing: tuple | None = None):
        """``signing``: (key, require_signed, link_id) or None: everything sent is signed,
        everything received verified before it is decoded (HMAC first, then the timestamp)."""
        self.url = url
        self.index = index
        self.faults = faults
        self.clock = clock  # () -> sim time in s
        self.rng = np.random.default_rng([seed, 100 + index])
        self.conn = mavutil.mavlink_connection(url, source_system=system_id,
                                               source_component=component_id)
        self.conn.mav.robust_parsing = True
        self.faulty = faults.applies_to(index) and any((faults.loss, faults.duplicate, faults.reorder,
                                                        faults.delay_s, faults.jitter_s))
        if self.faulty:
            self.conn.mav.file = _FaultyWriter(self)
        self.verifier = None
        self.require_signed = False
        if signing is not None:
            key, self.require_signed, link_id = signing
            self.verifier = mavsign.Verifier(key)
            signer = mavsign.Signer(key, link_id)
            self.conn.mav.file = _SigningWriter(self.conn.mav.file, signer)
        self._out_q: list = []     # (release_t, n, bytes)
        self._in_q: list = []      # (release_t, n, msg)
        self._held_out: bytes | None = None
        self._held_in = None
        self._n = 0
        self.setpoints_arrived = 0  # SET_ATTITUDE_TARGETs put behind a delay (see recv)
        self.released_delayed = False  # the message recv returned had been delayed
        self.new_period = lambda msg: True  # the server's period rule, for delayed arrivals
        self.stats = {"sent": 0, "received": 0, "dropped_out": 0, "dropped_in": 0, "bad_data": 0,
                      "ignored": 0}
        self.peers: set[tuple[int, int]] = set()
        self._datagrams = isinstance(self.conn, mavutil.mavudp)
        self._pending: list = []

    @property
    def mav(self):
        return self.conn.mav

    def fileno(self):
        port = getattr(self.conn, "port", None)
        if port is not None and hasattr(port, "fileno"):
            return port.fileno()
        return self.conn.fd

    # ------------------------------------------------------------------ faults
    def _delay(self) -> float:
        f = self.faults
        return f.delay_s + (self.rng.uniform(0.0, f.jitter_s) if f.jitter_s else 0.0)

    def _write(self, buf: bytes) -> None:
        self.stats["sent"] += 1
        try:
            self.conn.write(buf)
        except OSError:
            pass  # the peer is not listening (yet); UDP is fire-and-forget

    def _out(self, buf: bytes) -> None:
        f = self.faults
        if self.clock() < f.start_s:
            self._write(buf)
            return
        r = self.rng.random(3)
        if r[0] < f.loss:
            self.stats["dropped_out"] += 1
            return
        copies = 2 if r[1] < f.duplicate else 1
        if self._held_out is None and r[2] < f.reorder:
            self._held_out = buf
            return
        d = self._delay()
        for _ in range(copies):
            self._emit(buf, d)
        if self._held_out is not None:
            held, self._held_out = self._held_out, None
            self._emit(held, d)

    def _emit(self, buf: bytes, delay: float) -> None:
        if delay > 0:
            self._n += 1
            heapq.heappush(self._out_q, (self.clock() + delay, self._n, buf))
        else:
            self._write(buf)

    def flush(self) -> None:
        """Send the delayed packets that are due."""
        now = self.clock()
        while self._out_q and self._out_q[0][0] <= now:
            self._write(heapq.heappop(self._out_q)[2])

    # ------------------------------------------------------------------ receive
    def _recv_raw(self):
        try:
            if self._datagrams:
                return self._recv_datagram()
            msg = self.conn.recv_msg()
            if (msg is not None and self.verifier is not None and msg.get_type() != "BAD_DATA"
                    and not self._verified(bytes(msg.get_msgbuf()))):
                return None
            return msg
        except Exception:  # noqa: BLE001 - garbage on a link must never stop the vehicle
            self.stats["bad_data"] += 1
            return None

    def _recv_datagram(self):
        """UDP: every datagram is parsed on its own, so a truncated or forged frame header in
        one datagram cannot swallow the valid packets of the next ones."""
        while not self._pending:
            data = self.conn.recv()
            if not data:
                return None
            mav = self.conn.mav
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavutil.mavlink.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False
            frames = split_frames(data)
            if frames is not None:  # whole frames: the ones we do not act on are not decoded
                keep = [data[o:o + n] for o, n, mid, _, _ in frames if mid in HANDLED_IDS]
                if len(keep) < len(frames):
                    self.stats["ignored"] += len(frames) - len(keep)
                    if not keep:
                        continue
                    data = b"".join(keep)
                if self.verifier is not None:  # signed: verified before anything decodes them
                    keep = [f for f in keep if self._verified(f)]
                    if not keep:
                        continue
                    data = b"".join(keep)
            elif self.verifier is not None:
                self.stats["bad_data"] += 1  # not whole frames: nothing that could be verified
                continue
            msgs = mav.parse_buffer(data) or []
            if not msgs:
                self.stats["bad_data"] += 1  # a datagram without one complete frame
            for m in msgs:
                self.conn.post_message(m)
            self._pending = msgs
        return self._pending.pop(0)

    def _verified(self, frame: bytes) -> bool:
        """A signed frame that passes :meth:`roam_mav.mavsign.Verifier.check`, or an unsigned
        one on a link that does not require signing; refusals are counted in ``stats``."""
        if mavwire.is_signed(frame):
            r = self.verifier.check(frame)
            if r is mavsign.OK:
                return True
        else:
            if not self.require_signed:
                return True
            r = "unsigned_dropped"
        self.stats[r] = self.stats.get(r, 0) + 1
        return False

    def recv(self):
        """The next incoming message after faults, or None. BAD_DATA is counted and dropped."""
        while True:
            now = self.clock()
            if self._in_q and self._in_q[0][0] <= now:
                item = heapq.heappop(self._in_q)
                self.released_delayed = item[3]
                return item[2]
            self.released_delayed = False
            msg = self._recv_raw()
            if msg is None:
                return None
            if msg.get_type() == "BAD_DATA":
                self.stats["bad_data"] += 1
                continue
            self.stats["received"] += 1
            if not self.faulty or now < self.faults.start_s:
                return msg
            f = self.faults
            r = self.rng.random(3)
            if r[0] < f.loss:
                self.stats["dropped_in"] += 1
                continue
            if self._held_in is None and r[2] < f.reorder:
                self._held_in = msg
                continue
            d = self._delay()
            items = [msg] * (2 if r[1] < f.duplicate else 1)
            if self._held_in is not None:
                items.append(self._held_in)
                self._held_in = None
            for m in items:
                self._n += 1
                heapq.heappush(self._in_q, (now + d, self._n, m, d > 0))
            if d > 0 and msg.get_type() == "SET_ATTITUDE_TARGET" and self.new_period(msg):
                # lockstep's clock: a setpoint that arrived drives time even while its delay
                # holds it back (else sim time would wait for it and the delay would grow);
                # released, it does not drive time again (released_delayed)
                self.setpoints_arrived += len(items)

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass
