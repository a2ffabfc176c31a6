"""The SITL process: a :class:`~sitl.vehicle.Vehicle` on MAVLink links, in real time or lockstep.

Real time: sim time follows the wall clock (times ``speed``); setpoints are applied as they
arrive and held (zero-order hold) until the next one.

Lockstep: the plant advances exactly ``timing.lockstep_period_s`` of sim time each time a
fresh, valid SET_ATTITUDE_TARGET addressed to it arrives, or after ``timing.lockstep_timeout_s``
of wall time without one; then it immediately sends the telemetry due at the new sim time.
Commands are handled and ACKed at once without advancing time. A HEARTBEAT also goes out at
least once per wall second so tools keep the link alive while nobody drives the plant; it
changes nothing in the simulation.

One receive loop dispatches every message. Messages from our own system/component id are
echoes and ignored; commands and setpoints for another system or component are counted as
foreign and ignored (no ACK, as PX4).
"""

from __future__ import annotations

import math
import select
import time

from pymavlink.dialects.v20 import common as mavlink

from . import params
from . import telemetry as tm
from .config import SitlConfig, check_fault_links
from .link import FORWARDED, Link
from .mission import HANDLED as MISSION_MESSAGES
from .mission import MissionStore
from .vehicle import ACCEPTED, DENIED, FAILED, UNSUPPORTED, make_vehicle

M = mavlink
SEVERITY_NAMES = {0: "EMERGENCY", 1: "ALERT", 2: "CRITICAL", 3: "ERROR", 4: "WARNING", 5: "NOTICE",
                  6: "INFO", 7: "DEBUG"}
CMD_TAKEOFF, CMD_LAND, CMD_DO_SET_MODE, CMD_ARM = 22, 21, 176, 400
CMD_SET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES = 511, 512, 520


def signing_key(cfg: SitlConfig) -> bytes | None:
    """The ``[signing]`` key (the service's key rules, roam_mav.service.keys), or None."""
    if not (cfg.signing.key_file or cfg.signing.passphrase):
        return None
    from pathlib import Path

    from roam_mav.service.keys import load_signing_key
    return load_signing_key(cfg.signing, cfg.source or None,
                            Path(cfg.source).parent if cfg.source else None)


class SitlServer:
    def __init__(self, cfg: SitlConfig, links: list[str] | None = None, lockstep: bool = False,
                 speed: float = 1.0, seed: int | None = None, log=print):
        if not speed > 0 or not math.isfinite(speed):
            raise ValueError(f"--speed must be a positive number, got {speed}")
        self.cfg = cfg
        self.lockstep = lockstep
        self.speed = speed
        self.log = log
        self.seed = cfg.seed if seed is None else seed
        self.vehicle = make_vehicle(cfg, seed=self.seed)
        self.sysid = cfg.autopilot.system_id
        self.compid = cfg.autopilot.component_id
        urls = list(links) if links else list(cfg.links)
        check_fault_links(cfg.faults.link, len(urls))
        key = signing_key(cfg)
        self.links: list[Link] = []
        for i, url in enumerate(urls):
            sig = None if key is None else (key, cfg.signing.require_signed,
                                            min(255, cfg.signing.link_id + i))
            self.links.append(Link(url, i, self.sysid, self.compid, cfg.faults.link, self.seed,
                                   clock=lambda: self.vehicle.t, signing=sig))
        for link in self.links:
            link.new_period = lambda m: self._new_period(m.time_boot_ms)
        self.streams = [tm.Streams(cfg.telemetry) for _ in self.links]
        self.mission = MissionStore()  # the mission protocol's autopilot side (sitl/mission.py)
        self.period_us = int(round(cfg.timing.lockstep_period_s * 1e6))
        self.stop = False
        self._last_hb_wall = 0.0
        self._last_reject_note = -1e9
        self._last_mode = None
        self.steps = 0
        self._arrivals_used = 0  # delayed setpoint arrivals that have moved lockstep time
        self._poll_first = 0  # the link poll() reads first (round robin after a setpoint)
        self._last_period_ms = -1  # the newest period a setpoint has named (_new_period)

    # ------------------------------------------------------------------ output
    def _drain_events(self) -> None:
        v = self.vehicle
        while v.events:
            sev, text = v.events.pop(0)
            self.log(f"[{v.t:9.3f}] {SEVERITY_NAMES.get(sev, sev)}: {text}")
            for link in self.links:
                link.mav.statustext_send(sev, text.encode()[:50])

    def _in_dropout(self) -> bool:
        f = self.cfg.faults
        t = self.vehicle.t
        return any(s <= t < s + d for s, d in zip(f.telemetry_dropout_start_s,
                                                   f.telemetry_dropout_duration_s, strict=True))

    def send_telemetry(self) -> None:
        v = self.vehicle
        dropout = self._in_dropout()
        for link, st in zip(self.links, self.streams, strict=True):
            for mid in st.due(v.t_us):
                if dropout and mid != tm.HEARTBEAT:
                    continue
                tm.send_message(link.mav, mid, v, self.sysid)
            link.flush()
        self._drain_events()
        self._mode_heartbeat()

    def _mode_heartbeat(self) -> None:
        """A HEARTBEAT to every link right after a mode change, on a face that sends one
        (``Face.heartbeat_on_mode_change``: ArduCopter); a client then sees the new mode at
        once, not at the next periodic heartbeat."""
        v = self.vehicle
        if v.mode is self._last_mode:
            return
        first = self._last_mode is None
        self._last_mode = v.mode
        if first or not v.face.heartbeat_on_mode_change:
            return
        for link in self.links:
            tm.send_message(link.mav, tm.HEARTBEAT, v, self.sysid)
            link.flush()

    def _wall_heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_hb_wall >= 1.0:
            self._last_hb_wall = now
            for link in self.links:
                tm.send_message(link.mav, tm.HEARTBEAT, self.vehicle, self.sysid)

    # ------------------------------------------------------------------ input
    def _for_us(self, msg, with_component: bool = True) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and (not with_component or tc in (0, self.compid))

    def dispatch(self, link_i: int, msg) -> bool:
        """Handle one message. True if it was a fresh accepted setpoint."""
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            return False  # our own echo
        link = self.links[link_i]
        mtype = msg.get_type()
        v = self.vehicle
        if mtype == "HEARTBEAT":
            peer = (msg.get_srcSystem(), msg.get_srcComponent())
            if peer not in link.peers:
                link.peers.add(peer)
                self.log(f"[{v.t:9.3f}] link {link_i}: peer system {peer[0]} component {peer[1]} "
                         f"(type {msg.type})")
            return False
        if mtype == "TIMESYNC":
            # answered at once, ts1 echoed and tc1 our clock (ns, never 0), as PX4's and
            # ArduPilot's mavlink do for a request (tc1 = 0); an answer (tc1 != 0) is not ours
            if msg.tc1 == 0:
                link.mav.timesync_send(int(v.t * 1e9) + 1, msg.ts1)
            return False
        if mtype == "SET_ATTITUDE_TARGET":
            if not self._for_us(msg):
                v.counters["foreign_messages"] += 1
                return False
            ok = v.set_attitude_target(msg.type_mask, msg.q, (msg.body_roll_rate, msg.body_pitch_rate,
                                                             msg.body_yaw_rate), msg.thrust)
            if not ok and v.last_reject and v.t - self._last_reject_note >= 1.0:
                self._last_reject_note = v.t
                n = v.counters["setpoints_rejected"]
                self.log(f"[{v.t:9.3f}] WARNING: rejected setpoint ({n} so far): {v.last_reject}")
                link.mav.statustext_send(M.MAV_SEVERITY_WARNING, f"Rejected: {v.last_reject}"[:50].encode())
            # a delayed setpoint moved time when it arrived (Link.recv): not again when released
            return ok and not link.released_delayed and self._new_period(msg.time_boot_ms)
        if mtype in FORWARDED:
            # forwarded to the other links (FORWARDED); a position target or a trajectory is
            # not flown here: this SITL takes attitude setpoints only
            buf = bytes(msg.get_msgbuf())
            for i, other in enumerate(self.links):
                if i != link_i:
                    other._out(buf)
            key = ("position_targets_forwarded" if mtype == "SET_POSITION_TARGET_LOCAL_NED"
                   else "messages_forwarded")
            v.counters[key] = v.counters.get(key, 0) + 1
            return False
        if mtype in MISSION_MESSAGES:
            if not self._for_us(msg):
                v.counters["foreign_messages"] += 1
                return False
            for reply in self.mission.handle(link_i, msg, time.monotonic()):
                link.mav.send(reply)
            self._mission_events()
            return False
        if mtype in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            if not self._for_us(msg):
                v.counters["foreign_messages"] += 1
                return False
            self._param(link, msg)
            return False
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg):
                v.counters["foreign_messages"] += 1
                return False
            self._command(link_i, msg)
            return False
        return False

    def _mission_events(self) -> None:
        while self.mission.events:
            self.log(f"[{self.vehicle.t:9.3f}] {self.mission.events.pop(0)}")

    def _mission_tick(self) -> None:
        """An upload that stalled: its request again (wall clock: the protocol's timeouts)."""
        if self.mission.uploads:
            for i, reply in self.mission.tick(time.monotonic()):
                self.links[i].mav.send(reply)
            self._mission_events()

    def _param_value(self, link, name: str) -> None:
        cfg = self.vehicle.cfg
        value, ptype = params.wire(cfg, name)
        names = params.names(cfg)
        link.mav.param_value_send(name.encode(), value, ptype, len(names), names.index(name))

    def _param(self, link, msg) -> None:
        t = msg.get_type()
        names = params.names(self.vehicle.cfg)
        if t == "PARAM_REQUEST_LIST":
            for name in names:
                self._param_value(link, name)
            return
        pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        pid = pid.rstrip("\x00")
        if t == "PARAM_REQUEST_READ":
            if 0 <= msg.param_index < len(names):
                self._param_value(link, names[msg.param_index])
            elif msg.param_index < 0 and pid in names:
                self._param_value(link, pid)
            return
        if pid not in names:
            return  # unknown parameter: ignored, as PX4 and ArduPilot
        v = self.vehicle
        cfg, err = params.set_value(v.cfg, pid, msg.param_value, msg.param_type)
        if err:
            v.event(M.MAV_SEVERITY_WARNING, err)
        else:
            v.cfg = cfg
            self.cfg = cfg
            v.event(M.MAV_SEVERITY_INFO, f"{pid} set to {params.get(cfg, pid)[0]}")
        self._drain_events()
        # ArduPilot tells every link of a change (a companion learns a GCS's GUID_OPTIONS);
        # PX4 answers the link that asked
        for out in (self.links if v.face.kind == "ardupilot" and not err else [link]):
            self._param_value(out, pid)

    def _command(self, link_i: int, msg) -> None:
        v = self.vehicle
        link = self.links[link_i]
        v.counters["commands"] += 1
        cmd = msg.command
        if msg.get_type() == "COMMAND_LONG":
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        else:
            p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        after = None
        try:
            if cmd == CMD_ARM:
                res = v.command_arm(p[0], p[1])
            elif cmd == CMD_DO_SET_MODE:
                res = v.command_set_mode(p[0], p[1], p[2])
            elif cmd == CMD_TAKEOFF:
                res = v.command_takeoff(p[6])
            elif cmd == CMD_LAND:
                res = v.command_land()
            elif cmd == CMD_SET_MESSAGE_INTERVAL:
                # as PX4: an id it cannot stream, or HEARTBEAT (kept at 1 Hz), is FAILED
                if not (math.isfinite(p[0]) and math.isfinite(p[1]) and p[1] >= -1):
                    res = DENIED
                elif int(p[0]) != tm.HEARTBEAT and self.streams[link_i].set_interval(int(p[0]), p[1], v.t_us):
                    res = ACCEPTED
                else:
                    res = FAILED
            elif cmd in (CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES):
                mid = tm.AUTOPILOT_VERSION if cmd == CMD_REQUEST_CAPABILITIES else (
                    int(p[0]) if math.isfinite(p[0]) else -1)
                res = ACCEPTED if (mid in tm.STREAMS or mid in tm.ON_REQUEST) else DENIED
                if res == ACCEPTED:
                    after = mid
            else:
                res = UNSUPPORTED
        except Exception as e:  # noqa: BLE001 - a bad command must still get its ACK
            res, after = FAILED, None
            self.log(f"[{v.t:9.3f}] WARNING: command {cmd} failed: {e!r}")
        self._drain_events()  # STATUSTEXT explaining a denial goes out before the ACK
        link.mav.command_ack_send(cmd, res, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        if after is not None:
            tm.send_message(link.mav, after, v, self.sysid)
        self._mode_heartbeat()

    def _new_period(self, time_boot_ms: int) -> bool:
        """Lockstep's clock: a setpoint moves time one period unless it names (time_boot_ms, the
        sim time of the period it is for; 0 = no period named) a period already answered: a
        second setpoint for one period (sent for a state that was late after the controller
        had already sent one without it) updates the setpoint and does not add a period, which
        would put the controller a period behind for the rest of the flight."""
        if time_boot_ms == 0 or time_boot_ms > self._last_period_ms:
            self._last_period_ms = max(self._last_period_ms, time_boot_ms)
            return True
        self.vehicle.counters["setpoints_same_period"] += 1
        return False

    def poll(self, stop_on_setpoint: bool) -> bool:
        """Read and dispatch everything waiting on every link. True if a fresh setpoint came."""
        fresh = False
        self._mission_tick()
        n = len(self.links)
        first = self._poll_first
        for i in [(first + j) % n for j in range(n)]:
            link = self.links[i]
            while True:
                msg = link.recv()
                if msg is None:
                    break
                try:
                    got = self.dispatch(i, msg)
                except Exception as e:  # noqa: BLE001 - a malformed message must not crash the vehicle
                    self.vehicle.counters["bad_data"] += 1
                    self.log(f"[{self.vehicle.t:9.3f}] WARNING: ignored {msg.get_type()}: {e!r}")
                    got = False
                if got:
                    fresh = True
                    if stop_on_setpoint:
                        # the next poll starts with the next link: a companion that drives
                        # lockstep at full speed must not starve the ground station's link
                        self._poll_first = (i + 1) % n
                        return True
        return fresh

    def _wait(self, timeout: float) -> None:
        fds = []
        for link in self.links:
            try:
                fds.append(link.fileno())
            except Exception:  # noqa: BLE001
                pass
        if not fds:
            time.sleep(timeout)
            return
        try:
            select.select(fds, [], [], max(0.0, timeout))
        except (OSError, ValueError):
            time.sleep(min(timeout, 0.01))

    # ------------------------------------------------------------------ loops
    def describe(self) -> None:
        c = self.cfg
        mode = (f"lockstep: {c.timing.lockstep_period_s} s per setpoint, timeout "
                f"{c.timing.lockstep_timeout_s} s wall" if self.lockstep else f"real time x{self.speed}")
        self.log(f"roam-sitl: {self.vehicle.face.kind} face, system {self.sysid} component "
                 f"{self.compid}, {mode}, physics "
                 f"{c.timing.physics_rate_hz:g} Hz, seed {self.seed}, config {c.source or '(defaults)'}")
        v = c.vehicle
        curve = (f"thrust / {v.thrust_max_n} N" if v.thrust_curve_factor == 0 else
                 f"thrust curve THR_MDL_FAC {v.thrust_curve_factor:g} of {v.thrust_max_n} N")
        self.log(f"roam-sitl: airframe {v.mass_kg:g} kg, hover thrust {v.hover_thrust_norm:.4f} "
                 f"(normalized = {curve}), motor lag {v.motor_tau_s:g} s, attitude P "
                 f"{list(c.inner_loop.attitude_p)}, rate P {list(c.inner_loop.rate_p)} "
                 "(all: roam-sitl --print-airframe)")
        for link in self.links:
            self.log(f"roam-sitl: link {link.index}: {link.url}")
        if c.signing.key_file or c.signing.passphrase:
            self.log("roam-sitl: MAVLink 2 signing: everything sent is signed; unsigned frames "
                     + ("dropped" if c.signing.require_signed else "accepted"))

    def step_lockstep(self) -> bool:
        """Wait for one fresh setpoint (or the timeout), advance one period, send telemetry."""
        deadline = time.monotonic() + self.cfg.timing.lockstep_timeout_s
        fresh = False
        while not self.stop:
            arrived = sum(link.setpoints_arrived for link in self.links)
            if arrived > self._arrivals_used:
                self._arrivals_used = arrived  # delayed setpoints arrived: one period, they act when due
                fresh = True
            if fresh:
                break
            if self.poll(stop_on_setpoint=True):
                fresh = True
                break
            now = time.monotonic()
            if now >= deadline:
                break
            self._wait(min(deadline - now, 0.05))
        if not fresh:
            self.vehicle.counters["lockstep_timeouts"] += 1
            # a timeout: this period is gone, and so is a late answer to it (it must not move
            # time again: that would put the controller a period behind for good)
            self._last_period_ms = max(self._last_period_ms, self.vehicle.t_us // 1000)
        self.vehicle.advance(self.period_us * 1e-6)
        self.steps += 1
        self.send_telemetry()
        self._wall_heartbeat()
        return fresh

    def run(self) -> int:
        self.describe()
        self.send_telemetry()
        if self.lockstep:
            while not self.stop:
                self.step_lockstep()
        else:
            self._run_realtime()
        self.log(f"roam-sitl: stopped at sim time {self.vehicle.t:.3f} s; counters "
                 + ", ".join(f"{k} {v}" for k, v in self.vehicle.counters.items())
                 + "; bad_data on links " + ", ".join(str(lk.stats['bad_data']) for lk in self.links))
        self.close()
        return 0

    def _run_realtime(self) -> None:
        v = self.vehicle
        dt_us = v.dt_us
        wall0 = time.monotonic()
        sim0 = v.t_us
        warned = False
        while not self.stop:
            self.poll(stop_on_setpoint=False)
            target = sim0 + int((time.monotonic() - wall0) * self.speed * 1e6)
            if target - v.t_us > 500_000:  # cannot keep up: slip instead of spiralling
                if not warned:
                    self.log(f"[{v.t:9.3f}] WARNING: cannot keep up with x{self.speed}; slipping")
                    warned = True
                wall0, sim0 = time.monotonic(), v.t_us
                target = v.t_us + dt_us
            n = 0
            while v.t_us + dt_us <= target and n < 50:
                v.step()
                self.send_telemetry()
                n += 1
            nxt = wall0 + (v.t_us + dt_us - sim0) / (self.speed * 1e6)
            self._wait(max(0.0, min(nxt - time.monotonic(), 0.05)))

    def close(self) -> None:
        for link in self.links:
            link.close()
