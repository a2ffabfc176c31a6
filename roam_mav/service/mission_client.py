"""``mission.kind = "autopilot"``: the autopilot's own mission, read over the mission protocol and
flown waypoint by waypoint through the reference governor (without sockets: the service moves
the messages; :class:`roam_mav.service.core.FlightCore` carries it out).

Reading (mavlink devguide, services/mission; the client's side of a download):
MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT per seq -> MISSION_ITEM_INT (a
MISSION_ITEM, the float form, is taken too) ... -> MISSION_ACK ACCEPTED. No answer within
``list_timeout_s`` (1.5 s) for the list or ``item_timeout_s`` (0.25 s) for an item: asked
again, ``retries`` (5) times, then the read has failed. An item of another seq is ignored (the
one wanted is asked for again at its timeout); a MISSION_ACK from the autopilot during the read
(an error it reports) ends it. Everything runs from the service's loop: one message at a
time, never a wait. The read starts at the autopilot's first HEARTBEAT and is repeated every
``reload_s`` while the service is not engaged, so a mission uploaded later (or changed) is the
one flown; a read's outcome is said (STATUSTEXT) when it differs from the last one.

Items: MAV_CMD_NAV_WAYPOINT (16) only: param1 hold time (s), param2 acceptance radius (m; 0 or
NaN: ``acceptance_radius_m``), param4 yaw (deg, NED heading; NaN: keep the yaw it has), x/y/z
the position. Frames: MAV_FRAME_GLOBAL / GLOBAL_INT (altitude AMSL), GLOBAL_RELATIVE_ALT /
GLOBAL_RELATIVE_ALT_INT (altitude above home: HOME_POSITION's), converted to local NED about
the EKF origin (GPS_GLOBAL_ORIGIN, else the one HOME_POSITION implies: its global position
less its local one) by :func:`roam_mav.frames.global_to_ned`, the SITL's own conversion;
MAV_FRAME_LOCAL_NED and MAV_FRAME_LOCAL_ENU as they are (MISSION_ITEM_INT: metres * 1e4). Any
other command or frame **refuses the whole mission** with a STATUSTEXT naming the seq and the
command (or frame): a mission with an item skipped is not the mission the pilot planned (a
TAKEOFF, LAND, RTL or DO_ item changes what the next legs mean), so it is not flown at all. On
ArduPilot seq 0 is home (the protocol's convention there) and is not flown.

Fail safe: while there is no usable mission (not read yet, empty, refused, the read timed out,
a global item without an origin) the service does not engage (the engagement's block, rule 4
of :mod:`roam_mav.service.engagement`): nothing is streamed, an OFFBOARD / GUIDED_NOGPS
switch is refused by the autopilot for want of a stream, and the vehicle stays in the mode the
pilot has it in (its own position hold).

Flying: the source of the governor is the current waypoint (a hold there, at its yaw); the
governor brings the reference to it within its speed, acceleration and jerk limits, from the
measured state at the engagement and from its own state at each new waypoint (no jump, so the
legs join smoothly). A waypoint is reached when the measured position is within its
acceptance radius (3D distance) and, when it gives a yaw, the yaw is within ``yaw_tolerance_deg``,
and then ``hold`` seconds have passed (vehicle time; PX4's order): MISSION_ITEM_REACHED(seq)
and a STATUSTEXT, and the next waypoint becomes the source. After the last: a STATUSTEXT
"mission done", MISSION_CURRENT says complete, and the reference holds at the last waypoint.
MISSION_CURRENT (seq, total, state) goes out from the service's own component at 1 Hz and at
each change. Re-engaged after an outage the mission continues at its current item
(``engage.after_outage = "continue"``) or starts again at the first (``"restart"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink import mavutil

from ..frames import enu_to_ned, euler_ned_to_enu, global_to_ned, ned_to_enu, ned_to_global, wrap_pi
from ..paths import HoverPath
from .config import MissionAutopilotConfig

ML = mavutil.mavlink
_DEFAULTS = MissionAutopilotConfig()  # [mission.autopilot]'s defaults, for Download alone
MISSION = ML.MAV_MISSION_TYPE_MISSION
CMD_WAYPOINT = ML.MAV_CMD_NAV_WAYPOINT
GLOBAL_AMSL = (ML.MAV_FRAME_GLOBAL, ML.MAV_FRAME_GLOBAL_INT)
GLOBAL_RELATIVE = (ML.MAV_FRAME_GLOBAL_RELATIVE_ALT, ML.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
LOCAL = (ML.MAV_FRAME_LOCAL_NED, ML.MAV_FRAME_LOCAL_ENU)
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = (ML.MAV_SEVERITY_CRITICAL, ML.MAV_SEVERITY_WARNING,
                                                  ML.MAV_SEVERITY_NOTICE, ML.MAV_SEVERITY_INFO)
# what the mission read needs from the autopilot (Download, Origin: AutopilotMission.on_message)
MISSION_MESSAGES = frozenset(("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK",
                              "GPS_GLOBAL_ORIGIN", "HOME_POSITION"))
# MISSION_CURRENT.mission_state
NO_MISSION, NOT_STARTED, ACTIVE, COMPLETE = (ML.MISSION_STATE_NO_MISSION, ML.MISSION_STATE_NOT_STARTED,
                                             ML.MISSION_STATE_ACTIVE, ML.MISSION_STATE_COMPLETE)


class MissionRefused(ValueError):
    """A mission that is not flown; the text names the item and why."""


@dataclass(frozen=True)
class Waypoint:
    """One NAV_WAYPOINT in local NED (m); yaw NED heading (rad), NaN: keep."""
    seq: int
    pos_ned: tuple[float, float, float]
    hold_s: float
    radius_m: float
    yaw_ned: float


@dataclass
class Origin:
    """What global items need: the EKF origin (lat deg, lon deg, alt m AMSL) and home's altitude."""
    origin: tuple[float, float, float] | None = None     # GPS_GLOBAL_ORIGIN
    home: tuple[float, float, float] | None = None       # HOME_POSITION: lat, lon, alt
    home_local: tuple[float, float, float] | None = None  # HOME_POSITION: x, y, z (NED)

    def on_message(self, m) -> bool:
        t = m.get_type()
        if t == "GPS_GLOBAL_ORIGIN":
            self.origin = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
            return True
        if t == "HOME_POSITION":
            self.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
            self.home_local = (float(m.x), float(m.y), float(m.z))
            return True
        return False

    def local_origin(self):
        """GPS_GLOBAL_ORIGIN, else the origin HOME_POSITION implies; None without either."""
        if self.origin is not None:
            return self.origin
        if self.home is not None and all(math.isfinite(c) for c in self.home_local):
            hx, hy, hz = self.home_local
            return ned_to_global(-hx, -hy, -hz, self.home)
        return None


def same_waypoints(a: list[Waypoint] | None, b: list[Waypoint] | None) -> bool:
    """The same mission (a NaN yaw equals a NaN yaw: a re-read of an unchanged mission must
    not start it again)."""
    if a is None or b is None or len(a) != len(b):
        return a is b
    key = lambda w: (w.seq, w.pos_ned, w.hold_s, w.radius_m,  # noqa: E731
                     None if math.isnan(w.yaw_ned) else w.yaw_ned)
    return all(key(x) == key(y) for x, y in zip(a, b, strict=True))


def to_waypoints(items: list, origin: Origin, default_radius_m: float, max_position_m: float,
                 skip_home: bool = False) -> list[Waypoint]:
    """The mission's items (MISSION_ITEM_INT or MISSION_ITEM, in seq order) as waypoints in
    local NED, or :class:`MissionRefused` naming the first item that cannot be flown."""
    out = []
    for m in items:
        seq = int(m.seq)
        if skip_home and seq == 0:
            continue  # ArduPilot: seq 0 is home
        if m.command != CMD_WAYPOINT:
            raise MissionRefused(f"mission item {seq} command {m.command} unsupported")
        frame = int(m.frame)
        is_int = m.get_type() == "MISSION_ITEM_INT"
        if frame in GLOBAL_AMSL + GLOBAL_RELATIVE:
            lat, lon = (m.x * 1e-7, m.y * 1e-7) if is_int else (float(m.x), float(m.y))
            alt = float(m.z)
            if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)
                    and abs(lat) <= 90.0 and abs(lon) <= 180.0):
                raise MissionRefused(f"mission item {seq} position invalid")
            o = origin.local_origin()
            if o is None:
                raise MissionRefused("no GPS_GLOBAL_ORIGIN or HOME_POSITION: global items")
            if frame in GLOBAL_RELATIVE:
                if origin.home is None:
                    raise MissionRefused("no HOME_POSITION: relative altitudes")
                alt += origin.home[2]
            pos = global_to_ned(lat, lon, alt, o)
        elif frame in LOCAL:
            x, y, z = (m.x * 1e-4, m.y * 1e-4, float(m.z)) if is_int else (float(m.x), float(m.y),
                                                                            float(m.z))
            if not all(math.isfinite(c) for c in (x, y, z)):
                raise MissionRefused(f"mission item {seq} position not finite")
            if frame != ML.MAV_FRAME_LOCAL_NED:
                x, y, z = (float(c) for c in enu_to_ned((x, y, z)))
            pos = (x, y, z)
        else:
            raise MissionRefused(f"mission item {seq} frame {frame} unsupported")
        if max(abs(c) for c in pos) > max_position_m:
            raise MissionRefused(f"mission item {seq} beyond state.max_position_m")
        hold = float(m.param1) if math.isfinite(m.param1) and m.param1 > 0 else 0.0
        radius = float(m.param2) if math.isfinite(m.param2) and m.param2 > 0 else default_radius_m
        yaw = math.radians(m.param4) if math.isfinite(m.param4) else math.nan
        out.append(Waypoint(seq, tuple(float(c) for c in pos), hold, radius, yaw))
    if not out:
        raise MissionRefused("mission empty")
    return out


class Download:
    """One read of the autopilot's mission: :meth:`start`, then :meth:`on_message` for every
    message from the autopilot and :meth:`tick` from the loop; ``done`` with ``items`` (in seq
    order) or ``error`` (a text). ``send(msg)`` puts a pymavlink message on the link."""

    MAX_ITEMS = 1000  # a longer list is refused unread (PX4 stores 2000, ArduPilot ~700)

    def __init__(self, target: tuple[int, int], send,
                 list_timeout_s: float = _DEFAULTS.list_timeout_s,
                 item_timeout_s: float = _DEFAULTS.item_timeout_s, retries: int = _DEFAULTS.retries,
                 own: tuple[int, int] | None = None):
        self.target = target
        self.own = own  # our ids: replies addressed to another component (a ground station's
        # read of the same mission) are not ours; None: not checked
        self.send = send
        self.list_timeout_s = list_timeout_s
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self.count: int | None = None
        self.items: list = []
        self.done = False
        self.error: str | None = None
        self.t_sent = 0.0
        self.tries = 0

    def _ask(self, now: float) -> None:
        self.t_sent = now
        self.tries += 1
        if self.count is None:
            self.send(ML.MAVLink_mission_request_list_message(*self.target, MISSION))
        else:
            self.send(ML.MAVLink_mission_request_int_message(*self.target, len(self.items), MISSION))

    def start(self, now: float) -> None:
        self._ask(now)

    def _finish(self, error: str | None = None) -> None:
        self.done = True
        self.error = error

    def on_message(self, m, now: float) -> bool:
        """True when ``m`` belonged to this read."""
        if self.done:
            return False
        t = m.get_type()
        if getattr(m, "mission_type", MISSION) != MISSION:
            return False
        if self.own is not None and getattr(m, "target_system", 0) not in (0, self.own[0]):
            return False
        if self.own is not None and getattr(m, "target_component", 0) not in (0, self.own[1]):
            return False
        if t == "MISSION_COUNT" and self.count is None:
            self.count = int(m.count)
            self.tries = 0
            if self.count > self.MAX_ITEMS:
                self._finish(f"mission of {self.count} items: over {self.MAX_ITEMS}")
            elif self.count == 0:
                self._finish()
            else:
                self._ask(now)
            return True
        if t in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.count is not None:
            if m.seq != len(self.items):
                return True  # not the one asked for: asked again at the timeout
            self.items.append(m)
            self.tries = 0
            if len(self.items) == self.count:
                self.send(ML.MAVLink_mission_ack_message(*self.target, ML.MAV_MISSION_ACCEPTED,
                                                         MISSION))
                self._finish()
            else:
                self._ask(now)
            return True
        if t == "MISSION_ACK":
            self._finish(f"mission read refused (MAV_MISSION_RESULT {m.type})")
            return True
        return False

    def tick(self, now: float) -> None:
        if self.done:
            return
        wait = self.list_timeout_s if self.count is None else self.item_timeout_s
        if now - self.t_sent < wait:
            return
        if self.tries > self.retries:
            what = "MISSION_COUNT" if self.count is None else f"item {len(self.items)}"
            self._finish(f"mission read timeout: no {what}")
            return
        self._ask(now)


class AutopilotMission:
    """The autopilot's mission for the service: read (and re-read while not engaged), turned
    into waypoints, flown, reported. ``block`` is why the service must not engage (None: a
    mission is ready); ``texts`` the STATUSTEXTs to send (text, severity); ``send(msg)`` puts a
    pymavlink message on the link (the requests, MISSION_ACK, MISSION_CURRENT,
    MISSION_ITEM_REACHED)."""

    def __init__(self, cfg, target: tuple[int, int], send, max_position_m: float,
                 ardupilot: bool = False, own: tuple[int, int] | None = None):
        self.cfg = cfg  # MissionAutopilotConfig
        self.target = target
        self.own = own
        self.send = send
        self.max_position_m = max_position_m
        self.skip_home = ardupilot
        self.origin = Origin()
        self.download: Download | None = None
        self.waypoints: list[Waypoint] | None = None
        self.block: str | None = "mission not read yet"
        self.texts: list[tuple[str, int]] = []
        self._last_outcome: str | None = None
        self.next_read: float | None = None   # wall time of the next read (None: not started)
        self.t_read_done: float | None = None
        self.pending_items: list | None = None  # read, waiting for the origin
        # flying
        self.index = 0                    # the waypoint flown to
        self.arrived_t: float | None = None  # vehicle time it came within the radius
        self.yaw_enu = 0.0                # the yaw flown (kept through NaN yaws)
        self.complete = False
        self.started = False              # engaged on it at least once
        self.reached: list[int] = []      # the seqs reported, in order
        self.next_current = 0.0
        self.counters = {"reads": 0, "read_failures": 0}

    # -- reading -----------------------------------------------------------------------------
    def _say(self, outcome: str, severity: int, then: str | None = None) -> None:
        """A read's outcome, when it is not the last one's (then ``then``, a second text)."""
        if outcome != self._last_outcome:
            self._last_outcome = outcome
            self.texts.append((f"roam-mav: {outcome}"[:50], severity))
            if then:
                self.texts.append((f"roam-mav: {then}"[:50], severity))

    def start(self, now: float) -> None:
        """The autopilot is there (its first HEARTBEAT): the first read."""
        if self.next_read is None:
            self.next_read = now

    def _begin_read(self, now: float) -> None:
        c = self.cfg
        self.download = Download(self.target, self.send, c.list_timeout_s, c.item_timeout_s,
                                 c.retries, self.own)
        self.download.start(now)
        self.counters["reads"] += 1

    def on_message(self, m, now: float) -> bool:
        if self.origin.on_message(m):
            return True
        d = self.download
        return d is not None and d.on_message(m, now)

    def tick(self, now: float, engaged: bool) -> None:
        """From the loop: the read's timeouts, the next read (not while engaged)."""
        d = self.download
        if d is None:
            if self.pending_items is not None:
                self._convert(now)
            elif self.next_read is not None and now >= self.next_read and not engaged:
                self._begin_read(now)
            return
        if engaged and self.waypoints is not None:
            self.download = None  # engaged on the mission read before: this read is dropped
            self._schedule(now)
            return
        d.tick(now)
        if not d.done:
            return
        self.download = None
        if d.error is not None:
            self.counters["read_failures"] += 1
            self._fail(d.error, now)
            return
        self.pending_items = d.items
        self.t_read_done = now
        self._convert(now)

    def _schedule(self, now: float) -> None:
        self.next_read = now + self.cfg.reload_s if self.cfg.reload_s > 0 else math.inf

    def _fail(self, why: str, now: float) -> None:
        self.waypoints = None
        self.block = f"no mission: {why}"
        self._say(why, SEV_CRITICAL, "no mission: not engaging")
        self._schedule(now)

    def _convert(self, now: float) -> None:
        items = self.pending_items
        needs_origin = any(m.frame in GLOBAL_AMSL + GLOBAL_RELATIVE for m in items)
        needs_home = any(m.frame in GLOBAL_RELATIVE for m in items)
        waiting = needs_origin and (self.origin.local_origin() is None
                                    or (needs_home and self.origin.home is None))
        if waiting and now - self.t_read_done < self.cfg.origin_timeout_s:
            return  # the origin (asked for at the start) may still come
        self.pending_items = None
        try:
            wps = to_waypoints(items, self.origin, self.cfg.acceptance_radius_m,
                               self.max_position_m, self.skip_home)
        except MissionRefused as e:
            self._fail(str(e), now)
            return
        new = not same_waypoints(wps, self.waypoints)
        self.waypoints = wps
        self.block = None
        if new:
            self.index = 0
            self.arrived_t = None
            self.complete = False
            self.reached = []
        self._say(f"mission: {len(wps)} waypoints read", SEV_INFO)
        self._schedule(now)

    # -- flying ------------------------------------------------------------------------------
    def _source(self) -> HoverPath:
        wp = self.waypoints[self.index]
        if math.isfinite(wp.yaw_ned):
            self.yaw_enu = euler_ned_to_enu(0.0, 0.0, wp.yaw_ned)[2]
        return HoverPath(ned_to_enu(wp.pos_ned), self.yaw_enu)

    def engage(self, kind: str, x: np.ndarray, now: float) -> HoverPath:
        """Engaged (``kind``: start, continue or restart) at state ``x`` (ENU): the source, the
        current waypoint."""
        if kind != "continue":
            self.index = 0
            self.complete = False
            self.reached = []
        self.arrived_t = None
        self.started = True
        self.yaw_enu = float(x[11])
        self.download = None
        self.send_current(now)
        return self._source()

    def on_state(self, x: np.ndarray, t_s: float, now: float) -> HoverPath | None:
        """Engaged, state ``x`` (ENU) at vehicle time ``t_s``: the next waypoint's source when
        this one is reached (after its hold), else None."""
        if self.waypoints is None or self.complete:
            return None
        wp = self.waypoints[self.index]
        if self.arrived_t is None:
            d = float(np.linalg.norm(np.asarray(x[:3]) - ned_to_enu(wp.pos_ned)))
            yaw_ok = True
            if math.isfinite(wp.yaw_ned):
                want = euler_ned_to_enu(0.0, 0.0, wp.yaw_ned)[2]
                err = wrap_pi(float(x[11]) - want)
                yaw_ok = abs(err) <= math.radians(self.cfg.yaw_tolerance_deg)
            if d > wp.radius_m or not yaw_ok:
                return None
            self.arrived_t = t_s
        if t_s - self.arrived_t < wp.hold_s:
            return None
        self.reached.append(wp.seq)
        self.send(ML.MAVLink_mission_item_reached_message(wp.seq))
        self.arrived_t = None
        if self.index + 1 >= len(self.waypoints):
            self.complete = True
            self.texts.append((f"roam-mav: mission done: holding at item {wp.seq}", SEV_NOTICE))
            self.send_current(now)
            return None
        self.texts.append((f"roam-mav: mission item {wp.seq} reached", SEV_INFO))
        self.index += 1
        self.send_current(now)
        return self._source()

    def send_current(self, now: float) -> None:
        """MISSION_CURRENT: the item flown to, the total, the state."""
        self.next_current = now + 1.0
        wps = self.waypoints
        if wps is None:
            self.send(ML.MAVLink_mission_current_message(0, 0, NO_MISSION, 0))
            return
        state = COMPLETE if self.complete else ACTIVE if self.started else NOT_STARTED
        self.send(ML.MAVLink_mission_current_message(wps[self.index].seq, len(wps), state, 0))

    def current_due(self, now: float) -> None:
        if now >= self.next_current and self.next_read is not None:
            self.send_current(now)

    def summary(self) -> dict:
        """For ``<tlog>.summary.json``: the reads, the waypoints, what was reached."""
        return {**self.counters, "waypoints": None if self.waypoints is None else len(self.waypoints),
                "reached": list(self.reached), "complete": self.complete, "block": self.block}
