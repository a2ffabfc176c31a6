"""The condensed (lifted) linear MPC of Eq. (9)-(15) and its disturbance-aware form Eq. (25)-(27).

Decision variable: U = [u(k); ...; u(k+M-1)] (4M), inputs as deviations from hover trim;
inputs are held at u(k+M-1) from M to P-1. Prediction, Eq. (9) with Eq. (26):

    X = F x(k) + G U + Hd d_hat,     X = [x(k+1); ...; x(k+P)]

with d_hat held over the horizon (Hd = 0 when there is no observer). Cost over the P
predicted states: (X - W)' Qbar (X - W) plus either U' Rbar U (baseline, Eq. 12) or
dU' Rbar dU (Eq. 25), dU = D U - [u(k-1); 0...], u(k-1) the input actually applied last step.
Constraints, Eq. (15): u_min <= u <= u_max on every free input and |dU| <= du_max, the first
increment relative to u(k-1).

The disturbance convention is d_hat -> d: the plant is dx/dt = f(x, u) + E d and the
prediction adds +E d_hat (the convention d_hat -> d; Eq. 26's minus sign belongs to the paper's other
convention). Matrices are built once per linear model (i.e. per yaw bin), not per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config import MPCConfig
from .inputs import input_model
from .kernels import (
    EMPTY,
    accept_clip,
    all_finite,
    first_input_check,
    gradient_into,
    gradient_layout,
    mpc_prepare,
    mpc_prepare_shifted,
    shift_warm,
)
from .model import NU, NX, LinearModel, Params
from .qp import QPBackend, QPResult, make_backend

_NO_DHAT = np.zeros(6)
SHIFT = "shift"  # MPC.solve's warm start: the previous plan and duals shifted by one input


def prediction_matrices(A: np.ndarray, B: np.ndarray, E: np.ndarray, P: int, M: int):
    """F (nP x n), G (nP x 4M, inputs held after M), Hd (nP x 6), n the model's states."""
    n, m = B.shape
    F = np.zeros((n * P, n))
    G = np.zeros((n * P, m * M))
    Hd = np.zeros((n * P, E.shape[1]))
    Apow = [np.eye(n)]
    for _ in range(P):
        Apow.append(A @ Apow[-1])
    for i in range(P):  # row block i predicts x(k+i+1)
        F[i * n:(i + 1) * n] = Apow[i + 1]
        acc = np.zeros((n, E.shape[1]))
        for j in range(i + 1):
            acc += Apow[i - j] @ E
            col = min(j, M - 1)
            G[i * n:(i + 1) * n, col * m:(col + 1) * m] += Apow[i - j] @ B
        Hd[i * n:(i + 1) * n] = acc
    return F, G, Hd


def difference_matrix(M: int, m: int = NU) -> np.ndarray:
    """D with D U = [u0; u1 - u0; ...]: first block is u0 (the caller subtracts u(k-1))."""
    D = np.eye(M * m)
    for i in range(1, M):
        D[i * m:(i + 1) * m, (i - 1) * m:i * m] = -np.eye(m)
    return D


@dataclass
class MPCProblem:
    """Everything fixed for one linear model and one cost: built once, reused every step."""
    model: LinearModel
    P: int
    M: int
    penalize: str
    F: np.ndarray
    G: np.ndarray
    Hd: np.ndarray
    H: np.ndarray
    H_inv: np.ndarray
    D: np.ndarray
    GtQ: np.ndarray
    GtQF: np.ndarray
    GtQHd: np.ndarray
    DtR_first: np.ndarray  # (4M x 4): the u(k-1) term of the du cost gradient
    lb: np.ndarray
    ub: np.ndarray
    du: np.ndarray
    backend: QPBackend
    du_tiled: np.ndarray  # du repeated over the M inputs
    # (12P x n) the inner-loop states' part of the prediction, X = F x + Fw w + G U + Hd d (a model
    # with them: rotors, rate integrators; None: none). Its term goes into the QP's reference:
    # reference_for_inner
    Fw: np.ndarray | None = None

    def __post_init__(self):
        self.time_limit_s = 0.0  # the backend's time limit as last set (0: none)
        self._lc0 = -self.du_tiled.copy()
        self._uc0 = self.du_tiled.copy()
        dtr = self.DtR_first if self.penalize == "du" else np.zeros_like(self.DtR_first)
        self._K = np.ascontiguousarray(np.hstack([self.GtQF, self.GtQHd, -dtr, -self.GtQ]))
        # kernels.mpc_prepare's data: [f; lo0; hi0; K's nonzeros], the gradient written in
        # place each step, the bounds [lb; -du tiled], [ub; du tiled] (u(k-1) added to the
        # first increment rows in the backend's copy), K in kernels.gradient_layout (_gidx);
        # kernels.accept_clip's: [lb; ub; du tiled]
        n = self._K.shape[0]
        self._gidx, gvals = gradient_layout(self._K, NX, NX + 6 + NU)
        self._data = np.concatenate([np.zeros(n), self.lb, self._lc0, self.ub, self._uc0, gvals])
        self._f = self._data[:n]
        self._gvals = self._data[len(self._data) - len(gvals):]
        self._bounds = np.vstack([self.lb, self.ub, self.du_tiled])

    def gradient(self, x: np.ndarray, W: np.ndarray, d_hat: np.ndarray | None,
                 u_prev: np.ndarray) -> np.ndarray:
        """f = G'Q (F x + Hd d_hat - W) - D'R [u(k-1); 0] (the last term for du only), as one
        matrix-vector product with K = [G'QF, G'QHd, -D'R_first, -G'Q] (a new array)."""
        n = self._K.shape[0]
        f = np.empty(n)
        gradient_into(self._gidx, self._gvals, np.ascontiguousarray(x, float),
                      _NO_DHAT if d_hat is None else np.ascontiguousarray(d_hat, float),
                      np.ascontiguousarray(u_prev, float), np.ascontiguousarray(W, float).reshape(-1), f)
        return f

    def du_bounds(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lc = self._lc0.copy()
        uc = self._uc0.copy()
        lc[:NU] += u_prev
        uc[:NU] += u_prev
        return lc, uc

    def predict(self, x: np.ndarray, U: np.ndarray, d_hat: np.ndarray | None,
                w: np.ndarray | None = None) -> np.ndarray:
        """The predicted states (P, 12); ``w``: the inner-loop states now (a model with them)."""
        X = self.F @ x + self.G @ U
        if d_hat is not None:
            X += self.Hd @ d_hat
        if self.Fw is not None and w is not None:
            X += self.Fw @ w
        return X.reshape(self.P, NX)

    def reference_for_inner(self, W: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The reference (P, 12) to give the QP for the inner-loop states ``w`` now: W less their
        part of the prediction, so that the cost (F x + Fw w + G U + Hd d - W)' Q (...) is the
        QP's own, on x alone (a new array)."""
        return np.ascontiguousarray(W - (self.Fw @ w).reshape(self.P, NX))


def build_problem(model: LinearModel, cfg: MPCConfig, penalize: str, backend: str | None = None
                  ) -> MPCProblem:
    P, M = cfg.prediction_horizon, cfg.control_horizon
    Fw = None
    if model.inner_states:
        # predicted with the inner-loop states; the cost and the QP on the 12 states' rows
        Fa, G, Hd = prediction_matrices(model.Aa, model.Ba, model.Ea, P, M)
        n = model.Aa.shape[0]
        rows = (np.arange(P)[:, None] * n + np.arange(NX)[None, :]).ravel()
        F, Fw = np.ascontiguousarray(Fa[rows, :NX]), np.ascontiguousarray(Fa[rows, NX:])
        G, Hd = np.ascontiguousarray(G[rows]), np.ascontiguousarray(Hd[rows])
    else:
        F, G, Hd = prediction_matrices(model.A, model.B, model.E, P, M)
    qbar = np.tile(np.asarray(cfg.q_diag, float), P)
    rbar = np.tile(np.asarray(cfg.r_diag, float), M)
    D = difference_matrix(M)
    GtQ = G.T * qbar
    if penalize == "u":
        Rterm = np.diag(rbar)
    elif penalize == "du":
        Rterm = D.T @ (rbar[:, None] * D)
    else:
        raise ValueError(f"penalize must be 'u' or 'du', got {penalize!r}")
    H = GtQ @ G + Rterm
    H = 0.5 * (H + H.T)
    DtR_first = (D.T * rbar)[:, :NU]
    trim = model.u_trim
    lo = np.asarray(cfg.u_min, float)
    hi = np.asarray(cfg.u_max, float)
    if cfg.bounds_on == "absolute":
        lo, hi = lo - trim, hi - trim
    be = make_backend(backend or cfg.backend, H, D, cfg)
    return MPCProblem(model, P, M, penalize, F, G, Hd, H, np.linalg.inv(H), D, GtQ, GtQ @ F,
                      GtQ @ Hd, DtR_first, np.tile(lo, M), np.tile(hi, M),
                      np.asarray(cfg.du_max, float), be, np.tile(np.asarray(cfg.du_max, float), M),
                      Fw)


def project_feasible(U: np.ndarray, u_prev: np.ndarray, lb, ub, du, M: int) -> np.ndarray:
    """Sequentially clip a plan onto the box and increment bounds (always feasible when
    u_prev lies inside the box)."""
    out = np.array(U, float).reshape(M, NU)
    lo, hi = lb[:NU], ub[:NU]
    prev = u_prev
    for i in range(M):
        a = np.maximum(lo, prev - du)
        b = np.minimum(hi, prev + du)
        b = np.maximum(a, b)  # u_prev outside the box: move towards it as fast as allowed
        out[i] = np.clip(out[i], a, b)
        prev = out[i]
    return out.reshape(-1)


def first_input_ok(U, u_prev, prob: MPCProblem, tol: float) -> bool:
    """Acceptance of a solver's answer: the whole plan finite, the input applied now within
    its bounds and its increment bound (the rest of the plan is clipped onto the box and,
    before any later use as a fallback, checked in full). MPC.solve does this check and the
    clip in one kernel (kernels.accept_clip)."""
    return bool(first_input_check(np.asarray(U, float), np.asarray(u_prev, float), prob._bounds,
                                  float(tol)))


def is_feasible(U, u_prev, lb, ub, du, M, tol=1e-6) -> bool:
    """All bounds and increment bounds hold within ``tol`` (False for NaN/Inf)."""
    inc = np.empty_like(U)
    inc[:NU] = U[:NU] - u_prev
    inc[NU:] = U[NU:] - U[:-NU]
    dut = np.tile(du, M) if len(du) != len(U) else du
    worst = max(np.maximum(lb - U, U - ub).max(), (np.abs(inc) - dut).max())
    return bool(worst <= tol)  # NaN compares False


@dataclass
class MPCStats:
    steps: int = 0
    solved: int = 0
    fallback_shift: int = 0
    fallback_unconstrained: int = 0
    inexact: int = 0
    status_counts: dict = field(default_factory=dict)


@dataclass(slots=True)
class MPCSolution:
    u: np.ndarray           # first input, deviation from trim (4,)
    U: np.ndarray           # whole plan (4M,)
    source: str             # "qp", "qp_inexact", "fallback_shift", "fallback_unconstrained"
    qp: QPResult
    problem: MPCProblem


class MPC:
    """Linear MPC with yaw-binned models, explicit warm start and an explicit fallback.

    ``solve(prob, x, W, d_hat, u_prev, warm=None, prev_plan=None, prev_dual=None)``: x the
    measured state (12,), W the reference (12P,) or (P, 12), d_hat the disturbance estimate
    (6,) or None, u_prev the input applied last step (deviation from trim), warm an optional
    (x0, y0) warm start or SHIFT (the previous plan and duals shifted by one step).
    """

    _warm_buf: np.ndarray = EMPTY  # the shifted warm start [x0; y0] (solve), per instance once used

    def __init__(self, params: Params, cfg: MPCConfig, penalize: str, backend: str | None = None,
                 accept_inexact: bool = False):
        self.params = params
        self.cfg = cfg
        self.penalize = penalize
        self.backend_name = backend or cfg.backend
        self.accept_inexact = accept_inexact
        self._problems: dict[int, MPCProblem] = {}
        self.input_model = input_model(cfg)  # what the inputs are, and the model they drive
        self.stats = MPCStats()
        self.max_iter: int | None = None
        self.time_limit_s = 0.0  # the QP's wall-clock budget per solve (0: none)

    def yaw_bin(self, yaw: float) -> int:
        w = math.radians(self.cfg.yaw_bin_deg)
        return int(round(yaw / w))

    def problem_for_yaw(self, yaw: float) -> MPCProblem:
        if self.cfg.linearize_yaw == "zero":
            yaw = 0.0
        k = self.yaw_bin(yaw)
        prob = self._problems.get(k)
        if prob is None:
            lin_yaw = k * math.radians(self.cfg.yaw_bin_deg)
            prob = build_problem(self.input_model.linearize(self.params, lin_yaw), self.cfg,
                                 self.penalize, self.backend_name)
            if self.max_iter is not None:
                prob.backend.set_max_iter(self.max_iter)
            if self.time_limit_s > 0:
                prob.backend.set_time_limit(self.time_limit_s)
                prob.time_limit_s = self.time_limit_s
            self._problems[k] = prob
        return prob

    def set_max_iter(self, n: int) -> None:
        """Iteration budget for every model (the anytime experiment)."""
        self.max_iter = n
        for p in self._problems.values():
            p.backend.set_max_iter(n)

    def set_time_limit(self, seconds: float) -> None:
        """Wall-clock budget of every model's QP (0: none): a solve that runs out is not
        flown; the explicit fallback is (the previous plan shifted, else the unconstrained
        solution projected onto the bounds), counted in ``stats`` like any failed solve."""
        self.time_limit_s = max(0.0, float(seconds))
        for p in self._problems.values():
            p.backend.set_time_limit(self.time_limit_s)
            p.time_limit_s = self.time_limit_s

    def solve(self, prob: MPCProblem, x, W, d_hat, u_prev, warm=None,
              prev_plan: np.ndarray | None = None, prev_dual: np.ndarray | None = None,
              time_limit_s: float | None = None) -> MPCSolution:
        """x, W (12P,) or (P, 12), d_hat and u_prev float64 arrays, W C-contiguous. ``warm``:
        None (a cold start), (x0, y0), or SHIFT: prev_plan and prev_dual shifted by one input
        (:func:`shift_plan`, ``controller.shift_duals``; no duals or duals of another size:
        zeros). ``prev_plan`` is also the first fallback's plan. ``time_limit_s``: the time
        this solve may take (None: ``time_limit_s`` of :meth:`set_time_limit`); none left
        skips the QP for the fallback (status ``time_limit``)."""
        be = prob.backend
        f = prob._f
        d = _NO_DHAT if d_hat is None else d_hat
        if time_limit_s is not None:
            if time_limit_s <= 0.0:
                mpc_prepare(prob._gidx, prob._data, x, d, u_prev, W, be.lohi)  # the fallback's f
                return self._fallback(prob, QPResult(None, None, "time_limit", False, 0, 0.0, 0.0),
                                      f, u_prev, prev_plan)
            if abs(time_limit_s - prob.time_limit_s) > 2e-5:  # a settings update costs us
                be.set_time_limit(time_limit_s)
                prob.time_limit_s = time_limit_s
        # the gradient into f, the bounds with u(k-1) straight into the backend's vectors (and
        # the shifted warm start into self._warm_buf)
        if warm is None:
            mpc_prepare(prob._gidx, prob._data, x, d, u_prev, W, be.lohi)
            res = be.solve_assembled(f, None, None, False)
        elif isinstance(warm, str) and warm == SHIFT:
            n = len(f)
            if prev_plan is None or len(prev_plan) != n:
                raise ValueError(f"a shifted warm start needs a previous plan of {n} inputs")
            wb = self._warm_buf
            if len(wb) != 3 * n:
                self._warm_buf = wb = np.empty(3 * n)
                self._warm_views = (wb[:n], wb[n:])
            mpc_prepare_shifted(prob._gidx, prob._data, x, d, u_prev, W, be.lohi, prev_plan,
                                EMPTY if prev_dual is None else prev_dual, NU, wb)
            x0, y0 = self._warm_views
            res = be.solve_assembled(f, x0, y0, False)
        else:
            mpc_prepare(prob._gidx, prob._data, x, d, u_prev, W, be.lohi)
            res = be.solve_assembled(f, warm[0], warm[1], False)
        # the backend left the finiteness of x to us: accept_clip checks it with the rest of
        # first_input_ok (a non-finite answer is marked as the backend would have)
        acc = 0
        if res.ok:
            U = np.empty(len(f))
            acc = accept_clip(res.x, u_prev, prob._bounds, 1e-4, U)
            if acc < 0:
                res.ok, res.status = False, "non_finite"
        elif res.x is not None and not all_finite(res.x):
            res.status = "non_finite"
        st = self.stats
        st.steps += 1
        sc = st.status_counts
        sc[res.status] = sc.get(res.status, 0) + 1
        M = prob.M
        if acc > 0:  # first_input_ok, and U clipped onto the box (solver tolerance)
            st.solved += 1
            return MPCSolution(U[:NU], U, "qp", res, prob)
        if (self.accept_inexact and res.x is not None and res.status == "max_iter"
                and np.all(np.isfinite(res.x))):
            U = project_feasible(res.x, u_prev, prob.lb, prob.ub, prob.du, M)
            st.inexact += 1
            return MPCSolution(U[:NU].copy(), U, "qp_inexact", res, prob)
        return self._fallback(prob, res, f, u_prev, prev_plan, counted=True)

    def _fallback(self, prob: MPCProblem, res: QPResult, f, u_prev, prev_plan,
                  counted: bool = False) -> MPCSolution:
        """The explicit fallback for a solve that gave no acceptable answer, counted."""
        st = self.stats
        if not counted:
            st.steps += 1
            st.status_counts[res.status] = st.status_counts.get(res.status, 0) + 1
        M = prob.M
        U = shifted_plan_if_feasible(prob, prev_plan, u_prev)
        if U is not None:
            st.fallback_shift += 1
            return MPCSolution(U[:NU].copy(), U, "fallback_shift", res, prob)
        U = project_feasible(-(prob.H_inv @ f), u_prev, prob.lb, prob.ub, prob.du, M)
        st.fallback_unconstrained += 1
        return MPCSolution(U[:NU].copy(), U, "fallback_unconstrained", res, prob)


def shifted_plan_if_feasible(prob: MPCProblem, plan: np.ndarray | None, u_prev: np.ndarray
                             ) -> np.ndarray | None:
    """The first fallback: the previous plan shifted by one step, if it still meets every bound
    from the input applied last (else None)."""
    if plan is None or len(plan) != prob.M * NU:
        return None
    U = shift_plan(plan)
    return U if is_feasible(U, u_prev, prob.lb, prob.ub, prob.du_tiled, prob.M) else None


def shift_plan(U: np.ndarray) -> np.ndarray:
    """Previous plan shifted by one step, the last input repeated (a new array)."""
    U = np.ascontiguousarray(U, float)
    out = np.empty_like(U)
    shift_warm(U, U[:0], NU, out)
    return out


def unconstrained_solution(prob: MPCProblem, x, W, d_hat, u_prev) -> np.ndarray:
    """Closed form of Eq. (13) (and its du/disturbance-aware analogue): -H^-1 f."""
    return -(prob.H_inv @ prob.gradient(x, W, d_hat, u_prev))
