"""roam_mav.mavsign against pymavlink's signing, byte for byte, and the attacks it must survive."""

from __future__ import annotations

import json
import stat

from pymavlink import mavutil

from roam_mav import mavsign, mavwire
from roam_mav.mavwire import FastPacker, decode_state_frame

ML = mavutil.mavlink
KEY = bytes(range(32))
CRC = mavwire.CRC_EXTRA


def pymav_signer(key=KEY, sysid=1, compid=1, link_id=0, timestamp=None):
    m = ML.MAVLink(None, sysid, compid)
    m.signing.secret_key = key
    m.signing.sign_outgoing = True
    m.signing.link_id = link_id
    m.signing.timestamp = mavsign.now_timestamp() if timestamp is None else timestamp
    return m


def samples(m):
    """A few messages of different shapes (trailing zeros, arrays, strings, extensions)."""
    return [m.heartbeat_encode(2, 12, 0x81, 6 << 16, 4),
            m.attitude_encode(1234, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0),
            m.local_position_ned_encode(99, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            m.statustext_encode(4, b"hello signing"),
            m.command_long_encode(1, 1, 511, 0, 32, 20000, 0, 0, 0, 0, 0),
            m.set_attitude_target_encode(5, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.6)]


def test_frames_signed_by_pymavlink_verify_and_tampered_ones_do_not():
    for link_id in (0, 7):
        src = pymav_signer(link_id=link_id)
        v = mavsign.Verifier(KEY)
        for msg in samples(src):
            frame = bytes(msg.pack(src))
            assert mavwire.is_signed(frame) and frame[-13] == link_id
            assert v.check(frame) == mavsign.OK
            assert v.check(frame) == mavsign.OLD_TIMESTAMP  # the same frame again: a replay
            # every single flipped bit anywhere in the frame is refused, the stream untouched
            last = dict(v.streams)
            for i in range(len(frame)):
                bad = bytearray(frame)
                bad[i] ^= 0x10
                assert v.check(bytes(bad)) != mavsign.OK, i
            assert v.streams == last
    # a different key
    src = pymav_signer(key=bytes(31) + b"\1")
    frame = bytes(samples(src)[0].pack(src))
    assert mavsign.Verifier(KEY).check(frame) == mavsign.BAD_SIGNATURE
    # unsigned and truncated frames are not signed frames
    plain = ML.MAVLink(None, 1, 1)
    assert mavsign.Verifier(KEY).check(bytes(samples(plain)[0].pack(plain))) == mavsign.MALFORMED
    assert mavsign.Verifier(KEY).check(frame[:-1]) == mavsign.MALFORMED


def test_signer_is_byte_identical_to_pymavlink_and_pymavlink_accepts_it():
    t0 = mavsign.now_timestamp() + 10**9  # ahead of the clock: both use exactly this timestamp
    for link_id in (0, 3):
        ref = pymav_signer(sysid=1, compid=191, link_id=link_id, timestamp=t0)
        plain = ML.MAVLink(None, 1, 191)
        signer = mavsign.Signer(KEY, link_id, timestamp=t0 - 1, crc_extra=CRC)
        for a, b in zip(samples(ref), samples(plain), strict=True):
            want = bytes(a.pack(ref))
            ref.seq = (ref.seq + 1) % 256
            got = signer.sign(bytes(b.pack(plain)))
            plain.seq = (plain.seq + 1) % 256
            assert got == want
        assert signer.timestamp == ref.signing.timestamp - 1
    # the FastPacker's signed frames too
    ref = pymav_signer(sysid=1, compid=191, timestamp=t0)
    mav = ML.MAVLink(None, 1, 191)
    fp = FastPacker(mav, mavsign.Signer(KEY, 0, timestamp=t0 - 1))
    got = [fp.named_value_float(77, b"RM_STEPUS", 412.0), fp.debug_vect(b"REF_NED", 10**9, 1.0, 0.0, -2.0),
           fp.set_attitude_target(5, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.6)]
    want = []
    for msg in (ref.named_value_float_encode(77, b"RM_STEPUS", 412.0),
                ref.debug_vect_encode(b"REF_NED", 10**9, 1.0, 0.0, -2.0),
                ref.set_attitude_target_encode(5, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.6)):
        want.append(bytes(msg.pack(ref)))
        ref.seq = (ref.seq + 1) % 256
    assert got == want
    # and pymavlink with the key accepts what the Signer made (its timestamps are the clock's)
    rx = ML.MAVLink(None, 2, 1)
    rx.signing.secret_key = KEY
    signer = mavsign.Signer(KEY, 0, crc_extra=CRC)
    plain = ML.MAVLink(None, 1, 191)
    for msg in samples(plain):
        out = rx.parse_buffer(signer.sign(bytes(msg.pack(plain))))
        assert out and out[0].get_msgId() >= 0
    assert rx.signing.goodsig_count == len(samples(plain)) and rx.signing.badsig_count == 0


def test_signer_timestamps_strictly_increase_and_the_reserve_is_asked_for():
    calls = []
    s = mavsign.Signer(KEY, 0, timestamp=mavsign.now_timestamp() + 5000)  # ahead of the clock
    s.reserved = first = s.timestamp + 3

    def persist(ts):  # what the owner does: save, then the reserve is further ahead
        calls.append(ts)
        s.reserved = ts + 100

    s.on_reserve = persist
    ts = [s.next_timestamp() for _ in range(6)]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
    assert calls == [first] == [ts[2]]


def forged_future(frame: bytes, ahead_units: int) -> bytes:
    """``frame`` with its timestamp moved ahead and a signature that cannot be right."""
    bad = bytearray(frame)
    ts = mavsign.frame_timestamp(frame) + ahead_units
    bad[-12:-6] = ts.to_bytes(6, "little")
    bad[-6:] = bytes(6)
    return bytes(bad)


def test_a_forged_future_frame_does_not_lock_out_the_genuine_stream():
    src = pymav_signer()
    day = 86400 * mavsign.UNITS_PER_S
    first = bytes(src.attitude_encode(1, 0, 0, 0, 0, 0, 0).pack(src))
    v = mavsign.Verifier(KEY)
    assert v.check(first) == mavsign.OK
    assert v.check(forged_future(first, day)) == mavsign.BAD_SIGNATURE
    ok = 0
    for k in range(100):
        ok += v.check(bytes(src.attitude_encode(2 + k, 0, 0, 0, 0, 0, 0).pack(src))) == mavsign.OK
    assert ok == 100
    # also as the very first frame of a stream
    v = mavsign.Verifier(KEY)
    assert v.check(forged_future(first, day)) == mavsign.BAD_SIGNATURE
    assert v.streams == {}


def test_pymavlink_2_4_50_is_locked_out_by_the_same_frame():
    """The upstream bug this module works around (the report in the note): pymavlink stores
    the timestamp before it compares the HMAC. If this fails, pymavlink has been fixed."""
    src = pymav_signer()
    rx = ML.MAVLink(None, 2, 1)
    rx.robust_parsing = True
    rx.signing.secret_key = KEY
    first = bytes(src.attitude_encode(1, 0, 0, 0, 0, 0, 0).pack(src))
    assert rx.parse_buffer(first)[0].get_type() == "ATTITUDE"
    rx.parse_buffer(forged_future(first, 86400 * mavsign.UNITS_PER_S))
    good = 0
    for k in range(100):
        out = rx.parse_buffer(bytes(src.attitude_encode(2 + k, 0, 0, 0, 0, 0, 0).pack(src))) or []
        good += sum(1 for m in out if m.get_type() == "ATTITUDE")
    assert good == 0


def test_timestamp_rules_per_stream():
    now = mavsign.now_timestamp()
    v = mavsign.Verifier(KEY)
    a = pymav_signer(sysid=1, compid=1, link_id=0, timestamp=now)
    b = pymav_signer(sysid=1, compid=1, link_id=1, timestamp=now - 100)  # another link id
    fa = bytes(a.heartbeat_encode(2, 12, 0, 0, 4).pack(a))
    fb = bytes(b.heartbeat_encode(2, 12, 0, 0, 4).pack(b))
    assert v.check(fa) == mavsign.OK and v.check(fb) == mavsign.OK  # separate streams
    a.signing.timestamp -= 1  # equal to the last accepted one: refused (strictly greater)
    assert v.check(bytes(a.heartbeat_encode(2, 12, 0, 0, 4).pack(a))) == mavsign.OLD_TIMESTAMP
    # a new stream older than the window is refused, one inside it accepted
    old = pymav_signer(sysid=3, timestamp=now - 61 * mavsign.UNITS_PER_S)
    assert v.check(bytes(old.heartbeat_encode(2, 12, 0, 0, 4).pack(old))) == mavsign.OLD_TIMESTAMP
    assert (3, 1, 0) not in v.streams
    recent = pymav_signer(sysid=4, timestamp=now - 50 * mavsign.UNITS_PER_S)
    assert v.check(bytes(recent.heartbeat_encode(2, 12, 0, 0, 4).pack(recent))) == mavsign.OK
    # a bounded table: beyond max_streams a new stream is refused, known ones go on
    v = mavsign.Verifier(KEY, max_streams=2)
    for sysid in (1, 2, 3):
        s = pymav_signer(sysid=sysid)
        r = v.check(bytes(s.heartbeat_encode(2, 12, 0, 0, 4).pack(s)))
        assert r == (mavsign.OK if sysid < 3 else mavsign.OLD_TIMESTAMP)


def test_timestamp_store_round_trip_margin_and_atomic_file(tmp_path, caplog):
    path = tmp_path / "state" / "signing-timestamps.json"
    store = mavsign.TimestampStore(path, restart_margin_s=2.0, reserve_ahead_s=10.0)
    assert store.load() == ({}, 0)
    v = mavsign.Verifier(KEY, {(1, 1, 0): 1000})
    s = mavsign.Signer(KEY, 0, timestamp=mavsign.now_timestamp())
    store.save(v, s)  # periodic: the reserve is 10 s ahead, the streams get the margin on load
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert s.reserved >= s.timestamp + 10 * mavsign.UNITS_PER_S
    streams, out = store.load()
    assert streams == {(1, 1, 0): 1000 + 2 * mavsign.UNITS_PER_S} and out == s.reserved
    store.save(v, s, clean=True)
    streams, out = store.load()
    assert streams == {(1, 1, 0): 1000} and out == s.timestamp
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary left behind
    # a damaged file is reported and ignored
    path.write_text("{not json")
    assert store.load() == ({}, 0)
    path.write_text(json.dumps({"version": 1, "streams": [[1, 2]]}))
    assert store.load() == ({}, 0)
    assert "signing timestamps" in caplog.text


def test_signed_state_frames_decode_with_struct_after_the_check():
    src = pymav_signer()
    plain = ML.MAVLink(None, 1, 1)
    for make in (lambda m: m.attitude_encode(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.01),
                 lambda m: m.local_position_ned_encode(5, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0)):
        frame = bytes(make(src).pack(src))
        ref = ML.MAVLink(None, 2, 1).parse_buffer(frame)[0]
        assert decode_state_frame(frame) is None  # unsigned decoding refuses a signed frame
        got = decode_state_frame(frame, signed=True)
        assert got is not None and got.get_type() == ref.get_type()
        for name in ref.get_fieldnames():
            assert getattr(got, name) == getattr(ref, name)
        assert decode_state_frame(bytes(make(plain).pack(plain)), signed=True) is None


def test_signed_check_cost_is_printed():
    """Not a timing assertion: 1000 checks, the cost per frame printed (pytest -s)."""
    import time

    n = 1000
    src = pymav_signer()
    frames = [bytes(src.attitude_encode(k, 0, 0, 0, 0, 0, 0).pack(src)) for k in range(n)]
    v = mavsign.Verifier(KEY)
    t0 = time.perf_counter()
    assert all(v.check(f) == mavsign.OK for f in frames)
    print(f"Verifier.check: {(time.perf_counter() - t0) / n * 1e6:.2f} us per frame (n={n})")
