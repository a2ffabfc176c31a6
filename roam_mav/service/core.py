"""The service's flight core, without sockets: what the companion service does with each
MAVLink message from the autopilot and at each periodic tick (engagement, the control step,
coasting through gaps, the hover-thrust estimate, the autopilot's gains and mission, the
reference at run time), and one ledger of what was flown. Its edge
(:mod:`roam_mav.service.service`: the link, the tlog, systemd, the daemon loop) only reads,
dispatches and sends.

    core = FlightCore(scfg, cfg, out)      # out: where its MAVLink frames go (below)
    core.on_message(msg, t_rx)             # each decoded message from the autopilot
    core.tick(now)                         # every few ms: heartbeat, retries, coasting, ...
    core.stop(now)                         # the stop: phase STOPPED said, POWEROFF heartbeat

``out`` is the sending half of a link: ``mav`` (a pymavlink ``MAVLink`` whose ``*_send``
methods pack and hand each frame to its file), ``fast`` (a :class:`roam_mav.mavwire.FastPacker`
or None), ``send_frame(frame)``, ``begin_batch()``/``end_batch()`` and ``last_rx_cpu`` (the
thread time at the last read). :class:`roam_mav.service.link.Link` is one; :class:`MemoryOutbox`
keeps the frames in memory (tests, other transports).

The phases and the rules of when to stream, engage and stop are decided in
:mod:`roam_mav.service.engagement` (events in, decisions out); the core carries them out
(:meth:`FlightCore.announce`). The control step runs as soon as the message that completes a
fresh state has been handled; its latency (RM_STEPUS) is from ``t_rx``, the moment the bytes of
that message were read, to the moment the setpoint was handed to ``out``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import struct
import time
from collections import Counter

import numpy as np
from pymavlink import mavutil

from .. import mavwire, modes
from .. import telemetry as tm
from ..config import RoamConfig
from ..configio import ConfigError
from ..controller import Controller
from ..frames import enu_to_ned
from ..mavwire import FastPacker
from ..reference.governor import warm_up as governor_warm_up
from .autopilot import Autopilot
from .bridge import SetpointBridge
from .commands import CommandQueue
from .config import ServiceConfig
from .delay import DelayEstimator, RoundTrip
from .engagement import CONTROL, NEUTRAL, Engagement, Phase
from .gains import AutopilotGains
from .gains import required as gains_required
from .hover import HoverThrustEstimator
from .internals import Internals
from .manoeuvre import ABORTED, REFUSED, Manoeuvre
from .mission import anchored, make_mission
from .mission_client import MISSION_MESSAGES, AutopilotMission
from .setpoint import NonFiniteSetpoint
from .state import Reboot, StateInput
from .stats import Quantiles
from .targets import YAW_RATE_IGNORE, ReferenceInput, load_trajectory_file

mavlink = mavutil.mavlink
log = logging.getLogger("roam_mav.service")

# system_status of our HEARTBEAT per phase (the phases: engagement.Phase)
MAV_STATE = {Phase.IDLE: mavlink.MAV_STATE_STANDBY, Phase.PRIMING: mavlink.MAV_STATE_STANDBY,
             Phase.ENGAGED: mavlink.MAV_STATE_ACTIVE, Phase.OVERRIDE: mavlink.MAV_STATE_STANDBY,
             Phase.STALE: mavlink.MAV_STATE_CRITICAL, Phase.STOPPED: mavlink.MAV_STATE_POWEROFF}


class FlightCore:
    """The service without its link (module docstring). ``controller``: "roam" or "baseline"
    (default ``scfg.controller``). Config errors are raised here, naming the key.

    ``on_status(text)`` is called at each phase change (the edge tells systemd) and
    ``on_new_flight()`` when the vehicle is armed again after a flight (the edge starts a
    new tlog)."""

    def __init__(self, scfg: ServiceConfig, cfg: RoamConfig, out, *, controller: str | None = None):
        self.scfg = scfg
        self.cfg = cfg
        self.out = out
        self.which = controller or scfg.controller
        self.ts = cfg.mpc.ts_s
        src = scfg.source or None
        if scfg.state.max_skew_s >= 0.5 * self.ts:
            raise ConfigError("state.max_skew_s", f"{scfg.state.max_skew_s} s is not under half the "
                              f"control period ({self.ts} s): a state could pair one period's "
                              "position with another's attitude", src)
        self.ap = Autopilot(scfg.autopilot.kind)
        self.mission = make_mission(scfg, cfg)
        self._build_controller(cfg)  # refuses a torque preset (bridge.py)
        # the online hover-thrust estimate in the bridge's thrust map (hover.py), if enabled
        hc, spc = scfg.hover_thrust, scfg.setpoint
        self.hover = (HoverThrustEstimator(hc, self.bridge.hover_norm, cfg.vehicle.gravity_m_s2,
                                           (spc.thrust_min, spc.thrust_max))
                      if hc.enabled else None)
        # mission.kind = "identify": the excitation manoeuvre added to the hold (manoeuvre.py)
        self.manoeuvre = None
        if scfg.mission.kind == "identify":
            self.manoeuvre = Manoeuvre(scfg.mission.identify, cfg.vehicle.hover_thrust_n,
                                       self.bridge.builder, src)
        self._warm = None  # the QP warm-up generator, created once the state input exists
        self.state = StateInput(scfg.state, self.ts)
        # the reference at run time: mission or streamed targets, fence, governor (targets.py)
        self.refs = ReferenceInput(scfg.reference, (scfg.link.system_id, scfg.link.component_id),
                                   (scfg.link.autopilot_system, scfg.link.autopilot_component),
                                   self.ts, scfg.state.max_position_m, cfg.vehicle.gravity_m_s2,
                                   load_trajectory_file(scfg))
        governor_warm_up()
        self.stale_s = scfg.state.stale_periods * self.ts
        self.eng = Engagement(self.ap.engage_config(scfg.engage), self.stale_s,
                              scfg.link.heartbeat_timeout_s)
        self._settle()
        self._warm = self._warm_up()
        self.delay = DelayEstimator(self.ts, scfg.delay.window_s)
        self.rtt = RoundTrip()  # TIMESYNC: the loop delay until the first echo (delay.py)
        self.next_timesync = 0.0
        self.delay_compensated_s = 0.0  # the loop delay the last control step compensated
        self.target = (scfg.link.autopilot_system, scfg.link.autopilot_component)
        self.commands = CommandQueue(out, self.target, scfg.link.command_timeout_s,
                                     scfg.link.command_retries)
        self.on_status = lambda text: None
        self.on_new_flight = lambda: None
        self.counters: Counter = Counter()
        self.t_start = time.perf_counter()
        self.announced = Phase.IDLE
        self.ap_mode = None
        self.ap_armed = False
        self.ap_seen = False
        self.hb_requested = False
        self.flown = False
        self.engage_anchor = None
        self.consecutive_errors = 0
        self.step_k = 0
        self.internals = Internals(self.ts)  # the step's telemetry (internals.py)
        # the autopilot's own gains against the model (gains.py): asked for at its first
        # HEARTBEAT; mpc.attitude_loop.from_autopilot takes its attitude P before engaging
        # and (ArduPilot) what it must know before it flies: GUID_OPTIONS, MOT_THST_HOVER
        kind = scfg.autopilot.kind
        self.gains = (AutopilotGains(kind, tuple(cfg.mpc.attitude_loop.attitude_p),
                                     self.bridge.hover_norm, scfg.autopilot.gain_tolerance,
                                     read_gains=scfg.autopilot.read_gains)
                      if scfg.autopilot.read_gains or gains_required(kind) else None)
        self.kind_block = None  # the autopilot's HEARTBEAT names another kind than ours
        # mission.kind = "autopilot": the autopilot's mission read, flown, reported
        # (mission_client.py); no engagement until it is there
        self.apm = None
        if scfg.mission.kind == "autopilot":
            if scfg.reference.input != "mission":
                raise ConfigError("reference.input", "mission.kind = \"autopilot\" flies the "
                                  "autopilot's mission: it needs reference.input = \"mission\"", src)
            self.apm = AutopilotMission(scfg.mission.autopilot, self.target, out.mav.send,
                                        scfg.state.max_position_m, kind == modes.ARDUPILOT,
                                        (scfg.link.system_id, scfg.link.component_id))
        self.eng.blocked = self.block_reason()
        self.gains_pending = None  # attitude P to take once control is not running
        self.last_latency_us = 0.0
        # control timing: the last control step (wall, state time s, mission time) and coasting
        self.last_ctrl_wall = None
        self.last_ctrl_t = None
        self.coasted = 0
        # fixed-size figures: the service runs for hours
        self.latency = Quantiles()      # wall time, state bytes read -> setpoint written (us)
        self.latency_cpu = Quantiles()  # the same span in this thread's CPU time (us)
        self.engaged_setpoints = 0
        self.engaged_time_s = 0.0
        self.engaged_since = None
        self.next_hb = 0.0
        self.next_rate_check = self.t_start + 5.0

    @property
    def phase(self) -> str:
        return self.eng.phase.value

    # -- set-up ------------------------------------------------------------------------------
    def _warm_up(self):
        """A generator: each ``next`` builds one more yaw bin's QP (a few ms each; the bins
        nearest the vehicle's yaw first). The service advances it from its periodic work while
        it is not engaged, so it streams (and can be restarted) within a second instead of
        after ~1 s of QP builds; a bin still missing when control needs it is built then."""
        mpc = self.ctrl.mpc
        if self.cfg.mpc.linearize_yaw != "zero":
            w = math.radians(self.cfg.mpc.yaw_bin_deg)
            n = int(math.ceil(math.pi / w))
            while True:
                x = self.state.x
                k0 = mpc.yaw_bin(float(x[11]) if x is not None else 0.0)
                todo = [k for k in range(-n, n + 1) if k not in mpc._problems]
                if not todo:
                    break
                k = min(todo, key=lambda k: min(abs(k - k0), 2 * n + 1 - abs(k - k0)))
                mpc.problem_for_yaw(k * w)
                yield

    def _settle(self) -> None:
        """A few steps at start-up (one yaw bin: ~20 ms) so that caches and allocations
        settle and every code path of a step has run once."""
        x = np.zeros(12)
        for k in range(5):
            self.ctrl.step(k * self.ts, x)
        self.ctrl.coast(5 * self.ts)
        self.ctrl.step(6 * self.ts, x, 2 * self.ts)
        self.ctrl.reset()

    def warm_up_step(self) -> None:
        """One step of :meth:`_warm_up`, outside control only."""
        if self._warm is None or self.eng.phase == Phase.ENGAGED:
            if self.eng.phase == Phase.ENGAGED and self._warm is not None:
                self._warm = None  # its last steps would reset the controller: bins on demand
                log.info("warm-up cut short by the engagement; %d yaw bins built",
                         len(self.ctrl.mpc._problems))
            return
        try:
            next(self._warm)
        except StopIteration:
            self._warm = None
            log.info("warm-up done: %d yaw bins, %.2f s after start", len(self.ctrl.mpc._problems),
                     time.perf_counter() - self.t_start)

    # -- phases ------------------------------------------------------------------------------
    def announce(self) -> None:
        """Carry out what the engagement logic decided: phase changes (log, STATUSTEXT, RM_FS,
        systemd status) and command requests."""
        eng = self.eng
        while eng.transitions:
            tr = eng.transitions.pop(0)
            old = self.announced
            self.announced = tr.phase
            log.info("phase %s -> %s: %s", old.value, tr.phase.value, tr.why)
            if old == Phase.ENGAGED and self.engaged_since is not None:
                self.engaged_time_s += (self.state.t_s or 0.0) - self.engaged_since
                self.engaged_since = None
            self.counters[f"phase_{tr.phase.value}"] += 1
            if tr.phase == Phase.STALE:
                self.counters["stale_events"] += 1
            if old == Phase.ENGAGED and tr.phase != Phase.ENGAGED and self.manoeuvre is not None:
                msg = self.manoeuvre.interrupt(tr.why)
                if msg:
                    self.counters["identify_aborted"] += 1
                    log.warning("%s", msg)
                    self.statustext(msg, mavlink.MAV_SEVERITY_WARNING)
            self.statustext(f"roam-mav: {tr.phase.value}: {tr.why}", tr.severity)
            self.send_fs()
            self.on_status(f"{tr.phase.value}: {tr.why}")
            if tr.phase != Phase.ENGAGED:
                self.refs.disengage()
                self.ctrl.reset()
                self.delay.reset()
                self.last_ctrl_wall = None
                if self.hover is not None:
                    self.hover.restart()
        while eng.requests:
            req = eng.requests.pop(0)
            if req == "arm" and not self.commands.pending("arm"):
                self.commands.push(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm")
            elif req == "hold":  # at once, and the engage request (if any) never resent
                self.commands.cancel("set mode " + self.ap.engage_mode_name)
                self.commands.push(mavlink.MAV_CMD_DO_SET_MODE, self.ap.hold_mode_params(),
                                   "set mode hold (failsafe)", urgent=True)
            elif req == "set_mode":
                p1, p2 = self.ap.set_mode_params()
                self.commands.push(mavlink.MAV_CMD_DO_SET_MODE, (p1, p2),
                                   "set mode " + self.ap.engage_mode_name, self._mode_result)

    def _mode_result(self, result) -> None:
        """Our mode request was answered: ACCEPTED means the autopilot is in the mode now
        (PX4 and ArduPilot switch before they answer), so control starts on the next state
        instead of after the next 1 Hz heartbeat; the heartbeats confirm or overrule it."""
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self.eng.on_mode_granted(time.perf_counter())

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        try:
            self.out.mav.statustext_send(severity, text[:50].encode())
        except Exception as e:  # never let a log message break the loop
            log.debug("statustext: %s", e)

    def send_fs(self) -> None:
        t_ms = int((self.state.t_s or 0.0) * 1000) & 0xFFFFFFFF
        self.out.mav.named_value_float_send(t_ms, tm.FAILSAFE.encode(),
                                             float(tm.FAILSAFE_CODES[self.phase]))

    def engage(self, x: np.ndarray, t_s: float, kind: str) -> None:
        """Set the controller up for a mission that starts, restarts or continues here."""
        if kind != "continue" or self.engage_anchor is None:
            self.engage_anchor = x[:3].copy()
        # the mission (or the stream's target) through the fence and the governor, which
        # starts from this state (targets.py)
        src = (anchored(self.mission, self.engage_anchor) if self.apm is None
               else self.apm.engage(kind, x, time.perf_counter()))
        self.ctrl.path = self.refs.engage(src, self.eng.mission_t, x, self.engage_anchor,
                                          self.eng.mission_time, t_s)
        self.send_ref_texts()
        if self.manoeuvre is not None and kind == "start":  # once a flight, never resumed
            self.manoeuvre.start(self.engage_anchor)
        self.ctrl.reset(x)
        self.delay.reset()
        self.internals.reset()
        if self.hover is not None:
            self.hover.restart()
        self.consecutive_errors = 0
        self.engaged_since = t_s
        self.last_ctrl_wall = None
        n = enu_to_ned(self.engage_anchor)
        log.info("%s: anchor N%.1f E%.1f D%.1f, mission t = %.2f s", kind, n[0], n[1], n[2],
                 self.eng.mission_t)

    # -- receive -----------------------------------------------------------------------------
    def on_message(self, m, t_rx: float) -> None:
        """One decoded message from the autopilot (or a planner's target), read at ``t_rx``
        (time.perf_counter). An autopilot reboot (its clock went back) restarts the state
        input and is an engagement event; any other error is counted and logged, never lets
        the loop die."""
        try:
            self.dispatch(m, t_rx)
        except Reboot as e:
            self.counters["reboots"] += 1
            self.state.reset()
            self.eng.on_reboot(t_rx, str(e))
            self.announce()
        except Exception:
            self.counters["dispatch_errors"] += 1
            log.exception("handling %s failed", m.get_type())

    def dispatch(self, m, t_rx: float) -> None:
        mt = m.get_type()
        if mt in ("SET_POSITION_TARGET_LOCAL_NED", "TRAJECTORY_REPRESENTATION_WAYPOINTS"):
            # from a planner or the ground station (targets.py decides)
            self.on_target(m)
            return
        self.eng.on_autopilot_message(t_rx)  # the link passes the autopilot's messages only
        if not self.ap_seen and not self.hb_requested and mt != "HEARTBEAT":
            # heard before its heartbeat (a restart): ask for one now, not in up to a second
            self.hb_requested = True
            self.commands.push(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HEARTBEAT,),
                               "REQUEST_MESSAGE HEARTBEAT")
        if mt == "LOCAL_POSITION_NED":
            if self.state.pairs:
                self.state.on_local_position(m)
                self._maybe_step(t_rx)
        elif mt == "ATTITUDE":
            if self.state.pairs:
                self.state.on_attitude(m)
                self._maybe_step(t_rx)
        elif mt == "ODOMETRY":
            if self.state.odometry_too:
                self.state.on_odometry(m)
                self._maybe_step(t_rx)
        elif mt == "HEARTBEAT":
            self.on_heartbeat(m, t_rx)
        elif mt == "ATTITUDE_TARGET":
            self.delay.on_echo(m.time_boot_ms / 1000.0, m.thrust)
        elif mt == "TIMESYNC":
            if not self.rtt.on_timesync(m.tc1, m.ts1, time.perf_counter()):
                self.counters["other_msgs"] += 1
        elif mt == "COMMAND_ACK":
            self.commands.on_ack(m, t_rx)
        elif self.apm is not None and mt in MISSION_MESSAGES:
            if not self.apm.on_message(m, t_rx):
                self.counters["other_msgs"] += 1
        elif mt == "PARAM_VALUE" and self.gains is not None:
            if not self.gains.on_param_value(m.param_id, m.param_value):
                self.counters["other_msgs"] += 1
            elif self.gains.final:
                self.thrust_check(t_rx)
        else:
            self.counters["other_msgs"] += 1

    def on_target(self, m) -> None:
        path = self.refs.on_target(m, self.state.x, self.state.t_s)
        if path is not None and self.eng.phase == Phase.ENGAGED:
            self.ctrl.path = path
        self.send_ref_texts()

    def send_ref_texts(self) -> None:
        while self.refs.texts:
            text, sev = self.refs.texts.pop(0)
            log.warning("%s", text) if sev <= mavlink.MAV_SEVERITY_WARNING else log.info("%s", text)
            self.statustext(text, sev)

    def send_target_echo(self, t: float, t_s: float) -> None:
        """POSITION_TARGET_LOCAL_NED: the active target (after the fence), as autopilots echo it."""
        e = self.refs.echo(t, t_s)
        if e is None:
            return
        p, v, a, yaw = e
        self.out.mav.position_target_local_ned_send(
            int(round(t_s * 1000)) & 0xFFFFFFFF, mavlink.MAV_FRAME_LOCAL_NED, YAW_RATE_IGNORE,
            *(float(c) for c in p), *(float(c) for c in v), *(float(c) for c in a), float(yaw), 0.0)

    def on_heartbeat(self, m, now: float) -> None:
        if m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return  # another component's heartbeat relayed with the autopilot's ids
        first = not self.ap_seen
        self.ap_seen = True
        armed = Autopilot.armed(m.base_mode)
        in_mode = self.ap.is_engaged_mode(m.custom_mode)
        mode = self.ap.mode_name(m.custom_mode)
        if first:
            log.info("autopilot %d/%d: type %d autopilot %d mode %s %s", *self.target, m.type,
                     m.autopilot, mode, "armed" if armed else "disarmed")
            self.request_streams()
            self.request_gains(now)
            if self.apm is not None:  # the mission, and the origin its global items need
                self.apm.start(now)
                for mid in (mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mavlink.MAVLINK_MSG_ID_HOME_POSITION):
                    self.commands.push(mavlink.MAV_CMD_REQUEST_MESSAGE, (mid,),
                                       f"REQUEST_MESSAGE {mavlink.mavlink_map[mid].msgname}")
            if modes.kind_of(m.autopilot) != self.ap.kind:  # its mode numbers mean other modes
                self.kind_block = (f"autopilot.kind is {self.ap.kind}, the autopilot says "
                                   f"{modes.kind_of(m.autopilot)}")
                self.thrust_check(now)
        if armed and not self.ap_armed:
            if self.flown:  # a new flight (the edge: a new tlog)
                self.on_new_flight()
                self.flown = False
            log.info("vehicle armed")
        elif self.ap_armed and not armed:
            self.flown = True
            log.info("vehicle disarmed")
        if mode != self.ap_mode:
            log.info("autopilot mode %s", mode)
        self.ap_armed = armed
        self.ap_mode = mode
        self.eng.on_heartbeat(now, armed, in_mode, mode)
        self.announce()

    def request_streams(self) -> None:
        rate = self.scfg.state.rate_hz or 1.0 / self.ts
        interval = 1e6 / rate
        ids = ([mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE]
               if self.state.pairs else []) + (
            [mavlink.MAVLINK_MSG_ID_ODOMETRY] if self.state.odometry_too else [])
        for mid in ids:
            name = mavlink.mavlink_map[mid].msgname
            self.commands.push(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, interval),
                               f"SET_MESSAGE_INTERVAL {name} {rate:.0f} Hz")
        if self.scfg.delay.mode == "measured" and self.scfg.delay.echo_hz > 0:
            mid = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET  # the loop delay's echo
            self.commands.push(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, 1e6 / self.scfg.delay.echo_hz),
                               f"SET_MESSAGE_INTERVAL ATTITUDE_TARGET {self.scfg.delay.echo_hz:.0f} Hz")

    def request_gains(self, now: float) -> None:
        """Ask for the autopilot's gains by name (PARAM_REQUEST_READ, one each)."""
        g = self.gains
        if g is None or g.t_request is not None:
            return
        for name in g.names:
            self.out.mav.param_request_read_send(*self.target, name.encode(), -1)
        g.requested(now)

    def gains_due(self, now: float) -> None:
        """The gains' figures once final: logged, compared with the model (each difference a
        STATUSTEXT), and with from_autopilot the attitude P taken (now, or once control stops)."""
        g = self.gains
        if g is None or not g.due(now, self.scfg.autopilot.params_timeout_s):
            return
        g.final = True
        log.info("%s", g.report())
        self.take_hover(g.hover_start())
        self.thrust_check(now)
        for name, v, ref, what in g.differences():
            self.counters["gain_differences"] += 1
            log.warning("autopilot %s = %.4g, %s = %.4g: more than %.0f %% apart", name, v, what,
                        ref, 100 * g.tolerance)
            self.statustext(f"roam-mav: {name} {v:.3g} vs model {ref:.3g}"[:50],
                            mavlink.MAV_SEVERITY_WARNING)
        if g.missing():
            self.statustext(f"roam-mav: {len(g.missing())} gains not answered"[:50],
                            mavlink.MAV_SEVERITY_NOTICE)
        if self.cfg.mpc.attitude_loop.from_autopilot:
            p = g.attitude_p()
            if p is None:
                log.warning("mpc.attitude_loop.from_autopilot: the autopilot's attitude P did not "
                            "all come or is implausible; the preset's %s kept",
                            tuple(self.cfg.mpc.attitude_loop.attitude_p))
                self.statustext("roam-mav: autopilot gains not taken",
                                mavlink.MAV_SEVERITY_WARNING)
            elif p != tuple(self.cfg.mpc.attitude_loop.attitude_p):
                self.gains_pending = p
        self.take_gains()

    def block_reason(self) -> str | None:
        """Why the service must not fly now (the engagement's rule 4), or None: the autopilot
        is of another kind, reads our thrust otherwise (gains.thrust_block), or (mission.kind
        = "autopilot") has no usable mission."""
        return (self.kind_block or (None if self.gains is None else self.gains.thrust_block())
                or (None if self.apm is None else self.apm.block))

    def thrust_check(self, now: float) -> None:
        """Fly only while nothing blocks it (:meth:`block_reason`): a change is logged and said
        in a STATUSTEXT (the mission's own reasons by the mission's texts); a block while
        engaged stops the stream."""
        why = self.block_reason()
        if why == self.eng.blocked:
            return
        if why:
            log.error("not engaging: %s", why)
            if self.apm is None or why != self.apm.block:
                self.statustext(f"roam-mav: not engaging: {why}", mavlink.MAV_SEVERITY_CRITICAL)
        elif self.apm is not None:
            log.info("engaging allowed (was: %s)", self.eng.blocked)
        else:
            log.info("%s: thrust is read as thrust", self.ap.face.thrust_param or "thrust")
        self.eng.block(now, why)
        self.announce()

    def take_hover(self, h: float | None) -> None:
        """The autopilot's hover thrust (ArduPilot MOT_THST_HOVER) as the thrust map's start,
        unless the config fixes one (setpoint.thrust_model = "hover", hover_thrust.initial)."""
        sc = self.scfg
        if h is None or sc.setpoint.thrust_model == "hover" or sc.hover_thrust.initial > 0:
            return
        log.info("hover thrust %.4f from %s (the thrust map's was %.4f)", h,
                 self.ap.face.hover_param, self.bridge.hover_norm)
        self.bridge.rebase_hover(h)
        if self.hover is not None:
            spc = sc.setpoint
            self.hover = HoverThrustEstimator(sc.hover_thrust, h, self.cfg.vehicle.gravity_m_s2,
                                              (spc.thrust_min, spc.thrust_max))

    def _build_controller(self, cfg: RoamConfig) -> None:
        """The controller of ``cfg`` and the bridge from its output to the autopilot's
        setpoint (bridge.py, without sockets): at start, and when the autopilot's gains are
        taken."""
        self.cfg = cfg
        self.ctrl = Controller(cfg, self.which, self.mission,
                               max_gap_s=self.scfg.state.stale_periods * self.ts)
        self.bridge = SetpointBridge(cfg, self.ap.setpoint_config(self.scfg.setpoint), self.ctrl,
                                     self.scfg.source or None)

    def take_gains(self) -> None:
        """The autopilot's attitude P into the controller (a new one: its QPs depend on it),
        while no control runs; else kept for when it stops."""
        p = self.gains_pending
        if p is None or self.eng.phase in (Phase.ENGAGED, Phase.PRIMING):
            return
        self.gains_pending = None
        loop = dataclasses.replace(self.cfg.mpc.attitude_loop, attitude_p=p)
        cfg = dataclasses.replace(self.cfg, mpc=dataclasses.replace(self.cfg.mpc, attitude_loop=loop))
        hover, base = self.bridge.hover_norm, self.bridge.builder.thrust.hover_norm_configured
        self._build_controller(cfg)
        self.bridge.rebase_hover(base)  # the configured or the autopilot's (take_hover)
        self.bridge.set_hover_norm(hover)
        self._settle()
        self._warm = self._warm_up()
        self.counters["gains_taken"] += 1
        log.info("mpc.attitude_loop.attitude_p = %s, the autopilot's", p)
        self.statustext(f"roam-mav: attitude P {p[0]:.3g} {p[1]:.3g} {p[2]:.3g} taken"[:50],
                        mavlink.MAV_SEVERITY_NOTICE)

    # -- control -----------------------------------------------------------------------------
    def _maybe_step(self, t_rx: float) -> None:
        got = self.state.take(t_rx)
        if got is None:
            return
        x, t_s = got
        pos = self.state.position_ned()
        act = self.eng.on_state(t_rx, t_s, float(math.sqrt(x[3] ** 2 + x[4] ** 2 + x[5] ** 2)),
                                None if pos is None else -pos[2])
        kind = self.eng.engage_kind
        if kind is not None:
            self.engage(x, t_s, kind)
        self.announce()
        if act == NEUTRAL:
            self.send_setpoint(self.bridge.neutral(float(x[11])), t_rx, None, t_s)
            self.last_ctrl_wall = t_rx
            self.coasted = 0
            return
        if act != CONTROL:
            return
        if self.hover is not None:
            self.hover_step(x, t_s)
        k_before = self.ctrl.k
        try:
            self.control_step(x, t_s, t_rx)
            self.consecutive_errors = 0
        except Exception as e:  # the link must not die silently
            if self.ctrl.k != k_before:  # the step returned, but its input was never sent
                self.ctrl.retract()
            self.consecutive_errors += 1
            bad = isinstance(e, NonFiniteSetpoint)
            kind = "non-finite setpoint" if bad else type(e).__name__
            self.counters["step_errors"] += 1
            if bad:
                self.counters["nonfinite_setpoints"] += 1
            if self.counters["step_errors"] <= 5:
                log.exception("control step failed (%s); no setpoint this step", kind)
            else:
                log.error("control step failed (%s): %s", kind, e)
            self.statustext(f"roam-mav: step error {kind}"[:50], mavlink.MAV_SEVERITY_ERROR)
            if self.consecutive_errors >= self.scfg.engage.max_consecutive_errors:
                self.eng.fault(t_rx, f"{self.consecutive_errors} step errors, setpoints stopped")
                self.announce()

    def hover_step(self, x: np.ndarray, t_s: float) -> None:
        """The hover-thrust estimate from this state (before the step: its setpoint uses it)."""
        hv = self.hover
        try:
            hv.on_state(t_s, float(x[5]), float(x[9]), float(x[10]))
        except Exception as e:  # never fails a step: the map keeps what it has
            self.counters["hover_errors"] += 1
            log.debug("hover estimate: %s", e)
        self.bridge.set_hover_norm(hv.used)
        while hv.events:
            text, warn = hv.events.pop(0)
            (log.warning if warn else log.info)("%s", text)
            self.statustext(text, mavlink.MAV_SEVERITY_WARNING if warn else mavlink.MAV_SEVERITY_INFO)

    def hover_lead_s(self) -> float:
        """From a state's sample time to the thrust of its setpoint in effect at the rotors:
        the loop delay (measured, else the configured one and a period) and the rotors' lag."""
        loop = self.delay.loop_s
        if loop is None:
            loop = self.delay_s() + self.ts
        return loop + self.ctrl.input_model.rotor_lag_s

    def control_step(self, x: np.ndarray, t_s: float, t_rx: float) -> None:
        ctrl = self.ctrl
        t = self.eng.mission_t
        spc = self.scfg.setpoint
        delay_s = self.delay_s()
        self.delay_compensated_s = delay_s
        # the deadline is the step's budget: the QP gets what is left of it, and one that runs
        # out gives the MPC's fallback (counted by its source, the same as the controller's)
        out = ctrl.step(t, x, delay_s, t_rx + spc.deadline_s)
        sol = out.solution
        source = sol.source
        U = sol.U
        if time.perf_counter() - t_rx > spc.deadline_s:
            self.counters["deadline_miss"] += 1  # over even so (sent all the same: the freshest)
        if self.manoeuvre is not None:
            U = self.excite(U, t, x)
        sp = self.bridge.setpoint(U, out.x_start)
        self.send_setpoint(sp, t_rx, t_s)
        self.send_target_echo(t, t_s)
        self.delay.on_sent(t_s, sp.thrust)
        if self.hover is not None:
            self.hover.on_setpoint(t_s + self.hover_lead_s(), sp.thrust)
        self.last_ctrl_wall = t_rx
        self.last_ctrl_t = t
        self.coasted = 0
        if sp.clamped:
            self.counters["clamped"] += 1
        if source != "qp":
            self.counters[source] += 1
        self.engaged_setpoints += 1
        self.step_k += 1
        if self.step_k % self.scfg.logging.telemetry_every == 0:
            link = self.out
            link.begin_batch()
            try:
                self.send_internals(out, source, x, t, t_s)
            except (OverflowError, ValueError, struct.error) as e:  # never fails a step
                self.counters["telemetry_errors"] += 1
                log.debug("internals: %s", e)
            finally:
                link.end_batch()

    def excite(self, U: np.ndarray, t: float, x: np.ndarray) -> np.ndarray:
        """The identification manoeuvre's doublet at mission time ``t`` added to the whole plan
        (the feed-forward rates, differences of the plan, stay the plan's), and the controller
        told; its start, end, refusal or abort said in a STATUSTEXT."""
        du, msg = self.manoeuvre.step(t, x)
        if msg:
            bad = self.manoeuvre.state in (REFUSED, ABORTED)
            if bad:
                self.counters[f"identify_{self.manoeuvre.state}"] += 1
            log.log(logging.WARNING if bad else logging.INFO, "%s", msg)
            self.statustext(msg, mavlink.MAV_SEVERITY_WARNING if bad else mavlink.MAV_SEVERITY_NOTICE)
        if du is None:
            return U
        self.counters["identify_setpoints"] += 1
        self.ctrl.excite(du)
        return U + np.tile(du, len(U) // len(du))

    def delay_s(self) -> float:
        """The loop delay to compensate: measured (ATTITUDE_TARGET echoes; before the first
        echo of an engagement the link's TIMESYNC round trip), else the fixed one."""
        d = self.scfg.delay
        if d.mode == "fixed":
            return d.fixed_s
        if self.delay.loop_s is not None:
            return self.delay.delay_s
        rtt = self.rtt.rtt_s
        return rtt if rtt is not None else d.fixed_s

    def coast(self, now: float) -> None:
        """The state due has not come (1.5 periods and more since the last step): engaged, the
        plan's input for that period (rule 2 of the engagement: a gap shorter than the stale
        window is flown through on the plan, not held); priming outside the mode, the neutral
        setpoint again (the stream must not stall: in lockstep nothing moves without it).
        Within the stale window only."""
        ph = self.eng.phase
        last = self.last_ctrl_wall
        if last is None or now - last < (1.5 + self.coasted) * self.ts:
            return
        self.coasted += 1
        x = self.state.x
        if x is None:
            return
        if ph == Phase.PRIMING:
            if not self.eng.in_mode:
                self.send_setpoint(self.bridge.neutral(float(x[11])), now, None,
                                   self.state.t_s + self.coasted * self.ts)
                self.counters["coasted_neutral"] += 1
            return
        if self.ctrl.plan is None:
            return
        if self.ctrl.coast(self.last_ctrl_t + self.coasted * self.ts, self.delay_s()) is None:
            return
        try:
            sp = self.bridge.setpoint(self.ctrl.plan[4 * self.coasted:], x)
        except NonFiniteSetpoint:
            return
        t_period = self.state.t_s + self.coasted * self.ts
        self.send_setpoint(sp, now, None, t_period)
        if self.hover is not None:
            self.hover.on_setpoint(t_period + self.hover_lead_s(), sp.thrust)
        self.counters["coasted"] += 1

    def send_setpoint(self, sp, t_rx: float, t_s, t_period: float | None = None) -> None:
        """``t_period``: the autopilot time (s) of the period the setpoint is for (the state's,
        or a coasted period's), sent as time_boot_ms: PX4 and ArduPilot ignore it, and the
        lockstep SITL counts one period per period named, so that a late state's answer after
        a coasted one does not put the loop a period behind."""
        if t_period is None:
            t_period = t_s if t_s is not None else self.state.t_s
        t_boot = int(round((t_period or 0.0) * 1000)) & 0xFFFFFFFF
        link = self.out
        fast = link.fast
        if fast is not None:  # unsigned: the frame built directly, as pymavlink packs it
            link.send_frame(fast.set_attitude_target(t_boot, self.target[0], self.target[1],
                                                     sp.type_mask, sp.q, *sp.rates_frd, sp.thrust))
        else:
            link.mav.set_attitude_target_send(t_boot, self.target[0], self.target[1], sp.type_mask,
                                              sp.q, sp.rates_frd[0], sp.rates_frd[1],
                                              sp.rates_frd[2], sp.thrust)
        lat = (time.perf_counter() - t_rx) * 1e6
        self.last_latency_us = lat
        if t_s is not None:
            self.latency.add(lat)
            self.latency_cpu.add((time.thread_time() - self.out.last_rx_cpu) * 1e6)
        self.counters["setpoints"] += 1

    def send_internals(self, out, source: str, x: np.ndarray, t: float, t_s: float) -> None:
        """The step's internals telemetry (internals.py), on this link."""
        link = self.out
        fast = link.fast
        if fast is not None:  # unsigned link: frames built directly (a tenth of the cost)
            def nv(ms, name, value):
                link.send_frame(fast.named_value_float(ms, name, value))

            def dv(name, us, a, b, c):
                link.send_frame(fast.debug_vect(name, us, a, b, c))
        else:
            nv = link.mav.named_value_float_send
            dv = link.mav.debug_vect_send
        self.internals.send(out, source, x, t, t_s, latency_us=self.last_latency_us,
                            phase=self.phase, loop_delay_s=self.delay.loop_s, path=self.ctrl.path,
                            nv=nv, dv=dv, hover=self.hover)

    # -- periodic ----------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        if now >= self.next_hb:
            self.next_hb = now + 1.0
            self.out.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                         mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         MAV_STATE[self.eng.phase])
            if self.eng.phase != Phase.ENGAGED:
                self.send_fs()
        dc = self.scfg.delay
        if dc.mode == "measured" and dc.timesync_hz > 0 and now >= self.next_timesync:
            self.next_timesync = now + 1.0 / dc.timesync_hz
            self.out.mav.timesync_send(0, self.rtt.request(time.perf_counter()))
        self.commands.tick(now)
        self.gains_due(now)
        self.take_gains()
        self.warm_up_step()
        eng = self.eng
        if eng.phase == Phase.ENGAGED:
            loop = self.delay.loop_s
            if self.scfg.delay.mode == "measured" and loop is not None and loop > self.scfg.delay.max_s:
                self.counters["delay_failsafes"] += 1
                eng.fault(now, f"loop delay {loop * 1000:.0f} ms > {self.scfg.delay.max_s * 1000:.0f} ms")
            else:
                self.coast(now)
        elif eng.phase == Phase.PRIMING:
            self.coast(now)
        eng.on_tick(now)
        self.announce()
        if self.apm is not None:
            self.mission_tick(now)
        if eng.phase == Phase.ENGAGED:
            path = self.refs.on_tick(self.state.t_s)
            if path is not None:
                self.ctrl.path = path
            self.send_ref_texts()
        if now >= self.next_rate_check:
            self.next_rate_check = now + 5.0
            rate = self.state.rate_hz()
            if rate is not None and rate < 0.8 / self.ts:
                self.counters["slow_state_rate"] += 1
                log.warning("state rate %.1f Hz in vehicle time, below the control rate %.0f Hz: "
                            "states are lost or the stream is slow", rate, 1 / self.ts)
                self.statustext(f"roam-mav: state {rate:.0f} Hz < {1 / self.ts:.0f} Hz",
                                mavlink.MAV_SEVERITY_WARNING)

    def mission_tick(self, now: float) -> None:
        """mission.kind = "autopilot": the read's timeouts and re-reads, the block while there
        is no mission, the waypoint reached (engaged), MISSION_CURRENT, the texts."""
        apm = self.apm
        engaged = self.eng.phase == Phase.ENGAGED
        apm.tick(now, engaged)
        self.thrust_check(now)  # a mission read, refused or lost changes the block
        if engaged and self.state.x is not None:
            src = apm.on_state(self.state.x, self.state.t_s, now)
            if src is not None:
                path = self.refs.follow(src, self.state.t_s)
                if path is not None:
                    self.ctrl.path = path
        apm.current_due(now)
        while apm.texts:
            text, sev = apm.texts.pop(0)
            (log.warning if sev <= mavlink.MAV_SEVERITY_WARNING else log.info)("%s", text)
            self.statustext(text, sev)

    def stop(self, now: float) -> None:
        """The stop (once): the phase STOPPED carried out (setpoints end, STATUSTEXT, RM_FS)
        and a POWEROFF heartbeat, so the autopilot and the ground station know at once."""
        if self.eng.phase == Phase.STOPPED:
            return
        self.eng.stop(now)
        self.announce()
        try:
            self.out.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                        mavlink.MAV_STATE_POWEROFF)
        except Exception as e:  # a closed or broken link: the stop goes on
            log.debug("poweroff heartbeat: %s", e)

    def summary(self) -> dict:
        """The ledger of what was flown: setpoints, engaged time, latency, the loop delay,
        every counter (the edge adds its link's and the tlogs)."""
        loop = self.delay.loop_s if self.delay.loop_s is not None else self.delay.last_loop_s
        return {
            "controller": self.which,
            "phase": self.phase,
            "setpoints": self.counters["setpoints"],
            "engaged_setpoints": self.engaged_setpoints,
            "engaged_s": self.engaged_time_s,
            "loop_latency_us": self.latency.summary(),
            "loop_latency_cpu_us": self.latency_cpu.summary(),
            "loop_delay_ms": None if loop is None else loop * 1000.0,
            # the link's round trip (TIMESYNC), compensated until an engagement's first echo
            "timesync_rtt_ms": None if self.rtt.rtt_s is None else self.rtt.rtt_s * 1000.0,
            "timesync_answers": self.rtt.answers, "timesync_unmatched": self.rtt.unmatched,
            # what the last control step compensated (the figure lives past the stop's reset)
            "delay_compensated_periods": round(self.delay_compensated_s / self.ts, 3),
            "counters": dict(self.counters),
            "state": dict(self.state.counters),
            "controller_gaps": {"gaps": self.ctrl.gaps, "resyncs": self.ctrl.resyncs},
            "hover_thrust": None if self.hover is None else self.hover.summary(),
            "reference": self.refs.summary(),
            "mission": None if self.apm is None else self.apm.summary(),
        }


class MemoryOutbox:
    """The sending half of a link, in memory: every frame the core sends, in order, in
    ``frames`` (and to ``sink`` if given: another transport). ``messages()`` decodes them
    back with pymavlink (the tests' view of what went out)."""

    def __init__(self, system_id: int = 1, component_id: int = 191, sink=None):
        self.frames: list[bytes] = []
        self.sink = sink
        self.last_rx_cpu = 0.0
        self.mav = mavlink.MAVLink(self, system_id, component_id)
        self.fast = FastPacker(self.mav) if mavwire.FAST_CRC else None
        self._read = 0

    def write(self, buf) -> None:
        self.send_frame(bytes(buf))

    def send_frame(self, frame: bytes) -> None:
        self.frames.append(frame)
        if self.sink is not None:
            self.sink(frame)

    def begin_batch(self) -> None:
        pass

    def end_batch(self) -> None:
        pass

    def messages(self, new_only: bool = True) -> list:
        """The frames sent (since the last call, with ``new_only``), decoded."""
        start = self._read if new_only else 0
        self._read = len(self.frames)
        parser = mavlink.MAVLink(None)
        out = []
        for f in self.frames[start:]:
            out.extend(parser.parse_buffer(f) or [])
        return out
