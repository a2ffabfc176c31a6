"""MAVLink wire framing from the headers alone, without pymavlink: shared by the service's and
the SITL's receive paths, which skip decoding frames they do not act on."""

from __future__ import annotations

from pymavlink import mavutil

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    # roam_mav's package entry sets MAVLINK20 before any of its modules imports pymavlink
    raise ImportError("pymavlink.mavutil was imported before roam_mav, without MAVLINK20 in the "
                      "environment: its MAVLink 1 module lacks the extension fields; import "
                      "roam_mav first or set MAVLINK20=1")


def split_frames(data: bytes):
    """(offset, size, msgid, sysid, compid) of each MAVLink frame in ``data`` when it is a
    sequence of whole v1/v2 frames (as a UDP datagram is), from the headers alone; None when it
    is not (garbage, a partial frame): then the caller parses it byte by byte."""
    out = []
    i = 0
    n = len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD:
            if i + 10 > n:
                return None
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            out.append((i, size, data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16, data[i + 5],
                        data[i + 6]))
        elif magic == 0xFE:
            if i + 6 > n:
                return None
            size = 8 + data[i + 1]
            out.append((i, size, data[i + 5], data[i + 3], data[i + 4]))
        else:
            return None
        i += size
    return out if i == n else None
