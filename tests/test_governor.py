"""The reference governor (roam_mav/reference/governor.py) and the geofence
(roam_mav/reference/fence.py), without sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roam_mav.paths import Figure8Path, HoverPath, Path
from roam_mav.reference.fence import Fence, FencedPath
from roam_mav.reference.governor import GovernedPath, GovernorLimits

LIM = GovernorLimits(speed_m_s=2.0, accel_m_s2=2.5, jerk_m_s3=8.0, yaw_rate_rad_s=0.4)
DT = 0.02
T = np.arange(0.0, 12.0, DT)


def rollout(src: Path, pos, vel, acc=None, yaw=None, lim=LIM, t=T):
    g = GovernedPath(src, lim, 0.0, pos, vel, acc, yaw, DT)
    return g, g.eval(t)


def check_limits(vel, acc, g, lim=LIM, v0=0.0):
    speed = np.linalg.norm(vel, axis=1)
    assert speed.max() <= max(lim.speed_m_s * 1.01, v0 + 1e-9), speed.max()
    assert np.linalg.norm(acc, axis=1).max() <= lim.accel_m_s2 + 1e-9
    assert np.linalg.norm(g.jerk_at(T), axis=1).max() <= lim.jerk_m_s3 + 1e-9


def test_a_5_m_step_arrives_without_overshoot_within_the_limits():
    g, (pos, vel, acc, _) = rollout(HoverPath((5.0, 0.0, 1.0)), [0, 0, 1], [0, 0, 0])
    assert pos[:, 0].max() - 5.0 < 0.01 * 5.0
    check_limits(vel, acc, g)
    assert np.linalg.norm(vel, axis=1).max() > 0.95 * LIM.speed_m_s  # it does use the speed
    arrive = T[np.argmax(np.abs(pos[:, 0] - 5.0) < 0.05)]
    assert arrive < 5.0, arrive
    assert np.abs(pos[-1] - [5, 0, 1]).max() < 1e-3


def test_starts_from_the_measured_motion_and_comes_back_within_the_limits():
    """Engaged at 2 m/s east with the reference at the engage point: the governor starts at
    2 m/s (no step in the velocity the MPC is asked for), brakes within the acceleration and
    jerk limits and returns."""
    g, (pos, vel, acc, _) = rollout(HoverPath((0.0, 0.0, 1.0)), [0, 0, 1], [2.0, 0, 0])
    np.testing.assert_allclose(vel[0], [2.0, 0, 0])
    np.testing.assert_allclose(pos[0], [0, 0, 1])
    check_limits(vel, acc, g, v0=2.0)
    assert np.abs(pos[-1] - [0, 0, 1]).max() < 1e-3
    # braking from 2 m/s at 2.5 m/s^2 takes at least 0.8 m
    assert 0.8 < pos[:, 0].max() < 1.5


def test_faster_than_the_limit_at_the_start_decelerates_at_the_limit():
    g, (pos, vel, acc, _) = rollout(HoverPath((0.0, 0.0, 1.0)), [0, 0, 1], [5.0, 0, 0])
    check_limits(vel, acc, g, v0=5.0)
    assert np.linalg.norm(vel[-100:], axis=1).max() < 1e-3


def test_a_source_within_the_limits_is_followed_exactly_once_reached():
    src = Figure8Path((0.0, 0.0, 1.0), (1.0, 0.5), 12.0)
    g, (pos, vel, acc, _) = rollout(src, [0.5, -0.3, 0.8], [0, 0, 0])
    p_src, v_src, a_src, _ = src.eval(T)
    late = T > 6.0
    assert np.abs(pos[late] - p_src[late]).max() < 1e-4
    assert np.abs(vel[late] - v_src[late]).max() < 1e-3
    check_limits(vel, acc, g)


def test_a_source_faster_than_the_limit_is_flown_at_the_limit():
    src = Figure8Path((0.0, 0.0, 1.0), (4.0, 2.0), 4.0)  # peaks at 6.3 m/s
    g, (pos, vel, acc, _) = rollout(src, [0, 0, 1], [0, 0, 0])
    check_limits(vel, acc, g)
    assert np.all(np.isfinite(pos))


def test_off_grid_times_are_the_grid_rows_expanded_exactly():
    g, (pos, vel, acc, _) = rollout(HoverPath((5.0, 0.0, 1.0)), [0, 0, 1], [0, 0, 0])
    t = np.array([1.0, 1.013, 1.02 - 1e-12, 1.02])
    p, v, a, _ = g.eval(t)
    assert np.abs(p[2] - p[3]).max() < 1e-9 and np.abs(v[2] - v[3]).max() < 1e-9
    # the Taylor expansion of row 1.0 s matches a finite difference of the positions
    h = 1e-4
    pp = g.eval(np.array([1.013 - h, 1.013 + h]))[0]
    np.testing.assert_allclose((pp[1] - pp[0]) / (2 * h), v[1], atol=1e-6)


def test_yaw_turns_the_short_way_at_the_yaw_rate_limit():
    g, (_, _, _, yaw) = rollout(HoverPath((0.0, 0.0, 1.0), yaw=math.radians(170)), [0, 0, 1],
                                [0, 0, 0], yaw=math.radians(-170))
    rate = np.diff(yaw) / DT
    assert np.abs(rate).max() <= LIM.yaw_rate_rad_s + 1e-9
    assert rate[0] < 0  # -170 -> 170 deg is 20 deg the negative way
    err = (yaw[-1] - math.radians(170) + math.pi) % (2 * math.pi) - math.pi
    assert abs(err) < 1e-6


def test_hours_of_flight_keep_the_rollout_bounded():
    g = GovernedPath(Figure8Path(), LIM, 0.0, [0, 0, 1], [0, 0, 0], dt=DT)
    offs = DT * np.arange(0, 51)
    for k in range(0, 30000, 7):  # 10 min at 50 Hz, evaluated the way the controller does
        g.eval(k * DT + offs)
    assert len(g._buf) < 2000


def test_a_non_finite_start_or_source_is_refused():
    with pytest.raises(ValueError):
        GovernedPath(HoverPath(), LIM, 0.0, [math.nan, 0, 0], [0, 0, 0])

    class Bad(HoverPath):
        def eval(self, t):
            p, v, a, y = super().eval(t)
            p[len(p) // 2:] = math.nan
            return p, v, a, y

    g = GovernedPath(Bad(), LIM, 0.0, [0, 0, 1], [0, 0, 0])
    with pytest.raises(ValueError):
        g.eval(np.arange(0, 10, DT))


# -- the fence --------------------------------------------------------------------------------

def test_box_fence_clamps_positions_and_the_feed_forward_out_of_it():
    f = Fence("box", (-1, -2, 0), (1, 2, 3))
    pos, vel, acc, out = f.clamp([[2.0, 0, 1], [0, 0, 1], [0, -5, 4]], [[1, 1, 0], [1, 1, 1], [0, -1, 1]],
                                 [[1, 0, 0], [0, 0, 0], [0, 0, -1]])
    np.testing.assert_allclose(pos, [[1, 0, 1], [0, 0, 1], [0, -2, 3]])
    np.testing.assert_allclose(vel, [[0, 1, 0], [1, 1, 1], [0, 0, 0]])
    np.testing.assert_allclose(acc, [[0, 0, 0], [0, 0, 0], [0, 0, -1]])  # inward kept
    assert out.tolist() == [True, False, True]


def test_cylinder_fence_clamps_radially_and_in_height():
    f = Fence("cylinder", (0, 0, 0), (0, 0, 5), center=(1.0, 1.0), radius=2.0)
    pos, vel, _, out = f.clamp([[5.0, 1.0, 6.0], [1.5, 1.0, 1.0]], [[1.0, 1.0, 0.0], [3, 0, 0]])
    np.testing.assert_allclose(pos, [[3.0, 1.0, 5.0], [1.5, 1.0, 1.0]])
    np.testing.assert_allclose(vel, [[0.0, 1.0, 0.0], [3, 0, 0]])
    assert out.tolist() == [True, False]


def test_a_fenced_source_governed_stays_inside_and_counts():
    fence = Fence("box", (-1, -1, 0), (1, 1, 2))
    src = FencedPath(HoverPath((5.0, 0.0, 1.0)), fence)
    g, (pos, vel, acc, _) = rollout(src, [0, 0, 1], [0, 0, 0])
    assert pos[:, 0].max() <= 1.0 + 1e-3
    assert src.clamped > 0
    assert abs(pos[-1, 0] - 1.0) < 1e-3 and fence.contains(pos[:1])[0]


@pytest.mark.parametrize("accel, ratio, w", [(0.5, 2.0, 3.0), (1.0, 2.0, 3.0), (2.5, 2.0, 1.0),
                                             (2.5, 3.0, 3.0), (4.0, 2.0, 3.0), (8.0, 20.0, 3.0)])
def test_steps_of_any_size_within_the_configurable_limits_do_not_overshoot(accel, ratio, w):
    """The service's config allows a bandwidth up to 3 rad/s and jerk >= 2 x acceleration."""
    for vmax in (0.5, 2.0, 5.0):
        lim = GovernorLimits(vmax, accel, ratio * accel, 0.4, w)
        for d in (0.05, 0.3, 0.5, 2.0, 5.0, 20.0):
            g, (pos, vel, acc, _) = rollout(HoverPath((d, 0.0, 1.0)), [0, 0, 1], [0, 0, 0], lim=lim,
                                            t=np.arange(0.0, 60.0, DT))
            assert pos[:, 0].max() - d < 0.005 * d, (vmax, d)
            assert np.linalg.norm(vel, axis=1).max() <= 1.01 * vmax
            assert np.linalg.norm(acc, axis=1).max() <= accel + 1e-9
