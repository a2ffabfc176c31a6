"""Helpers to run roam-sitl as a real process and talk to it over real UDP (tests, benchmark).

``SitlProcess`` starts ``python -m sitl.main`` with a link to a local UDP port chosen by the
OS (bound to port 0, never a fixed port) and always stops it (``close`` sends SIGTERM, then
kills). ``Client`` is a pymavlink ``udpin`` endpoint on that port with one receive loop that
dispatches every message into ``last`` (by type), ``acks``, ``texts`` and optional callbacks.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parent.parent.parent  # the checkout (roam_mav/harness/ -> /)


class Client:
    def __init__(self, system_id: int = 1, component_id: int = 191, signing_key: bytes | None = None):
        """``signing_key``: sign everything sent and accept only frames signed with it
        (pymavlink's own signing: the SITL and the service verify it with roam_mav.mavsign)."""
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=system_id,
                                               source_component=component_id)
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.port = self.conn.port.getsockname()[1]
        self.last: dict = {}
        self.counts: dict = defaultdict(int)
        self.acks: list = []
        self.texts: list[str] = []
        self.handlers: dict = {}
        self.log: list = []          # (type, msg) of every message when record=True
        self.record = False

    @property
    def mav(self):
        return self.conn.mav

    def pump(self, timeout: float = 0.0) -> int:
        """Dispatch every waiting message; wait up to ``timeout`` for the first. Returns count."""
        n = 0
        deadline = time.monotonic() + timeout
        while True:
            m = self.conn.recv_msg()
            if m is None:
                if n or time.monotonic() >= deadline:
                    return n
                select.select([self.conn.port], [], [], max(0.0, min(0.05, deadline - time.monotonic())))
                continue
            n += 1
            t = m.get_type()
            self.last[t] = m
            self.counts[t] += 1
            if self.record:
                self.log.append((t, m))
            if t == "COMMAND_ACK":
                self.acks.append(m)
            elif t == "STATUSTEXT":
                self.texts.append(m.text)
            h = self.handlers.get(t)
            if h is not None:
                h(m)

    def wait(self, pred, timeout: float = 10.0, what: str = "condition"):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.pump(0.05)
            r = pred()
            if r:
                return r
        raise TimeoutError(f"timed out after {timeout} s waiting for {what}")

    def command(self, cmd: int, *params: float, target=(1, 1), timeout: float = 5.0):
        p = list(params) + [0.0] * (7 - len(params))
        n0 = len(self.acks)
        self.mav.command_long_send(target[0], target[1], cmd, 0, *p)
        return self.wait(lambda: next((a for a in self.acks[n0:] if a.command == cmd), None), timeout,
                         f"COMMAND_ACK for {cmd}")

    def close(self) -> None:
        self.conn.close()


class SitlProcess:
    def __init__(self, client: Client, *args: str, config: str = "configs/sitl_calm.toml",
                 lockstep: bool = True):
        cmd = [sys.executable, "-m", "sitl.main", "--config", str(ROOT / config),
               "--link", f"udpout:127.0.0.1:{client.port}", *args]
        if lockstep:
            cmd.append("--lockstep")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.output = ""

    def close(self, timeout: float = 5.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self.output += out or ""
        return self.proc.returncode
