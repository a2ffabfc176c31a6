"""systemd/roam-mav.service: the required settings, and ``systemd-analyze verify`` where present."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parent.parent / "systemd" / "roam-mav.service"


def _unit():
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read(UNIT)
    return cp


def test_unit_settings():
    s = _unit()["Service"]
    assert s["Type"] == "notify" and s["Restart"] == "on-failure"
    assert s["WatchdogSec"] and s["User"] == "roam-mav"
    assert s["NoNewPrivileges"] == "yes" and s["ProtectSystem"] == "strict"
    assert s["LogsDirectory"] == "roam-mav" and s["StateDirectory"] == "roam-mav"
    assert s["CacheDirectory"] == "roam-mav"  # NUMBA_CACHE_DIR: the kernels' compile cache
    assert s["KillSignal"] == "SIGTERM"
    assert "roam-mav run" in s["ExecStart"]


def test_systemd_analyze_verify(tmp_path):
    """In CI (CI set) this must run; elsewhere it is skipped where systemd is not installed."""
    import os

    exe = Path(sys.executable).with_name("roam-mav")
    missing = [what for what, ok in (("systemd-analyze", shutil.which("systemd-analyze")),
                                     ("the roam-mav console script", exe.exists())) if not ok]
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI must verify the unit, but {' and '.join(missing)} is missing")
        pytest.skip(f"{' and '.join(missing)} not installed")
    unit = tmp_path / "roam-mav.service"
    unit.write_text(UNIT.read_text().replace("/opt/roam-mav/.venv/bin/roam-mav", str(exe)))
    r = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    r = subprocess.run(["systemd-analyze", "security", "--offline=true", str(unit)],
                       capture_output=True, text=True, timeout=60)
    line = [ln for ln in r.stdout.splitlines() if "Overall exposure level" in ln]
    assert line, r.stdout + r.stderr
    level = float(line[0].split(":")[1].split()[0])
    assert level <= 2.5, line[0]


def test_notify_watchdog_and_sigterm(tmp_path):
    """roam-mav run as a child with a notify socket: READY=1, WATCHDOG=1 from the loop, STATUS=,
    and on SIGTERM STOPPING=1, exit 0, the tlog closed."""
    import os
    import signal
    import socket
    import time

    sock_path = str(tmp_path / "notify")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(sock_path)
    srv.settimeout(0.2)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    env = dict(os.environ, NOTIFY_SOCKET=sock_path, WATCHDOG_USEC="400000")
    env.pop("WATCHDOG_PID", None)
    p = subprocess.Popen([sys.executable, "-m", "roam_mav.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                          "--log-dir", str(tmp_path / "tlogs")], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    got = []
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and sum(m == "WATCHDOG=1" for m in got) < 5:
            try:
                got.append(srv.recv(4096).decode())
            except TimeoutError:
                pass
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=15)
        while True:
            try:
                got.append(srv.recv(4096).decode())
            except TimeoutError:
                break
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        srv.close()
    assert p.returncode == 0, out
    assert got[0].startswith("READY=1")
    assert sum(m == "WATCHDOG=1" for m in got) >= 5
    assert "STOPPING=1" in got and any(m.startswith("STATUS=stopped") for m in got)
    tlogs = list((tmp_path / "tlogs").glob("*.tlog"))
    assert len(tlogs) == 1 and "stopped; tlogs:" in out
