"""Connection strings (``--connect``, ``link.connect``): parsed and checked before a link opens.

pymavlink's ``mavlink_connection`` turns a bad string into a traceback from deep inside
(``socket.gaierror`` for an unknown host, ``OverflowError`` for port 99999, a log-file replay
for the path of a regular file), so the service reads the string itself first:

* ``udpin:HOST:PORT`` (also ``udp:HOST:PORT`` and a bare ``HOST:PORT``, pymavlink's legacy
  forms of it), ``tcpin:HOST:PORT``: listen on HOST (empty or ``0.0.0.0``: every interface);
  PORT 0 lets the system choose.
* ``udpout:HOST:PORT``, ``udpbcast:HOST:PORT``, ``tcp:HOST:PORT``: send to HOST, PORT 1-65535.
* ``uds:PATH`` / ``unix:PATH``: a Unix-domain socket.
* anything else is a serial device, ``DEVICE`` or ``DEVICE,BAUD`` (``/dev/ttyAMA0,921600``);
  without ``,BAUD`` the link uses ``link.baud``.

:func:`parse_connect` checks the syntax only (no name lookup, no file access);
:func:`check_connect` also resolves the host, tries to bind a listening address (so an address
that is not this machine's is reported here, not by ``bind``) and checks that a serial device
exists and is a character device. Both raise :class:`EndpointError`, whose message names the
value and what is wrong; callers add which flag or key it came from.
"""

from __future__ import annotations

import os
import re
import socket
import stat
from dataclasses import dataclass

INBOUND = ("udpin", "tcpin")
OUTBOUND = ("udpout", "udpbcast", "tcp")
# pymavlink's prefixes the service does not support (websocket, multicast): refused by name
UNSUPPORTED = ("wsserver:", "ws:", "wss:", "mcast:", "csv:")
_ALIASES = {"udp": "udpin"}
_LABEL = r"[A-Za-z0-9_][A-Za-z0-9_-]{0,62}"
_HOSTNAME = re.compile(rf"^(?=.{{1,253}}$){_LABEL}(\.{_LABEL})*\.?$")


class EndpointError(ValueError):
    """A connection string that cannot work; the message names the value and the fault."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string. ``kind``: udpin, udpout, udpbcast, tcp, tcpin, uds or serial.
    Sockets have ``host`` and ``port``; serial has ``device`` and ``baud`` (None: not given);
    uds has ``device`` (the socket's path)."""

    url: str
    kind: str
    host: str | None = None
    port: int | None = None
    device: str | None = None
    baud: int | None = None

    @property
    def is_udp(self) -> bool:
        return self.kind in ("udpin", "udpout", "udpbcast")

    @property
    def is_socket(self) -> bool:
        return self.kind in INBOUND + OUTBOUND

    @property
    def listens(self) -> bool:
        return self.kind in INBOUND


def _port(url: str, text: str, kind: str) -> int:
    if not text:
        raise EndpointError(f"{url!r}: the port is missing (expected HOST:PORT)")
    if not text.isdigit():
        raise EndpointError(f"{url!r}: port {text!r} is not a number")
    port = int(text)
    low = 0 if kind in INBOUND else 1
    if not low <= port <= 65535:
        raise EndpointError(f"{url!r}: port {port} is out of range ({low}-65535)")
    return port


def _host(url: str, host: str, kind: str) -> str:
    if not host:
        if kind in INBOUND:
            return ""  # every interface
        raise EndpointError(f"{url!r}: the host is missing (expected HOST:PORT)")
    if not _HOSTNAME.match(host):
        raise EndpointError(f"{url!r}: {host!r} is not a host name or IPv4 address")
    return host


def parse_connect(url: str) -> Endpoint:
    """Parse ``url`` (syntax only). Raises :class:`EndpointError`."""
    if not isinstance(url, str) or not url.strip():
        raise EndpointError(f"{url!r}: empty connection string")
    if url != url.strip():
        raise EndpointError(f"{url!r}: leading or trailing white space")
    low = url.lower()
    for pre in UNSUPPORTED:
        if low.startswith(pre):
            raise EndpointError(f"{url!r}: {pre[:-1]} links are not supported (use udpin:, udpout:, "
                                "udpbcast:, tcp:, tcpin: HOST:PORT, uds:PATH or a serial DEVICE[,BAUD])")
    scheme, sep, rest = url.partition(":")
    kind = _ALIASES.get(scheme, scheme)
    if sep and kind in ("uds", "unix"):
        if not rest:
            raise EndpointError(f"{url!r}: the socket path is missing")
        return Endpoint(url, "uds", device=rest)
    if sep and kind in INBOUND + OUTBOUND:
        if rest.count(":") == 0:
            raise EndpointError(f"{url!r}: the port is missing (expected {scheme}:HOST:PORT)")
        if rest.count(":") > 1:
            raise EndpointError(f"{url!r}: expected {scheme}:HOST:PORT (IPv6 addresses are not "
                                "supported by pymavlink)")
        h, _, p = rest.partition(":")
        port = _port(url, p, kind)
        return Endpoint(url, kind, host=_host(url, h, kind), port=port)
    if sep and "/" not in scheme and "\\" not in scheme:
        if rest.count(":") == 0 and "/" not in rest:
            # pymavlink's bare HOST:PORT: a UDP listener
            return Endpoint(url, "udpin", host=_host(url, scheme, "udpin"), port=_port(url, rest, "udpin"))
        raise EndpointError(f"{url!r}: unknown connection kind {scheme + ':'!r} (use udpin:, udpout:, "
                            "udpbcast:, tcp:, tcpin: HOST:PORT, uds:PATH or a serial DEVICE[,BAUD])")
    # a serial device, DEVICE or DEVICE,BAUD
    if sep:
        # pymavlink opens any string with a ':' in it as UDP HOST:PORT
        raise EndpointError(f"{url!r}: a serial device path must not contain ':' (pymavlink would "
                            "open it as UDP HOST:PORT); use the /dev/ttyXXX it links to")
    device, comma, baud_s = url.rpartition(",")
    if not comma:
        return Endpoint(url, "serial", device=url)
    if not device:
        raise EndpointError(f"{url!r}: the serial device is missing (expected DEVICE,BAUD)")
    if "," in device:
        raise EndpointError(f"{url!r}: expected DEVICE,BAUD with one comma")
    if not baud_s.isdigit() or int(baud_s) <= 0:
        raise EndpointError(f"{url!r}: baud rate {baud_s!r} is not a positive integer")
    return Endpoint(url, "serial", device=device, baud=int(baud_s))


def check_connect(url: str) -> Endpoint:
    """:func:`parse_connect`, then what can be checked without opening the link: the host
    resolves (IPv4, as pymavlink's sockets), a listening address can be bound, a serial
    device exists and is a character device. Raises :class:`EndpointError`."""
    ep = parse_connect(url)
    if ep.is_socket and ep.host:
        try:
            socket.getaddrinfo(ep.host, ep.port, socket.AF_INET)
        except (socket.gaierror, UnicodeError) as e:
            why = e.strerror if isinstance(e, socket.gaierror) and e.strerror else str(e)
            raise EndpointError(f"{url!r}: cannot resolve host {ep.host!r} ({why})") from None
    if ep.listens:
        # the same options as pymavlink's listening sockets, so the probe fails exactly when
        # the link's bind would (an address that is not this machine's, a port in use for TCP)
        udp = ep.kind == "udpin"
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM if udp else socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((ep.host, ep.port))
        except OSError as e:
            raise EndpointError(f"{url!r}: cannot listen on {ep.host or '*'}:{ep.port} "
                                f"({e.strerror or e})") from None
        finally:
            s.close()
    if ep.kind == "serial":
        try:
            st = os.stat(ep.device)
        except OSError as e:
            raise EndpointError(f"{url!r}: serial device {ep.device}: {e.strerror}") from None
        if not stat.S_ISCHR(st.st_mode):
            what = "a directory" if stat.S_ISDIR(st.st_mode) else "a regular file" if \
                stat.S_ISREG(st.st_mode) else "not a character device"
            raise EndpointError(f"{url!r}: {ep.device} is {what}, not a serial device")
    return ep
