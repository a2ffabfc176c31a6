"""The service's flight core without sockets (roam_mav.service.core): real MAVLink frames in
(packed by a pymavlink vehicle, parsed back), the core's frames out into a MemoryOutbox, a
hovering vehicle whose states come at 50 Hz. Each failure path under a sustained fault: a gap
flown through on the plan then a stale stream that stops and asks for the hold, the pilot's
override, a reboot, a step that keeps failing. The same paths over UDP against the SITL are in
test_service_link.py and test_service_e2e.py."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from roam_mav import modes
from roam_mav.config import load_config
from roam_mav.service.config import load_service_config
from roam_mav.service.core import FlightCore, MemoryOutbox, mavlink

OFFBOARD = modes.by_name(modes.PX4, "OFFBOARD").custom_mode
POSCTL = modes.by_name(modes.PX4, "POSCTL").custom_mode
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


class Vehicle:
    """A PX4 autopilot's side of the link, as frames: a vehicle at rest 2 m up (NED z -2),
    its clock ``t_s`` advanced a period per state."""

    def __init__(self, core: FlightCore):
        self.core = core
        self.frames: list[bytes] = []
        self.mav = mavlink.MAVLink(self, 1, 1)
        self.parser = mavlink.MAVLink(None)
        self.t_s = 10.0
        self.offset = 0.0   # wall time skipped (a gap): added to the real clock
        self.mode = POSCTL

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))

    def now(self) -> float:
        return time.perf_counter() + self.offset

    def deliver(self) -> None:
        frames, self.frames = self.frames, []
        for f in frames:
            for m in self.parser.parse_buffer(f) or []:
                self.core.on_message(m, self.now())

    def heartbeat(self, mode: int | None = None) -> None:
        if mode is not None:
            self.mode = mode
        self.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, ARMED,
                                self.mode, mavlink.MAV_STATE_ACTIVE)
        self.deliver()

    def state(self, advance: bool = True) -> None:
        ms = int(round(self.t_s * 1000))
        self.mav.local_position_ned_send(ms, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0)
        self.mav.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.deliver()
        self.core.tick(self.now())
        if advance:
            self.t_s += self.core.ts

    def fly(self, periods: int) -> None:
        for _ in range(periods):
            self.state()
            if int(round(self.t_s / self.core.ts)) % 50 == 0:
                self.heartbeat()


def setpoints(msgs) -> list:
    return [m for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]


def mode_requests(msgs) -> list:
    return [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_DO_SET_MODE]


@pytest.fixture(scope="module")
def scfg():
    """The service preset, holding the engage point (a vehicle that stays where it is is then
    on its path)."""
    return load_service_config(None, {"mission": {"kind": "hover"}})


@pytest.fixture(scope="module")
def attitude():
    return load_config("attitude")


@pytest.fixture
def engaged(scfg, attitude):
    """A core engaged by the pilot's switch to OFFBOARD after a second of priming."""
    out = MemoryOutbox()
    core = FlightCore(scfg, attitude, out)
    v = Vehicle(core)
    v.heartbeat()
    v.fly(60)  # priming: neutral setpoints, the mode not asked for (auto_engage off)
    assert core.phase == "priming"
    msgs = out.messages()
    assert len(setpoints(msgs)) >= 55 and not mode_requests(msgs)
    v.heartbeat(OFFBOARD)
    v.fly(50)
    assert core.phase == "engaged"
    return core, v, out


def test_engaged_it_answers_every_state_with_a_finite_setpoint_near_hover(engaged):
    core, v, out = engaged
    out.messages()
    v.fly(100)
    sps = setpoints(out.messages())
    assert len(sps) == 100
    hover = core.bridge.hover_norm
    for m in sps:
        assert all(math.isfinite(c) for c in (*m.q, m.thrust, m.body_roll_rate))
        assert abs(m.thrust - hover) < 0.05
    # the ledger: every setpoint counted once, with its latency; the RM_FS and internals went too
    s = core.summary()
    assert s["phase"] == "engaged" and s["engaged_setpoints"] >= 100
    assert s["loop_latency_us"]["n"] >= s["engaged_setpoints"]
    assert core.internals.last_npe < 0.05


def test_a_short_gap_is_flown_on_the_plan_and_a_long_one_stops_and_asks_for_the_hold(engaged):
    core, v, out = engaged
    out.messages()
    # no state for 3 periods (within the stale window): the plan's next inputs go out
    t_last = v.now()
    for k in range(1, 4):
        v.offset += core.ts
        core.tick(max(v.now(), t_last + (k + 0.6) * core.ts))
    assert core.phase == "engaged"
    coasted = setpoints(out.messages())
    assert 1 <= len(coasted) <= 3 and core.counters["coasted"] == len(coasted)
    v.t_s += 3 * core.ts
    v.fly(10)  # the states again: control resumes, the mission's time kept
    assert core.phase == "engaged" and len(setpoints(out.messages())) == 10
    # a sustained outage: past the stale window the stream stops, the hold is asked for
    for _ in range(40):
        v.offset += core.ts
        core.tick(v.now())
    assert core.phase == "stale_state"
    msgs = out.messages()
    req = mode_requests(msgs)
    hold = modes.HOLD[modes.PX4]
    assert req and (req[0].param2, req[0].param3) == (hold.main, hold.sub)
    n_sp = len(setpoints(msgs))
    assert n_sp <= core.scfg.state.stale_periods  # the coasting ends with the window
    # states again while the autopilot is still in OFFBOARD: silence (rule 1), however good
    v.fly(50)
    assert core.phase == "stale_state" and not setpoints(out.messages())


def test_the_pilots_switch_away_stops_the_stream_at_once(engaged):
    core, v, out = engaged
    out.messages()
    v.heartbeat(POSCTL)
    assert core.phase == "pilot_override"
    v.fly(50)  # within override_holdoff_s (2 s): silence
    assert not setpoints(out.messages())
    assert core.ctrl.plan is None


def test_a_reboot_restarts_the_state_input_and_disengages(engaged):
    core, v, out = engaged
    v.t_s = 0.5  # the autopilot's clock from the start: it rebooted
    for _ in range(30):
        v.state()
    assert core.counters["reboots"] >= 1
    assert core.phase != "engaged"


def test_a_step_that_keeps_failing_sends_nothing_and_disengages(engaged):
    core, v, out = engaged
    out.messages()

    def broken(*a, **k):
        raise FloatingPointError("solver blew up")

    core.ctrl.step = broken
    v.fly(5)
    msgs = out.messages()
    assert not setpoints(msgs)
    assert core.counters["step_errors"] >= core.scfg.engage.max_consecutive_errors
    assert core.phase == "stale_state"
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any("step error FloatingPointError" in t for t in texts)


def test_forged_junk_never_reaches_the_controller(engaged):
    """A state the vehicle cannot have become (a 50 m jump) or a non-finite one: rejected by
    the state input, the step not run on it, the vehicle flown on the plan meanwhile."""
    core, v, out = engaged
    out.messages()
    k0 = core.ctrl.k
    ms = int(round(v.t_s * 1000))
    for z in (-52.0, float("nan")):
        v.mav.local_position_ned_send(ms, 0.0, 0.0, z, 0.0, 0.0, 0.0)
        v.mav.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        v.deliver()
        ms += 20
    assert core.ctrl.k == k0
    assert core.state.counters["implausible"] + core.state.counters["gated"] >= 2
    v.t_s += 2 * core.ts
    v.fly(5)
    assert core.phase == "engaged" and len(setpoints(out.messages())) == 5


def test_the_stop_says_so_and_ends_the_stream(engaged):
    core, v, out = engaged
    out.messages()
    core.stop(v.now())
    msgs = out.messages()
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert hb and hb[-1].system_status == mavlink.MAV_STATE_POWEROFF
    assert core.phase == "stopped"
    v.fly(5)
    assert not setpoints(out.messages())
    assert np.isfinite(core.summary()["engaged_s"])


def test_the_hold_goes_ahead_of_unanswered_commands_and_cancels_the_engage_request():
    """The failsafe's hold must not wait behind commands the autopilot does not answer (each
    resent command_retries times a command_timeout_s apart), nor be followed by our own
    request for the offboard mode sent again."""
    from roam_mav.service.commands import CommandQueue

    out = MemoryOutbox()
    offboard, hold = modes.ENGAGE[modes.PX4], modes.HOLD[modes.PX4]
    q = CommandQueue(out, (1, 1), timeout_s=1.0, retries=6)
    q.push(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (32, 2e4), "interval")
    q.push(mavlink.MAV_CMD_DO_SET_MODE, offboard.set_mode_params(), "set mode OFFBOARD")
    q.tick(0.0)
    q.tick(1.0)  # the interval resent: no answer
    q.push(mavlink.MAV_CMD_DO_SET_MODE, hold.set_mode_params(), "set mode hold (failsafe)", urgent=True)
    q.cancel("set mode OFFBOARD")
    q.tick(1.005)
    sent = [(m.command, m.confirmation) for m in out.messages(new_only=False)]
    assert sent == [(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0), (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 1),
                    (mavlink.MAV_CMD_DO_SET_MODE, 0)]
    assert out.messages(new_only=False)[-1].param2 == hold.main
    ack = mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)
    q.on_ack(ack, 1.1)  # the hold accepted: the interval resumes, its attempts kept
    assert q.results["set mode hold (failsafe)"] == mavlink.MAV_RESULT_ACCEPTED
    m = out.messages()[-1]
    assert (m.command, m.confirmation) == (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 2)
    assert not q.pending("set mode OFFBOARD")



def test_a_sustained_stream_of_junk_between_good_states_never_reaches_the_controller(engaged):
    """Four seconds in which every other period's state is forged (a 50 m jump, a NaN, a roll
    of 3 rad, in turn) and a junk twin comes beside each good state: the controller steps on
    the good states only, each answered with one finite setpoint near hover, and the vehicle
    stays engaged on its path."""
    core, v, out = engaged
    out.messages()
    k0 = core.ctrl.k
    bad = [(-52.0, 0.0), (float("nan"), 0.0), (-2.0, 3.0)]
    for n in range(200):
        ms = int(round(v.t_s * 1000))
        if n % 2:
            z, roll = bad[(n // 2) % 3]
            v.mav.local_position_ned_send(ms, 0.0, 0.0, z, 0.0, 0.0, 0.0)
            v.mav.attitude_send(ms, roll, 0.0, 0.0, 0.0, 0.0, 0.0)
            v.deliver()
            core.tick(v.now())
            v.t_s += core.ts
        else:
            v.state(advance=False)
            v.mav.local_position_ned_send(ms + 5, 0.0, 0.0, -52.0, 0.0, 0.0, 0.0)  # its twin
            v.mav.attitude_send(ms + 5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            v.deliver()
            v.t_s += core.ts
    sps = setpoints(out.messages())
    assert core.phase == "engaged"
    assert core.ctrl.k - k0 == 100 and len(sps) == 100
    hover = core.bridge.hover_norm
    assert all(math.isfinite(m.thrust) and abs(m.thrust - hover) < 0.05 for m in sps)
    assert core.state.counters["implausible"] + core.state.counters["gated"] >= 100
    assert core.internals.last_npe < 0.05


def test_with_no_echo_and_no_timesync_answer_the_configured_delay_is_compensated(engaged):
    """An autopilot that answers neither ATTITUDE_TARGET echoes nor TIMESYNC, for seconds on
    end: the step compensates delay.fixed_s, never an estimate from nothing."""
    core, v, out = engaged
    v.fly(100)
    sent = [m for m in out.messages(new_only=False) if m.get_type() == "TIMESYNC"]
    assert sent and core.rtt.rtt_s is None and core.delay.loop_s is None
    assert core.delay_s() == core.scfg.delay.fixed_s == core.delay_compensated_s
