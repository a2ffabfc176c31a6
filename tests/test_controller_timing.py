"""The controller on an imperfect link, in process: measured sample times, gaps (lost states)
and a loop delay (roam_mav.controller's timing notes; roam_mav.sim.SimLink is the link)."""

from __future__ import annotations

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.controller import Controller
from roam_mav.metrics import PathDistance
from roam_mav.observers import AstSmo
from roam_mav.paths import make_path
from roam_mav.sim import SimLink, simulate

SETTLE = 100  # samples after the first 2 s: the move onto the path is the same for all


@pytest.fixture(scope="module")
def cfg():
    # the mechanisms on the model's own plant: rotors without lag, so that the plant is what
    # the controller models (the lag's cost is pinned in tests/test_sitl_closedloop.py)
    return load_config("attitude", {"mpc": {"attitude_loop": {"rotor_lag_s": 0.0}}})


def npe_settled(cfg, which, link=None, duration=12.0):
    r = simulate(cfg, which, duration_s=duration, link=link)
    return float(np.mean(PathDistance(r.path_vertices)(r.x[SETTLE:, :3])))


@pytest.fixture(scope="module")
def clean(cfg):
    return npe_settled(cfg, "roam")


def test_a_perfect_simlink_is_the_perfect_loop(cfg):
    a = simulate(cfg, "roam", duration_s=2.0)
    b = simulate(cfg, "roam", duration_s=2.0, link=SimLink())
    assert np.array_equal(a.x, b.x)


def test_delay_is_compensated(cfg, clean):
    comp = npe_settled(cfg, "roam", SimLink(delay_steps=5))
    blind = npe_settled(cfg, "roam", SimLink(delay_steps=5, compensate=False))
    print(f"clean {clean:.4f} m, 100 ms compensated {comp:.4f} m, uncompensated {blind:.4f} m")
    assert comp < 4.0 * clean
    assert blind > 10.0 * comp


def test_a_fraction_of_a_period_of_delay_is_compensated_as_such(cfg):
    """5.4 periods of delay (the input arrives mid-period): compensated as 5.4 it flies about
    as well as a whole 5, and far better than rounded up to 6 (which the service did)."""
    frac = npe_settled(cfg, "roam", SimLink(delay_steps=5.4))
    ceil = npe_settled(cfg, "roam", SimLink(delay_steps=5.4, told_steps=6))
    whole = npe_settled(cfg, "roam", SimLink(delay_steps=5))
    print(f"5 periods {whole:.4f} m; 5.4 compensated as 5.4 {frac:.4f} m, as 6 {ceil:.4f} m")
    assert frac < 0.6 * ceil
    assert frac < 1.25 * whole


def test_lost_states_are_predicted_across_and_coasted(cfg, clean):
    # 40 % loss of each of the two state messages and of the setpoints
    lossy = SimLink(state_loss=0.64, input_loss=0.4, seed=3)
    coast = npe_settled(cfg, "roam", lossy)
    hold = npe_settled(cfg, "roam", SimLink(state_loss=0.64, input_loss=0.4, seed=3, coast=False))
    print(f"clean {clean:.4f} m, 40 % loss coasting {coast:.4f} m, holding {hold:.4f} m")
    assert coast < 0.5 * hold


def test_observer_gap_matches_the_disturbance(cfg):
    """A constant disturbance on the observer's own linear model: with every other state lost
    the estimate converges to the same value as without gaps."""
    ctrl = Controller(cfg, "roam", make_path(cfg.reference))
    model = ctrl.mpc.problem_for_yaw(0.0).model
    d = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0])
    u = np.array([0.05, 0.01, -0.01, 0.0])
    est = {}
    for gap in (1, 2, 3):
        obs = AstSmo(cfg.observer.ast_smo, cfg.mpc.ts_s)
        x = np.zeros(12)
        d_hat = None
        for k in range(300):
            x = model.A @ x + model.B @ u + model.E @ d
            if k % gap == gap - 1:
                d_hat = obs.update(x, u, model, (u,) * (gap - 1))
        est[gap] = d_hat
    for gap in (2, 3):
        np.testing.assert_allclose(est[gap][:3], d[:3], atol=0.02)
        np.testing.assert_allclose(est[gap], est[1], atol=0.02)


def test_coast_follows_the_plan_and_stops_at_the_horizon(cfg):
    ctrl = Controller(cfg, "roam", make_path(cfg.reference))
    x = np.zeros(12)
    x[2] = 1.0
    assert ctrl.coast(0.02) is None  # no plan yet
    ctrl.step(0.0, x)
    ts = ctrl.ts
    u1 = ctrl.coast(ts)
    np.testing.assert_allclose(u1, ctrl.plan[4:8] + ctrl.trim)
    assert ctrl.coast(ts) is None  # that period has its input
    assert ctrl.coast(ctrl.M * ts) is None  # beyond the plan
    np.testing.assert_array_equal(ctrl.input_at(ts), ctrl.plan[4:8])


def test_the_linear_feed_keeps_the_estimate_but_plans_without_its_angular_part(cfg):
    assert cfg.controller("roam").disturbance_feed == "linear"
    ctrl = Controller(cfg, "roam", make_path(cfg.reference))
    x = np.zeros(12)
    out = None
    for k in range(20):  # a body-rate residual the observer explains as angular disturbance
        x = x.copy()
        x[6] += 0.01
        out = ctrl.step(k * ctrl.ts, x)
    assert np.any(out.d_hat[3:] != 0.0)
    np.testing.assert_array_equal(out.d_fed[:3], out.d_hat[:3])
    assert np.all(out.d_fed[3:] == 0.0)


def test_a_step_whose_input_was_never_sent_is_retracted(cfg):
    ctrl = Controller(cfg, "roam", make_path(cfg.reference))
    x = np.zeros(12)
    ctrl.step(0.0, x)
    u0 = ctrl.input_at(0.0).copy()
    ctrl.step(ctrl.ts, x)
    ctrl.plan[:] = np.nan  # e.g. the caller's setpoint from it failed: nothing was sent
    ctrl.inputs[-1][1][:] = np.nan
    ctrl.retract()
    assert ctrl.plan is None and len(ctrl.inputs) == 1
    np.testing.assert_array_equal(ctrl.u_prev, u0)
    out = ctrl.step(2 * ctrl.ts, x, 0.05)  # predicts across a delay with what really acted
    assert np.all(np.isfinite(out.x_start)) and np.all(np.isfinite(out.u))


def test_rotor_states_carry_the_delay_prediction_on_a_lagged_plant():
    """On the model's own plant with the preset's 20 ms rotor lag (``simulate`` flies it), a
    5-period delay: with the lag as rotor states the state predicted across the delay is the
    state that comes but for the disturbance's change over the delay (under a millimetre), and
    the flight within 3x of the clean one (8 s: 0.0140 against 0.0048 m); with the lag as
    20 ms more delay ("delay", what the 12-state model could do) the prediction is off by
    centimetres and the flight 2.5x worse (0.035 m). The preset's disturbance: in calm air
    both fly as clean."""
    out = {}
    for mode in ("state", "delay"):
        c = load_config("attitude", {"mpc": {"attitude_loop": {"rotor_model": mode}}})
        ctrl = Controller(c, "roam", make_path(c.reference))
        got = {}
        orig = ctrl.step

        def step(t, x, delay_s=0.0, deadline=None, orig=orig, ctrl=ctrl, got=got):
            o = orig(t, x, delay_s, deadline)
            got[round(t / ctrl.ts)] = (np.array(x), o.x_start.copy())
            return o

        ctrl.step = step
        r = simulate(c, "roam", duration_s=8.0, controller=ctrl, link=SimLink(delay_steps=5))
        npe = float(np.mean(PathDistance(r.path_vertices)(r.x[SETTLE:, :3])))
        lead = 5 if mode == "state" else 6  # "delay" predicts to the lag's end too
        err = max(np.abs(got[k][1] - got[k + lead][0])[:3].max() for k in range(SETTLE, 300))
        out[mode] = (npe, err)
    clean = npe_settled(load_config("attitude"), "roam", duration=8.0)
    print(f"20 ms rotor lag: clean {clean:.5f} m; 5 periods, the lag as states "
          f"{out['state'][0]:.5f} m (predicted position off by at most {out['state'][1]:.1e} m), "
          f"as delay {out['delay'][0]:.5f} m ({out['delay'][1]:.1e} m)")
    assert out["state"][1] < 2e-3 and out["state"][1] < 0.2 * out["delay"][1]
    assert out["state"][0] < 3.5 * clean
    assert out["delay"][0] > 2.0 * out["state"][0]
