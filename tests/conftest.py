"""Fixtures shared by the service's test files."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

import roam_mav  # noqa: F401  (sets MAVLINK20 before any test imports pymavlink)

sys.path.insert(0, str(Path(__file__).resolve().parent))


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
