"""The autopilot's side of the MAVLink mission protocol (mavlink devguide, services/mission), as
PX4 keeps it: a ground station uploads a mission, anyone downloads it. Transport-free:
:meth:`MissionStore.handle` takes one decoded message and returns the replies, pymavlink
message objects for the link it came on; :meth:`MissionStore.tick` returns the re-sent
requests of an upload that has stalled. :mod:`sitl.server` moves them.

Upload (the sender is the client): MISSION_COUNT -> MISSION_REQUEST_INT seq 0 -> MISSION_ITEM_INT
(or MISSION_ITEM) 0 -> ... -> MISSION_ACK ACCEPTED; the new mission replaces the stored one only
when complete. An item out of sequence is ignored and the expected one asked for again; no
item for ``item_timeout_s`` (250 ms, wall clock) re-sends the request, ``retries`` (5) times,
then the upload is cancelled (MISSION_ACK OPERATION_CANCELLED) and the stored mission is
kept. COUNT 0 and MISSION_CLEAR_ALL clear it (ACK ACCEPTED).

Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT (or MISSION_REQUEST)
seq -> MISSION_ITEM_INT (or MISSION_ITEM); a seq beyond the mission -> MISSION_ACK
INVALID_SEQUENCE. The client's MISSION_ACK ends it (nothing kept per download).

Only mission_type MISSION (0) is stored: an upload of a fence or rally list is answered
UNSUPPORTED; their download is an empty list (COUNT 0). The items are stored as they came
(MISSION_ITEM_INT's encoding: global x/y in degrees * 1e7, local in metres * 1e4); the SITL does
not fly them (no AUTO.MISSION here): a companion reads them (roam_mav.service.mission_client).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

M = mavlink
MISSION_TYPE = M.MAV_MISSION_TYPE_MISSION
GLOBAL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                 M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                 M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_ENU, M.MAV_FRAME_LOCAL_OFFSET_NED)
HANDLED = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
           "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_ACK")


@dataclass(frozen=True)
class Item:
    """One stored item in MISSION_ITEM_INT's encoding."""
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float

    @staticmethod
    def from_message(m) -> Item:
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":  # floats: degrees or metres
            scale = 1e7 if m.frame in GLOBAL_FRAMES else 1e4 if m.frame in LOCAL_FRAMES else 1.0
            x, y = int(round(x * scale)), int(round(y * scale))
        return Item(m.frame, m.command, m.current, m.autocontinue,
                    (m.param1, m.param2, m.param3, m.param4), int(x), int(y), float(m.z))

    def message(self, target: tuple[int, int], seq: int, as_int: bool):
        if as_int:
            return M.MAVLink_mission_item_int_message(*target, seq, self.frame, self.command,
                                                      self.current, self.autocontinue, *self.params,
                                                      self.x, self.y, self.z, MISSION_TYPE)
        scale = 1e7 if self.frame in GLOBAL_FRAMES else 1e4 if self.frame in LOCAL_FRAMES else 1.0
        return M.MAVLink_mission_item_message(*target, seq, self.frame, self.command, self.current,
                                              self.autocontinue, *self.params, self.x / scale,
                                              self.y / scale, self.z, MISSION_TYPE)


@dataclass
class _Upload:
    peer: tuple[int, int]
    count: int
    items: list
    t_sent: float = 0.0
    tries: int = 0


class MissionStore:
    MAX_ITEMS = 500

    def __init__(self, item_timeout_s: float = 0.25, retries: int = 5):
        self.items: list[Item] = []
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self.uploads: dict[int, _Upload] = {}  # link index -> the upload under way on it
        self.counters = {"uploads": 0, "uploads_cancelled": 0, "downloads": 0, "items_sent": 0}
        self.events: list[str] = []  # what happened, for the server's log

    @staticmethod
    def _ack(peer, result: int, mission_type: int = MISSION_TYPE):
        return M.MAVLink_mission_ack_message(*peer, result, mission_type)

    def _request(self, link: int, now: float):
        up = self.uploads[link]
        up.t_sent = now
        up.tries += 1
        return M.MAVLink_mission_request_int_message(*up.peer, len(up.items), MISSION_TYPE)

    def handle(self, link: int, m, now: float) -> list:
        """One mission-protocol message ``m`` (addressed to us) from link ``link``; the replies."""
        t = m.get_type()
        peer = (m.get_srcSystem(), m.get_srcComponent())
        mtype = getattr(m, "mission_type", MISSION_TYPE)
        if t == "MISSION_COUNT":
            if mtype != MISSION_TYPE:
                return [self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype)]
            if m.count > self.MAX_ITEMS:
                return [self._ack(peer, M.MAV_MISSION_NO_SPACE)]
            if m.count == 0:
                self.uploads.pop(link, None)
                self.items = []
                self.events.append("mission cleared (count 0)")
                return [self._ack(peer, M.MAV_MISSION_ACCEPTED)]
            self.uploads[link] = _Upload(peer, m.count, [])
            return [self._request(link, now)]
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            up = self.uploads.get(link)
            if up is None or mtype != MISSION_TYPE:
                return []  # not uploading: ignored (PX4 ignores a stray item)
            if m.seq != len(up.items):
                # a late duplicate, or one ahead: ask for the one expected again
                return [] if m.seq < len(up.items) else [self._request(link, now)]
            up.items.append(Item.from_message(m))
            up.tries = 0
            if len(up.items) < up.count:
                return [self._request(link, now)]
            del self.uploads[link]
            self.items = up.items
            self.counters["uploads"] += 1
            self.events.append(f"mission of {len(self.items)} items stored")
            return [self._ack(peer, M.MAV_MISSION_ACCEPTED)]
        if t == "MISSION_REQUEST_LIST":
            if mtype == MISSION_TYPE:
                self.counters["downloads"] += 1
                return [M.MAVLink_mission_count_message(*peer, len(self.items), MISSION_TYPE)]
            if mtype in (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
                return [M.MAVLink_mission_count_message(*peer, 0, mtype)]
            return [self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype)]
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if mtype != MISSION_TYPE or not 0 <= m.seq < len(self.items):
                return [self._ack(peer, M.MAV_MISSION_INVALID_SEQUENCE, mtype)]
            self.counters["items_sent"] += 1
            return [self.items[m.seq].message(peer, m.seq, t == "MISSION_REQUEST_INT")]
        if t == "MISSION_CLEAR_ALL":
            if mtype not in (MISSION_TYPE, M.MAV_MISSION_TYPE_ALL):
                return [self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype)]
            self.items = []
            self.uploads.pop(link, None)
            self.events.append("mission cleared")
            return [self._ack(peer, M.MAV_MISSION_ACCEPTED, mtype)]
        return []  # MISSION_ACK of a download: nothing to do

    def tick(self, now: float) -> list[tuple[int, object]]:
        """(link, message) of the requests due again; a stalled upload cancelled."""
        out = []
        for link, up in list(self.uploads.items()):
            if now - up.t_sent < self.item_timeout_s:
                continue
            if up.tries > self.retries:
                del self.uploads[link]
                self.counters["uploads_cancelled"] += 1
                self.events.append(f"mission upload cancelled: item {len(up.items)} never came")
                out.append((link, self._ack(up.peer, M.MAV_MISSION_OPERATION_CANCELLED)))
            else:
                out.append((link, self._request(link, now)))
        return out
