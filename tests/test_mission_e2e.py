"""mission.kind = "autopilot" end to end (issue 13, deliverable 3).

Must hold: a mission of 5 waypoints uploaded to roam-sitl (lockstep) by a ground-station process
(this test, pymavlink's mission protocol: tests/mission_gcs.py) is read by roam-mav run and flown
over UDP, with a MISSION_ITEM_REACHED for each seq 0..4 in order (seen by the ground station,
forwarded by the SITL from the service's component, and in the service's tlog), the final
position within the acceptance radius (tests/mission_flights.py).

Failure paths, the service's own loop against a scripted autopilot over real UDP
(test_service_link.Peer) whose mission side is the SITL's store (sitl/mission.py): an autopilot
that never answers, an empty mission, a non-waypoint item: each said in a STATUSTEXT, and the
service never streams (so never engages) while the vehicle is armed with a fresh state; a
mission uploaded later is read at the next re-read and the service streams."""

from __future__ import annotations

import time

import pytest
from mission_flights import MISSION_NED, RADIUS_M, fly_mission
from mission_gcs import ML, waypoint_items
from test_service_link import Peer, connect

from sitl.mission import MissionStore


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_5_waypoint_mission_uploaded_by_a_gcs_is_read_and_flown_end_to_end(tmp_path, autopilot):
    """PX4: seqs 0..4, OFFBOARD. ArduPilot (the SITL's Copter face, GUIDED_NOGPS): the ground
    station puts home at seq 0, as it does for ArduPilot; the service flies seqs 1..5."""
    r = fly_mission(tmp_path, autopilot=autopilot)
    print(f"{autopilot}: reached (seq, s after the engagement): {r['reached_s']}; final error "
          f"{r['final_error_m']:.3f} m; thrust-limit run {r['max_thrust_run_s']:.2f} s")
    n = len(MISSION_NED)
    seqs = list(range(n)) if autopilot == "px4" else list(range(1, n + 1))
    assert r["gcs_reached"] == [(k, 191) for k in seqs], r["gcs_reached"]
    assert [s for s, _t in r["reached_s"]] == seqs
    times = [t for _s, t in r["reached_s"]]
    assert times == sorted(times) and times[0] > 0
    assert times[3] - times[2] > 1.0 + 1.5     # item 3 starts after item 2's 1 s hold (+ a 3 m leg)
    assert r["final_error_m"] < RADIUS_M and r["final_error_tlog_m"] < RADIUS_M
    assert r["still_offboard"] and r["rc"] == 0
    done = f"roam-mav: mission done: holding at item {seqs[-1]}"
    assert "roam-mav: mission: 5 waypoints read" in r["texts"]
    assert done in r["texts"] and done in r["gcs_texts"]   # forwarded to the ground station
    assert r["max_thrust_run_s"] <= 0.1


class MissionPeer(Peer):
    """The scripted autopilot with the SITL's mission store (None: it never answers)."""

    def __init__(self, port, store: MissionStore | None):
        super().__init__(port)
        self.store = store

    def pump(self, timeout=0.0):
        n0 = len(self.msgs)
        super().pump(timeout)
        for m in self.msgs[n0:]:
            if self.store is not None and m.get_type().startswith("MISSION_"):
                for reply in self.store.handle(0, m, time.monotonic()):
                    self.mav.send(reply)

    def requests(self, kind="MISSION_REQUEST_LIST"):
        return [m for m in self.msgs if m.get_type() == kind]


def fly_armed(peer: MissionPeer, seconds: float) -> None:
    """Heartbeats at 5 Hz and states at 50 Hz (wall time), armed in POSCTL."""
    t_end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < t_end:
        if k % 10 == 0:
            peer.heartbeat()
        peer.state()
        peer.pump(0.02)
        k += 1


def mission_service(running, **autopilot):
    ap = {"list_timeout_s": 0.2, "item_timeout_s": 0.1, "retries": 2, "reload_s": 0.0, **autopilot}
    return running(overrides={"mission": {"kind": "autopilot", "autopilot": ap},
                              "engage": {"auto_engage": True, "min_altitude_m": 0.0}})


def test_an_autopilot_that_never_answers_the_read_times_out_and_nothing_engages(running):
    r = mission_service(running)
    peer = MissionPeer(r.port, None)
    r.peers.append(peer)
    connect(peer, r.svc)
    fly_armed(peer, 1.5)
    assert len(peer.requests()) == 3                   # the request and 2 retries, 0.2 s apart
    texts = peer.texts()
    assert "roam-mav: mission read timeout: no MISSION_COUNT" in texts, texts
    assert "roam-mav: no mission: not engaging" in texts
    assert peer.setpoints() == [] and r.svc.phase == "idle"   # armed, fresh states: no stream
    assert not any(c.command == ML.MAV_CMD_DO_SET_MODE for c in peer.commands)
    assert r.svc.summary()["mission"]["read_failures"] == 1


def test_an_empty_mission_then_one_uploaded_later(running):
    store = MissionStore()
    r = mission_service(running, reload_s=0.5)
    peer = MissionPeer(r.port, store)
    r.peers.append(peer)
    connect(peer, r.svc)
    fly_armed(peer, 1.0)
    assert "roam-mav: mission empty" in peer.texts(), peer.texts()
    assert peer.setpoints() == []
    # a ground station uploads a mission (straight into the store): the next read takes it
    items = waypoint_items([(0.0, 0.0, -2.0), (1.0, 0.0, -2.0)], frame=ML.MAV_FRAME_LOCAL_NED)
    gcs = ML.MAVLink(None, 255, 190)

    def wire(m, mav):
        return ML.MAVLink(None).decode(bytearray(m.pack(mav)))

    replies = store.handle(1, wire(ML.MAVLink_mission_count_message(1, 1, 2, 0), gcs), 0.0)
    for it in items:
        replies = store.handle(1, wire(it, gcs), 0.0)
    assert replies[0].type == ML.MAV_MISSION_ACCEPTED
    fly_armed(peer, 2.0)
    assert "roam-mav: mission: 2 waypoints read" in peer.texts(), peer.texts()
    assert len(peer.setpoints()) > 20                 # priming: the stream OFFBOARD needs
    assert any(c.command == ML.MAV_CMD_DO_SET_MODE for c in peer.commands)   # auto_engage asks


def test_a_mission_with_a_non_waypoint_item_is_refused_naming_it(running):
    store = MissionStore()
    items = (waypoint_items([(0.0, 0.0, -2.0), (1.0, 0.0, -2.0)], frame=ML.MAV_FRAME_LOCAL_NED)
             + waypoint_items([(0.0, 0.0, 0.0)], frame=ML.MAV_FRAME_LOCAL_NED,
                              command=ML.MAV_CMD_NAV_LAND))
    items[2].seq = 2
    gcs = ML.MAVLink(None, 255, 190)

    def wire(m, mav):
        return ML.MAVLink(None).decode(bytearray(m.pack(mav)))

    store.handle(1, wire(ML.MAVLink_mission_count_message(1, 1, 3, 0), gcs), 0.0)
    for it in items:
        store.handle(1, wire(it, gcs), 0.0)
    assert len(store.items) == 3
    r = mission_service(running)
    peer = MissionPeer(r.port, store)
    r.peers.append(peer)
    connect(peer, r.svc)
    fly_armed(peer, 1.0)
    assert "roam-mav: mission item 2 command 21 unsupported" in peer.texts(), peer.texts()
    assert peer.setpoints() == [] and r.svc.summary()["mission"]["block"] == (
        "no mission: mission item 2 command 21 unsupported")
    acks = peer.requests("MISSION_ACK")
    assert acks and acks[-1].type == ML.MAV_MISSION_ACCEPTED   # the read itself went well
