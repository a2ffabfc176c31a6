"""Position targets (roam_mav/service/targets.py) without sockets: SET_POSITION_TARGET_LOCAL_NED
decoding (PX4's semantics), the stream through the fence and the governor, timeouts, jumps, the
safety clamps and what is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roam_mav.reference.governor import GovernedPath
from roam_mav.service.config import ReferenceConfig, load_service_config
from roam_mav.service.link import mavlink
from roam_mav.service.targets import ReferenceInput, Refused, TargetPath, decode

OWN = (1, 191)
AP = (1, 1)
SOURCES = [(255, None), (1, None)]
ALL = 0
IGN_ACC, IGN_VEL, IGN_POS = 64 | 128 | 256, 8 | 16 | 32, 1 | 2 | 4
YAW_RATE_IGN, YAW_IGN = 2048, 1024


def msg(pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), mask=IGN_ACC | YAW_RATE_IGN,
        frame=mavlink.MAV_FRAME_LOCAL_NED, yaw=0.0, yaw_rate=0.0, target=OWN, src=(255, 190)):
    """A SET_POSITION_TARGET_LOCAL_NED as it comes off the wire (packed and parsed back)."""
    tx = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    m = mavlink.MAVLink_set_position_target_local_ned_message(
        0, target[0], target[1], frame, mask, *pos, *vel, *acc, yaw, yaw_rate)
    buf = m.pack(tx)
    rx = mavlink.MAVLink(None)
    out = rx.parse_buffer(bytes(buf))
    assert out and out[0].get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    return out[0]


def dec(m, x=None):
    return decode(m, OWN, SOURCES, x if x is not None else np.zeros(12), 10.0, 1000.0, AP)


def test_local_ned_position_velocity_acceleration_and_yaw_in_enu():
    t = dec(msg((1.0, 2.0, -3.0), (0.1, 0.2, -0.3), (0.01, 0.02, 0.03), mask=YAW_RATE_IGN,
                yaw=0.0))
    np.testing.assert_allclose(t.pos, [2.0, 1.0, 3.0])
    np.testing.assert_allclose(t.vel, [0.2, 0.1, 0.3])
    np.testing.assert_allclose(t.acc, [0.02, 0.01, -0.03])
    assert t.yaw == pytest.approx(math.pi / 2)  # north in NED is +90 deg from east in ENU
    assert math.isnan(t.yaw_rate)


def test_per_axis_masks_as_px4_accepts_them():
    # north/east position, down velocity (an altitude-rate command)
    t = dec(msg((1.0, 2.0, 0.0), (0.0, 0.0, -0.5), mask=4 | 8 | 16 | IGN_ACC | YAW_IGN | YAW_RATE_IGN))
    np.testing.assert_allclose(t.pos[:2], [2.0, 1.0])
    assert math.isnan(t.pos[2]) and t.vel[2] == pytest.approx(0.5)
    assert np.isnan(t.vel[:2]).all()
    # velocity alone, acceleration alone, yaw rate
    t = dec(msg(vel=(1.0, 0, 0), mask=IGN_POS | IGN_ACC | YAW_IGN, yaw_rate=0.3))
    assert np.isnan(t.pos).all() and t.yaw_rate == pytest.approx(-0.3)
    dec(msg(acc=(0.0, 1.0, 0.0), mask=IGN_POS | IGN_VEL | YAW_IGN | YAW_RATE_IGN))
    # position + acceleration without velocity: refused (PX4 does not take it)
    with pytest.raises(Refused) as e:
        dec(msg(mask=IGN_VEL | YAW_RATE_IGN))
    assert e.value.kind == "unsupported"
    with pytest.raises(Refused) as e:
        dec(msg(mask=IGN_ACC | 512))  # force
    assert e.value.kind == "unsupported"
    with pytest.raises(Refused) as e:  # nothing but the yaw
        dec(msg(mask=IGN_POS | IGN_VEL | IGN_ACC | YAW_RATE_IGN))
    assert e.value.kind == "unsupported"


def test_body_frame_rotates_velocity_and_acceleration_by_the_attitude_and_drops_position():
    x = np.zeros(12)
    x[11] = math.pi / 2  # ENU yaw 90 deg: facing north
    t = dec(msg((5.0, 5.0, 5.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), mask=YAW_IGN | YAW_RATE_IGN,
                frame=mavlink.MAV_FRAME_BODY_NED), x)
    assert np.isnan(t.pos).all()
    np.testing.assert_allclose(t.vel, [0.0, 1.0, 0.0], atol=1e-12)   # forward = north
    np.testing.assert_allclose(t.acc, [1.0, 0.0, 0.0], atol=1e-12)   # right (FRD y) = east
    with pytest.raises(Refused) as e:  # a partial body vector cannot be rotated
        dec(msg(vel=(1.0, 0, 0), mask=IGN_POS | 16 | IGN_ACC | YAW_IGN | YAW_RATE_IGN,
                frame=mavlink.MAV_FRAME_BODY_NED), x)
    assert e.value.kind == "unsupported"


@pytest.mark.parametrize("frame", [0, 7, 9, 11, 12])
def test_other_frames_are_refused(frame):
    with pytest.raises(Refused) as e:
        dec(msg(frame=frame))
    assert e.value.kind == "frame"


@pytest.mark.parametrize("target, src, kind", [
    ((0, 0), (255, 190), "broadcast"), ((1, 0), (255, 190), "broadcast"),
    ((1, 1), (255, 190), "not_addressed"), ((2, 191), (255, 190), "not_addressed"),
    (OWN, (42, 190), "foreign_source"), (OWN, (1, 1), "foreign_source")])
def test_only_targets_addressed_to_us_from_the_sources_count(target, src, kind):
    with pytest.raises(Refused) as e:
        dec(msg(target=target, src=src))
    assert e.value.kind == kind


def test_own_system_planner_is_a_source():
    dec(msg(src=(1, 192)))


def test_non_finite_or_absurd_values_are_dropped_but_nan_in_ignored_fields_is_fine():
    with pytest.raises(Refused) as e:
        dec(msg((math.nan, 0, 0)))
    assert e.value.kind == "nonfinite"
    with pytest.raises(Refused) as e:
        dec(msg(vel=(0, math.inf, 0)))
    assert e.value.kind == "nonfinite"
    with pytest.raises(Refused) as e:
        dec(msg(mask=IGN_ACC | YAW_RATE_IGN, yaw=math.nan))
    assert e.value.kind == "nonfinite"
    with pytest.raises(Refused) as e:
        dec(msg((5000.0, 0, 0)))
    assert e.value.kind == "malformed"
    dec(msg(acc=(math.nan, math.nan, math.nan), yaw_rate=math.nan))


def test_target_path_extrapolates_the_feed_forward():
    t = dec(msg((0.0, 0.0, -2.0), (1.0, 0.0, 0.0), (0.2, 0.0, 0.0), mask=YAW_IGN | YAW_RATE_IGN))
    p = TargetPath(t, 3.0, np.zeros(3), np.zeros(3), 0.7)
    pos, vel, acc, yaw = p.eval(np.array([3.0, 3.5]))
    np.testing.assert_allclose(pos[1], [0.0, 0.5 + 0.1 * 0.25, 2.0])
    np.testing.assert_allclose(vel[1], [0.0, 1.1, 0.0])
    assert yaw[1] == pytest.approx(0.7)  # the yaw held


# -- the stream through the ReferenceInput -----------------------------------------------------

def make(**over) -> ReferenceInput:
    cfg = ReferenceConfig(input="stream", **over)
    return ReferenceInput(cfg, OWN, AP, 0.02, 1000.0)


def engaged(ri: ReferenceInput, x=None, t_s=100.0):
    x = np.zeros(12) if x is None else x
    x[2] = 2.0
    path = ri.engage(None, 0.0, x, x[:3].copy(), lambda ts: ts - t_s, t_s)
    return path, x


def test_hold_where_engaged_before_any_target_and_follow_the_stream():
    ri = make()
    x = np.zeros(12)
    x[3] = 1.0  # moving east at 1 m/s
    path, x = engaged(ri, x)
    assert isinstance(path, GovernedPath) and not ri.following
    pos, vel, _, _ = path.eval(np.array([0.0, 10.0]))
    np.testing.assert_allclose(vel[0], [1.0, 0, 0])                 # from the measured velocity
    np.testing.assert_allclose(pos[1], [0, 0, 2.0], atol=1e-3)      # back to where it engaged
    # a stream along north at 0.5 m/s, 10 Hz, starting where it is held
    for k in range(30):
        p_ned = (0.05 * k, 0.0, -2.0)
        new = ri.on_target(msg(p_ned, (0.5, 0, 0), mask=IGN_ACC | YAW_IGN | YAW_RATE_IGN), x,
                           100.0 + 0.1 * k)
        assert new is not None
        path = new
    assert ri.following and ri.counters["accepted"] == 30 and ri.counters["jumps"] == 0
    # between samples the reference goes on along the feed-forward (not held)
    p = path.source.eval(np.array([2.9, 3.3]))[0]
    assert p[1, 1] - p[0, 1] == pytest.approx(0.2)


def test_a_jump_restarts_the_governor_from_the_measured_state():
    ri = make()
    path, x = engaged(ri)
    x2 = x.copy()
    x2[0] = 0.3  # the vehicle is 0.3 m east of the governor's reference
    new = ri.on_target(msg((5.0, 0.0, -2.0)), x2, 101.0)
    assert ri.counters["jumps"] == 1
    np.testing.assert_allclose(new.eval(np.array([1.0]))[0][0], [0.3, 0.0, 2.0])
    # and a small change continues from the governor's state
    new2 = ri.on_target(msg((5.2, 0.0, -2.0)), x, 101.1)
    assert ri.counters["jumps"] == 1
    np.testing.assert_allclose(new2.state_at(1.1)[0], new.state_at(1.1)[0])


def test_the_stream_lost_is_a_smooth_stop_and_a_hold_at_the_last_target():
    ri = make(timeout_s=0.6)
    path, x = engaged(ri)
    for k in range(10):
        path = ri.on_target(msg((0.1 * k, 0.0, -2.0), (1.0, 0, 0), mask=IGN_ACC | YAW_IGN | YAW_RATE_IGN),
                            x, 100.0 + 0.1 * k) or path
    assert ri.on_tick(100.9 + 0.5) is None          # 0.5 s since the last: not yet
    hold = ri.on_tick(100.9 + 0.61)
    assert hold is not None and ri.counters["timeouts"] == 1 and not ri.following
    assert any("lost" in t for t, _ in ri.texts)
    t_sw = 1.51
    # continuous across the switch (no step in position or velocity)
    p0, v0, _, _ = path.state_at(t_sw)
    p1, v1, _, _ = hold.state_at(t_sw)
    np.testing.assert_allclose(p1, p0, atol=1e-9)
    np.testing.assert_allclose(v1, v0, atol=1e-9)
    end = hold.eval(np.array([t_sw + 10.0]))
    np.testing.assert_allclose(end[0][0], [0.0, 0.9, 2.0], atol=1e-3)  # the last target (ENU)
    assert np.linalg.norm(end[1][0]) < 1e-3
    assert ri.on_tick(105.0) is None                # once


def test_speed_and_fence_clamps_are_counted_and_said():
    ri = make(fence="box", fence_north_m=(-2.0, 2.0), fence_east_m=(-2.0, 2.0), fence_down_m=(-3.0, 1.0))
    path, x = engaged(ri)
    path = ri.on_target(msg((10.0, 0.0, -2.0), (9.0, 0, 0), mask=IGN_ACC | YAW_IGN | YAW_RATE_IGN),
                        x, 100.5)
    assert ri.counters["speed_clamped"] == 1 and ri.counters["fence_clamped"] == 1
    texts = " ".join(t for t, _ in ri.texts)
    assert "speed" in texts and "fence" in texts
    pos, vel, _, _ = path.eval(np.arange(0.5, 20.0, 0.02))
    assert pos[:, 1].max() <= 2.0 + 0.01                     # north stays inside
    assert np.linalg.norm(vel, axis=1).max() <= 2.0 * 1.01   # the speed limit
    np.testing.assert_allclose(pos[-1], [0.0, 2.0, 2.0], atol=1e-3)


def test_refused_targets_change_nothing_and_are_counted():
    ri = make()
    path, x = engaged(ri)
    for m in (msg((math.nan, 0, 0)), msg(frame=7), msg(target=(0, 0)), msg(src=(42, 1))):
        assert ri.on_target(m, x, 100.5) is None
    assert ri.path is path
    c = ri.counters
    assert (c["nonfinite"], c["frame"], c["broadcast"], c["foreign_source"]) == (1, 1, 1, 1)
    assert any("frame" in t for t, _ in ri.texts)


def test_mission_input_ignores_targets():
    ri = ReferenceInput(ReferenceConfig(input="mission"), OWN, AP, 0.02, 1000.0)
    from roam_mav.paths import HoverPath

    x = np.zeros(12)
    ri.engage(HoverPath((0, 0, 1)), 0.0, x, x[:3], lambda ts: ts - 100.0, 100.0)
    assert ri.on_target(msg(), x, 100.1) is None
    assert ri.counters["ignored_mission"] == 1


def test_config_keys_are_checked_by_name():
    from roam_mav.configio import ConfigError

    with pytest.raises(ConfigError, match="reference.timeout_s"):
        load_service_config(None, {"reference": {"timeout_s": 0.3}})
    with pytest.raises(ConfigError, match="reference.fence"):
        load_service_config(None, {"reference": {"fence": "sphere"}})
    with pytest.raises(ConfigError, match="reference.jerk_max_m_s3"):
        load_service_config(None, {"reference": {"jerk_max_m_s3": 4.0, "accel_max_m_s2": 2.5}})
    with pytest.raises(ConfigError, match="reference.bandwidth_rad_s"):
        load_service_config(None, {"reference": {"bandwidth_rad_s": 5.0}})
    with pytest.raises(ConfigError, match="reference.fence_north_m"):
        load_service_config(None, {"reference": {"fence_north_m": [3.0, 1.0]}})
    with pytest.raises(ConfigError, match=r"reference.sources\[1\]"):
        load_service_config(None, {"reference": {"sources": ["255", "1/300"]}})


def test_fence_about_the_engage_point_or_the_local_origin():
    x = np.zeros(12)
    x[:3] = [10.0, 20.0, 5.0]  # ENU: 10 m east, 20 m north, 5 m up
    box = dict(fence="box", fence_north_m=(-1.0, 1.0), fence_east_m=(-2.0, 2.0),
               fence_down_m=(-3.0, 0.0))
    ri = make(**box)
    ri.engage(None, 0.0, x, x[:3].copy(), lambda ts: ts - 100.0, 100.0)
    np.testing.assert_allclose(ri.fence.lo, [8.0, 19.0, 5.0])
    np.testing.assert_allclose(ri.fence.hi, [12.0, 21.0, 8.0])
    ri = make(fence_origin="absolute", **box)
    ri.engage(None, 0.0, x, x[:3].copy(), lambda ts: ts - 100.0, 100.0)
    np.testing.assert_allclose(ri.fence.lo, [-2.0, -1.0, 0.0])
    cyl = make(fence="cylinder", fence_radius_m=3.0, fence_down_m=(-4.0, -1.0))
    cyl.engage(None, 0.0, x, x[:3].copy(), lambda ts: ts - 100.0, 100.0)
    np.testing.assert_allclose(cyl.fence.center, [10.0, 20.0])
    p = cyl.fence.clamp([[20.0, 20.0, 5.0]])[0][0]
    np.testing.assert_allclose(p, [13.0, 20.0, 6.0])  # on the wall, and 1 m up at least


def test_a_mission_outside_the_fence_is_clamped_and_said():
    from roam_mav.paths import HoverPath

    ri = ReferenceInput(ReferenceConfig(input="mission", fence="box", fence_north_m=(-1.0, 1.0),
                                        fence_east_m=(-1.0, 1.0), fence_down_m=(-5.0, 5.0)),
                        OWN, AP, 0.02, 1000.0)
    x = np.zeros(12)
    path = ri.engage(HoverPath((3.0, 0.0, 0.0)), 0.0, x, x[:3], lambda ts: ts - 100.0, 100.0)
    pos = path.eval(np.arange(0.0, 10.0, 0.02))[0]
    assert pos[:, 0].max() <= 1.0 + 0.01
    assert ri.on_tick(100.02) is None
    assert ri.counters["fence_clamped"] == 1
    assert any("mission outside the fence" in t for t, _ in ri.texts)


def test_velocity_only_and_yaw_rate_targets_integrate_from_the_reference():
    ri = make()
    x = np.zeros(12)
    x[11] = 0.5
    path, x = engaged(ri, x)
    t = msg(vel=(0.0, 1.0, 0.0), mask=IGN_POS | IGN_ACC | YAW_IGN, yaw_rate=-0.2)  # east, NED yaw rate
    path = ri.on_target(t, x, 100.5)
    src = path.source.eval(np.array([0.5, 1.5]))
    np.testing.assert_allclose(src[0][1] - src[0][0], [1.0, 0.0, 0.0], atol=1e-9)  # east 1 m/s
    assert src[3][1] - src[3][0] == pytest.approx(0.2)  # ENU yaw turns the other way
    assert ri.counters["jumps"] == 0


def test_a_2_hz_stream_is_extrapolated_between_samples_not_stepped():
    """At 2 Hz the reference between samples follows the feed-forward: the governed reference's
    velocity stays near the target's instead of dropping between samples."""
    ri = make()
    path, x = engaged(ri)
    for k in range(20):  # 10 s at 2 Hz, north at 0.5 m/s
        path = ri.on_target(msg((0.25 * k, 0.0, -2.0), (0.5, 0, 0), mask=IGN_ACC | YAW_IGN | YAW_RATE_IGN),
                            x, 100.0 + 0.5 * k) or path
        if k >= 10:
            t = np.arange(0.5 * k, 0.5 * k + 0.5, 0.02)
            vel = path.eval(t)[1]
            np.testing.assert_allclose(vel[:, 1], 0.5, atol=1e-3)


def test_targets_before_the_engagement_are_followed_only_when_fresh():
    x = np.zeros(12)
    x[2] = 2.0
    for age, follows in ((0.5, True), (1.5, False)):
        ri = make()
        assert ri.on_target(msg((3.0, 0.0, -2.0)), x, 100.0 - age) is None  # not engaged: kept
        path = ri.engage(None, 0.0, x, x[:3].copy(), lambda ts: ts - 100.0, 100.0)
        assert ri.following is follows
        end = path.eval(np.array([20.0]))[0][0]
        np.testing.assert_allclose(end, [0.0, 3.0, 2.0] if follows else [0.0, 0.0, 2.0], atol=1e-3)
