"""Fixtures shared by the service's test files."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

import roam_mav  # noqa: F401  (sets MAVLINK20 before any test imports pymavlink)

sys.path.insert(0, str(Path(__file__).resolve().parent))

# the presets the package ships (roam_mav/presets/*.toml): the config tests and the wheel test
PRESETS = ("attitude", "identify", "paper", "service", "service_demo", "sitl", "sitl_calm", "tuned")

# the public flight logs nobody here wrote (../shared/logs beside the repository, or
# $ROAM_MAV_PUBLIC_LOGS): every log reader is tested on them; never committed
PUBLIC_LOGS = Path(os.environ.get("ROAM_MAV_PUBLIC_LOGS")
                   or Path(__file__).resolve().parent.parent.parent / "shared" / "logs")


def public_logs() -> list[Path]:
    """The public logs (their README left out), or a skip that says where they were looked for."""
    if not PUBLIC_LOGS.is_dir():
        pytest.skip(f"the public logs are not here ({PUBLIC_LOGS}: ../shared/logs beside the "
                    "repository, or $ROAM_MAV_PUBLIC_LOGS)")
    return sorted(p for p in PUBLIC_LOGS.iterdir() if p.is_file() and p.name != "README.md")


@pytest.fixture
def running(tmp_path):
    """Services on free ports (test_service_link.Running: the service's own loop in a thread),
    stopped with their autopilot peers closed when the test ends."""
    from test_service_link import Running

    made = []

    def make(**kw):
        r = Running(tmp_path, **kw)
        made.append(r)
        return r

    yield make
    for r in made:
        if r.thread.is_alive():
            r.stop()
        for peer in r.peers:
            peer.close()


@pytest.fixture
def sitl_start():
    """``start(*args, config=..., lockstep=True) -> (client, process)``: a ``roam-sitl``
    process and a ground-station client on it, after its first HEARTBEAT; all closed after the
    test."""
    from roam_mav.harness.sitlproc import Client, SitlProcess

    made = []

    def _start(*args, **kw):
        c = Client()
        p = SitlProcess(c, *args, **kw)
        made.append((c, p))
        c.wait(lambda: "HEARTBEAT" in c.last, 15, "the first HEARTBEAT")
        return c, p

    yield _start
    for c, p in made:
        p.close()
        c.close()
