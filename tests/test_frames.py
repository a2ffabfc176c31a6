"""NED/FRD <-> ENU/FLU conventions pinned by known poses and by rotation matrices."""

import math

import numpy as np
import pytest

from roam_mav import frames


def test_positions_and_velocities():
    np.testing.assert_array_equal(frames.ned_to_enu([1.0, 2.0, -3.0]), [2.0, 1.0, 3.0])
    np.testing.assert_array_equal(frames.frd_to_flu([0.1, 0.2, 0.3]), [0.1, -0.2, -0.3])


def test_known_poses():
    # nose north, level: NED yaw 0 is ENU yaw +90 deg
    assert frames.euler_ned_to_enu(0.0, 0.0, 0.0) == pytest.approx((0.0, 0.0, math.pi / 2))
    # nose east: NED yaw +90 deg is ENU yaw 0
    assert frames.euler_ned_to_enu(0.0, 0.0, math.pi / 2) == pytest.approx((0.0, 0.0, 0.0))
    # nose up 10 deg (PX4 positive pitch) is negative pitch about FLU's left axis
    assert frames.euler_ned_to_enu(0.0, math.radians(10), math.radians(90))[1] == pytest.approx(
        -math.radians(10))


@pytest.mark.parametrize("seed", range(20))
def test_euler_conversion_agrees_with_rotation_matrices(seed):
    rng = np.random.default_rng(seed)
    roll, pitch, yaw = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
    R_ned_frd = frames.rot_zyx(roll, pitch, yaw)
    R_enu_flu = frames.NED_TO_ENU @ R_ned_frd @ frames.FRD_TO_FLU
    expected = frames.euler_from_rot(R_enu_flu)
    got = frames.euler_ned_to_enu(roll, pitch, yaw)
    np.testing.assert_allclose(np.unwrap(np.array([expected, got]), axis=0), [expected, expected],
                               atol=1e-9)
    # and back
    back = frames.euler_enu_to_ned(*got)
    np.testing.assert_allclose(frames.rot_zyx(*back), R_ned_frd, atol=1e-9)


def test_quaternion_round_trip():
    for rpy in [(0.1, -0.2, 0.3), (0.0, 0.0, math.pi - 0.01), (-0.5, 0.4, -2.0)]:
        q = frames.quat_from_euler(*rpy)
        assert sum(c * c for c in q) == pytest.approx(1.0)
        np.testing.assert_allclose(frames.euler_from_quat(q), rpy, atol=1e-12)
        np.testing.assert_allclose(frames.rot_from_quat(q), frames.rot_zyx(*rpy), atol=1e-12)


def test_state_from_ned():
    x = frames.state_from_ned([1, 2, -3], [0.1, 0.2, -0.3], [0.01, 0.02, 0.03], 0.0, 0.0, 0.0)
    np.testing.assert_allclose(x[:6], [2, 1, 3, 0.2, 0.1, 0.3])
    np.testing.assert_allclose(x[6:9], [0.01, -0.02, -0.03])
    assert x[11] == pytest.approx(math.pi / 2)
