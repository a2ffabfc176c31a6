"""When the service streams, what it streams, and when it engages: a state machine without
sockets. Events go in (a heartbeat, a fresh state, a periodic tick, a fault, a reboot), the
decision comes out; :class:`roam_mav.service.core.FlightCore` carries it out.

Phases (RM_FS codes in :mod:`roam_mav.telemetry`):

* ``idle`` -- no autopilot, no fresh state, or disarmed: nothing streamed.
* ``priming`` -- armed with a fresh state while the autopilot is *not* in the offboard mode:
  a neutral setpoint (level, current yaw, hover thrust) on every state, which the autopilot
  ignores outside OFFBOARD / GUIDED_NOGPS but which makes the mode available. With
  ``auto_engage`` the service asks for the mode after ``prime_s``; without, it waits for the
  pilot to switch.
* ``engaged`` -- the autopilot is in the mode and the controller flies the mission.
* ``pilot_override`` -- the pilot switched away: silence for ``override_holdoff_s``, then
  priming, without auto re-engage until the pilot engages again.
* ``stale_state`` -- no fresh state for ``stale_periods`` control periods, a loop delay above
  ``delay.max_s``, or control faults in a row: setpoints stop so that the autopilot's own
  offboard-loss failsafe takes over. It stays silent while the autopilot is still in the
  offboard mode, however good the states are again, and goes to idle once the autopilot has
  left it (its failsafe acted, or the pilot took over).
* ``stopped`` -- SIGTERM.

The rules it keeps:

1. While the autopilot is in the offboard mode, nothing but the output of control is ever
   streamed: no neutral setpoint, ever (a neutral stream would keep the autopilot's failsafe
   from acting while nobody controls the vehicle).
2. A gap shorter than the stale window is flown through: control resumes from the measured
   state with the mission's time and anchor kept (the controller predicts across the gap).
3. After a longer outage the stream stops, and control comes back only on a fresh engage
   (the pilot switching to the mode, or ``auto_engage`` after ``reengage_holdoff_s``); the
   mission then continues where it stopped, at its anchor (``engage.after_outage =
   "continue"``), or starts again where the vehicle is (``"restart"``); a STATUSTEXT says which.
4. While :attr:`Engagement.blocked` names a reason (ArduPilot: GUID_OPTIONS not yet known, or
   without bit 3, so that thrust would be read as a climb rate), nothing is streamed and
   nothing engages: not by ``auto_engage``, not on the pilot's switch; a block that comes while
   engaged stops the stream at once (and asks for the hold with ``on_stale = "hold"``).
5. A reboot needs consistent evidence (:class:`roam_mav.service.state.StateInput`), and so does
   the loss of the autopilot: it is alive while anything it sends arrives, not only its 1 Hz
   heartbeat.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from pymavlink.dialects.v20 import common as mavlink

from .config import EngageConfig

SEV_CRITICAL, SEV_WARNING, SEV_INFO = (mavlink.MAV_SEVERITY_CRITICAL, mavlink.MAV_SEVERITY_WARNING,
                                      mavlink.MAV_SEVERITY_INFO)


class Phase(StrEnum):
    IDLE = "idle"
    PRIMING = "priming"
    ENGAGED = "engaged"
    OVERRIDE = "pilot_override"
    STALE = "stale_state"
    STOPPED = "stopped"

    def __str__(self) -> str:
        return self.value


# what to do with a fresh state (Engagement.on_state)
NOTHING, NEUTRAL, CONTROL = "nothing", "neutral", "control"


@dataclass
class Transition:
    phase: Phase
    why: str
    severity: int = SEV_INFO


class Engagement:
    """The engagement logic of one service. Times: ``now`` wall (perf_counter) seconds, ``t_s``
    the autopilot's time of a state in seconds. Decisions come back as return values and in
    :attr:`transitions` (phase changes with their reason, for the caller to announce) and
    :attr:`requests` ("arm", "set_mode": commands to send)."""

    def __init__(self, cfg: EngageConfig, stale_s: float, heartbeat_timeout_s: float):
        self.cfg = cfg
        self.stale_s = stale_s
        self.ap_timeout_s = heartbeat_timeout_s
        self.phase = Phase.IDLE
        self.phase_since = 0.0
        self.transitions: list[Transition] = []
        self.requests: list[str] = []
        # the autopilot, from its heartbeats and from everything else it sends
        self.ap_heard = None          # wall time anything of the autopilot's last arrived
        self.ap_hb_seen = False
        self.armed = False
        self.in_mode = False          # the autopilot is in the offboard/guided mode
        self.mode = None
        self.pilot_edge = False       # the autopilot entered the mode (the pilot engaged)
        self.auto_suppressed = False  # after a pilot override: no auto re-engage
        self.last_fresh = None        # wall time of the last fresh state
        self.prime_since = None       # autopilot time the neutral stream began
        self.last_mode_request = -1e9
        # the mission
        self.mission_t0 = None        # autopilot time at which mission time `offset` was flown
        self.mission_offset = 0.0
        self.mission_t = 0.0          # the mission time of the last control step
        self.flown_mission = False    # a mission was engaged since the vehicle armed
        self.engage_kind = None       # "start", "continue" or "restart" of the last engage
        self.outage_since = None      # wall time the last outage (stale) began
        self.blocked: str | None = None  # why the service must not fly now (rule 4)

    # -- helpers -----------------------------------------------------------------------------
    def _set(self, phase: Phase, why: str, now: float, severity: int = SEV_INFO) -> None:
        if phase == self.phase:
            return
        self.phase = phase
        self.phase_since = now
        self.transitions.append(Transition(phase, why, severity))
        if phase != Phase.PRIMING:
            self.prime_since = None

    def ap_alive(self, now: float) -> bool:
        return self.ap_heard is not None and now - self.ap_heard < self.ap_timeout_s

    def fresh(self, now: float) -> bool:
        return self.last_fresh is not None and now - self.last_fresh <= self.stale_s

    def mission_time(self, t_s: float) -> float:
        return self.mission_offset + (t_s - self.mission_t0)

    # -- events ------------------------------------------------------------------------------
    def on_autopilot_message(self, now: float) -> None:
        """Anything accepted from the autopilot: it is alive."""
        self.ap_heard = now

    def on_heartbeat(self, now: float, armed: bool, in_mode: bool, mode: str) -> None:
        self.ap_heard = now
        if in_mode and not self.in_mode and self.mode is not None:
            self.pilot_edge = True
        if armed and not self.armed:
            self.flown_mission = False  # a new flight: a new mission
            self.mission_offset = 0.0
        if self.armed and not armed:
            self.auto_suppressed = False
        self.armed, self.in_mode, self.mode = armed, in_mode, mode
        self.ap_hb_seen = True
        ph = self.phase
        if ph == Phase.ENGAGED:
            if not armed:
                self._set(Phase.IDLE, "vehicle disarmed", now)
            elif not in_mode:
                self._set(Phase.OVERRIDE, f"pilot switched to {mode}, setpoints stopped", now,
                          SEV_WARNING)
                self.auto_suppressed = True
        elif ph == Phase.PRIMING and not armed and not (self.cfg.auto_engage and self.cfg.arm):
            self._set(Phase.IDLE, "vehicle disarmed", now)

    def on_mode_granted(self, now: float) -> None:
        """Our request for the mode was ACCEPTED: the autopilot is in it."""
        if not self.in_mode and self.phase == Phase.PRIMING:
            self.in_mode = True

    def on_state(self, now: float, t_s: float, speed: float, altitude: float | None) -> str:
        """A fresh state arrived: NOTHING, NEUTRAL (stream the neutral setpoint) or CONTROL (run
        a control step at mission time :attr:`mission_t`; :attr:`engage_kind` is set when
        this state engages)."""
        self.last_fresh = now
        self.ap_heard = now
        self.engage_kind = None
        if self.phase == Phase.IDLE:
            self._maybe_prime(now)
        ph = self.phase
        if ph == Phase.ENGAGED:
            self.mission_t = self.mission_time(t_s)
            return CONTROL
        if ph != Phase.PRIMING:
            return NOTHING
        if self.prime_since is None:
            self.prime_since = t_s  # vehicle time: what the autopilot counts
        if self.in_mode:
            want = self.pilot_edge or (self.cfg.auto_engage and not self.auto_suppressed)
            if want and self.armed:
                self.pilot_edge = False
                self._engage(now, t_s)
                return CONTROL
            return NOTHING  # rule 1: never a neutral setpoint while the mode is on
        if self.cfg.auto_engage and not self.auto_suppressed:
            self._auto_request(now, t_s, speed, altitude)
        return NEUTRAL

    def _engage(self, now: float, t_s: float) -> None:
        if self.flown_mission and self.cfg.after_outage == "continue":
            kind = "continue"
            self.mission_offset = self.mission_t
        else:
            kind = "restart" if self.flown_mission else "start"
            self.mission_offset = 0.0
        self.mission_t0 = t_s
        self.mission_t = self.mission_offset
        self.engage_kind = kind
        self.flown_mission = True
        self.auto_suppressed = False
        why = {"start": "mission starts", "continue": f"mission continues at t={self.mission_t:.1f}s",
               "restart": "mission restarts here"}[kind]
        self._set(Phase.ENGAGED, why, now)

    def _auto_request(self, now: float, t_s: float, speed: float, altitude: float | None) -> None:
        c = self.cfg
        if self.prime_since is None or t_s - self.prime_since < c.prime_s:
            return
        if self.flown_mission and now - (self.outage_since or -1e9) < c.reengage_holdoff_s:
            return  # after a failsafe: the configured hold-off first
        if not self.armed:
            if c.arm and "arm" not in self.requests:
                self.requests.append("arm")
            return
        if c.min_altitude_m > 0 and (altitude is None or altitude < c.min_altitude_m):
            return
        if speed > c.max_speed_m_s:
            return  # e.g. still climbing in the takeoff
        if now - self.last_mode_request >= c.mode_request_interval_s:
            self.last_mode_request = now
            self.requests.append("set_mode")

    def block(self, now: float, why: str | None) -> None:
        """Rule 4: ``why`` the service must not fly (None: it may again)."""
        self.blocked = why
        if why is None or self.phase not in (Phase.PRIMING, Phase.ENGAGED):
            return
        if self.phase == Phase.ENGAGED and self.cfg.on_stale == "hold" and self.in_mode:
            self.requests.append("hold")
        self._set(Phase.IDLE, f"not flying: {why}", now, SEV_CRITICAL)

    def _maybe_prime(self, now: float) -> None:
        c = self.cfg
        if (self.blocked is None and self.ap_alive(now) and self.ap_hb_seen and self.fresh(now)
                and not self.in_mode and (self.armed or (c.auto_engage and c.arm))):
            self.pilot_edge = False
            self._set(Phase.PRIMING, "streaming, waiting for the mode" +
                      (" (auto)" if c.auto_engage and not self.auto_suppressed else ""), now)

    def on_tick(self, now: float) -> None:
        ph = self.phase
        if ph in (Phase.PRIMING, Phase.ENGAGED):
            if not self.fresh(now):
                age = (now - self.last_fresh) * 1000 if self.last_fresh else 0.0
                self.fault(now, f"state stale {age:.0f} ms, setpoints stopped")
            elif not self.ap_alive(now):
                self._set(Phase.IDLE, "autopilot lost", now, SEV_CRITICAL)
            elif ph == Phase.PRIMING and self.in_mode and not self.armed:
                self._set(Phase.IDLE, "vehicle disarmed", now)
        elif ph == Phase.STALE:
            if self.fresh(now) and now - self.phase_since > 2 * self.stale_s and not self.in_mode:
                self._set(Phase.IDLE, "state is back; re-engage needed", now)
        elif ph == Phase.OVERRIDE:
            if now - self.phase_since >= self.cfg.override_holdoff_s:
                self._set(Phase.IDLE, "override hold-off over", now)
        if self.phase == Phase.IDLE:
            self._maybe_prime(now)

    def fault(self, now: float, why: str) -> None:
        """Stop streaming now (stale state, too much delay, control faults): the autopilot's
        failsafe takes over."""
        if self.phase in (Phase.PRIMING, Phase.ENGAGED):
            if self.phase == Phase.ENGAGED and self.cfg.on_stale == "hold" and self.in_mode:
                self.requests.append("hold")
            self.outage_since = now
            self._set(Phase.STALE, why, now, SEV_CRITICAL)

    def on_reboot(self, now: float, why: str) -> None:
        self.flown_mission = False  # its local frame and time start again: so does the mission
        self.mission_offset = 0.0
        self.last_fresh = None
        self._set(Phase.IDLE, f"autopilot reboot ({why})", now, SEV_CRITICAL)

    def stop(self, now: float) -> None:
        self._set(Phase.STOPPED, "service stopping", now, SEV_WARNING)
