"""The control step's small-vector work, compiled (numba).

On vectors of 4 to 600 entries a numpy call costs 0.3-0.8 us whatever it computes, and a
control step made of some sixty of them spent ~50 us around a ~75 us OSQP solve. These
kernels do that work in a handful of compiled calls. A call costs ~0.15 us plus ~0.1 us per
array argument back to back, about twice that in the closed loop (caches cold after the
solver and the plant), so each kernel takes its arrays packed into a few per-object
workspaces. The formulas are the ones documented where they are used:

* :func:`ast_smo_update`: the AST-SMO update, Eq. (19)-(24) (``observers.AstSmo``);
* :func:`mpc_prepare`: the QP gradient f = K z and the bound vectors [lb; du bounds] and
  [ub; du bounds] written into the backend's buffers (``mpc.MPCProblem``);
* :func:`shift_warm`: the previous plan and OSQP duals shifted by one input block;
* :func:`accept_clip`: the acceptance of a solver's answer and its clip onto the box
  (``mpc.first_input_ok``).

The numpy formulas they replace are kept in tests/test_kernels.py as the reference.

Compiled code is cached on disk (``cache=True``): next to this file, or in ``NUMBA_CACHE_DIR``
when set (numba reads it). Where neither is writable (a read-only install under systemd
without NUMBA_CACHE_DIR), the kernels are compiled in memory at every start instead (about
2 s, on the first control step: the service's warm-up steps take it).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def _jit(fn=None, **options):
    if fn is None:
        return lambda f: _jit(f, **options)
    try:
        return njit(cache=True, **options)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(**options)(fn)


@_jit
def all_finite(v):
    """No NaN or Inf in v (1-D)."""
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


# AST-SMO workspace rows (observers.AstSmo): [A B E] on the acceleration rows, the
# coefficients, the state; SMO_COLS columns: A (12), B (up to 11: the 4 inputs, then a model's
# up to 7 inner-loop states, taken as inputs), E (6) from column SMO_E
SMO_ABE, SMO_COEF, SMO_D, SMO_XI, SMO_RES, SMO_S, SMO_XPREV, SMO_ROWS = 0, 6, 15, 16, 17, 18, 19, 20
SMO_E, SMO_COLS = 23, 29


@_jit
def ast_smo_update(x, u_prev, ws, ts, alpha, scale, d_out):
    """One AST-SMO step (see ``observers.AstSmo``): the new estimate into ``d_out`` and the
    workspace ``ws`` (SMO_ROWS x 22) updated in place.

    ``ws`` rows: 0-5 [A B E] on the acceleration rows (6 x SMO_COLS: B from column 12, one
    column per entry of ``u_prev``, E from SMO_E); 6-14 (first 6 columns) a,
    Lambda, Lambda / Ts, k1_base Ts, k1_base gamma Ts, k2 Ts, d_max, xi_max and 1 / Ts; then
    d_hat, xi, the filtered residual, s (6 each) and x(k-1) (12).

    ``scale`` = Delta t / Ts, the measured time since the previous update in control periods
    (1 on a clean link): x(k-1) in ``ws`` is then the previous state propagated to one period
    before now and the residual over Delta t is taken per period (divided by ``scale``); the
    update itself is one period's correction (integrating the increments over the whole gap,
    i.e. a longer Euler step of a high-gain observer, oscillates: measured at 1.5x and 2x).
    With scale 1 every operation is the same as before it existed, to the bit."""
    c = SMO_COEF
    inv_ts = ws[c + 8, 0]
    d_hat, xi, res_f, s, x_prev = ws[SMO_D], ws[SMO_XI], ws[SMO_RES], ws[SMO_S], ws[SMO_XPREV]
    for i in range(6):
        # v_hat(k) = [A x(k-1) + B u(k-1) + E d_hat] on the velocity and rate rows
        v = 0.0
        for j in range(12):
            v += ws[i, j] * x_prev[j]
        for j in range(u_prev.shape[0]):
            v += ws[i, 12 + j] * u_prev[j]
        for j in range(6):
            v += ws[i, SMO_E + j] * d_hat[j]
        e = (x[3 + i] - v) / scale
        if alpha < 1.0:
            res_f[i] += alpha * (e * inv_ts - res_f[i])
            si = ws[c + 1, i] * res_f[i]
        else:
            si = e * ws[c + 2, i]
        h = math.tanh(ws[c, i] * si)
        abs_s = abs(si)
        d = (d_hat[i] + (ws[c + 3, i] + ws[c + 4, i] * abs_s) * math.sqrt(abs_s) * h
             + ws[c + 5, i] * xi[i])
        dmax = ws[c + 6, i]
        d_out[i] = min(max(d, -dmax), dmax)
        xm = ws[c + 7, i]
        xi[i] = min(max(xi[i] + ts * h, -xm), xm)
        s[i] = si
    for i in range(6):
        d_hat[i] = d_out[i]
    for j in range(12):
        x_prev[j] = x[j]


GRAD_HEADER = 6  # gradient layout: nz, m, runs, nx, head, P


def gradient_layout(K: np.ndarray, nx: int, head: int, gap: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The gradient matrix K (m x nz, nz = head + nx P, z = [head entries; W (P x nx) row by
    row]) for :func:`gradient_into`: its columns reordered to [head; W state by state], each
    row's nonzeros as runs of consecutive columns (zero gaps up to ``gap`` kept inside a run).
    Returns (idx, vals): idx = [nz, m, runs, nx, head, P, row pointers (m + 1), run starts,
    run lengths, run offsets into vals] (int64), vals the runs' entries.

    K is sparse: G'Q has an input's block only from its first step on, and an input channel
    reaches only some states (thrust: z and its rate; yaw torque: yaw and its rate), 13-30 %
    nonzero on our problems; state by state its nonzeros are a few long runs per row."""
    m, nz = K.shape
    P = (nz - head) // nx
    if head + nx * P != nz:
        raise ValueError(f"gradient matrix of {nz} columns is not {head} + {nx} P")
    w = np.arange(P * nx).reshape(P, nx).T.ravel()  # state-major position -> time-major W index
    Kp = K[:, np.concatenate([np.arange(head), head + w])]
    ptr, starts, lens, offs, vals = [0], [], [], [], []
    nv = 0
    for r in range(m):
        cols = np.flatnonzero(Kp[r])
        if len(cols):
            cut = np.flatnonzero(np.diff(cols) > gap + 1)
            for a, b in zip(np.r_[cols[0], cols[cut + 1]], np.r_[cols[cut], cols[-1]], strict=True):
                starts.append(a)
                lens.append(b - a + 1)
                offs.append(nv)
                vals.append(Kp[r, a:b + 1])
                nv += b - a + 1
        ptr.append(len(starts))
    idx = np.concatenate([[nz, m, len(starts), nx, head, P], ptr, starts, lens, offs]).astype(np.int64)
    return idx, (np.concatenate(vals) if vals else np.zeros(0))


@_jit(fastmath={"reassoc", "contract"})
def gradient_into(idx, vals, x, d, u_prev, W, f):
    """f = K [x; d; u_prev; W] (the MPC gradient, ``mpc.MPCProblem.gradient``) with K in the
    layout of :func:`gradient_layout`; W (12P,) or (P, 12), C-contiguous. The sums are
    reassociated (vectorized): f agrees with the dense product to rounding."""
    nz, m, nruns, nx, head, P = idx[0], idx[1], idx[2], idx[3], idx[4], idx[5]
    o_ptr = GRAD_HEADER
    o_start = o_ptr + m + 1
    o_len = o_start + nruns
    o_off = o_len + nruns
    z = np.empty(nz)
    nx0, nd, nu = x.shape[0], d.shape[0], u_prev.shape[0]
    for j in range(nx0):
        z[j] = x[j]
    for j in range(nd):
        z[nx0 + j] = d[j]
    for j in range(nu):
        z[nx0 + nd + j] = u_prev[j]
    Wf = W.reshape(W.size)
    p = head
    for s in range(nx):
        for i in range(P):
            z[p] = Wf[i * nx + s]
            p += 1
    for r in range(m):
        acc = 0.0
        for q in range(idx[o_ptr + r], idx[o_ptr + r + 1]):
            a = idx[o_start + q]
            L = idx[o_len + q]
            o = idx[o_off + q]
            vv = vals[o:o + L]  # views: the loop below vectorizes
            zz = z[a:a + L]
            sub = 0.0
            for j in range(L):
                sub += vv[j] * zz[j]
            acc += sub
        f[r] = acc


@_jit
def mpc_prepare(idx, data, x, d, u_prev, W, lohi):
    """The data of one QP. ``data`` = [f (n); lo0 (m); hi0 (m); the gradient's vals], n =
    idx[1] (see :func:`gradient_layout`): the gradient into f (:func:`gradient_into`);
    ``lohi`` (2 x m) <- [lo0; hi0] with u_prev added to the first increment rows (n .. n+3):
    lo0 = [lb; -du_max tiled], hi0 = [ub; du_max tiled]."""
    n = idx[1]
    m = lohi.shape[1]
    gradient_into(idx, data[n + 2 * m:], x, d, u_prev, W, data[:n])
    for i in range(m):
        lohi[0, i] = data[n + i]
        lohi[1, i] = data[n + m + i]
    for j in range(u_prev.shape[0]):
        lohi[0, n + j] += u_prev[j]
        lohi[1, n + j] += u_prev[j]


@_jit
def mpc_prepare_shifted(idx, data, x, d, u_prev, W, lohi, plan, dual, nu, out):
    """:func:`mpc_prepare` and :func:`shift_warm` (plan, dual, nu, out) in one call."""
    mpc_prepare(idx, data, x, d, u_prev, W, lohi)
    shift_warm(plan, dual, nu, out)


@_jit
def shift_warm(plan, dual, nu, out):
    """out[:n] <- the plan (n) shifted by one input block of nu, the last block repeated;
    when out has 3n entries, out[n:] <- the OSQP duals [bounds (n); increments (n)] shifted
    alike, or zeros (a cold dual start) when ``dual`` is not of length 2n."""
    n = plan.shape[0]
    last = n - nu
    for i in range(n):
        out[i] = plan[i + nu if i < last else i]
    if out.shape[0] < 3 * n:
        return
    if dual.shape[0] == 2 * n:
        for i in range(n):
            j = i + nu if i < last else i
            out[n + i] = dual[j]
            out[2 * n + i] = dual[n + j]
    else:
        for i in range(n, 3 * n):
            out[i] = 0.0


@_jit
def first_input_check(U, u_prev, bounds, tol):
    """``mpc.first_input_ok``: the whole plan finite, its first input (len(u_prev)) within
    [lb, ub] and within du of u_prev, to tol; ``bounds`` = [lb; ub; du tiled] (3 x n)."""
    if not all_finite(U):
        return False
    for j in range(u_prev.shape[0]):
        u = U[j]
        if bounds[0, j] - u > tol or u - bounds[1, j] > tol or abs(u - u_prev[j]) - bounds[2, j] > tol:
            return False
    return True


@_jit
def accept_clip(U, u_prev, bounds, tol, out):
    """:func:`first_input_check`: 1 when it holds, and then out <- U clipped onto [lb, ub];
    0 when the first input is out of its bounds, -1 when U is not finite."""
    if not all_finite(U):
        return -1
    if not first_input_check(U, u_prev, bounds, tol):
        return 0
    for i in range(U.shape[0]):
        out[i] = min(max(U[i], bounds[0, i]), bounds[1, i])
    return 1


EMPTY = np.empty(0)
_warm = False


def warm_up() -> None:
    """Compile (or load from the cache) every kernel for the argument types of the control
    step, once per process, so that no step in flight pays for it: numba compiles lazily, at
    a kernel's first call, and the shifted warm start is first used some 50 steps in.
    ``controller.Controller`` calls this on construction."""
    global _warm
    if _warm:
        return
    x, u, d = np.zeros(12), np.zeros(4), np.zeros(6)
    all_finite(x)
    ast_smo_update(x, u, np.zeros((SMO_ROWS, SMO_COLS)), 0.02, 1.0, 1.0, d)
    idx, vals = gradient_layout(np.ones((4, 34)), 12, 22)
    data = np.concatenate([np.zeros(4 + 16), vals])
    W = np.zeros((1, 12))
    W.flags.writeable = False  # the controller's reference rows are read-only views
    lohi = np.zeros((2, 8))
    mpc_prepare(idx, data, x, d, u, W, lohi)
    plan, dual = np.zeros(4), np.zeros(8)
    mpc_prepare_shifted(idx, data, x, d, u, W, lohi, plan, dual, 4, np.zeros(12))
    gradient_into(idx, vals, x, d, u, W.reshape(-1), np.zeros(4))  # the policy's KKT gradient
    shift_warm(plan, EMPTY, 4, np.zeros(4))
    accept_clip(plan, u, np.zeros((3, 4)), 1e-4, np.zeros(4))
    _warm = True
