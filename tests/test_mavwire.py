"""roam_mav.mavwire, the one framing/CRC/codec module, against pymavlink's packing."""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from roam_mav import mavsign, mavwire

ML = mavutil.mavlink
KEY = bytes(range(32))


def _mav(sysid=7, compid=191):
    return ML.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _frames():
    mav = _mav()
    msgs = [ML.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
            ML.MAVLink_attitude_message(1234, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0),
            ML.MAVLink_named_value_float_message(99, b"RM_NPE", 0.25),
            ML.MAVLink_odometry_message(1, 1, 12, 0, 0, 0, (1, 0, 0, 0), 0, 0, 0, 0, 0, 0,
                                        [float("nan")] * 21, [float("nan")] * 21, 0, 0, 0)]
    return [bytes(m.pack(mav)) for m in msgs]


def test_the_tables_are_the_dialects():
    for mid, cls in ML.mavlink_map.items():
        assert mavwire.CRC_EXTRA[mid] == cls.crc_extra
        assert mavwire.PAYLOAD_LEN[mid] == cls.unpacker.size


def test_crc16_c_and_python_agree_with_pymavlink():
    data = bytes(range(256)) * 3
    ref = ML.x25crc(data).crc
    assert mavwire.crc16(data) == ref
    assert mavwire._crc_py(data) == ref
    assert mavwire._crc_py(data[100:], mavwire._crc_py(data[:100])) == ref


def test_frame_header_and_split_frames_read_pymavlink_frames():
    frames = _frames()
    for f in frames:
        size, msgid, sysid, compid = mavwire.frame_header(f)
        assert (size, sysid, compid) == (len(f), 7, 191)
        assert mavwire.crc16(f[1:10 + f[1]] + bytes((mavwire.CRC_EXTRA[msgid],))) == int.from_bytes(
            f[-2:], "little")
    data = b"".join(frames)
    got = mavwire.split_frames(data)
    assert [(o, n) for o, n, *_ in got] == [(sum(map(len, frames[:k])), len(f)) for k, f in enumerate(frames)]
    assert [mid for _, _, mid, _, _ in got] == [0, 30, 251, 331]
    assert mavwire.split_frames(data[:-1]) is None          # a partial last frame
    assert mavwire.split_frames(b"\x00" + data) is None     # garbage
    assert mavwire.frame_header(b"\xfd\x05") is None         # no whole header
    assert mavwire.split_frames(b"") == []


def test_signed_and_v1_frames():
    signer = mavsign.Signer(KEY, 3)
    f = signer.sign(_frames()[1])
    assert mavwire.is_signed(f) and mavwire.frame_header(f)[0] == len(f)
    assert not mavwire.is_signed(_frames()[1])
    v1 = bytes([0xFE, 9, 0, 1, 1, 0]) + bytes(9) + b"\x00\x00"
    assert mavwire.frame_header(v1) == (len(v1), 0, 1, 1) and not mavwire.is_signed(v1)


@pytest.mark.parametrize("name", ["ATTITUDE", "LOCAL_POSITION_NED"])
def test_state_ids_are_what_decode_state_frame_decodes(name):
    assert getattr(ML, f"MAVLINK_MSG_ID_{name}") in mavwire.STATE_IDS
