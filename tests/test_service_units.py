"""Service pieces without a link: config schema, signing keys, missions, setpoints, sd_notify."""

from __future__ import annotations

import hashlib
import math
import socket

import numpy as np
import pytest

from roam_mav import frames
from roam_mav.config import load_config
from roam_mav.configio import ConfigError
from roam_mav.service.config import SigningConfig, load_service_config
from roam_mav.service.link import load_signing_key
from roam_mav.service.mission import WaypointPath, load_waypoints, make_mission
from roam_mav.service.sdnotify import Notifier
from roam_mav.service.setpoint import IGNORE_RATES, NonFiniteSetpoint, SetpointBuilder


def test_default_config_loads_and_names_the_preset():
    s = load_service_config()
    assert s.controller_preset == "attitude" and s.controller == "roam"
    assert s.link.component_id == 191 and s.autopilot.kind == "px4"
    assert load_service_config("service_demo").engage.auto_engage is True


def test_unknown_key_names_key_and_file(tmp_path):
    p = tmp_path / "svc.toml"
    p.write_text('base = "service"\n[engage]\nauto_engag = true\n')
    with pytest.raises(ConfigError) as e:
        load_service_config(p)
    assert "engage.auto_engag" in str(e.value) and str(p) in str(e.value)
    p.write_text('[setpoint]\nthrust_min = 0.9\nthrust_max = 0.5\n')
    with pytest.raises(ConfigError, match="setpoint.thrust_min"):
        load_service_config(p)
    p.write_text('[signing]\nrequire_signed = true\n')
    with pytest.raises(ConfigError, match="signing.require_signed"):
        load_service_config(p)


def test_signing_key_file_permissions(tmp_path):
    key = bytes(range(32))
    p = tmp_path / "k"
    p.write_bytes(key)
    p.chmod(0o644)
    with pytest.raises(ConfigError, match="group"):
        load_signing_key(SigningConfig(key_file=str(p)))
    p.chmod(0o600)
    assert load_signing_key(SigningConfig(key_file=str(p))) == key
    p.write_text(key.hex() + "\n")
    p.chmod(0o400)
    assert load_signing_key(SigningConfig(key_file=str(p))) == key
    p.write_text("short")
    with pytest.raises(ConfigError, match="32 raw bytes"):
        load_signing_key(SigningConfig(key_file=str(p)))
    # MAVProxy's passphrase: SHA-256
    assert load_signing_key(SigningConfig(passphrase="hello")) == hashlib.sha256(b"hello").digest()
    assert load_signing_key(SigningConfig()) is None


def test_waypoint_file(tmp_path):
    p = tmp_path / "wp.toml"
    p.write_text('frame = "ned"\nspeed_m_s = 1.0\npoints = [[0, 0, 0], [2, 0, -1]]\n')
    path = load_waypoints(p, yaw=0.3)
    L = math.sqrt(5)
    T = WaypointPath.PEAK * L / 1.0
    pos, vel, acc, yaw = path.eval(np.array([0.0, T / 2, T, T + 5]))
    np.testing.assert_allclose(pos[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(pos[2], frames.ned_to_enu((2, 0, -1)), atol=1e-12)  # ENU (0, 2, 1)
    np.testing.assert_allclose(pos[3], pos[2])
    assert np.linalg.norm(vel[1]) == pytest.approx(1.0, rel=1e-9)  # peak speed at mid-leg
    np.testing.assert_allclose(vel[[0, 2, 3]], 0.0, atol=1e-12)
    assert np.all(yaw == 0.3)
    p.write_text('points = [[0, 0]]\n')
    with pytest.raises(ConfigError, match=r"points\[0\]"):
        load_waypoints(p, 0.0)
    p.write_text('points = [[0, 0, 0]]\nspeed = 2\n')
    with pytest.raises(ConfigError, match="speed"):
        load_waypoints(p, 0.0)


def test_missions_anchor_at_engage_position(tmp_path):
    cfg = load_config("tuned")
    for kind in ("preset", "paper", "hover", "figure8"):
        s = load_service_config(None, {"mission": {"kind": kind, "duration_s": 5.0}})
        from roam_mav.service.mission import anchored

        path = anchored(make_mission(s, cfg), (3.0, -1.0, 2.5))
        pos, vel, _, _ = path.eval(np.array([0.0, 5.0, 9.0]))
        np.testing.assert_allclose(pos[0], (3.0, -1.0, 2.5), atol=1e-12)
        np.testing.assert_allclose(pos[2], pos[1])  # held after duration_s
        np.testing.assert_allclose(vel[2], 0.0)


def builder(**kw):
    s = load_service_config(None, {"setpoint": kw} if kw else None)
    return SetpointBuilder(s.setpoint, 12.75, 0.65 * 9.81)


def build(b, x, thrust_n):
    """The builder's setpoint for the attitude and rates of the 12-state ``x`` (ENU/FLU)."""
    return b.build_from(x[9], x[10], x[11], x[6], x[7], x[8], thrust_n)


def test_setpoint_thrust_model_and_clamps():
    b = builder()
    x = np.zeros(12)
    x[11] = math.pi / 2
    sp = build(b, x, 0.65 * 9.81)
    assert sp.thrust == pytest.approx(0.65 * 9.81 / 12.75) and not sp.clamped
    np.testing.assert_allclose(sp.q, (1, 0, 0, 0), atol=1e-12)
    assert sp.type_mask == 0
    # thrust clamp
    assert build(b, x, 100.0).thrust == 0.95 and build(b, x, -3.0).thrust == 0.05
    # tilt clamp: scaled down together to 35 deg
    x2 = x.copy()
    x2[9], x2[10] = 0.6, 0.6
    sp = build(b, x2, 6.0)
    r, p, _ = frames.euler_from_quat(sp.q)
    assert sp.clamped and frames.tilt_of(r, p) == pytest.approx(math.radians(35), abs=1e-6)
    assert r == pytest.approx(-p, rel=1e-6)  # the same factor on both (FRD pitch = -FLU pitch)
    # rate clamp
    x3 = x.copy()
    x3[6:9] = (10.0, -10.0, 5.0)
    sp = build(b, x3, 6.0)
    assert sp.rates_frd == (3.0, 3.0, -1.5) and sp.clamped
    # hover model: normalized = hover_throttle * T / (m g)
    h = builder(thrust_model="hover", hover_throttle=0.4)
    assert build(h, x, 0.65 * 9.81).thrust == pytest.approx(0.4)
    assert build(builder(send_rates=False), x, 6.0).type_mask == IGNORE_RATES
    assert builder(send_rates=False).neutral(0.0).type_mask == IGNORE_RATES


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_setpoint_raises(bad):
    b = builder()
    for i in (6, 9, 10, 11):
        x = np.zeros(12)
        x[i] = bad
        with pytest.raises(NonFiniteSetpoint):
            build(b, x, 6.0)
    with pytest.raises(NonFiniteSetpoint):
        build(b, np.zeros(12), bad)


def test_sdnotify_datagrams(tmp_path):
    path = str(tmp_path / "notify")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.settimeout(1.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
        assert n.enabled and n.watchdog_s == 2.0
        n.ready("up")
        assert srv.recv(256) == b"READY=1\nSTATUS=up"
        n.watchdog(now=100.0)
        assert srv.recv(256) == b"WATCHDOG=1"
        n.watchdog(now=100.2)  # not due before a quarter period
        n.watchdog(now=100.6)
        assert srv.recv(256) == b"WATCHDOG=1"
        n.stopping()
        assert srv.recv(256) == b"STOPPING=1"
    finally:
        srv.close()
    off = Notifier({})
    assert not off.enabled
    off.ready()  # a no-op outside systemd


def test_fast_packer_is_byte_identical_to_pymavlink():
    from pymavlink import mavutil

    from roam_mav.mavwire import FastPacker

    ml = mavutil.mavlink
    a, b = ml.MAVLink(None, 1, 191), ml.MAVLink(None, 1, 191)
    a.seq = b.seq = 240  # the sequence number wraps within the test
    fp = FastPacker(a)
    rng = np.random.default_rng(1)
    for k in range(20):
        v = float(rng.normal()) if k % 3 else 0.0
        got = fp.named_value_float(1234 + k, b"RM_STEPUS", v)
        want = b.named_value_float_encode(1234 + k, b"RM_STEPUS", v).pack(b)
        b.seq = (b.seq + 1) % 256
        assert got == want
        got = fp.debug_vect(b"REF_NED", 10**9 + k, 0.0, v, -2.0 * k)
        want = b.debug_vect_encode(b"REF_NED", 10**9 + k, 0.0, v, -2.0 * k).pack(b)
        b.seq = (b.seq + 1) % 256
        assert got == want
        q = [float(w) for w in rng.normal(size=4)]
        r = [0.0 if k % 4 == 0 else float(w) for w in rng.normal(size=3)]
        thrust = 0.0 if k % 5 == 0 else 0.6
        got = fp.set_attitude_target(1000 + k, 1, 1, 0b00000111, q, *r, thrust)
        want = b.set_attitude_target_encode(1000 + k, 1, 1, 0b00000111, q, *r, thrust).pack(b)
        b.seq = (b.seq + 1) % 256
        assert got == want
    assert a.seq == b.seq
    # and a parser reads them back
    c = ml.MAVLink(None, 2, 1)
    msgs = c.parse_buffer(fp.debug_vect(b"DHAT_LIN", 5, 1.0, 2.0, 3.0))
    assert msgs[0].get_type() == "DEBUG_VECT" and msgs[0].name == "DHAT_LIN" and msgs[0].z == 3.0


def test_state_frames_decode_as_pymavlink_decodes_them():
    from pymavlink import mavutil

    from roam_mav.mavwire import decode_state_frame

    ml = mavutil.mavlink
    rng = np.random.default_rng(2)
    # state frames: decoded field for field as pymavlink decodes them, trailing zeros included
    src = ml.MAVLink(None, 1, 1)
    for k in range(30):
        v = [0.0 if (k + i) % 3 == 0 else float(rng.normal()) for i in range(6)]
        if k % 7 == 0:
            v = [0.0] * 6  # all zero: the payload is trimmed to the time field
        for msg in (src.attitude_encode(5000 + k, *v), src.local_position_ned_encode(5000 + k, *v)):
            frame = bytes(msg.pack(src))
            got = decode_state_frame(frame)
            ref = ml.MAVLink(None, 2, 1).parse_buffer(frame)[0]
            assert got is not None and got.get_type() == ref.get_type()
            for name in ref.get_fieldnames():
                assert getattr(got, name) == getattr(ref, name), name
            bad = bytearray(frame)
            bad[12] ^= 0x40  # a flipped bit: CRC mismatch -> not decoded here
            assert decode_state_frame(bytes(bad)) is None
    # other messages, signed frames and truncated frames are left to pymavlink
    hb = bytes(src.heartbeat_encode(2, 12, 0, 0, 0).pack(src))
    assert decode_state_frame(hb) is None
    frame = bytes(src.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(src))
    signed = bytearray(frame)
    signed[2] |= 1
    assert decode_state_frame(bytes(signed)) is None
    assert decode_state_frame(frame[:-1]) is None


@pytest.mark.parametrize("key, value", [("attitude_state", "model"), ("lead_steps", 10),
                                        ("mode", "rates"), ("resync_rad", 0.25)])
def test_the_torque_bridge_keys_are_refused_as_removed(key, value):
    """Issue 11, deliverable 1: the torque bridge went; a config that still sets one of its
    keys is told so, naming the key, instead of flying something else than it says."""
    with pytest.raises(ConfigError, match=f"setpoint.{key}: removed: the torque bridge is gone"):
        load_service_config(None, {"setpoint": {key: value}})


@pytest.mark.parametrize("preset", ["tuned", "paper"])
def test_a_torque_preset_is_refused_naming_controller_preset(tmp_path, preset):
    from roam_mav.service.core import FlightCore, MemoryOutbox

    scfg = load_service_config(None)
    with pytest.raises(ConfigError, match="controller_preset.*mpc.input_model = .torque"):
        FlightCore(scfg, load_config(preset), MemoryOutbox())
