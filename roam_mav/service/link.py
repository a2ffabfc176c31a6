"""The MAVLink link of the service: transport, ids, signing, tlog, one receive path, filtering.

* pymavlink's MAVLink 2 module (MAVLINK20 is set by the roam_mav package; :mod:`roam_mav.mavwire`
  refuses MAVLink 1).
* UDP (``udpin:``, ``udp:``, ``udpout:``) is this module's own socket, which answers only its
  autopilot (:class:`UdpTransport`): the peer is ``link.peer`` when set, the ``udpout:``
  address, or else the source address of the first valid HEARTBEAT from
  ``link.autopilot_system/autopilot_component`` (signed when signing is required). It moves
  to a new address only on such a heartbeat after the current peer has sent nothing accepted
  for ``link.heartbeat_timeout_s`` (an autopilot restarted on a new port), logged. Nothing is
  sent before a peer is known. A datagram from any other address costs O(1) (a bounded table
  of the last 64 such addresses and a counter, ``other_address``); it is not parsed, not
  logged to the tlog and never becomes a destination. (pymavlink's ``udpin`` sends every
  frame to every address it ever heard from.) Other connection strings (tcp, tcpin,
  udpbcast, serial) stay pymavlink connections.
* Receiving reads raw bytes and parses them with ``mav.parse_buffer`` (robust parsing:
  garbage becomes BAD_DATA, never an exception): no ``recv_match`` and no type filters.
  The wall time at which the bytes were read is returned with the messages, for the latency
  measurement.
* Accepted: messages from the configured autopilot system/component only, and
  SET_POSITION_TARGET_LOCAL_NED and TRAJECTORY_REPRESENTATION_WAYPOINTS from anyone on the
  peer's address (a ground station's or a planner's target the autopilot forwards;
  :mod:`roam_mav.service.targets` decides, by its addressing and ``reference.sources``);
  everything else (other systems or components, BAD_DATA, unsigned frames when signing is
  required, bad signatures, replayed timestamps) is dropped and counted in
  :attr:`Link.counters`.
* Signing (MAVLink 2, :mod:`roam_mav.mavsign`, not pymavlink's): every frame is verified
  (HMAC first, then the per-stream timestamp) before it is logged or decoded; outgoing frames
  are signed with a strictly increasing timestamp. Unsigned incoming ones are accepted unless
  ``require_signed``. The last accepted timestamp of each stream and our outgoing reserve
  persist in ``signing.timestamp_file`` (default ``$STATE_DIRECTORY/signing-timestamps.json``,
  else beside the tlogs), saved about once a second when idle and at close.
* The tlog: every frame sent, as it went out (signed), and every frame received from the peer
  that passed the signature check (good or foreign, as it came off the wire) goes to the
  current :class:`roam_mav.tlog.TlogWriter`; datagrams from other addresses do not.
"""
from __future__ import annotations

import logging
import os
import select
import socket
import time
from collections import Counter
from pathlib import Path

from pymavlink import mavutil

from .. import mavsign, mavwire
from ..mavwire import FastPacker, decode_state_frame, split_frames
from .config import LinkConfig, SigningConfig
from .endpoint import parse_connect
from .keys import load_signing_key  # noqa: F401 (its home is .keys; importable here)

mavlink = mavutil.mavlink
log = logging.getLogger("roam_mav.service")

# MAVLink 2 signing epoch: 2015-01-01T00:00:00Z, in 10 us units
SIGNING_EPOCH_S = mavsign.EPOCH_S


# the messages the service acts on: HEARTBEAT, PARAM_VALUE (gains.py), ATTITUDE,
# LOCAL_POSITION_NED, COMMAND_ACK, ODOMETRY, ATTITUDE_TARGET (the loop delay's echo), and for
# the autopilot's mission (mission_client.py) MISSION_ITEM 39, MISSION_COUNT 44, MISSION_ACK 47,
# GPS_GLOBAL_ORIGIN 49, MISSION_ITEM_INT 73, HOME_POSITION 242
USED_IDS = frozenset((0, 22, 30, 32, 77, 83, 331, 39, 44, 47, 49, 73, 242, 111))  # + TIMESYNC (delay.py)
# SET_POSITION_TARGET_LOCAL_NED and TRAJECTORY_REPRESENTATION_WAYPOINTS: passed on from any
# sender on the peer's address (targets.py filters)
TARGET_IDS = frozenset((84, 332))
# what may make an address the autopilot's (with its ids; signed when signing is required)
LOCK_IDS = frozenset((0, 30, 32, 331))
LOCK_TYPES = frozenset(("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "ODOMETRY"))


OTHER_ADDRESSES_KEPT = 64     # the table of other source addresses (status, logs)
DRAIN_PER_READ = 256          # datagrams from other addresses skipped in one read()
SAVE_EVERY_S = 1.0            # signing timestamps saved when idle at most this often,
SAVE_AT_LEAST_S = 1.5         # at least this often while never idle (under the restart
                              # margin, mavsign.TimestampStore), and at once for a new stream


def _resolve(host: str, port: int) -> tuple[str, int]:
    """An IPv4 (address, port), as recvfrom reports a source (pymavlink's sockets are IPv4)."""
    return socket.getaddrinfo(host or "0.0.0.0", port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][:2]


def _addr(a) -> str:
    return "none yet" if a is None else f"{a[0]}:{a[1]}"


def parse_peer(text: str) -> tuple[str, int]:
    """``link.peer`` = "HOST:PORT", resolved."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: expected HOST:PORT")
    return _resolve(host, int(port))


class UdpTransport:
    """A plain non-blocking IPv4 UDP socket: bound for ``udpin``, ephemeral for ``udpout``.
    It keeps no addresses: :class:`Link` decides where to send and whom to listen to."""

    def __init__(self, bind: tuple[str, int] | None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        except OSError:
            pass
        if bind is not None:
            self.sock.bind(bind)  # no SO_REUSEADDR: nobody else may bind our port beside us
        self.sock.setblocking(False)
        self.recvfrom = self.sock.recvfrom
        self.sendto = self.sock.sendto

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()


def timestamp_file(signing: SigningConfig, env=None, log_dir=None, base: Path | None = None) -> Path | None:
    """Where the signing timestamps persist: ``signing.timestamp_file`` (relative to the
    config file's directory), else ``$STATE_DIRECTORY/signing-timestamps.json``, else beside
    the tlogs; None when none of these is known."""
    name = "signing-timestamps.json"
    if signing.timestamp_file:
        p = Path(signing.timestamp_file).expanduser()
        return p if p.is_absolute() or base is None else base / p
    env = os.environ if env is None else env
    if env.get("STATE_DIRECTORY"):
        return Path(env["STATE_DIRECTORY"].split(":")[0]) / name
    return None if log_dir is None else Path(log_dir) / name


class Link:
    """One MAVLink connection to the autopilot, as ``link.system_id/component_id``.

    ``env``, ``log_dir`` and ``base`` (the config file's directory) place the signing
    timestamp file (:func:`timestamp_file`)."""

    def __init__(self, cfg: LinkConfig, signing: SigningConfig, key: bytes | None = None,
                 connect: str | None = None, *, env=None, log_dir=None, base: Path | None = None):
        self.cfg = cfg
        self.url = connect or cfg.connect
        ep = parse_connect(self.url)
        self.ap_sys = cfg.autopilot_system
        self.ap_comp = cfg.autopilot_component
        self.counters: Counter = Counter()
        self.tlog = None
        self.last_rx_cpu = 0.0
        self._batch: list | None = None
        self.mav = mavlink.MAVLink(self, cfg.system_id, cfg.component_id)
        self.mav.robust_parsing = True
        # -- transport
        self.udp: UdpTransport | None = None
        self.conn = None
        self.peer: tuple[str, int] | None = None
        self.fixed_peer = False
        self.peer_heard = 0.0            # monotonic time of the peer's last accepted message
        self.other_addresses: dict = {}  # the last OTHER_ADDRESSES_KEPT other sources: datagrams
        self._other_logged = -1e9
        self.hb_timeout = cfg.heartbeat_timeout_s
        if ep.kind in ("udpin", "udpout"):
            if ep.kind == "udpin":
                self.udp = UdpTransport((ep.host, ep.port))
            else:
                self.udp = UdpTransport(None)
                self.peer, self.fixed_peer = _resolve(ep.host, ep.port), True
            if cfg.peer:
                self.peer, self.fixed_peer = parse_peer(cfg.peer), True
            self.datagrams = True
        else:
            kwargs = {}
            if ep.kind == "serial" and ep.baud is None:
                kwargs["baud"] = cfg.baud
            self.conn = mavutil.mavlink_connection(self.url, source_system=cfg.system_id,
                                                   source_component=cfg.component_id,
                                                   autoreconnect=True, **kwargs)
            # UDP: every datagram holds whole frames; a partial frame at the end of one
            # (garbage that looked like a header) must not swallow the start of the next one
            self.datagrams = ep.is_udp
        # -- signing
        self.signing = key is not None
        self.require_signed = bool(signing.require_signed)
        self.verifier: mavsign.Verifier | None = None
        self.signer: mavsign.Signer | None = None
        self.store: mavsign.TimestampStore | None = None
        self._saved_at = time.monotonic()
        if key is not None:
            streams, out_ts = {}, 0
            path = timestamp_file(signing, env, log_dir, base)
            if path is not None:
                self.store = mavsign.TimestampStore(path)
                streams, out_ts = self.store.load()
            self.verifier = mavsign.Verifier(key, streams)
            self.signer = mavsign.Signer(key, signing.link_id, out_ts, on_reserve=self._on_reserve)
            if self.store is not None:
                self._save()  # the outgoing reserve is on disk before the first frame goes out
                log.info("signing timestamps: %s (%d streams)", self.store.path, len(streams))
        self.fast = FastPacker(self.mav, self.signer) if mavwire.FAST_CRC else None

    # -- sending ------------------------------------------------------------------------------
    def begin_batch(self) -> None:
        """Messages sent until :meth:`end_batch` go out as one write (one UDP datagram of whole
        frames): one system call instead of one per message. Each is still logged alone."""
        self._batch = []

    def write(self, buf) -> None:
        """The mav's file: pymavlink's ``send`` hands each packed frame here (signed here)."""
        frame = bytes(buf)
        if self.signer is not None and frame[0] == mavwire.MAGIC_V2:
            frame = self.signer.sign(frame)
        self.send_frame(frame)

    def send_frame(self, frame: bytes) -> None:
        """A whole frame (from :class:`FastPacker`, signed there on a signed link): batched or
        written, then logged."""
        self.counters["sent"] += 1
        if self._batch is not None:
            self._batch.append(frame)
        else:
            self._send(frame)  # out first, logged right after (the tlog is buffered)
        if self.tlog is not None:
            self.tlog.write(frame)

    def end_batch(self) -> None:
        batch, self._batch = self._batch, None
        if batch:
            data = b"".join(batch)
            if self.datagrams and len(data) > 65000:
                raise ValueError("batch too large for one datagram")
            self._send(data)

    def _send(self, data: bytes) -> None:
        if self.udp is None:
            self.conn.write(data)
            return
        if self.peer is None:
            self.counters["unsent_no_peer"] += 1  # no autopilot heard yet: nobody to send to
            return
        try:
            self.udp.sendto(data, self.peer)
        except OSError as e:
            self.counters["send_errors"] += 1
            log.debug("send error: %s", e)

    # -- logging ------------------------------------------------------------------------------
    def set_tlog(self, writer) -> None:
        self.tlog = writer

    # -- signing ------------------------------------------------------------------------------
    @staticmethod
    def _signing_now() -> int:
        return mavsign.now_timestamp()

    def _verified(self, frame: bytes) -> bool:
        """Signing on: may this frame be logged and decoded? A signed frame must pass
        :meth:`roam_mav.mavsign.Verifier.check` (HMAC first); an unsigned one passes unless
        ``require_signed``. Refusals are counted."""
        if mavwire.is_signed(frame):
            r = self.verifier.check(frame)
            if r is mavsign.OK:
                return True
            self.counters[r] += 1
            return False
        if self.require_signed:
            self.counters["unsigned_dropped"] += 1
            return False
        return True

    def _on_reserve(self, ts: int) -> None:
        self._save()  # the outgoing timestamp reached the persisted reserve: a new one first

    def _save(self, clean: bool = False) -> None:
        self._saved_at = time.monotonic()
        try:
            self.store.save(self.verifier, self.signer, clean)
        except OSError as e:
            self.counters["timestamp_save_errors"] += 1
            if self.counters["timestamp_save_errors"] == 1:
                log.warning("signing timestamps: cannot write %s: %s", self.store.path, e)

    def _maybe_save(self, idle: bool) -> None:
        v = self.verifier
        if self.store is not None and v.changed:
            dt = time.monotonic() - self._saved_at
            if v.new_stream or dt >= SAVE_AT_LEAST_S or (idle and dt >= SAVE_EVERY_S):
                self._save()

    # -- peer ---------------------------------------------------------------------------------
    def _other(self, data: bytes, addr) -> list | None:
        """A datagram from an address that is not the peer: counted and dropped in O(1); only
        when there is no live peer (none yet, or silent for heartbeat_timeout_s, and none
        configured) may it be the autopilot's heartbeat from a new address: then the messages."""
        if not self.fixed_peer and (self.peer is None or
                                    time.monotonic() - self.peer_heard >= self.hb_timeout):
            msgs = self._peer_heartbeat(data)
            if msgs:
                old, self.peer = self.peer, addr
                self.peer_heard = time.monotonic()
                if old is None:
                    log.info("autopilot %d/%d at %s:%d", self.ap_sys, self.ap_comp, *addr)
                else:
                    self.counters["peer_moves"] += 1
                    log.warning("autopilot %d/%d moved from %s:%d to %s:%d (silent before)",
                                self.ap_sys, self.ap_comp, *old, *addr)
                return msgs
        c = self.counters
        c["other_address"] += 1
        t = self.other_addresses
        t[addr] = t.pop(addr, 0) + 1
        if len(t) > OTHER_ADDRESSES_KEPT:
            del t[next(iter(t))]
        now = time.monotonic()
        if now - self._other_logged >= 10.0:
            self._other_logged = now
            # before the autopilot is heard its own telemetry lands here too: info, not warning
            log.log(logging.INFO if self.peer is None else logging.WARNING,
                    "dropped %d datagrams from %d+ addresses that are not the autopilot's "
                    "(peer %s), last from %s:%d", c["other_address"], len(t), _addr(self.peer), *addr)
        return None

    def _peer_heartbeat(self, data: bytes) -> list | None:
        """The autopilot's HEARTBEAT, or one of its state frames (ATTITUDE, LOCAL_POSITION_NED,
        ODOMETRY: they come at 50 Hz where the heartbeat comes at 1 Hz, so a restarted service
        finds its autopilot at once), among the first 4 frames of ``data`` (signed and verified
        when signing is required), decoded; None if there is none."""
        i, n = 0, len(data)
        for _ in range(4):
            h = mavwire.frame_header(data, i)
            if h is None:
                return None
            size, msgid, sysid, compid = h
            if i + size > n:
                return None
            if msgid in LOCK_IDS and sysid == self.ap_sys and compid == self.ap_comp:
                frame = data[i:i + size]
                if self.verifier is not None and not self._verified(frame):
                    return None
                return [m for m in self._parse(frame, verified=True)
                        if m.get_type() in LOCK_TYPES] or None
            i += size
        return None

    def status(self) -> str:
        """The transport's part of a status line."""
        last = next(reversed(self.other_addresses), None)
        return (f"peer {_addr(self.peer)} other_address {self.counters['other_address']}"
                + ("" if last is None else f" (last {_addr(last)})"))

    # -- receive ------------------------------------------------------------------------------
    def fileno(self):
        if self.udp is not None:
            return self.udp.fileno()
        return getattr(self.conn, "fd", None)

    def wait(self, timeout_s: float) -> None:
        """Block until bytes may be readable or the timeout passes."""
        fd = self.fileno()
        if fd is None:
            time.sleep(min(timeout_s, 0.001))
            return
        try:
            select.select([fd], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            time.sleep(min(timeout_s, 0.01))

    def read(self) -> tuple[list, float] | None:
        """One chunk of bytes off the link (one datagram from the peer for UDP), parsed:
        (messages accepted from the autopilot, perf_counter time the bytes were read), or
        None when nothing was waiting. Everything received from the peer that passes the
        signature check is logged; rejected messages are counted. Datagrams from other
        addresses are skipped (up to DRAIN_PER_READ in one call: then ([], now))."""
        if self.udp is not None:
            recvfrom = self.udp.recvfrom
            for _ in range(DRAIN_PER_READ):
                try:
                    data, addr = recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    self._maybe_save(True)
                    return None
                except OSError as e:
                    self.counters["read_errors"] += 1
                    log.debug("read error: %s", e)
                    return None
                if addr == self.peer:
                    break
                msgs = self._other(data, addr)
                if msgs is not None:  # the autopilot's heartbeat: the peer from now on
                    t_rx = time.perf_counter()
                    self.last_rx_cpu = time.thread_time()
                    self.counters["bytes_in"] += len(data)
                    return msgs, t_rx
            else:
                return [], time.perf_counter()
        else:
            try:
                data = self.conn.recv()
            except OSError as e:
                self.counters["read_errors"] += 1
                log.debug("read error: %s", e)
                return None
            if not data:
                self._maybe_save(True)
                return None
        t_rx = time.perf_counter()
        self.last_rx_cpu = time.thread_time()  # CPU time of this thread, for the CPU latency
        self.counters["bytes_in"] += len(data)
        out = None
        if self.datagrams:
            frames = split_frames(data)
            if frames is not None:
                out = self._read_frames(data, frames)
        if out is None:
            out = self._parse(data)
        if out and self.udp is not None:
            self.peer_heard = time.monotonic()
        if self.verifier is not None:
            self._maybe_save(False)
        return out, t_rx

    def _read_frames(self, data: bytes, frames) -> list:
        """Fast path for a datagram of whole frames: with signing every frame is verified
        first (refused ones are neither logged nor decoded); a frame from anyone but the
        autopilot, or of a type the service does not use, is logged as it came and not decoded
        (pymavlink's decode is most of the receive cost); the state frames are decoded with
        struct; the rest by pymavlink, one by one."""
        w = self.tlog
        out = []
        c = self.counters
        fast = self.fast is not None
        verify = self._verified if self.verifier is not None else None
        for off, size, msgid, sysid, compid in frames:
            frame = data[off:off + size]
            if verify is not None and not verify(frame):
                continue
            if msgid in TARGET_IDS:  # a position target, from whoever: targets.py decides
                out.extend(self._parse(frame, verified=True))
                continue
            if sysid != self.ap_sys or compid != self.ap_comp:
                c["foreign"] += 1
                if w is not None:
                    w.write(frame)
                continue
            if msgid not in USED_IDS:
                c["unused"] += 1
                if w is not None:
                    w.write(frame)
                continue
            if fast and msgid in mavwire.STATE_IDS:
                m = decode_state_frame(frame, frame[2] == mavwire.SIGNED)
                if m is not None:
                    if w is not None:
                        w.write(frame)
                    c["accepted"] += 1
                    out.append(m)
                    continue
            out.extend(self._parse(frame, verified=True))
        return out

    def _parse(self, data: bytes, verified: bool = False) -> list:
        """pymavlink's parse of ``data``; with signing, each message's frame is verified
        unless the caller already did (``verified``)."""
        mav = self.mav
        msgs = mav.parse_buffer(data)
        if self.datagrams and mav.buf_len() > 0:
            self.counters["bad_data"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            mav.have_prefix_error = False
        if not msgs:
            return []
        accepted = []
        w = self.tlog
        verify = self._verified if (self.verifier is not None and not verified) else None
        for m in msgs:
            mid = m.get_msgId()
            if mid < 0:  # BAD_DATA: garbage, bad CRC
                self.counters["bad_data"] += 1
                continue
            buf = m.get_msgbuf()
            if verify is not None and not verify(bytes(buf)):
                continue
            if w is not None:
                w.write(buf)
            hdr = m.get_header()
            if mid in TARGET_IDS:  # a position target, from whoever: targets.py decides
                self.counters["targets"] += 1
                accepted.append(m)
                continue
            if hdr.srcSystem != self.ap_sys or hdr.srcComponent != self.ap_comp:
                self.counters["foreign"] += 1
                continue
            self.counters["accepted"] += 1
            accepted.append(m)
        return accepted

    def close(self) -> None:
        if self.store is not None:
            self._save(clean=True)
        try:
            if self.udp is not None:
                self.udp.close()
            else:
                self.conn.close()
        except OSError:
            pass
