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
    assert s["KillSignal"] == "SIGTERM"
    assert "roam-mav run" in s["ExecStart"]


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_systemd_analyze_verify(tmp_path):
    exe = Path(sys.executable).with_name("roam-mav")
    if not exe.exists():
        pytest.skip("roam-mav console script not installed in this environment")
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
