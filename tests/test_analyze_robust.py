"""Damaged and foreign input: truncation at every byte, byte flips, garbage, not-a-tlog."""

import json

import numpy as np
import pytest
from pymavlink import mavutil

from roam_mav.analyze import TlogError, analyze_tlog, main
from roam_mav.analyze.reader import scan
from roam_mav.harness.synth import circle_flight

OFFSET = 0.15


def boundaries(raw: bytes):
    """(start, length) of every record, walked independently of the scanner."""
    out, i = [], 0
    while i < len(raw):
        m, plen = raw[i + 8], raw[i + 9]
        n = 8 + 10 + plen + 2 + (13 if raw[i + 10] & 1 else 0) if m == 0xFD else 8 + 6 + plen + 2
        out.append((i, n))
        i += n
    assert i == len(raw)
    return out


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("flight")
    path = circle_flight(d, duration_s=2.0, prime_s=0.2, tail_s=0.2, offset_e=OFFSET)
    raw = path.read_bytes()
    return path, raw, boundaries(raw)


def test_truncation_at_every_byte_of_the_last_packets(flight, tmp_path):
    _, raw, recs = flight
    start = recs[-3][0]
    p = tmp_path / "cut.tlog"
    for cut in range(start, len(raw) + 1):
        p.write_bytes(raw[:cut])
        fa = analyze_tlog(p, keep_series=False)
        whole = [r for r in recs if r[0] + r[1] <= cut]
        assert fa.records == len(whole), cut
        tail = whole[-1][0] + whole[-1][1]
        if cut == tail:
            assert fa.skipped == []
        else:
            assert fa.skipped == [{"offset": tail, "length": cut - tail,
                                   "reason": "truncated record at end of file"}], cut
        assert fa.npe_avg_m == pytest.approx(OFFSET, abs=1e-5)


@pytest.mark.parametrize("seed", range(8))
def test_random_byte_flips_are_skipped_exactly(flight, tmp_path, seed):
    _, raw, recs = flight
    rng = np.random.default_rng(seed)
    buf = bytearray(raw)
    offs = sorted(set(int(x) for x in rng.integers(0, len(raw), 12)))
    for o in offs:
        buf[o] ^= int(rng.integers(1, 256))
    p = tmp_path / "flipped.tlog"
    p.write_bytes(bytes(buf))
    fa = analyze_tlog(p)
    starts = np.array([r[0] for r in recs])
    damaged = set()
    for o in offs:
        k = int(np.searchsorted(starts, o, side="right") - 1)
        if o - recs[k][0] >= 8:  # inside the frame: the CRC must catch it
            damaged.add(k)
    assert fa.records == len(recs) - len(damaged)
    spans = [(s["offset"], s["offset"] + s["length"]) for s in fa.skipped]
    # each damaged record is inside a reported span, and each span starts at a damaged record
    for k in damaged:
        a, n = recs[k]
        assert any(lo <= a and a + n <= hi for lo, hi in spans), (k, spans)
    assert all(int(np.searchsorted(starts, lo, side="right") - 1) in damaged for lo, _ in spans)
    assert sum(hi - lo for lo, hi in spans) == sum(recs[k][1] for k in damaged)
    assert fa.npe_avg_m == pytest.approx(OFFSET, abs=1e-5)  # every surviving sample is genuine


def test_heavy_corruption_never_crashes(flight, tmp_path):
    _, raw, _ = flight
    rng = np.random.default_rng(42)
    for frac in (0.001, 0.01, 0.1, 0.5):
        buf = bytearray(raw)
        idx = rng.integers(0, len(raw), int(len(raw) * frac))
        buf_np = np.frombuffer(buf, np.uint8).copy()
        buf_np[idx] = rng.integers(0, 256, len(idx))
        p = tmp_path / f"c{frac}.tlog"
        p.write_bytes(buf_np.tobytes())
        try:
            fa = analyze_tlog(p)
        except TlogError as e:  # nothing valid left: a clear error, not a crash
            assert "not a tlog" in str(e)
            continue
        assert fa.skipped_regions > 0 and fa.records > 0
        fa.to_json()
        assert all(0 <= s["offset"] < len(raw) for s in fa.skipped)


def test_garbage_prefix_and_inserted_garbage(flight, tmp_path):
    _, raw, recs = flight
    rng = np.random.default_rng(7)
    junk = bytes(rng.integers(0, 256, 100, dtype=np.uint8))
    mid = recs[len(recs) // 2][0]
    ins = bytes(rng.integers(0, 256, 37, dtype=np.uint8))
    p = tmp_path / "junk.tlog"
    p.write_bytes(junk + raw[:mid] + ins + raw[mid:])
    fa = analyze_tlog(p)
    assert fa.records == len(recs)
    assert [(s["offset"], s["length"]) for s in fa.skipped] == [(0, 100), (100 + mid, 37)]
    assert fa.npe_avg_m == pytest.approx(OFFSET, abs=1e-5)


def test_damaged_timestamp_is_repaired_and_reported(flight, tmp_path):
    path, raw, recs = flight
    good = analyze_tlog(path)
    k = len(recs) // 3
    buf = bytearray(raw)
    buf[recs[k][0] + 1] ^= 0x40  # + 2^54 us: centuries
    p = tmp_path / "ts.tlog"
    p.write_bytes(bytes(buf))
    fa = analyze_tlog(p)
    assert fa.records == len(recs) and fa.skipped == []
    assert [r["offset"] for r in fa.timestamp_repairs] == [recs[k][0]]
    assert fa.duration_s == pytest.approx(good.duration_s)
    assert fa.npe_avg_m == pytest.approx(good.npe_avg_m)


@pytest.mark.parametrize("content, expect", [
    (b"", "the file is empty"),
    (b"timestamp,x,y,z\n1,2,3,4\n" * 20, "it is text"),
    (b"\xa3\x95\x80\x80" + bytes(300), "DataFlash"),
    (bytes(range(256)) * 8, "no valid record"),
])
def test_not_a_tlog_gives_a_clear_error(tmp_path, content, expect):
    p = tmp_path / "x.tlog"
    p.write_bytes(content)
    with pytest.raises(TlogError) as ei:
        analyze_tlog(p)
    msg = str(ei.value)
    assert str(p) in msg and "not a tlog" in msg and expect in msg


def test_raw_mavlink_stream_without_timestamps_is_named(tmp_path):
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    raw = b"".join(mavutil.mavlink.MAVLink_local_position_ned_message(i, 1.0 * i, 0, 0, 0, 0, 0).pack(mav)
                   for i in range(50))
    p = tmp_path / "raw.mavlink"
    p.write_bytes(raw)
    with pytest.raises(TlogError, match="raw MAVLink stream without tlog timestamps"):
        analyze_tlog(p)


def test_cli_errors(tmp_path, capsys):
    p = tmp_path / "notes.txt"
    p.write_text("hello\n")
    assert main([str(p)]) == 2
    err = capsys.readouterr().err
    assert "not a tlog" in err and str(p) in err
    assert main([str(tmp_path / "missing.tlog")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_scanner_reads_only_requested_ids(flight):
    path, _, recs = flight
    seen = []
    rep = scan(path, {32: lambda t, src, p: seen.append((src, len(p)))})
    assert rep.records == len(recs)
    assert rep.message_counts()["LOCAL_POSITION_NED"] == len(seen) > 0
    assert set(seen) == {(0x0101, 28)}  # src = sys << 8 | comp; payload padded to the full length


def test_progress_callback_counts_every_byte(tmp_path):
    from roam_mav.analyze import reader

    path = circle_flight(tmp_path, duration_s=60.0)  # > 1 chunk
    assert path.stat().st_size > reader.CHUNK
    got = []
    scan(path, {}, progress=got.append)
    assert sum(got) == path.stat().st_size and len(got) > 1


def test_newer_dialect_extension_bytes_are_accepted(tmp_path):
    import struct

    from pymavlink.generator.mavcrc import x25crc

    ml = mavutil.mavlink
    payload = struct.pack("<Iffffff", 1234, 1.5, -2.5, -3.0, 0.0, 0.0, 0.0) + b"\x01\x02\x03\x04"
    hdr = bytes([0xFD, len(payload), 0, 0, 7, 1, 1]) + (32).to_bytes(3, "little")
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([ml.MAVLink_local_position_ned_message.crc_extra]))
    frame = hdr + payload + crc.crc.to_bytes(2, "little")
    p = tmp_path / "ext.tlog"
    p.write_bytes(b"".join((1_765_600_000_000_000 + k * 20_000).to_bytes(8, "big") + frame for k in range(5)))
    fa = analyze_tlog(p)
    assert fa.records == 5 and fa.skipped == []
    assert fa.series.pos[0] == pytest.approx([1.5, -2.5, -3.0])


@pytest.mark.parametrize("shape", ["one_record", "same_timestamps", "heartbeats_only", "reference_only",
                                   "internals_without_states"])
def test_degenerate_logs_give_figures_or_reasons(tmp_path, shape):
    from roam_mav import telemetry as tm
    from roam_mav.analyze.cli import compare_text, summary_text, write_report
    from roam_mav.analyze.plots import make_all
    from roam_mav.harness.synth import ARMED, PX4_OFFBOARD, FlightLog

    fl = FlightLog(tmp_path / "log")
    n = 1 if shape == "one_record" else 5
    for i in range(n):
        t = 0.0 if shape == "same_timestamps" else 0.02 * i
        if shape in ("one_record", "heartbeats_only", "same_timestamps"):
            fl.heartbeat_ap(t, PX4_OFFBOARD, ARMED)
        if shape == "same_timestamps":
            fl.lpn(t, (0.1 * i, 0.0, -1.0), boot_ms=0)
            fl.set_attitude_target(t)
        if shape in ("reference_only", "internals_without_states"):
            fl.debug_vect(t, tm.REF_NED, (0.1 * i, 0.0, -1.0))
        if shape == "internals_without_states":
            fl.nvf(t, tm.FAILSAFE, 2)
            fl.nvf(t, tm.SOLVE_US, 100.0 + i)
            fl.debug_vect(t, tm.DHAT_LIN, (1.0, 2.0, 3.0))
    fa = analyze_tlog(fl.close())
    d = json.loads(fa.to_json())
    assert d["records"] == fa.records > 0
    assert d["npe_avg_m"] is None and "npe" in d["unavailable"]
    if shape == "same_timestamps":
        assert fa.setpoint_rate_hz is None and "do not advance" in fa.unavailable["setpoint_rate"]
    if shape == "internals_without_states":
        assert fa.solve_us["n"] == 5 and "trajectory" in fa.unavailable
    assert summary_text(fa) and compare_text([fa, fa])
    figs = make_all([fa, fa], tmp_path / "out")
    md, html = write_report([fa, fa], figs, tmp_path / "out")
    assert md.exists() and html.exists()
