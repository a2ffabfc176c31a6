"""Observers: convergence on a constant disturbance, tracking of the paper's sinusoid, the sign
convention d_hat -> d (the paper's two signs disagree)."""

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.model import Params, linearize
from roam_mav.observers import AstSmo, KalmanDisturbanceObserver
from roam_mav.sim import simulate

CONST = np.array([0.6, -0.4, 0.3, 0.2, -0.3, 0.1])


def linear_plant_estimates(obs, cfg, d_of_t, seconds):
    """The observer's own (linear, discrete) model as the plant, open loop: the estimate must
    converge to the disturbance itself (d_hat -> d, not -d)."""
    lin = linearize(Params.from_config(cfg.vehicle), 0.0, cfg.mpc.ts_s)
    x = np.zeros(12)
    u_dev = np.array([0.1, 0.0, 0.0, 0.0])
    est = []
    for k in range(int(seconds / cfg.mpc.ts_s)):
        est.append(np.array(obs.update(x, u_dev, lin)))
        x = lin.A @ x + lin.B @ u_dev + lin.E @ d_of_t(k * cfg.mpc.ts_s)
    return np.array(est)


@pytest.mark.parametrize("preset", ["tuned", "paper"])
def test_ast_smo_converges_to_a_constant_disturbance_with_the_right_sign(preset):
    cfg = load_config(preset)
    obs = AstSmo(cfg.observer.ast_smo, cfg.mpc.ts_s)
    seconds = 5.0 if preset == "tuned" else 60.0  # the paper's literal gains are slow
    est = linear_plant_estimates(obs, cfg, lambda t: CONST, seconds)
    final = est[-int(1.0 / cfg.mpc.ts_s):].mean(axis=0)
    np.testing.assert_allclose(final, CONST, atol=0.02)


def test_kalman_observer_converges_to_a_constant_disturbance():
    cfg = load_config("tuned")
    obs = KalmanDisturbanceObserver(cfg.observer.kf, cfg.mpc.ts_s)
    est = linear_plant_estimates(obs, cfg, lambda t: CONST, 4.0)
    np.testing.assert_allclose(est[-25:].mean(axis=0), CONST, atol=0.02)


@pytest.mark.parametrize("observer", ["ast_smo", "kf"])
def test_observers_converge_on_a_constant_disturbance_in_closed_loop(observer):
    """Nonlinear plant, ROAM flying the paper path: the lumped estimate settles on the true
    constant disturbance (the model mismatch it also absorbs is small at these tilts)."""
    cfg = load_config("tuned", {"disturbance": {"amplitude": [0.0] * 6, "noise_std": [0.0] * 6,
                                                "constant": list(CONST)},
                                "controllers": {"roam": {"observer": observer}}})
    r = simulate(cfg, "roam", duration_s=8.0)
    final = r.d_hat[-50:].mean(axis=0)
    np.testing.assert_allclose(final, CONST, atol=0.05)


def test_tuned_ast_smo_tracks_the_paper_sinusoid_in_closed_loop():
    cfg = load_config("tuned")
    m = simulate(cfg, "roam", duration_s=12.0).metrics(cfg)
    ratios = np.array(m["observer_rmse_ratio"])
    assert np.all(ratios <= 0.25), ratios


def test_observer_reset_forgets():
    cfg = load_config("tuned")
    obs = AstSmo(cfg.observer.ast_smo, cfg.mpc.ts_s)
    linear_plant_estimates(obs, cfg, lambda t: CONST, 1.0)
    assert np.abs(obs.estimate).max() > 0.1
    obs.reset()
    assert not obs.estimate.any()


def test_ast_smo_with_rotor_states_converges_on_a_lagged_plant_where_the_12_state_model_errs():
    """The attitude preset's model with inner-loop states as the plant (thrust and torques
    lagging the attitude loop's command, its rate integrators), a constant disturbance and
    changing setpoints: given those states, the observer predicts as the plant moves and
    converges to the disturbance; with the 12-state model (rotors that follow at once, no
    integrator) it reads each setpoint change as a disturbance of its own."""
    from roam_mav.inputs import input_model

    cfg = load_config("attitude")
    assert cfg.mpc.attitude_loop.rotor_model == "state"
    m = input_model(cfg.mpc).linearize(Params.from_config(cfg.vehicle), 0.0)
    ts = cfg.mpc.ts_s
    d = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0])
    errs = {}
    for rotors in (True, False):
        obs = AstSmo(cfg.observer.ast_smo, ts)
        z = np.zeros(m.Aa.shape[0])
        out = []
        for k in range(int(6.0 / ts)):
            u = np.array([0.2 * np.sin(0.5 * k * ts), 0.05 * np.sign(np.sin(2.0 * k * ts)),
                          -0.05 * np.sign(np.sin(1.5 * k * ts)), 0.0])
            w_prev = z[12:].copy()  # the inner-loop states
            z = m.Aa @ z + m.Ba @ u + m.Ea @ d
            out.append(obs.update(z[:12], u, m, (), w_prev if rotors else None))
        errs[rotors] = np.abs(np.array(out)[150:] - d).max(axis=0)
    print(f"max estimate error after 3 s, with rotor states {np.round(errs[True], 4)}, "
          f"without {np.round(errs[False], 4)}")
    assert errs[True].max() < 0.02
    assert errs[False].max() > 5 * errs[True].max()
