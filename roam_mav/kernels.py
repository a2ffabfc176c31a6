"""The control step's small-vector work, compiled (numba).

On vectors of 4 to 600 entries a numpy call costs 0.3-0.8 us whatever it computes, and a
control step made of some sixty of them spent ~50 us around a ~75 us OSQP solve. These
kernels do that work in a handful of compiled calls (~0.1 us each to dispatch, plus ~60 ns per
array argument); the formulas are the ones documented where they are used:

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


def _jit(fn):
    try:
        return njit(cache=True)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(fn)


@_jit
def all_finite(v):
    """No NaN or Inf in v (1-D)."""
    for i in range(v.shape[0]):
        if not math.isfinite(v[i]):
            return False
    return True


@_jit
def ast_smo_update(x, u_prev, ABE, x_prev, d_hat, xi, res_f, s, coef, ts, alpha, d_out):
    """One AST-SMO step (see ``observers.AstSmo``), in place: the new estimate into ``d_out``,
    xi, the filtered residual res_f, s and x_prev (<- x) updated.

    ``ABE`` (6 x 22) = [A B E] on the acceleration rows; ``coef`` (9 x 6) rows: a, Lambda,
    Lambda / Ts, k1_base Ts, k1_base gamma Ts, k2 Ts, d_max, xi_max, 1 / Ts (first entry)."""
    inv_ts = coef[8, 0]
    for i in range(6):
        # v_hat(k) = [A x(k-1) + B u(k-1) + E d_hat] on the velocity and rate rows
        v = 0.0
        for j in range(12):
            v += ABE[i, j] * x_prev[j]
        for j in range(4):
            v += ABE[i, 12 + j] * u_prev[j]
        for j in range(6):
            v += ABE[i, 16 + j] * d_hat[j]
        e = x[3 + i] - v
        if alpha < 1.0:
            res_f[i] += alpha * (e * inv_ts - res_f[i])
            si = coef[1, i] * res_f[i]
        else:
            si = e * coef[2, i]
        h = math.tanh(coef[0, i] * si)
        abs_s = abs(si)
        d = d_hat[i] + (coef[3, i] + coef[4, i] * abs_s) * math.sqrt(abs_s) * h + coef[5, i] * xi[i]
        dmax = coef[6, i]
        d_out[i] = min(max(d, -dmax), dmax)
        xm = coef[7, i]
        xi[i] = min(max(xi[i] + ts * h, -xm), xm)
        s[i] = si
    for j in range(12):
        x_prev[j] = x[j]


@_jit
def gradient_into(K, x, d, u_prev, W, f):
    """f = K [x; d; u_prev; W] (the MPC gradient, ``mpc.MPCProblem.gradient``)."""
    nx, nd, nu = x.shape[0], d.shape[0], u_prev.shape[0]
    z = np.empty(K.shape[1])
    for j in range(nx):
        z[j] = x[j]
    for j in range(nd):
        z[nx + j] = d[j]
    o = nx + nd
    for j in range(nu):
        z[o + j] = u_prev[j]
    o += nu
    for j in range(W.shape[0]):
        z[o + j] = W[j]
    np.dot(K, z, f)  # BLAS dgemv


@_jit
def mpc_prepare(K, x, d, u_prev, W, f, lo, hi, lo0, hi0):
    """The data of one QP: the gradient into f (:func:`gradient_into`); the bounds
    lo = lo0 and hi = hi0 with u_prev added to the first increment rows (rows n .. n+3, n =
    len(f)): lo0 = [lb; -du_max tiled], hi0 = [ub; du_max tiled]."""
    gradient_into(K, x, d, u_prev, W, f)
    n = f.shape[0]
    for i in range(lo0.shape[0]):
        lo[i] = lo0[i]
        hi[i] = hi0[i]
    for j in range(u_prev.shape[0]):
        lo[n + j] += u_prev[j]
        hi[n + j] += u_prev[j]


@_jit
def shift_warm(plan, dual, nu, x0, y0):
    """x0 <- the plan shifted by one input block of nu, the last block repeated; y0 <- the
    OSQP duals [bounds (n); increments (n)] shifted alike, or zeros (a cold dual start) when
    ``dual`` is not of length 2n (y0 may be empty then)."""
    n = plan.shape[0]
    last = n - nu
    for i in range(n):
        x0[i] = plan[i + nu if i < last else i]
    if dual.shape[0] == 2 * n:
        for i in range(n):
            j = i + nu if i < last else i
            y0[i] = dual[j]
            y0[n + i] = dual[n + j]
    else:
        for i in range(y0.shape[0]):
            y0[i] = 0.0


@_jit
def first_input_check(U, u_prev, lb, ub, du, tol):
    """``mpc.first_input_ok``: the whole plan finite, its first input (len(u_prev)) within
    [lb, ub] and within du of u_prev, to tol."""
    if not all_finite(U):
        return False
    for j in range(u_prev.shape[0]):
        u = U[j]
        if lb[j] - u > tol or u - ub[j] > tol or abs(u - u_prev[j]) - du[j] > tol:
            return False
    return True


@_jit
def accept_clip(U, u_prev, lb, ub, du, tol, out):
    """:func:`first_input_check`, and when it holds out <- U clipped onto [lb, ub]."""
    if not first_input_check(U, u_prev, lb, ub, du, tol):
        return False
    for i in range(U.shape[0]):
        out[i] = min(max(U[i], lb[i]), ub[i])
    return True


EMPTY = np.empty(0)
