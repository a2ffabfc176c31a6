"""The compiled kernels of the control step (roam_mav.kernels) against the numpy formulas they
replaced, kept here as the reference: on random inputs and on the states of a closed loop."""

import math

import numpy as np
import pytest

from roam_mav import kernels
from roam_mav.config import load_config
from roam_mav.controller import Controller, shift_duals
from roam_mav.model import NU, NX, Params, linearize
from roam_mav.mpc import MPC, build_problem, first_input_ok, shift_plan
from roam_mav.observers import ACC, AstSmo
from roam_mav.paths import make_path
from roam_mav.sim import simulate

TOL = 1e-12


class NumpyAstSmo:
    """The numpy AST-SMO update, Eq. (19)-(24), as it was before the kernel."""

    def __init__(self, obs: AstSmo):
        self.o = obs
        self.d_hat = np.zeros(6)
        self.xi = np.zeros(6)
        self.res_f = np.zeros(6)
        self.x_prev = None
        self.s = np.zeros(6)

    def update(self, x, u_prev, model):
        o = self.o
        if self.x_prev is None:
            self.x_prev = np.array(x, float)
            return self.d_hat
        ABE = np.hstack([model.A[ACC], model.B[ACC], model.E[ACC]])
        v_hat = ABE @ np.concatenate((self.x_prev, u_prev, self.d_hat))
        if o.alpha < 1.0:
            self.res_f += o.alpha * ((x[ACC] - v_hat) / o.ts - self.res_f)
            s = o.lam * self.res_f
        else:
            s = (x[ACC] - v_hat) * (o.lam / o.ts)
        h = np.tanh(o.a * s)
        abs_s = np.abs(s)
        d = (self.d_hat + (o.k1b * o.ts + o.k1b * o.gamma * o.ts * abs_s) * np.sqrt(abs_s) * h
             + o.k2 * o.ts * self.xi)
        self.d_hat = np.minimum(np.maximum(d, -o.dmax), o.dmax)
        xi_max = o.dmax / np.maximum(o.k2, 1e-9)
        self.xi = np.minimum(np.maximum(self.xi + o.ts * h, -xi_max), xi_max)
        self.s = s
        self.x_prev = np.array(x, float)
        return self.d_hat


def numpy_gradient(prob, x, W, d_hat, u_prev):
    """f = K [x; d_hat; u(k-1); W], K = [G'QF, G'QHd, -D'R_first (du only), -G'Q]."""
    dtr = prob.DtR_first if prob.penalize == "du" else 0.0 * prob.DtR_first
    K = np.hstack([prob.GtQF, prob.GtQHd, -dtr, -prob.GtQ])
    d = np.zeros(6) if d_hat is None else d_hat
    return K @ np.concatenate([x, d, u_prev, np.reshape(W, -1)])


def numpy_shift_plan(U):
    out = np.empty_like(U)
    out[:-NU] = U[NU:]
    out[-NU:] = U[-NU:]
    return out


def numpy_shift_duals(y, n):
    if y is None or len(y) != 2 * n:
        return None
    out = np.empty_like(y)
    out[:n - NU] = y[NU:n]
    out[n - NU:n] = y[n - NU:n]
    out[n:2 * n - NU] = y[n + NU:]
    out[2 * n - NU:] = y[2 * n - NU:]
    return out


def numpy_first_input_ok(U, u_prev, prob, tol):
    if not math.isfinite(float(U.sum())):
        return False
    u0 = U[:NU]
    worst = max((prob.lb[:NU] - u0).max(), (u0 - prob.ub[:NU]).max(),
                (np.abs(u0 - u_prev) - prob.du).max())
    return bool(worst <= tol)


@pytest.fixture(scope="module")
def tuned():
    return load_config("tuned")


@pytest.mark.parametrize("diff_tau_s", [0.0, 0.05])
def test_ast_smo_kernel_matches_numpy_on_random_inputs(tuned, diff_tau_s):
    cfg = load_config("tuned", {"observer": {"ast_smo": {"diff_tau_s": diff_tau_s}}})
    obs = AstSmo(cfg.observer.ast_smo, cfg.mpc.ts_s)
    assert (obs.alpha < 1.0) == (diff_tau_s > 0)
    ref = NumpyAstSmo(obs)
    params = Params.from_config(cfg.vehicle)
    models = [linearize(params, yaw, cfg.mpc.ts_s) for yaw in (0.0, 0.7)]
    rng = np.random.default_rng(3)
    for k in range(400):
        x = rng.normal(0, 0.5, 12)
        u = rng.normal(0, 1.0, 4)
        model = models[(k // 50) % 2]
        a, b = obs.update(x, u, model), ref.update(x, u, model)
        np.testing.assert_allclose(a, b, rtol=0, atol=TOL)
    np.testing.assert_allclose(obs.xi, ref.xi, rtol=0, atol=TOL)
    np.testing.assert_allclose(obs.s, ref.s, rtol=0, atol=1e-9 * max(1.0, np.abs(ref.s).max()))
    np.testing.assert_allclose(obs.gain_k1, obs.k1b * (1 + obs.gamma * np.abs(ref.s)), rtol=1e-12)
    assert np.abs(obs.estimate).max() > 0  # the clamp and the dynamics were exercised


def test_ast_smo_estimate_is_a_new_array_each_step(tuned):
    obs = AstSmo(tuned.observer.ast_smo, tuned.mpc.ts_s)
    lin = linearize(Params.from_config(tuned.vehicle), 0.0, tuned.mpc.ts_s)
    obs.update(np.zeros(12), np.zeros(4), lin)
    d1 = obs.update(np.full(12, 0.1), np.zeros(4), lin)
    keep = d1.copy()
    d2 = obs.update(np.full(12, 0.3), np.zeros(4), lin)
    assert d2 is not d1 and np.array_equal(d1, keep)


@pytest.mark.parametrize("penalize", ["u", "du"])
@pytest.mark.parametrize("preset", ["tuned", "paper"])
def test_gradient_and_bounds_kernels_match_numpy(preset, penalize):
    cfg = load_config(preset)
    params = Params.from_config(cfg.vehicle)
    prob = build_problem(linearize(params, 0.4, cfg.mpc.ts_s), cfg.mpc, penalize, "osqp")
    rng = np.random.default_rng(5)
    n = 4 * prob.M
    for _ in range(20):
        x = rng.normal(0, 1, 12)
        W = rng.normal(0, 1, 12 * prob.P)
        d = rng.normal(0, 0.5, 6)
        u = rng.normal(0, 1, 4)
        for dh in (d, None):
            ref = numpy_gradient(prob, x, W, dh, u)
            scale = np.abs(ref).max()
            np.testing.assert_allclose(prob.gradient(x, W, dh, u), ref, rtol=0, atol=TOL * scale)
            lohi = np.full((2, 2 * n), np.nan)
            prob._f[:] = np.nan
            kernels.mpc_prepare(prob._gidx, prob._data, x, np.zeros(6) if dh is None else dh, u, W, lohi)
            np.testing.assert_allclose(prob._f, ref, rtol=0, atol=TOL * scale)
            lo, hi = lohi
            lc, uc = prob.du_bounds(u)
            np.testing.assert_array_equal(lo, np.concatenate([prob.lb, lc]))
            np.testing.assert_array_equal(hi, np.concatenate([prob.ub, uc]))


def test_shift_kernels_match_numpy():
    rng = np.random.default_rng(6)
    for M in (1, 2, 10, 30):
        n = NU * M
        U = rng.normal(size=n)
        np.testing.assert_array_equal(shift_plan(U), numpy_shift_plan(U))
        y = rng.normal(size=2 * n)
        np.testing.assert_array_equal(shift_duals(y, n), numpy_shift_duals(y, n))
        assert shift_duals(y[:-1], n) is None and shift_duals(None, n) is None
        out = np.full(3 * n, np.nan)
        kernels.shift_warm(U, y, NU, out)
        np.testing.assert_array_equal(out[:n], numpy_shift_plan(U))
        np.testing.assert_array_equal(out[n:], numpy_shift_duals(y, n))
        kernels.shift_warm(U, kernels.EMPTY, NU, out)  # no duals: a cold dual start
        assert not out[n:].any()
        np.testing.assert_array_equal(out[:n], numpy_shift_plan(U))


def test_accept_clip_matches_numpy(tuned):
    params = Params.from_config(tuned.vehicle)
    prob = build_problem(linearize(params, 0.0, tuned.mpc.ts_s), tuned.mpc, "du", "daqp")
    rng = np.random.default_rng(7)
    n = 4 * prob.M
    seen = set()
    for k in range(3000):
        u_prev = rng.uniform(prob.lb[:NU], prob.ub[:NU])
        U = u_prev[np.arange(n) % NU] + rng.normal(0, 1, n) * prob.du_tiled * rng.choice([0.3, 1.0, 3.0])
        if k % 100 == 7:
            U[rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
        for tol in (1e-4, 0.0):
            ok_ref = numpy_first_input_ok(U, u_prev, prob, tol)
            out = np.full(n, np.nan)
            code = kernels.accept_clip(U, u_prev, prob._bounds, tol, out)
            ok = code > 0
            assert ok == ok_ref == first_input_ok(U, u_prev, prob, tol)
            assert (code < 0) == (not np.all(np.isfinite(U)))
            if ok:
                np.testing.assert_array_equal(out, np.minimum(np.maximum(U, prob.lb), prob.ub))
            seen.add(ok)
    assert seen == {True, False}


def test_all_finite():
    v = np.arange(12.0)
    assert kernels.all_finite(v) and kernels.all_finite(kernels.EMPTY)
    for bad in (np.nan, np.inf, -np.inf):
        w = v.copy()
        w[5] = bad
        assert not kernels.all_finite(w)


@pytest.mark.parametrize("backend", ["osqp", "daqp"])
def test_closed_loop_kernels_match_numpy(tuned, backend):
    """A closed loop of ROAM: at every step the observer, the gradient, the bounds, the shifted
    warm start and the acceptance agree with their numpy formulas on the controller's own
    inputs; and the input applied is the QP's answer clipped, as before."""
    ctrl = Controller(tuned, "roam", make_path(tuned.reference), backend=backend)
    ref_obs = NumpyAstSmo(ctrl.observer)
    mpc = ctrl.mpc
    solve0 = MPC.solve
    checked = {"steps": 0, "shift": 0}

    def solve(self, prob, x, W, d_hat, u_prev, warm=None, prev_plan=None, prev_dual=None,
              time_limit_s=None):
        f_ref = numpy_gradient(prob, x, W, d_hat, u_prev)
        plan, dual = ctrl.plan, ctrl.dual
        sol = solve0(self, prob, x, W, d_hat, u_prev, warm, prev_plan, prev_dual, time_limit_s)
        if warm == "shift":
            assert prev_plan is plan
            n = len(plan)
            np.testing.assert_array_equal(self._warm_buf[:n], numpy_shift_plan(plan))
            if backend == "osqp":
                assert prev_dual is dual
                y = numpy_shift_duals(dual, n)
                np.testing.assert_array_equal(self._warm_buf[n:], np.zeros(2 * n) if y is None else y)
            else:
                assert prev_dual is None
            checked["shift"] += 1
        np.testing.assert_allclose(prob._f, f_ref, rtol=0, atol=TOL * np.abs(f_ref).max())
        res = sol.qp
        if sol.source == "qp":
            assert numpy_first_input_ok(res.x, u_prev, prob, 1e-4)
            np.testing.assert_array_equal(sol.U, np.minimum(np.maximum(res.x, prob.lb), prob.ub))
        elif res.ok:
            assert not numpy_first_input_ok(res.x, u_prev, prob, 1e-4)
        checked["steps"] += 1
        return sol

    update0 = ctrl.observer.update

    def update(x, u_prev, model):
        want = ref_obs.update(x, u_prev, model)
        got = update0(x, u_prev, model)
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
        ref_obs.d_hat = got.copy()  # no drift of the reference beyond one step's rounding
        return got

    ctrl.observer.update = update
    mpc.solve = solve.__get__(mpc)
    simulate(tuned, "roam", controller=ctrl, duration_s=3.0)
    assert checked["steps"] == 150
    assert checked["shift"] > 50 if backend == "osqp" else checked["shift"] == 0  # DAQP starts cold


def test_state_check_refuses_non_finite_and_misshaped_states(tuned):
    ctrl = Controller(tuned, "roam", make_path(tuned.reference))
    for bad in (np.full(12, np.inf), np.zeros(11), np.zeros((12, 1))):
        with pytest.raises(ValueError, match="12 finite values"):
            ctrl.step(0.0, bad)
    assert ctrl.step(0.0, list(np.zeros(NX))).u.shape == (4,)  # any sequence of 12 numbers


def test_reference_rows_are_read_only_views(tuned):
    ctrl = Controller(tuned, "roam", make_path(tuned.reference))
    W = ctrl.reference(0.02 * 3, 0.0)
    assert not W.flags.writeable and not ctrl.ref_now.flags.writeable
    with pytest.raises(ValueError):
        W[0, 0] = 1.0
    W2 = ctrl.reference(0.02 * 3, 2 * np.pi)  # another yaw branch: a copy, the block untouched
    assert abs(W2[0, 11] - W[0, 11] - 2 * np.pi) < 1e-12
    np.testing.assert_array_equal(ctrl.reference(0.02 * 3, 0.0), W)


def test_a_non_finite_answer_is_marked_and_falls_back(tuned):
    """The backend leaves the finiteness check to the MPC's acceptance kernel: a NaN answer the
    solver calls solved is counted as non_finite, as the backend's own check would, and the
    step falls back."""
    from roam_mav.qp import QPResult

    ctrl = Controller(tuned, "roam", make_path(tuned.reference), backend="daqp")
    x = np.zeros(12)
    ctrl.reset(x)
    ctrl.step(0.0, x)
    prob = ctrl.mpc.problem_for_yaw(0.0)
    n = 4 * prob.M
    calls = []

    def nan_solve(f, x0=None, y0=None, check_finite=True):
        calls.append(check_finite)
        return QPResult(np.full(n, np.nan), None, "solved", True, 1, 1e-6, 1e-6)

    prob.backend.solve_assembled = nan_solve
    out = ctrl.step(0.02, x)
    assert calls == [False]
    assert not out.qp.ok and out.qp.status == "non_finite"
    assert out.solution.source == "fallback_shift" and np.all(np.isfinite(out.u))
    assert ctrl.mpc.stats.status_counts["non_finite"] == 1
