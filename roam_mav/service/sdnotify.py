"""systemd notifications (READY, WATCHDOG, STATUS, STOPPING) without a dependency.

Writes datagrams to ``$NOTIFY_SOCKET`` (a leading '@' is the abstract namespace). A no-op
when the service does not run under systemd. ``watchdog(now)`` sends WATCHDOG=1 when it is
due: every quarter of ``$WATCHDOG_USEC`` (systemd wants one every half at the latest).
"""

from __future__ import annotations

import os
import socket
import time


class Notifier:
    def __init__(self, env=None):
        env = os.environ if env is None else env
        addr = env.get("NOTIFY_SOCKET", "")
        self.sock = None
        self.addr = None
        if addr:
            if addr.startswith("@"):
                addr = "\0" + addr[1:]
            self.addr = addr
            try:
                self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self.sock.setblocking(False)
            except OSError:
                self.sock = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        self.watchdog_s = None
        if usec.isdigit() and (not pid or pid == str(os.getpid())):
            self.watchdog_s = int(usec) / 1e6
        self._next_wd = 0.0
        self.sent = 0

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    def notify(self, text: str) -> None:
        if self.sock is None:
            return
        try:
            self.sock.sendto(text.encode(), self.addr)
            self.sent += 1
        except OSError:
            pass

    def ready(self, status: str = "") -> None:
        self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def status(self, status: str) -> None:
        self.notify(f"STATUS={status}")

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def watchdog(self, now: float | None = None) -> None:
        """Feed the watchdog if due (cheap when not)."""
        if self.watchdog_s is None or self.sock is None:
            return
        now = time.monotonic() if now is None else now
        if now >= self._next_wd:
            self._next_wd = now + self.watchdog_s / 4.0
            self.notify("WATCHDOG=1")
