"""State assembly from LOCAL_POSITION_NED + ATTITUDE (roam_mav.service.state): pairing within
a period, odd timestamps, reboots on evidence only, plausibility and innovation gates."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from roam_mav.service.config import StateConfig
from roam_mav.service.state import Reboot, StateInput


def lpn(t, x=0.0, y=0.0, z=-2.0, vx=0.0, vy=0.0, vz=0.0):
    return SimpleNamespace(time_boot_ms=t, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz)


def att(t, roll=0.0, pitch=0.0, yaw=0.0):
    return SimpleNamespace(time_boot_ms=t, roll=roll, pitch=pitch, yaw=yaw, rollspeed=0.0,
                           pitchspeed=0.0, yawspeed=0.0)


class Feed:
    def __init__(self, **cfg):
        self.s = StateInput(StateConfig(**cfg))
        self.used = []   # (time_ms of the state, its x position) per fresh state

    def pos(self, t, **kw):
        self.s.on_local_position(lpn(t, **kw))
        self._take()

    def att(self, t, **kw):
        self.s.on_attitude(att(t, **kw))
        self._take()

    def both(self, t, **kw):
        self.att(t)
        self.pos(t, **kw)

    def _take(self):
        got = self.s.take(0.0)
        if got is not None:
            self.used.append((round(got[1] * 1000), got[0][1]))  # ENU y = NED x


def test_one_lost_attitude_costs_one_period_not_the_flight():
    """Defect 3: with max_skew 30 ms one odd frame paired every later ATTITUDE with the previous
    period's position."""
    f = Feed()
    for k in range(10):
        f.both(1000 + 20 * k, x=0.01 * k)
    f.pos(1200, x=0.10)                   # its ATTITUDE is lost
    f.pos(1210, x=0.105)                  # an extra position off the grid
    for k in range(11, 40):
        f.both(1000 + 20 * k, x=0.01 * k)
    times = [t for t, _ in f.used]
    assert 1200 not in times and 1210 not in times
    assert times[-29:] == [1000 + 20 * k for k in range(11, 40)]   # every later period, in step
    assert all(x == pytest.approx(0.01 * (t - 1000) / 20) for t, x in f.used)


def test_skew_must_stay_inside_a_period():
    f = Feed(evidence=1)
    f.att(1000)
    f.pos(1015)     # 15 ms apart: not one state (max_skew 9 ms)
    assert f.used == []
    f.pos(1008)
    assert [t for t, _ in f.used] == [1008]


def test_one_future_or_old_frame_neither_reboots_nor_locks_out():
    """Defect 7 and 5's cousin: a single frame a day ahead or far back changes nothing."""
    f = Feed()
    for k in range(5):
        f.both(1000 + 20 * k)
    f.att(1000 + 86_400_000)             # a day ahead
    f.pos(100)                            # far back (a reboot would look like this)
    for k in range(5, 30):
        f.both(1000 + 20 * k)
    assert len(f.used) == 28              # all genuine states after the gate's first two
    assert f.s.counters["reboots"] == 0


def test_a_real_reboot_needs_consistent_evidence():
    f = Feed()
    for k in range(10):
        f.both(50_000 + 20 * k)
    with pytest.raises(Reboot):
        for k in range(10):
            f.both(300 + 20 * k)          # the autopilot's clock starts again, consistently
    assert f.s.counters["reboots"] == 1


def test_absurd_values_are_never_flown():
    """Defect 6: finite but absurd values from the autopilot's ids."""
    f = Feed()
    for k in range(5):
        f.both(1000 + 20 * k)
    n = len(f.used)
    f.both(1100, x=1e30)
    f.both(1120, x=3e38)
    f.att(1140, roll=math.nan)
    f.pos(1140)
    f.both(1160, vx=900.0)
    assert len(f.used) == n
    assert f.s.counters["implausible"] >= 4


def test_innovation_gate_rejects_a_jump_and_reseeds_after_an_outage():
    f = Feed()
    for k in range(5):
        f.both(1000 + 20 * k)
    n = len(f.used)
    f.both(1100, x=5.0)                   # 5 m in 20 ms
    assert len(f.used) == n and f.s.counters["gated"] == 1
    f.both(1120, x=0.0)                   # the genuine stream goes on
    assert len(f.used) == n + 1
    # after a 1.9 s outage: a new timeline (3 states confirm it), then 3 consistent states
    # re-seed the gate before one is flown
    for k in range(6):
        f.both(3000 + 20 * k, x=1.0)
    assert [t for t, _ in f.used[n + 1:]] == [3080, 3100]
    assert f.s.counters["timeline_jumps"] == 1 and f.s.counters["gate_seeding"] >= 2
