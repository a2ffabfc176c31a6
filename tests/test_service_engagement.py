"""The engagement state machine alone (roam_mav.service.engagement): events in, decisions out,
no sockets. One test per rule and transition."""

from __future__ import annotations

import pytest

from roam_mav.service.config import EngageConfig
from roam_mav.service.engagement import CONTROL, NEUTRAL, NOTHING, Engagement, Phase

TS = 0.02
STALE = 5 * TS


def make(**kw):
    return Engagement(EngageConfig(**kw), STALE, 3.0)


class Clock:
    """Wall and vehicle time moving together, one control period per state."""

    def __init__(self, e: Engagement):
        self.e = e
        self.now = 100.0
        self.t_s = 10.0

    def states(self, n: int, speed=0.0, alt=2.0):
        out = []
        for _ in range(n):
            self.now += TS
            self.t_s += TS
            out.append(self.e.on_state(self.now, self.t_s, speed, alt))
            self.e.on_tick(self.now)
        return out

    def silence(self, seconds: float):
        end = self.now + seconds
        while self.now < end:
            self.now += 0.005
            self.e.on_tick(self.now)

    def hb(self, armed=True, in_mode=False, mode="POSCTL"):
        self.e.on_heartbeat(self.now, armed, in_mode, mode)


def primed(**kw):
    e = make(**kw)
    c = Clock(e)
    c.hb()
    assert c.states(1) == [NEUTRAL]
    assert e.phase == Phase.PRIMING
    return e, c


def engaged(**kw):
    e, c = primed(**kw)
    c.states(10)
    c.hb(in_mode=True, mode="OFFBOARD")
    assert c.states(1) == [CONTROL]
    assert e.phase == Phase.ENGAGED and e.engage_kind == "start"
    return e, c


def test_idle_until_autopilot_armed_and_fresh():
    e = make()
    c = Clock(e)
    assert c.states(3) == [NOTHING] * 3       # no heartbeat yet
    c.hb(armed=False)
    assert c.states(3) == [NOTHING] * 3       # disarmed
    c.hb(armed=True)
    assert c.states(1) == [NEUTRAL] and e.phase == Phase.PRIMING


def test_pilot_engage_flies_the_mission_from_its_start():
    e, c = engaged()
    assert c.states(5) == [CONTROL] * 5
    assert e.mission_t == pytest.approx(5 * TS)


def test_override_stops_at_once_and_blocks_auto_reengage():
    e, c = engaged(auto_engage=True, override_holdoff_s=0.5)
    c.hb(in_mode=False, mode="POSCTL")
    assert e.phase == Phase.OVERRIDE
    assert c.states(3) == [NOTHING] * 3
    c.silence(0.6)
    c.states(100)
    assert e.phase == Phase.PRIMING and "set_mode" not in e.requests


def test_gap_inside_the_stale_window_keeps_mission_time():
    e, c = engaged()
    c.states(10)
    t_before = e.mission_t
    c.now += 3 * TS   # three states lost
    c.t_s += 3 * TS
    assert c.states(1) == [CONTROL] and e.phase == Phase.ENGAGED
    assert e.mission_t == pytest.approx(t_before + 4 * TS)


def test_outage_stops_the_stream_and_never_streams_neutral_in_the_mode():
    """Defect 1: after an outage the autopilot is still in OFFBOARD: nothing is sent (its
    failsafe must act), however good the states are again."""
    e, c = engaged()
    c.silence(2 * STALE)
    assert e.phase == Phase.STALE
    assert "hold" in e.requests                # the autopilot's hold, asked for at once
    assert c.states(200) == [NOTHING] * 200    # 4 s of fresh states, still in the mode
    assert e.phase == Phase.STALE
    c.hb(in_mode=False, mode="AUTO.LOITER")  # the autopilot's failsafe acted
    out = c.states(20)
    assert e.phase == Phase.PRIMING and out[-1] == NEUTRAL


@pytest.mark.parametrize("after, kind", [("continue", "continue"), ("restart", "restart")])
def test_reengage_after_an_outage_continues_or_restarts(after, kind):
    e, c = engaged(after_outage=after)
    c.states(50)
    t_flown = e.mission_t
    c.silence(2 * STALE)
    c.hb(in_mode=False, mode="AUTO.LOITER")
    c.states(20)
    c.hb(in_mode=True, mode="OFFBOARD")       # the pilot engages again
    assert c.states(1) == [CONTROL]
    assert e.engage_kind == kind
    assert e.mission_t == pytest.approx(t_flown if kind == "continue" else 0.0)
    assert ("continues" if kind == "continue" else "restarts") in e.transitions[-1].why


def test_auto_reengage_waits_for_the_holdoff():
    e, c = engaged(auto_engage=True, reengage_holdoff_s=1.0, prime_s=0.1)
    c.silence(2 * STALE)
    c.hb(in_mode=False, mode="AUTO.LOITER")
    e.requests.clear()
    c.states(20)                              # 0.4 s: primed, but inside the hold-off
    assert e.phase == Phase.PRIMING and "set_mode" not in e.requests
    c.states(60)
    assert "set_mode" in e.requests


def test_autopilot_alive_on_any_message_not_only_heartbeats():
    """Defect 7: two lost HEARTBEATs while state flows at 50 Hz do not disengage."""
    e, c = engaged()
    c.states(250)                             # 5 s of states, no heartbeat
    assert e.phase == Phase.ENGAGED


def test_disarm_and_reboot_go_idle_and_the_next_flight_starts_over():
    e, c = engaged(after_outage="continue")
    c.states(20)
    c.hb(armed=False, in_mode=True, mode="OFFBOARD")
    assert e.phase == Phase.IDLE
    c.hb(armed=True)
    c.states(5)
    c.hb(armed=True, in_mode=True, mode="OFFBOARD")
    c.states(1)
    assert e.engage_kind == "start" and e.mission_t == 0.0
    e.on_reboot(c.now, "test")
    assert e.phase == Phase.IDLE and not e.flown_mission


def test_faults_stop_the_stream():
    e, c = engaged()
    e.fault(c.now, "loop delay 400 ms > 300 ms")
    assert e.phase == Phase.STALE and c.states(3) == [NOTHING] * 3


def test_silent_on_stale_asks_for_nothing():
    e, c = engaged(on_stale="silent")
    c.silence(2 * STALE)
    assert e.phase == Phase.STALE and "hold" not in e.requests


def test_an_accepted_mode_request_engages_before_the_heartbeat():
    e, c = primed(auto_engage=True, prime_s=0.1)
    c.states(20)
    assert "set_mode" in e.requests
    e.on_mode_granted(c.now)
    assert c.states(1) == [CONTROL] and e.phase == Phase.ENGAGED


def test_a_block_keeps_it_silent_and_stops_an_engaged_stream_at_once():
    """Rule 4 (ArduPilot: GUID_OPTIONS without bit 3): no priming, no engage on the pilot's
    switch; a block while engaged stops the stream and asks for the hold."""
    e = make(auto_engage=True)
    e.blocked = "GUID_OPTIONS 0 lacks bit 3 (8): thrust would be a climb rate"
    c = Clock(e)
    c.hb()
    assert c.states(20) == [NOTHING] * 20 and e.phase == Phase.IDLE and not e.requests
    c.hb(in_mode=True, mode="GUIDED_NOGPS")               # the pilot switches: still nothing
    assert c.states(5) == [NOTHING] * 5 and e.phase == Phase.IDLE
    e, c = engaged()
    e.block(c.now, "GUID_OPTIONS not answered")
    assert e.phase == Phase.IDLE and e.requests == ["hold"]
    assert "GUID_OPTIONS not answered" in e.transitions[-1].why
    assert c.states(3) == [NOTHING] * 3
    e.block(c.now, None)                                  # lifted: primes again once out of the mode
    c.hb(in_mode=False, mode="BRAKE")
    assert c.states(1) == [NEUTRAL] and e.phase == Phase.PRIMING
