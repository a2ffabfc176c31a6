"""MPC and QP backends: the closed form of Eq. (13), backend agreement, bounds, fallback."""

import math

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.controller import Controller
from roam_mav.model import Params, linearize
from roam_mav.mpc import MPC, build_problem, is_feasible, prediction_matrices, unconstrained_solution
from roam_mav.paths import make_path
from roam_mav.sim import simulate


@pytest.fixture(scope="module")
def tuned():
    return load_config("tuned")


def test_prediction_matrices_match_a_rollout_with_inputs_held_after_M(tuned):
    lin = linearize(Params.from_config(tuned.vehicle), 0.3, 0.02)
    P, M = 12, 4
    F, G, Hd = prediction_matrices(lin.A, lin.B, lin.E, P, M)
    rng = np.random.default_rng(1)
    x0, U, d = rng.normal(size=12), rng.normal(size=4 * M), rng.normal(size=6)
    X = (F @ x0 + G @ U + Hd @ d).reshape(P, 12)
    x = x0
    for i in range(P):
        u = U[4 * min(i, M - 1):4 * min(i, M - 1) + 4]
        x = lin.A @ x + lin.B @ u + lin.E @ d
        np.testing.assert_allclose(X[i], x, atol=1e-10)


def test_unconstrained_solution_is_eq13(tuned):
    cfg = load_config("paper")
    params = Params.from_config(cfg.vehicle)
    prob = build_problem(linearize(params, 0.0, cfg.mpc.ts_s), cfg.mpc, "u", "osqp")
    rng = np.random.default_rng(2)
    x = rng.normal(0, 0.1, 12)
    W = rng.normal(0, 0.5, 12 * cfg.mpc.prediction_horizon)
    Qx = np.diag(np.tile(cfg.mpc.q_diag, cfg.mpc.prediction_horizon))
    Rx = np.diag(np.tile(cfg.mpc.r_diag, cfg.mpc.control_horizon))
    G, F = prob.G, prob.F
    eq13 = np.linalg.solve(G.T @ Qx @ G + Rx, G.T @ Qx @ (W - F @ x))
    np.testing.assert_allclose(unconstrained_solution(prob, x, W, None, np.zeros(4)), eq13, atol=1e-8)
    # the paper's bounds never bind, so the QP returns the closed form too
    lc, uc = prob.du_bounds(np.zeros(4))
    res = prob.backend.solve(prob.gradient(x, W, None, np.zeros(4)), prob.lb, prob.ub, lc, uc)
    assert res.ok
    np.testing.assert_allclose(res.x, eq13, atol=2e-3)


@pytest.mark.parametrize("penalize", ["u", "du"])
def test_backends_agree_on_constrained_problems(tuned, penalize):
    params = Params.from_config(tuned.vehicle)
    lin = linearize(params, math.radians(45), tuned.mpc.ts_s)
    po = build_problem(lin, tuned.mpc, penalize, "osqp")
    pd = build_problem(lin, tuned.mpc, penalize, "daqp")
    rng = np.random.default_rng(4)
    active = 0
    for _ in range(20):
        x = rng.normal(0, 0.3, 12)
        x[:3] = rng.normal(0, 1.0, 3)
        W = np.zeros(12 * tuned.mpc.prediction_horizon)
        u_prev = rng.uniform(po.lb[:4], po.ub[:4]) * 0.5
        f = po.gradient(x, W, None, u_prev)
        lc, uc = po.du_bounds(u_prev)
        ro = po.backend.solve(f, po.lb, po.ub, lc, uc)
        rd = pd.backend.solve(f, pd.lb, pd.ub, lc, uc)
        assert ro.ok and rd.ok, (ro.status, rd.status)
        # DAQP is exact; OSQP (eps 1e-7 in the tuned preset, whose H has cond ~6e6) must reach
        # the same optimum: cost within 1e-6 relative, inputs within 0.01 N / N m
        # (measured: at most 0.0065 on these states, 0.002 on closed-loop states)
        cost_o = 0.5 * ro.x @ po.H @ ro.x + f @ ro.x
        cost_d = 0.5 * rd.x @ pd.H @ rd.x + f @ rd.x
        assert abs(cost_o - cost_d) <= 1e-6 * abs(cost_d)
        np.testing.assert_allclose(ro.x, rd.x, atol=1e-2)
        unc = unconstrained_solution(po, x, W, None, u_prev)
        active += not is_feasible(unc, u_prev, po.lb, po.ub, po.du_tiled, po.M)
    assert active >= 10  # the comparison is about constrained problems


@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_closed_loop_never_violates_bounds(tuned, backend):
    r = simulate(tuned, "roam", backend=backend, duration_s=4.0)
    lo = np.asarray(tuned.mpc.u_min)
    hi = np.asarray(tuned.mpc.u_max)
    du = np.asarray(tuned.mpc.du_max)
    assert np.all(r.u >= lo - 1e-6) and np.all(r.u <= hi + 1e-6)
    inc = np.abs(np.diff(r.u, axis=0))
    assert np.all(inc <= du + 1e-5)
    # the first increment is relative to the hover trim the controller starts from
    assert np.all(np.abs(r.u[0] - [tuned.vehicle.mass_kg * tuned.vehicle.gravity_m_s2, 0, 0, 0])
                  <= du + 1e-6)
    # and the constraints did bind in the transient
    assert np.any(inc >= du - 1e-6)


def test_failed_solve_falls_back_explicitly_and_is_counted(tuned):
    ctrl = Controller(tuned, "roam", make_path(tuned.reference), backend="osqp")
    x = np.zeros(12)
    ctrl.reset(x)
    out = ctrl.step(0.0, x)
    assert out.solution.source == "qp"
    ctrl.mpc.set_max_iter(1)  # every solve now stops early: status max_iter, not ok
    u_before = ctrl.u_prev.copy()
    out = ctrl.step(0.02, x)
    assert not out.qp.ok and out.qp.status == "max_iter"
    assert out.solution.source == "fallback_shift"
    prob = out.solution.problem
    assert is_feasible(out.solution.U, u_before, prob.lb, prob.ub, prob.du_tiled, prob.M)
    # without a previous plan the clipped unconstrained solution is used
    ctrl.plan = None
    u_before = ctrl.u_prev.copy()
    out = ctrl.step(0.04, x)
    assert out.solution.source == "fallback_unconstrained"
    assert is_feasible(out.solution.U, u_before, prob.lb, prob.ub, prob.du_tiled, prob.M)
    st = ctrl.mpc.stats
    assert st.fallback_shift == 1 and st.fallback_unconstrained == 1 and st.solved == 1
    assert np.all(np.isfinite(out.u))


def test_non_finite_state_is_refused(tuned):
    ctrl = Controller(tuned, "roam", make_path(tuned.reference))
    x = np.zeros(12)
    x[3] = np.nan
    with pytest.raises(ValueError, match="12 finite values"):
        ctrl.step(0.0, x)


def test_yaw_models_are_cached_per_bin(tuned):
    mpc = MPC(Params.from_config(tuned.vehicle), tuned.mpc, "du")
    a = mpc.problem_for_yaw(0.01)
    assert mpc.problem_for_yaw(0.02) is a
    b = mpc.problem_for_yaw(math.radians(45))
    assert b is not a and b.model.yaw == pytest.approx(math.radians(45))


def test_reference_rows_on_and_off_the_control_grid(tuned):
    from roam_mav.paths import full_state_reference

    path = make_path(tuned.reference)
    ctrl = Controller(tuned, "roam", path)
    ts, P = tuned.mpc.ts_s, tuned.mpc.prediction_horizon
    for t in (0.0, 0.02 * 7, 0.02 * 499, 0.02 * 500, 3.013):  # cached block, its edge, off grid
        W = ctrl.reference(t, 0.0)
        exact = full_state_reference(path, t + ts * np.arange(0, P + 1), 9.81)
        np.testing.assert_allclose(W, exact[1:], atol=1e-12)
        np.testing.assert_allclose(ctrl.ref_now, exact[0], atol=1e-12)
    # the reference yaw is put on the branch of the measured yaw
    W = ctrl.reference(0.0, 2 * np.pi + 0.1)
    assert abs(W[0, 11] - (2 * np.pi + np.pi / 4)) < 1e-12


def test_a_backend_without_warm_starts_loads_no_policy(tuned):
    """DAQP (no active-set warm start, the tuned default) never uses the shipped policy, so it
    is not loaded; OSQP gets it."""
    c = Controller(tuned, "roam", make_path(tuned.reference), backend="daqp")
    assert c.policy is None
    x = np.zeros(12)
    c.reset(x)
    assert c.step(0.0, x).warm_source == "none"
    c = Controller(tuned, "roam", make_path(tuned.reference), backend="osqp")
    assert c.policy is not None
    c.reset(x)
    assert c.step(0.0, x).warm_source == "policy"


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_a_time_budget_bounds_the_qp_and_gives_the_counted_fallback(tuned, backend):
    """Issue 11, defect 4: the deadline is a budget given to the solver before it runs, not
    a check after the step returned."""
    ctrl = Controller(tuned, "roam", make_path(tuned.reference), backend=backend)
    x = np.zeros(12)
    for k in range(3):
        out = ctrl.step(k * ctrl.ts, x)
        assert out.solution.source == "qp"
    plan = ctrl.plan.copy()
    import time as _t

    out = ctrl.step(3 * ctrl.ts, x, deadline=_t.perf_counter() - 1.0)  # no time left
    st = ctrl.mpc.stats
    assert out.solution.source == "fallback_shift" and out.qp.status == "time_limit"
    np.testing.assert_array_equal(out.solution.U[:-4], plan[4:])  # the previous plan shifted
    assert st.status_counts["time_limit"] == 1 and st.fallback_shift == 1 and st.steps == 4
    out = ctrl.step(4 * ctrl.ts, x, deadline=_t.perf_counter() + 1.0)  # plenty: a real solve
    assert out.solution.source == "qp" and st.steps == 5
    # a budget the solver cannot meet: it stops on its own limit
    ctrl.mpc.set_time_limit(1e-7)
    ctrl.plan = None
    out = ctrl.step(5 * ctrl.ts, np.r_[1.0, -1.0, 0.5, np.zeros(9)])
    assert out.qp.status == "time_limit" and out.solution.source == "fallback_unconstrained"
    assert np.all(np.isfinite(out.u))
