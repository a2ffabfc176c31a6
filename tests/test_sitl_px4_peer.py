"""roam-sitl as a PX4 peer (issue 13, deliverable 6), a real process over real UDP (lockstep):
a refused OFFBOARD switch answered TEMPORARILY_REJECTED, NAV_TAKEOFF while armed raised to
MIS_TAKEOFF_ALT, GPS_RAW_INT / VFR_HUD / GLOBAL_POSITION_INT / GPS_GLOBAL_ORIGIN /
HOME_POSITION consistent with the local position (roam_mav.frames), the mission protocol
(upload, download, clear, a stalled upload cancelled), and a companion's STATUSTEXT and
mission progress forwarded to the ground station's link. Without sockets: the store
(sitl/mission.py) and the service's downloader plugged together in tests/test_mission.py."""

from __future__ import annotations

import math
import time

import pytest
from mission_gcs import ORIGIN, download, upload, waypoint_items
from pymavlink import mavutil
from test_sitl_protocol import ACCEPTED, TEMPORARILY_REJECTED, stream

from roam_mav.frames import global_to_ned
from roam_mav.harness.sitlproc import Client

ML = mavutil.mavlink


@pytest.fixture
def start(sitl_start):
    return sitl_start  # tests/conftest.py


def test_offboard_refused_temporarily_and_takeoff_raised_to_the_minimum(start):
    c, _p = start()
    a = c.command(176, 1, 6)
    assert a.result == TEMPORARILY_REJECTED           # PX4's commander: no setpoint stream yet
    assert any("Offboard" in t for t in c.texts)
    assert c.command(400, 1).result == ACCEPTED
    # armed: a takeoff to 0.5 m above home is raised to MIS_TAKEOFF_ALT (2.5 m), and said so
    assert c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, ORIGIN[2] + 0.5).result == ACCEPTED
    c.wait(lambda: any("minimum takeoff altitude: 2.50" in t for t in c.texts), 3, "the text")
    stream(c, 300)
    assert c.last["LOCAL_POSITION_NED"].z == pytest.approx(-2.5, abs=0.15)
    assert c.last["HEARTBEAT"].custom_mode == (4 << 16) | (3 << 24)  # takeoff done: Hold


def test_global_telemetry_agrees_with_the_local_position(start):
    c, _p = start("--set", "autopilot.takeoff_alt_m=3.0")
    assert c.command(400, 1).result == ACCEPTED
    assert c.command(512, 49).result == ACCEPTED      # GPS_GLOBAL_ORIGIN on request
    stream(c, 250)                                    # 5 s: up to 3 m
    for name in ("GPS_RAW_INT", "VFR_HUD", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
        assert name in c.last, name
    o = c.last["GPS_GLOBAL_ORIGIN"]
    assert (o.latitude, o.longitude, o.altitude) == (473977420, 85455940, 488000)
    h = c.last["HOME_POSITION"]
    assert (h.latitude, h.longitude, h.altitude, h.x, h.y, h.z) == (473977420, 85455940, 488000, 0, 0, 0)
    lpn, gpi, raw, hud = (c.last[k] for k in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                                               "GPS_RAW_INT", "VFR_HUD"))
    n, e, d = global_to_ned(gpi.lat * 1e-7, gpi.lon * 1e-7, gpi.alt * 1e-3, ORIGIN)
    assert abs(n - lpn.x) < 0.05 and abs(e - lpn.y) < 0.05 and abs(d - lpn.z) < 0.05
    assert gpi.relative_alt == pytest.approx(-lpn.z * 1000, abs=50)
    assert raw.fix_type == 3 and raw.satellites_visible == 12
    assert raw.alt == pytest.approx(gpi.alt, abs=50) and abs(raw.lat - gpi.lat) < 20
    assert hud.alt == pytest.approx(488.0 - lpn.z, abs=0.05) and 0 < hud.throttle < 100
    # rates: about 5 Hz GPS_RAW_INT and 4 Hz VFR_HUD of sim time
    c.record = True
    stream(c, 100)                                    # 2 s
    kinds = [t for t, _m in c.log]
    assert 8 <= kinds.count("GPS_RAW_INT") <= 12 and 6 <= kinds.count("VFR_HUD") <= 10


def test_mission_upload_download_and_clear_over_udp(start):
    c, _p = start()
    items = waypoint_items([(ORIGIN[0] + 1e-5 * k, ORIGIN[1], 5.0) for k in range(5)],
                           frame=ML.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    assert upload(c, items) == ML.MAV_MISSION_ACCEPTED
    got = download(c)
    assert [(m.seq, m.x, m.y, m.z, m.command, m.frame) for m in got] == [
        (k, it.x, it.y, it.z, it.command, it.frame) for k, it in enumerate(items)]
    # the float form (MISSION_REQUEST): degrees
    c.mav.mission_request_send(1, 1, 3, 0)
    m = c.wait(lambda: c.last.get("MISSION_ITEM"), 3, "MISSION_ITEM")
    assert m.x == pytest.approx(ORIGIN[0] + 3e-5, abs=4e-6)   # a float32: ~0.4 m (why _INT exists)
    n_ack = c.counts["MISSION_ACK"]
    c.mav.mission_clear_all_send(1, 1, 0)
    c.wait(lambda: c.counts["MISSION_ACK"] > n_ack, 3, "the ACK")
    assert c.last["MISSION_ACK"].type == ML.MAV_MISSION_ACCEPTED
    assert download(c) == []
    # fence and rally lists are empty, not refused
    c.mav.mission_request_list_send(1, 1, ML.MAV_MISSION_TYPE_FENCE)
    m = c.wait(lambda: c.last.get("MISSION_COUNT") if c.last["MISSION_COUNT"].mission_type == 1 else None,
               3, "the fence's MISSION_COUNT")
    assert m.count == 0


def test_a_stalled_upload_is_asked_again_then_cancelled_and_the_mission_kept(start):
    c, _p = start()
    items = waypoint_items([(1.0, 0.0, -2.0)], frame=ML.MAV_FRAME_LOCAL_NED)
    assert upload(c, items) == ML.MAV_MISSION_ACCEPTED
    n_req = c.counts["MISSION_REQUEST_INT"]
    t0 = time.monotonic()
    c.mav.mission_count_send(1, 1, 3, 0)              # then never an item
    c.wait(lambda: c.last.get("MISSION_ACK") is not None
           and c.last["MISSION_ACK"].type == ML.MAV_MISSION_OPERATION_CANCELLED, 5, "the cancel")
    waited = time.monotonic() - t0
    assert c.counts["MISSION_REQUEST_INT"] - n_req == 6   # the request and 5 retries
    assert 1.2 <= waited <= 3.0, waited                    # 6 x 250 ms
    assert len(download(c)) == 1                           # the stored mission kept


def test_a_companions_statustext_and_mission_progress_reach_the_ground_station(start):
    gcs = Client(255, 190)
    try:
        c, _p = start("--link", f"udpout:127.0.0.1:{gcs.port}")   # c: the companion's link
        gcs.wait(lambda: "HEARTBEAT" in gcs.last, 15, "the heartbeat on the GCS link")
        c.mav.statustext_send(6, b"roam-mav: hello")
        c.mav.mission_item_reached_send(3)
        c.mav.mission_current_send(4, 5, 2, 0)
        gcs.wait(lambda: "MISSION_CURRENT" in gcs.last and "MISSION_ITEM_REACHED" in gcs.last,
                 3, "the forwarded progress")
        assert gcs.last["MISSION_ITEM_REACHED"].seq == 3
        assert gcs.last["MISSION_ITEM_REACHED"].get_srcComponent() == 191
        assert gcs.last["MISSION_CURRENT"].seq == 4 and gcs.last["MISSION_CURRENT"].total == 5
        gcs.wait(lambda: "roam-mav: hello" in gcs.texts, 3, "the forwarded STATUSTEXT")
    finally:
        gcs.close()


@pytest.mark.parametrize("face", ["px4", "ardupilot"])
def test_timesync_requests_are_answered_with_ts1_echoed(start, face):
    """A TIMESYNC request (tc1 = 0) is answered at once with ts1 echoed and tc1 the vehicle's
    clock, as PX4's and ArduPilot's mavlink do: the service's round trip before an engagement
    (roam_mav.service.delay.RoundTrip); an answer sent to it (tc1 != 0) is not answered."""
    c, _p = start("--autopilot", face)
    c.mav.timesync_send(0, 123456789)
    c.wait(lambda: "TIMESYNC" in c.last, 3, "the TIMESYNC answer")
    a = c.last["TIMESYNC"]
    assert a.ts1 == 123456789 and a.tc1 > 0
    del c.last["TIMESYNC"]
    c.mav.timesync_send(5, 987654321)   # an answer, not a request
    time.sleep(0.3)
    assert "TIMESYNC" not in c.last
