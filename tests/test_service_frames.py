"""The setpoint direction of roam_mav.frames (controller ENU/FLU -> MAVLink NED/FRD), pinned
against the rotation-matrix definition and against the state direction."""

import math

import numpy as np
import pytest

from roam_mav import frames as f

RNG = np.random.default_rng(7)
ANGLES = [tuple(v) for v in RNG.uniform([-0.8, -0.8, -math.pi], [0.8, 0.8, math.pi], (25, 3))]


@pytest.mark.parametrize("roll,pitch,yaw", ANGLES)
def test_setpoint_quaternion_is_the_ned_frd_rotation(roll, pitch, yaw):
    q, _ = f.attitude_setpoint_to_ned(roll, pitch, yaw, 0.0, 0.0, 0.0)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    # v_enu = R_ef v_flu  =>  v_ned = P R_ef D v_frd  (P: NED<->ENU, D: FRD<->FLU)
    R_nf = f.NED_TO_ENU @ f.rot_zyx(roll, pitch, yaw) @ f.FRD_TO_FLU
    np.testing.assert_allclose(f.rot_from_quat(q), R_nf, atol=1e-12)


@pytest.mark.parametrize("roll,pitch,yaw", ANGLES)
def test_setpoint_inverts_state_from_ned(roll, pitch, yaw):
    rates = tuple(RNG.normal(size=3))
    q, rates_frd = f.attitude_setpoint_to_ned(roll, pitch, yaw, *rates)
    r_n, p_n, y_n = f.euler_from_quat(q)
    x = f.state_from_ned((1.0, 2.0, -3.0), (0.1, 0.2, 0.3), rates_frd, r_n, p_n, y_n)
    np.testing.assert_allclose(x[6:9], rates, atol=1e-12)
    np.testing.assert_allclose(x[9:11], (roll, pitch), atol=1e-9)
    assert abs(f.wrap_pi(x[11] - yaw)) < 1e-9
    np.testing.assert_allclose(x[0:3], (2.0, 1.0, 3.0))
    np.testing.assert_allclose(x[3:6], (0.2, 0.1, -0.3))


def test_known_values():
    # level, nose North: ENU yaw 90 deg is NED yaw 0: identity quaternion
    q, _ = f.attitude_setpoint_to_ned(0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(q, (1, 0, 0, 0), atol=1e-12)
    # nose East (ENU yaw 0) is NED yaw +90 deg
    q, _ = f.attitude_setpoint_to_ned(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(q, (math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)), atol=1e-12)
    # FLU pitch +0.1 (nose down) is FRD pitch -0.1; FLU rates (p, q, r) -> FRD (p, -q, -r)
    q, rates = f.attitude_setpoint_to_ned(0.0, 0.1, math.pi / 2, 0.1, 0.2, 0.3)
    assert f.euler_from_quat(q)[1] == pytest.approx(-0.1)
    assert rates == (0.1, -0.2, -0.3)
    # the thrust axis: FLU pitch > 0 tilts body z towards the nose: with the nose North, the
    # thrust (-z_frd) has a North component
    thrust_ned = f.rot_from_quat(q) @ np.array([0.0, 0.0, -1.0])
    assert thrust_ned[0] > 0.09 and thrust_ned[2] < -0.99


@pytest.mark.parametrize("roll,pitch,yaw", ANGLES[:8])
def test_odometry_body_and_local_velocity(roll, pitch, yaw):
    q, _ = f.attitude_setpoint_to_ned(roll, pitch, yaw, 0.0, 0.0, 0.0)
    v_ned = np.array([0.5, -0.2, 0.1])
    v_frd = f.rot_from_quat(q).T @ v_ned
    a = f.state_from_odometry_ned((1, 2, 3), q, v_ned, (0.1, 0.2, 0.3), vel_in_body=False)
    b = f.state_from_odometry_ned((1, 2, 3), q, v_frd, (0.1, 0.2, 0.3), vel_in_body=True)
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(a[3:6], f.ned_to_enu(v_ned), atol=1e-12)
    np.testing.assert_allclose(a[9:11], (roll, pitch), atol=1e-9)


def test_tilt():
    assert f.tilt_of(0.0, 0.0) == 0.0
    assert f.tilt_of(0.3, 0.0) == pytest.approx(0.3)
    assert f.tilt_of(0.0, -0.4) == pytest.approx(0.4)
    # tilt = angle between body z and world z
    R = f.rot_zyx(0.3, 0.4, 1.0)
    assert f.tilt_of(0.3, 0.4) == pytest.approx(math.acos(R[2, 2]))
