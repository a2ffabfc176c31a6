"""The model against references that can be audited: finite differences of Eq. (3) and a fine
RK4 integration of the continuous linear model."""

import math

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.model import (
    E_CONT,
    Params,
    discretize,
    dynamics,
    hover_point,
    jacobian,
    linearize,
    rk4_step,
)


@pytest.fixture(scope="module")
def params():
    return Params.from_config(load_config("paper").vehicle)


def fd_jacobian(x, u, p, eps=1e-6):
    A = np.zeros((12, 12))
    B = np.zeros((12, 4))
    for i in range(12):
        dx = np.zeros(12)
        dx[i] = eps
        A[:, i] = (dynamics(x + dx, u, p) - dynamics(x - dx, u, p)) / (2 * eps)
    for i in range(4):
        du = np.zeros(4)
        du[i] = eps
        B[:, i] = (dynamics(x, u + du, p) - dynamics(x, u - du, p)) / (2 * eps)
    return A, B


@pytest.mark.parametrize("yaw", [0.0, math.radians(45), -2.0])
def test_jacobian_at_hover_matches_finite_differences(params, yaw):
    x, u = hover_point(params, yaw)
    A, B = jacobian(x, u, params)
    Af, Bf = fd_jacobian(x, u, params)
    np.testing.assert_allclose(A, Af, atol=1e-6)
    np.testing.assert_allclose(B, Bf, atol=1e-6)


def test_jacobian_away_from_hover_matches_finite_differences(params):
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.normal(0, 0.3, 12)
        u = np.array([7.0, 0.01, -0.02, 0.005])
        A, B = jacobian(x, u, params)
        Af, Bf = fd_jacobian(x, u, params)
        np.testing.assert_allclose(A, Af, atol=1e-5)
        np.testing.assert_allclose(B, Bf, atol=1e-6)


def test_hover_signs_follow_eq3_not_eq5(params):
    """The paper's Eq. (5) has the sign wrong: at psi = 0, du/dt = +g theta and dv/dt = -g phi."""
    A, _ = jacobian(*hover_point(params, 0.0), params)
    assert A[3, 10] == pytest.approx(params.g)
    assert A[4, 9] == pytest.approx(-params.g)
    # the nonlinear model agrees: positive pitch (about FLU y, nose down) tilts thrust to +x
    x = np.zeros(12)
    x[10] = 0.01
    f = dynamics(x, np.array([params.hover_thrust, 0, 0, 0]), params)
    assert f[3] > 0


def test_hover_is_an_equilibrium(params):
    x, u = hover_point(params, 0.7)
    np.testing.assert_allclose(dynamics(x, u, params), 0.0, atol=1e-12)


def test_zoh_discretization_matches_fine_rk4(params):
    lin = linearize(params, math.radians(30), 0.02)
    rng = np.random.default_rng(0)
    x0 = rng.normal(0, 0.2, 12)
    u = rng.normal(0, 0.5, 4)
    d = rng.normal(0, 0.5, 6)

    def f(x):
        return lin.Ac @ x + lin.Bc @ u + lin.Ec @ d

    x = x0.copy()
    n = 2000
    h = 0.02 / n
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(lin.A @ x0 + lin.B @ u + lin.E @ d, x, atol=1e-11)


def test_disturbance_matrix_acts_on_the_six_acceleration_rows(params):
    assert E_CONT.shape == (12, 6)
    np.testing.assert_array_equal(E_CONT[3:9], np.eye(6))
    assert not E_CONT[:3].any() and not E_CONT[9:].any()
    A, B, E = discretize(np.zeros((12, 12)), np.zeros((12, 4)), E_CONT, 0.1)
    np.testing.assert_allclose(E[3:9], 0.1 * np.eye(6))


def _composite(x, u, p, loop):
    """Eq. (3) driven through the modelled attitude loop: u = [T, phi_sp, theta_sp, r_sp]."""
    from roam_mav.model import attitude_loop_torques

    return dynamics(x, np.concatenate(([u[0]], attitude_loop_torques(x, u, p, loop))), p)


@pytest.mark.parametrize("yaw", [0.0, math.radians(45), -2.0])
def test_attitude_input_model_is_the_jacobian_of_eq3_through_the_attitude_loop(params, yaw):
    loop = load_config("attitude").mpc.attitude_loop
    lm = linearize(params, yaw, 0.02, loop)
    x0, u0 = hover_point(params, yaw)
    eps = 1e-6
    A = np.column_stack([(_composite(x0 + e, u0, params, loop) - _composite(x0 - e, u0, params, loop))
                         / (2 * eps) for e in np.eye(12) * eps])
    B = np.column_stack([(_composite(x0, u0 + e, params, loop) - _composite(x0, u0 - e, params, loop))
                         / (2 * eps) for e in np.eye(4) * eps])
    np.testing.assert_allclose(lm.Ac, A, atol=1e-6)
    np.testing.assert_allclose(lm.Bc, B, atol=1e-6)
    # the attitude loop itself: a roll setpoint step settles the roll there (second order,
    # gain attitude_p / rate_tau_s); the yaw rate input is the yaw rate at steady state
    assert lm.Bc[6, 1] == pytest.approx(loop.attitude_p[0] / loop.rate_tau_s[0])
    ss = np.linalg.solve(lm.Ac[6:12, 6:12][[0, 1, 2, 3, 4], :][:, [0, 1, 2, 3, 4]],
                         -lm.Bc[6:11, 1])
    assert ss[3] == pytest.approx(1.0)  # phi = phi_sp
    assert lm.Bc[8, 3] == pytest.approx(1.0 / loop.rate_tau_s[2])


@pytest.mark.parametrize("rate_i", [(0.0, 0.0, 0.0), (10.0, 10.0, 5.0)])
def test_inner_states_follow_the_nonlinear_plant_with_its_rotor_lag_and_integrators(rate_i):
    """The model with inner-loop states (rotor_lag_s as four states, rate_i as three more): an
    attitude and thrust step flown open loop through the modelled attitude loop, its rate
    integrators and first-order rotors (RK4 at 10 sub-steps, the rotors' lag and the
    integrators per sub-step, as ``roam_mav.sim`` flies them) is what Aa, Ba predict; the
    rotor states are the thrust and torques the rotors give."""
    from roam_mav.inputs import input_model

    cfg = load_config("attitude", {"mpc": {"attitude_loop": {"rotor_model": "state",
                                                             "rate_i": list(rate_i)}}})
    p = Params.from_config(cfg.vehicle)
    im = input_model(cfg.mpc)
    m = im.linearize(p, 0.0)
    n = 16 if not any(rate_i) else 19
    assert m.inner_states and m.Aa.shape == (n, n) and m.Ba.shape == (n, 4)
    assert (m.n_rotor, m.n_integ) == (4, 3 if any(rate_i) else 0)
    assert np.array_equal(m.A, linearize(p, 0.0, m.ts, cfg.mpc.attitude_loop).A)  # the 12 stay
    lag, sub = cfg.mpc.attitude_loop.rotor_lag_s, 10
    h = m.ts / sub
    a = 1.0 - math.exp(-h / lag)
    trim = np.array([p.hover_thrust, 0.0, 0.0, 0.0])
    u = np.array([0.3, 0.1, -0.05, 0.1])
    x, act, z = np.zeros(12), trim.copy(), np.zeros(n)
    integ = np.zeros(3) if any(rate_i) else None
    big = np.full(4, 1e3)
    for _ in range(10):
        for _ in range(sub):
            act += a * (im.plant_wrench(x, u + trim, p, -big, big, integ) - act)
            if integ is not None:
                im.integrate(integ, x, u + trim, h)
            x = rk4_step(x, act, p, None, h)
        z = m.Aa @ z + m.Ba @ u
        assert np.allclose(z[12:16], act - trim, atol=0.01 * np.abs(act - trim).max())
        assert np.allclose(z[3:12], x[3:12], atol=0.1 * np.abs(x[3:12]).max())
        if integ is not None:
            assert np.allclose(z[16:], integ, atol=0.02 * np.abs(integ).max())
    # and without the inner-loop states the 12 states run ahead of the plant
    z12 = np.zeros(12)
    for _ in range(10):
        z12 = m.A @ z12 + m.B @ u
    e16, e12 = np.abs(z[3:12] - x[3:12]).max(), np.abs(z12[3:12] - x[3:12]).max()
    print(f"after 10 periods: {n} states off by {e16:.2g}, 12 states by {e12:.2g}")
    assert e12 > 5 * e16
    # a 'delay' preset keeps the 12-state model (with no integrator)
    as_delay = input_model(load_config("attitude", {"mpc": {"attitude_loop": {
        "rotor_model": "delay", "rate_i": [0.0, 0.0, 0.0]}}}).mpc)
    assert not as_delay.linearize(p, 0.0).inner_states and as_delay.lag_as_delay_s == lag
    assert im.lag_as_delay_s == 0.0 and im.rotor_lag_s == lag


def test_rate_integrators_without_a_rotor_lag_are_15_states():
    """Rotors that follow at once (rotor_lag_s = 0) with a rate integrator: the 12 states and
    the three integrators, the torque J (e / rate_tau + i) straight into Eq. (3)."""
    cfg = load_config("attitude", {"mpc": {"attitude_loop": {"rotor_lag_s": 0.0}}})
    p = Params.from_config(cfg.vehicle)
    m = linearize(p, 0.0, cfg.mpc.ts_s, cfg.mpc.attitude_loop, 0.0)
    assert m.Aa.shape == (15, 15) and (m.n_rotor, m.n_integ) == (0, 3)
    # with empty integrators and no input, the first step is the 12-state model's
    x = np.zeros(12)
    x[6] = 0.1
    assert np.allclose((m.Aa @ np.concatenate([x, np.zeros(3)]))[:12], m.A @ x, atol=1e-3)
    # a steady rate error fills the integrator at rate_i
    z = m.Aa @ np.concatenate([x, np.zeros(3)])
    assert z[12] == pytest.approx(-10.0 * 0.1 * cfg.mpc.ts_s, rel=0.2)
