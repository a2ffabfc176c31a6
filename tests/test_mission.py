"""The autopilot's mission without sockets (issue 13, deliverable 3): the global <-> local
conversion against closed forms, the protocol's two sides (sitl/mission.py, the autopilot's;
roam_mav/service/mission_client.py, the service's download) plugged together through real
pymavlink packing, with losses and silence, the items' conversion and refusals, and the
waypoint sequencing. Over UDP with real processes: tests/test_mission_e2e.py and
tests/test_sitl_px4_peer.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mission_gcs import ML, ORIGIN, waypoint_items

from roam_mav.frames import EARTH_RADIUS_M, global_to_ned, ned_to_global
from roam_mav.service.config import MissionAutopilotConfig
from roam_mav.service.mission_client import (
    AutopilotMission,
    Download,
    MissionRefused,
    Origin,
    to_waypoints,
)
from sitl.mission import MissionStore


def haversine_m(lat1, lon1, lat2, lon2, r=EARTH_RADIUS_M):
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * r * math.asin(math.sqrt(a))


def bearing(lat1, lon1, lat2, lon2):
    p1, p2, dl = math.radians(lat1), math.radians(lat2), math.radians(lon2 - lon1)
    return math.atan2(math.sin(dl) * math.cos(p2),
                      math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl))


# -- global <-> local ----------------------------------------------------------------------------

def test_global_to_ned_known_values():
    # 0.001 deg of latitude is R * 0.001 * pi / 180 = 111.19 m north; of longitude at 47.4 deg,
    # that times cos(lat) east (to 1 mm over 75 m: the projection's curvature is below that)
    n, e, d = global_to_ned(ORIGIN[0] + 0.001, ORIGIN[1], 500.0, ORIGIN)
    assert n == pytest.approx(EARTH_RADIUS_M * math.radians(0.001), abs=1e-6) and e == 0.0
    assert d == pytest.approx(-12.0)          # 12 m above the origin's altitude
    n, e, d = global_to_ned(ORIGIN[0], ORIGIN[1] + 0.001, 488.0, ORIGIN)
    assert e == pytest.approx(EARTH_RADIUS_M * math.radians(0.001) * math.cos(math.radians(ORIGIN[0])),
                              abs=1e-3)
    assert abs(n) < 1e-3 and d == 0.0
    assert global_to_ned(*ORIGIN, ORIGIN) == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("dlat,dlon", [(0.01, 0.02), (-0.3, 0.1), (0.05, -0.4), (1.0, 1.0)])
def test_the_projection_keeps_distance_and_bearing_from_the_origin(dlat, dlon):
    """Azimuthal equidistant (PX4's map_projection): the distance from the origin is the
    great-circle distance (haversine, an independent formula) and the direction its bearing."""
    lat, lon = ORIGIN[0] + dlat, ORIGIN[1] + dlon
    n, e, _ = global_to_ned(lat, lon, 0.0, ORIGIN)
    assert math.hypot(n, e) == pytest.approx(haversine_m(ORIGIN[0], ORIGIN[1], lat, lon), rel=1e-9)
    assert math.atan2(e, n) == pytest.approx(bearing(ORIGIN[0], ORIGIN[1], lat, lon), abs=1e-9)
    back = ned_to_global(n, e, -5.0, ORIGIN)
    assert back[0] == pytest.approx(lat, abs=1e-10) and back[1] == pytest.approx(lon, abs=1e-10)
    assert back[2] == pytest.approx(ORIGIN[2] + 5.0)


def test_the_sitl_and_the_service_convert_alike():
    """The SITL's GLOBAL_POSITION_INT and HOME_POSITION and the service's items use one pair of
    functions: a point sent by the SITL comes back to its local position."""
    for ned in [(3.0, -4.0, -2.0), (120.0, 80.0, -30.0), (-1500.0, 2500.0, -100.0)]:
        lat, lon, alt = ned_to_global(*ned, ORIGIN)
        lat_i, lon_i = round(lat * 1e7), round(lon * 1e7)   # the wire's 1e-7 degrees
        got = global_to_ned(lat_i * 1e-7, lon_i * 1e-7, alt, ORIGIN)
        assert np.allclose(got, ned, atol=0.01)              # 1e-7 deg is 1.1 cm


# -- the protocol, both sides, no sockets ---------------------------------------------------------

class Pipe:
    """Messages packed and parsed by pymavlink (MAVLink 2) between the service's download and
    the SITL's store; ``drop(kind, n)`` loses the first n of a type."""

    def __init__(self, store: MissionStore | None, drops=None):
        self.store = store
        self.gcs = ML.MAVLink(None, 1, 191)       # the service's ids
        self.ap = ML.MAVLink(None, 1, 1)
        self.drops = dict(drops or {})
        self.to_service: list = []
        self.sent: list = []

    def _wire(self, msg, mav):
        return ML.MAVLink(None).decode(bytearray(msg.pack(mav)))

    def send(self, msg):  # the service's send
        m = self._wire(msg, self.gcs)
        self.sent.append(m)
        if self.store is None:
            return  # an autopilot that never answers
        for r in self.store.handle(0, m, 0.0):
            t = r.get_type()
            if self.drops.get(t, 0) > 0:
                self.drops[t] -= 1
                continue
            self.to_service.append(self._wire(r, self.ap))


def store_with(items) -> MissionStore:
    st = MissionStore()
    up = ML.MAVLink(None, 255, 190)
    ap = ML.MAVLink(None, 1, 1)
    wire = lambda m, mav: ML.MAVLink(None).decode(bytearray(m.pack(mav)))  # noqa: E731
    replies = st.handle(1, wire(ML.MAVLink_mission_count_message(1, 1, len(items), 0), up), 0.0)
    while replies and replies[0].get_type() == "MISSION_REQUEST_INT":
        seq = wire(replies[0], ap).seq
        replies = st.handle(1, wire(items[seq], up), 0.0)
    assert replies[0].get_type() == "MISSION_ACK" and replies[0].type == ML.MAV_MISSION_ACCEPTED
    return st


def run_download(pipe: Pipe, d: Download, t_end: float = 20.0, dt: float = 0.01) -> float:
    """Step a fake clock; deliver what the store answered; the time the download ended."""
    now = 0.0
    d.start(now)
    while not d.done and now < t_end:
        while pipe.to_service:
            d.on_message(pipe.to_service.pop(0), now)
        now += dt
        d.tick(now)
    return now


def test_upload_into_the_store_then_download_gives_the_items_back():
    items = waypoint_items([(ORIGIN[0] + 1e-5 * k, ORIGIN[1] - 2e-5 * k, 3.0 + k) for k in range(5)])
    pipe = Pipe(store_with(items))
    d = Download((1, 1), pipe.send)
    run_download(pipe, d)
    assert d.done and d.error is None
    assert [(m.seq, m.x, m.y, m.z, m.param2) for m in d.items] == [
        (k, it.x, it.y, it.z, it.param2) for k, it in enumerate(items)]
    kinds = [m.get_type() for m in pipe.sent]
    assert kinds == ["MISSION_REQUEST_LIST"] + ["MISSION_REQUEST_INT"] * 5 + ["MISSION_ACK"]
    assert [m.seq for m in pipe.sent[1:6]] == [0, 1, 2, 3, 4]
    assert pipe.sent[-1].type == ML.MAV_MISSION_ACCEPTED


def test_lost_replies_are_asked_for_again():
    items = waypoint_items([(1.0, 2.0, -3.0)] * 3, frame=ML.MAV_FRAME_LOCAL_NED)
    pipe = Pipe(store_with(items), drops={"MISSION_COUNT": 2, "MISSION_ITEM_INT": 3})
    d = Download((1, 1), pipe.send)
    t = run_download(pipe, d)
    assert d.done and d.error is None and len(d.items) == 3
    # 2 lost counts cost 2 x 1.5 s, 3 lost items 3 x 0.25 s
    assert 3.0 + 0.75 <= t < 3.0 + 0.75 + 0.2, t



class LossyPipe(Pipe):
    """Sustained faults both ways: each message lost with probability ``loss``, and an
    answer that gets through sometimes twice, sometimes swapped with the next one."""

    def __init__(self, store, rng, loss):
        super().__init__(store)
        self.rng, self.loss = rng, loss

    def send(self, msg):
        if self.rng.random() < self.loss:
            return  # lost on its way to the autopilot
        m = self._wire(msg, self.gcs)
        self.sent.append(m)
        for r in self.store.handle(0, m, 0.0):
            if self.rng.random() < self.loss:
                continue
            w = self._wire(r, self.ap)
            self.to_service.append(w)
            if self.rng.random() < 0.1:
                self.to_service.append(w)  # duplicated
            if len(self.to_service) > 1 and self.rng.random() < 0.1:
                self.to_service[-1], self.to_service[-2] = self.to_service[-2], self.to_service[-1]


@pytest.mark.parametrize("loss", [0.2, 0.4])
def test_a_read_under_sustained_loss_duplicates_and_reordering_is_exact_or_fails_cleanly(loss):
    """Over 40 seeds: the read either gives back exactly the mission, or ends with its error
    (retries used up); never a wrong, short or reordered list."""
    items = waypoint_items([(ORIGIN[0] + 1e-5 * k, ORIGIN[1] - 2e-5 * k, 3.0 + k) for k in range(8)])
    want = [(k, it.x, it.y, it.z) for k, it in enumerate(items)]
    outcomes = {"exact": 0, "error": 0}
    for seed in range(40):
        pipe = LossyPipe(store_with(items), np.random.default_rng(seed), loss)
        d = Download((1, 1), pipe.send)
        run_download(pipe, d, t_end=60.0)
        assert d.done, seed
        if d.error is None:
            assert [(m.seq, m.x, m.y, m.z) for m in d.items] == want, seed
            outcomes["exact"] += 1
        else:
            assert d.error.startswith("mission read timeout"), (seed, d.error)
            outcomes["error"] += 1
    print(f"loss {loss}: {outcomes}")
    assert outcomes["exact"] >= 20  # retries carry most reads through


def test_an_autopilot_that_never_answers_times_the_read_out():
    pipe = Pipe(None)
    d = Download((1, 1), pipe.send)
    t = run_download(pipe, d)
    assert d.done and d.error == "mission read timeout: no MISSION_COUNT"
    assert len(pipe.sent) == 6 and {m.get_type() for m in pipe.sent} == {"MISSION_REQUEST_LIST"}
    assert 6 * 1.5 <= t < 6 * 1.5 + 0.1


def test_replies_to_another_component_are_not_this_reads():
    """A ground station reading the same mission: its MISSION_COUNT and items are not ours."""
    d = Download((1, 1), lambda m: None, own=(1, 191))
    d.start(0.0)
    assert not d.on_message(ML.MAVLink_mission_count_message(255, 190, 3, 0), 0.1)
    assert d.on_message(ML.MAVLink_mission_count_message(1, 191, 0, 0), 0.1)
    assert d.done and d.items == []
    d = Download((1, 1), lambda m: None)
    d.start(0.0)
    d.on_message(ML.MAVLink_mission_count_message(1, 191, 65535, 0), 0.1)
    assert d.done and d.error == "mission of 65535 items: over 1000"


def test_an_empty_mission_reads_as_empty_and_a_refusal_ends_the_read():
    pipe = Pipe(MissionStore())
    d = Download((1, 1), pipe.send)
    run_download(pipe, d)
    assert d.done and d.error is None and d.items == []
    d = Download((1, 1), lambda m: None)
    d.start(0.0)
    d.on_message(ML.MAVLink_mission_ack_message(1, 191, ML.MAV_MISSION_ERROR, 0), 0.1)
    assert d.done and "refused" in d.error


# -- items -> waypoints -------------------------------------------------------------------------

def origin_known(home=True) -> Origin:
    o = Origin(origin=ORIGIN)
    if home:
        o.home, o.home_local = ORIGIN, (0.0, 0.0, 0.0)
    return o


def test_items_in_each_frame_become_local_ned():
    lat, lon, alt = ned_to_global(10.0, -5.0, -7.0, ORIGIN)
    items = (waypoint_items([(lat, lon, alt)], frame=ML.MAV_FRAME_GLOBAL_INT, hold_s=2.0, radius_m=0.0,
                            yaw_deg=90.0)
             + waypoint_items([(lat, lon, 7.0)], frame=ML.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
             + waypoint_items([(1.25, -2.5, -3.0)], frame=ML.MAV_FRAME_LOCAL_NED)
             + waypoint_items([(1.25, -2.5, 3.0)], frame=ML.MAV_FRAME_LOCAL_ENU))
    for k, it in enumerate(items):
        it.seq = k
    # and one in the float form (MISSION_ITEM, degrees)
    items.append(ML.MAVLink_mission_item_message(1, 1, 4, ML.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1,
                                                 0, 0, 0, math.nan, lat, lon, 7.0, 0))
    wps = to_waypoints(items, origin_known(), 0.4, 1e4)
    np.testing.assert_allclose(wps[0].pos_ned, (10.0, -5.0, -7.0), atol=0.01)
    np.testing.assert_allclose(wps[1].pos_ned, (10.0, -5.0, -7.0), atol=0.01)
    np.testing.assert_allclose(wps[2].pos_ned, (1.25, -2.5, -3.0), atol=1e-9)
    np.testing.assert_allclose(wps[3].pos_ned, (-2.5, 1.25, -3.0), atol=1e-9)
    np.testing.assert_allclose(wps[4].pos_ned, (10.0, -5.0, -7.0), atol=0.5)   # float32 degrees
    assert wps[0].hold_s == 2.0 and wps[0].radius_m == 0.4 and wps[0].yaw_ned == pytest.approx(math.pi / 2)
    assert math.isnan(wps[1].yaw_ned) and wps[1].radius_m == 0.5


def test_home_position_alone_gives_the_origin():
    """Without GPS_GLOBAL_ORIGIN the origin is HOME_POSITION's global position less its local one."""
    home_ned = (4.0, -3.0, -1.0)
    o = Origin(home=ned_to_global(*home_ned, ORIGIN), home_local=home_ned)
    lat, lon, _ = ned_to_global(20.0, 10.0, 0.0, ORIGIN)
    # relative altitude 5 m above home (which is 1 m up): down -6 m
    (wp,) = to_waypoints(waypoint_items([(lat, lon, 5.0)]), o, 0.5, 1e4)
    np.testing.assert_allclose(wp.pos_ned, (20.0, 10.0, -6.0), atol=0.01)


@pytest.mark.parametrize("items,origin,text", [
    (waypoint_items([(1, 1, -2), (2, 2, -2)], frame=ML.MAV_FRAME_LOCAL_NED)[:1]
     + waypoint_items([(0, 0, 5)], frame=ML.MAV_FRAME_LOCAL_NED, command=ML.MAV_CMD_NAV_LAND),
     None, "mission item 0 command 21 unsupported"),
    (waypoint_items([(47.4, 8.5, 5)], frame=ML.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT), None,
     "mission item 0 frame 11 unsupported"),
    (waypoint_items([(47.4, 8.5, 5)]), Origin(), "no GPS_GLOBAL_ORIGIN or HOME_POSITION"),
    (waypoint_items([(47.4, 8.5, 5)]), Origin(origin=ORIGIN), "no HOME_POSITION: relative altitudes"),
    (waypoint_items([(1e5, 0, -2)], frame=ML.MAV_FRAME_LOCAL_NED), None, "beyond state.max_position_m"),
    ([], None, "mission empty"),
])
def test_missions_that_cannot_be_flown_are_refused_naming_the_item(items, origin, text):
    if len(items) > 1:
        items[1].seq = 1
        text = "mission item 1 command 21 unsupported"
    with pytest.raises(MissionRefused, match=text):
        to_waypoints(items, origin or origin_known(), 0.5, 1e4)


def test_ardupilot_seq_0_is_home_and_not_flown():
    items = waypoint_items([(0, 0, 0), (1, 0, -2)], frame=ML.MAV_FRAME_LOCAL_NED)
    wps = to_waypoints(items, Origin(), 0.5, 1e4, skip_home=True)
    assert [w.seq for w in wps] == [1]


# -- sequencing, no sockets ----------------------------------------------------------------------

def ready_mission(items, cfg=None) -> tuple[AutopilotMission, list]:
    sent = []
    pipe = Pipe(store_with(items))

    def send(msg):
        sent.append(msg)
        if msg.get_type().startswith("MISSION_REQUEST") or msg.get_type() == "MISSION_ACK":
            pipe.send(msg)

    apm = AutopilotMission(cfg or MissionAutopilotConfig(), (1, 1), send, 1e4)
    apm.origin = origin_known()
    apm.start(0.0)
    now = 0.0
    for _ in range(100):
        now += 0.01
        while pipe.to_service:
            apm.on_message(pipe.to_service.pop(0), now)
        apm.tick(now, engaged=False)
        if apm.block is None:
            break
    return apm, sent


def x_at(ned, yaw_enu=0.0):
    x = np.zeros(12)
    x[:3] = (ned[1], ned[0], -ned[2])
    x[11] = yaw_enu
    return x


def test_waypoints_are_reached_in_order_with_their_hold_and_reported():
    pts = [(1.0, 0.0, -2.0), (1.0, 1.0, -2.0), (0.0, 1.0, -2.0)]
    items = waypoint_items(pts, frame=ML.MAV_FRAME_LOCAL_NED, radius_m=0.2)
    items[1].param1 = 1.5      # hold 1.5 s at item 1
    apm, sent = ready_mission(items)
    assert apm.block is None and apm.texts[-1][0] == "roam-mav: mission: 3 waypoints read"
    src = apm.engage("start", x_at((0.0, 0.0, -2.0)), 0.0)
    np.testing.assert_allclose(src.center, (0.0, 1.0, 2.0))          # ENU of item 0
    assert apm.on_state(x_at((0.5, 0.0, -2.0)), 1.0, 1.0) is None      # 0.5 m off: not yet
    src = apm.on_state(x_at((0.9, 0.0, -2.0)), 1.1, 1.1)               # within 0.2 m
    np.testing.assert_allclose(src.center, (1.0, 1.0, 2.0))
    assert apm.on_state(x_at((1.0, 1.0, -2.0)), 2.0, 2.0) is None      # arrived: the hold starts
    assert apm.on_state(x_at((1.0, 1.0, -2.0)), 3.4, 3.4) is None      # 1.4 s < 1.5 s
    assert apm.on_state(x_at((1.1, 1.0, -2.0)), 3.5, 3.5) is not None  # held 1.5 s: next
    assert apm.on_state(x_at((0.0, 1.0, -2.05)), 4.0, 4.0) is None     # the last: done
    assert apm.complete and apm.reached == [0, 1, 2]
    reached = [m.seq for m in sent if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1, 2]
    cur = [m for m in sent if m.get_type() == "MISSION_CURRENT"]
    assert cur[-1].mission_state == ML.MISSION_STATE_COMPLETE and cur[-1].total == 3
    texts = [t for t, _s in apm.texts]
    assert texts[-1] == "roam-mav: mission done: holding at item 2"
    # it holds: no more sources, whatever the state
    assert apm.on_state(x_at((5.0, 5.0, -2.0)), 9.0, 9.0) is None


def test_a_waypoint_with_a_yaw_waits_for_the_yaw_and_nan_keeps_it():
    items = waypoint_items([(1.0, 0.0, -2.0), (2.0, 0.0, -2.0)], frame=ML.MAV_FRAME_LOCAL_NED)
    items[0].param4 = 90.0     # face east: ENU yaw 0
    apm, _ = ready_mission(items)
    src = apm.engage("start", x_at((0.0, 0.0, -2.0), yaw_enu=1.0), 0.0)
    assert src.yaw == pytest.approx(0.0)
    assert apm.on_state(x_at((1.0, 0.0, -2.0), yaw_enu=0.5), 1.0, 1.0) is None   # 29 deg off
    src = apm.on_state(x_at((1.0, 0.0, -2.0), yaw_enu=0.1), 2.0, 2.0)            # 6 deg: reached
    assert src.yaw == pytest.approx(0.0)        # item 1's NaN yaw keeps item 0's


def test_continue_keeps_the_item_and_restart_begins_again():
    items = waypoint_items([(1.0, 0.0, -2.0), (2.0, 0.0, -2.0)], frame=ML.MAV_FRAME_LOCAL_NED)
    apm, _ = ready_mission(items)
    apm.engage("start", x_at((0.0, 0.0, -2.0)), 0.0)
    apm.on_state(x_at((1.0, 0.0, -2.0)), 1.0, 1.0)
    assert apm.index == 1
    assert apm.engage("continue", x_at((1.5, 0.0, -2.0)), 2.0).center[0] == 0.0  # item 1: E 0
    assert apm.index == 1
    apm.engage("restart", x_at((1.5, 0.0, -2.0)), 3.0)
    assert apm.index == 0 and apm.reached == []


def test_a_reread_of_the_same_mission_keeps_its_progress_and_a_changed_one_starts_again():
    items = waypoint_items([(1.0, 0.0, -2.0), (2.0, 0.0, -2.0)], frame=ML.MAV_FRAME_LOCAL_NED)
    assert math.isnan(items[0].param4)                   # NaN yaws: NaN != NaN must not matter
    apm, _ = ready_mission(items)
    apm.engage("start", x_at((0.0, 0.0, -2.0)), 0.0)
    apm.on_state(x_at((1.0, 0.0, -2.0)), 1.0, 1.0)
    assert apm.index == 1
    apm.pending_items, apm.t_read_done = list(items), 2.0   # the re-read while not engaged
    apm._convert(2.0)
    assert apm.index == 1 and apm.reached == [0]
    items[1].x = 30000                                      # 3 m north now: a new mission
    apm.pending_items = list(items)
    apm._convert(3.0)
    assert apm.index == 0 and apm.reached == []


def test_no_mission_blocks_and_says_why_once():
    apm, _ = ready_mission([])
    assert apm.block == "no mission: mission empty"
    assert [t for t, _s in apm.texts] == ["roam-mav: mission empty", "roam-mav: no mission: not engaging"]
