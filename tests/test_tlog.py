import io
import os
import struct
import time

import pytest
from pymavlink import mavutil

from roam_mav.tlog import TlogWriter

ml = mavutil.mavlink


def _mav(sysid=1, compid=191):
    return ml.MAVLink(io.BytesIO(), srcSystem=sysid, srcComponent=compid)


def _lpn(mav, i):
    m = ml.MAVLink_local_position_ned_message(i * 20, 0.1 * i, -0.2 * i, -1.0 - i, 1.0, 2.0, 3.0)
    m.pack(mav)
    return m


def _read_all(path):
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            break
        out.append(m)
    conn.close()
    return out


def test_round_trip_through_pymavlink(tmp_path):
    mav = _mav()
    t0 = 1_765_600_000_000_000
    with TlogWriter(tmp_path, prefix="t") as w:
        for i in range(100):
            w.write(_lpn(mav, i).get_msgbuf(), t_us=t0 + i * 20_000)
        path = w.path
    assert path.name.startswith("t_") and path.suffix == ".tlog"
    msgs = _read_all(path)
    assert len(msgs) == 100
    for i, m in enumerate(msgs):
        assert m.get_type() == "LOCAL_POSITION_NED"
        assert m.time_boot_ms == i * 20
        assert m.x == pytest.approx(0.1 * i, abs=1e-6)
        assert m._timestamp == pytest.approx((t0 + i * 20_000) * 1e-6, abs=1e-6)
    # byte layout: 8-byte big-endian timestamp then the packet
    raw = path.read_bytes()
    assert struct.unpack(">Q", raw[:8])[0] == t0
    assert raw[8] == 0xFD


def test_default_timestamp_is_now(tmp_path):
    mav = _mav()
    before = time.time()
    with TlogWriter(tmp_path) as w:
        w.write(_lpn(mav, 1).get_msgbuf())
        path = w.path
    after = time.time()
    (m,) = _read_all(path)
    assert before - 1e-3 <= m._timestamp <= after + 1e-3


def test_never_overwrites_and_new_file_per_writer(tmp_path):
    mav = _mav()
    w1 = TlogWriter(tmp_path)
    w1.write(_lpn(mav, 1).get_msgbuf(), 1)
    w1.close()
    w2 = TlogWriter(tmp_path)
    w2.write(_lpn(mav, 2).get_msgbuf(), 2)
    w2.close()
    assert w1.path != w2.path
    assert len(_read_all(w1.path)) == 1 and len(_read_all(w2.path)) == 1
    # a pre-existing file with the name the writer would pick is skipped, not clobbered
    w3 = TlogWriter(tmp_path, prefix="x")
    w3.close()
    stamp = w3.stamp
    nxt = tmp_path / f"x_{stamp}_001.tlog"
    nxt.write_bytes(b"precious")
    w3b = TlogWriter(tmp_path, prefix="x")
    existing = set(tmp_path.iterdir())
    w3b.stamp = stamp  # same second as w3: force the collisions with _000 and _001
    w3b._counter = 0
    w3b._open_next()
    w3b.write(_lpn(mav, 3).get_msgbuf(), 3)
    w3b.close()
    assert nxt.read_bytes() == b"precious"
    assert w3b.path not in existing and w3b.path.name.startswith(f"x_{stamp}_")
    assert len(_read_all(w3b.path)) == 1


def test_rotation_by_size(tmp_path):
    mav = _mav()
    bufs = [_lpn(mav, i).get_msgbuf() for i in range(50)]
    rec = 8 + len(bufs[0])
    with TlogWriter(tmp_path, max_bytes=rec * 10 + 3) as w:
        for i, b in enumerate(bufs):
            w.write(b, t_us=1000 + i)
        paths = list(w.paths)
    assert len(paths) == 5
    assert [p.name[-8:] for p in paths] == ["000.tlog", "001.tlog", "002.tlog", "003.tlog", "004.tlog"]
    got = []
    for p in paths:
        assert p.stat().st_size <= rec * 10 + 3
        got += [m.time_boot_ms for m in _read_all(p)]
    assert got == [i * 20 for i in range(50)]


def test_buffered_until_interval_or_flush(tmp_path):
    mav = _mav()
    w = TlogWriter(tmp_path, flush_interval_s=3600)
    w.write(_lpn(mav, 1).get_msgbuf(), 5)
    assert w.path.stat().st_size == 0  # still buffered: no syscall per message
    w.flush()
    assert w.path.stat().st_size > 0
    w.close()
    w.write(_lpn(mav, 2).get_msgbuf(), 6)  # after close: ignored, not a crash
    assert len(_read_all(w.path)) == 1


def test_time_based_flush(tmp_path):
    mav = _mav()
    w = TlogWriter(tmp_path, flush_interval_s=0.05)
    w.write(_lpn(mav, 1).get_msgbuf(), 5)
    time.sleep(0.06)
    w.write(_lpn(mav, 2).get_msgbuf(), 6)
    assert len(_read_all(w.path)) == 2
    w.close()


def test_disk_error_does_not_raise_into_control_path(tmp_path):
    w = TlogWriter(tmp_path, flush_interval_s=0)
    os.close(w._fd)  # simulate the file going away under us
    w._fd = os.open(os.devnull, os.O_RDONLY)
    w.write(b"\xfd" + bytes(20), 1)  # EBADF on write -> remembered, not raised
    assert isinstance(w.error, OSError)
    w.write(b"\xfd" + bytes(20), 2)
    w.close()
    w2 = TlogWriter(tmp_path, flush_interval_s=0, raise_errors=True)
    os.close(w2._fd)
    w2._fd = os.open(os.devnull, os.O_RDONLY)
    with pytest.raises(OSError):
        w2.write(b"\xfd" + bytes(20), 1)
    w2.close()
