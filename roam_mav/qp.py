"""QP backends behind one small interface.

Problem (structure fixed at construction, data updated per solve):

    minimize    1/2 z' H z + f' z
    subject to  lb <= z <= ub            (simple bounds, n rows)
                lc <= C z <= uc          (general rows, e.g. input increments)

Lifecycle: ``backend = make_backend(name, H, C, cfg)`` once per model, then
``backend.solve(f, lb, ub, lc, uc, x0=None, y0=None) -> QPResult`` per step. ``x0``/``y0`` are
the primal and dual warm start (``y`` stacks the duals of the bounds then of the general
rows, OSQP's sign convention: positive at an upper bound). ``x0 = None`` is a cold start.
A result carries status, iterations and wall-clock solve time; callers must check ``ok``.
The MPC writes the bounds straight into the backend's ``lo = [lb; lc]`` and ``hi = [ub; uc]``
and calls ``solve_assembled(f, x0, y0)``, the same solve without the copies.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .kernels import all_finite


@dataclass(slots=True)
class QPResult:
    x: np.ndarray | None
    y: np.ndarray | None
    status: str            # "solved", "max_iter", "infeasible", "error", ...
    ok: bool               # solved to tolerance
    iterations: int
    solve_time_s: float    # wall clock around the solver call
    solver_time_s: float   # as reported by the solver


class QPBackend:
    name = "base"

    def __init__(self, H: np.ndarray, C: np.ndarray):
        self.n = H.shape[0]
        self.nc = C.shape[0]
        self.H = H
        self.C = C
        # the bounds of the next solve, lo = [lb; lc] and hi = [ub; uc] (no bound: -+1e20),
        # the rows of one array (kernels.mpc_prepare writes them)
        self.lohi = np.array([np.full(self.n + self.nc, -1e20), np.full(self.n + self.nc, 1e20)])
        self.lo, self.hi = self.lohi

    def solve(self, f, lb, ub, lc, uc, x0=None, y0=None) -> QPResult:
        n = self.n
        self.lo[:n], self.lo[n:] = lb, lc
        self.hi[:n], self.hi[n:] = ub, uc
        return self.solve_assembled(f, x0, y0)

    def solve_assembled(self, f, x0=None, y0=None, check_finite: bool = True) -> QPResult:
        """:meth:`solve` with the bounds already in ``self.lo`` and ``self.hi``. With
        ``check_finite=False`` a solution with NaN or Inf is not marked ``non_finite``: the
        caller checks it (the MPC does, with its acceptance test)."""
        raise NotImplementedError

    def set_max_iter(self, n: int) -> None:
        raise NotImplementedError

    def set_time_limit(self, seconds: float) -> None:
        """A wall-clock budget for each solve (0: none); a solve that runs out returns status
        ``time_limit``, not ``ok`` (the MPC then takes its explicit fallback)."""
        raise NotImplementedError


class OsqpBackend(QPBackend):
    """OSQP (ADMM, the paper's kind of first-order solver), with explicit warm start.

    OSQP's own automatic warm start is turned off: every solve starts from exactly the given
    (x0, y0), or from zeros for a cold start, so warm-start sources can be compared.
    Accurate defaults (eps 1e-6): at eps 1e-4 the answer was off by up to 0.05 N on this QP.
    No polishing (``OsqpConfig.polish``: OSQP 1.x prints on every solve without active
    constraints, and a polished answer can be far off while reported solved).
    """

    name = "osqp"

    def __init__(self, H, C, eps_abs=1e-6, eps_rel=1e-6, max_iter=4000, polish=False, rho=0.1,
                 adaptive_rho=True, check_termination=5, scaling=10):
        super().__init__(H, C)
        import osqp

        self._osqp = osqp
        P = sp.csc_matrix(np.triu(H))
        A = sp.csc_matrix(np.vstack([np.eye(self.n), C]))
        self.solver = osqp.OSQP()
        self.solver.setup(P=P, q=np.zeros(self.n), A=A, l=self.lo, u=self.hi, verbose=False,
                          eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, polishing=polish,
                          rho=rho, adaptive_rho=adaptive_rho, warm_starting=True,
                          check_termination=check_termination, scaling=scaling, eps_prim_inf=1e-5,
                          eps_dual_inf=1e-5)
        self._zx = np.zeros(self.n)
        self._zy = np.zeros(self.n + self.nc)

    def set_max_iter(self, n: int) -> None:
        self.solver.update_settings(max_iter=int(n))

    def set_time_limit(self, seconds: float) -> None:
        self.solver.update_settings(time_limit=float(seconds) if seconds > 0 else 1e10)

    def solve_assembled(self, f, x0=None, y0=None, check_finite: bool = True) -> QPResult:
        t0 = time.perf_counter()
        self.solver.update(q=f, l=self.lo, u=self.hi)
        self.solver.warm_start(x=self._zx if x0 is None else x0, y=self._zy if y0 is None else y0)
        res = self.solver.solve(raise_error=False)
        dt = time.perf_counter() - t0
        info = res.info
        ok = info.status_val == 1  # OSQP_SOLVED
        if ok:
            status = "solved"
        else:
            st = str(info.status).lower()
            if "max" in st and "iter" in st:
                status = "max_iter"
            elif "infeasible" in st:
                status = "infeasible"
            elif "time" in st:
                status = "time_limit"
            else:
                status = st or "error"
        x = res.x  # the binding returns the solution as new arrays, not views of its workspace
        if check_finite and x is not None and not all_finite(x):
            ok, status = False, "non_finite"
        return QPResult(x, res.y, status, ok, int(info.iter), dt, float(info.solve_time))


class DaqpBackend(QPBackend):
    """DAQP, an exact dual active-set solver; one workspace reused across solves.

    With ``active_set_warm_start``, a primal warm start is handed over as an initial active set:
    the constraints that the guess holds at a bound are marked active (DAQP's ``sense`` flag 1).
    Off by default (it did not pay, see DaqpConfig); otherwise every solve is cold.
    """

    name = "daqp"

    def __init__(self, H, C, primal_tol=1e-6, iter_limit=1000, active_set_warm_start=False):
        super().__init__(H, C)
        import daqp

        self.active_set_warm_start = active_set_warm_start
        self.model = daqp.Model()
        self._sense = np.zeros(self.n + self.nc, dtype=np.int32)
        self.C = np.ascontiguousarray(C, dtype=float)
        self.model.setup(np.ascontiguousarray(H, dtype=float), np.zeros(self.n), self.C,
                         self.hi, self.lo, self._sense)
        self.model.settings = {"primal_tol": primal_tol, "iter_limit": int(iter_limit)}
        self._iter_limit = iter_limit

    def set_max_iter(self, n: int) -> None:
        self.model.settings = {"iter_limit": int(n)}

    def set_time_limit(self, seconds: float) -> None:
        self.model.settings = {"time_limit": max(0.0, float(seconds))}  # 0: none

    def _active_guess(self, x0, tol=1e-7):
        n = self.n
        s = self._sense
        s[:] = 0
        s[:n][x0 >= self.hi[:n] - tol] = 1
        s[:n][x0 <= self.lo[:n] + tol] = 1
        cz = self.C @ x0
        s[n:][cz >= self.hi[n:] - tol] = 1
        s[n:][cz <= self.lo[n:] + tol] = 1
        return s

    def solve_assembled(self, f, x0=None, y0=None, check_finite: bool = True) -> QPResult:
        t0 = time.perf_counter()
        if x0 is not None and self.active_set_warm_start:
            sense = self._active_guess(np.asarray(x0))
        else:
            self._sense[:] = 0
            sense = self._sense
        self.model.update(f=f, bupper=self.hi, blower=self.lo, sense=sense)
        x, fval, exitflag, info = self.model.solve()
        dt = time.perf_counter() - t0
        ok = exitflag in (1, 2)  # optimal, soft-optimal
        status = _DAQP_STATUS.get(exitflag) or f"exit{exitflag}"
        # x and lam are new arrays per solve (the binding copies them out of its workspace)
        x = np.asarray(x, float)
        if check_finite and not all_finite(x):
            ok, status = False, "non_finite"
        return QPResult(x, info.get("lam"), status, ok, int(info.get("iterations", 0)), dt,
                        float(info.get("solve_time", 0.0)))


_DAQP_STATUS = {1: "solved", 2: "solved", -1: "infeasible", -2: "cycling", -3: "unbounded",
                -4: "max_iter", -5: "nonconvex", -6: "overdetermined", -7: "time_limit"}


def make_backend(name: str, H: np.ndarray, C: np.ndarray, mpc_cfg=None) -> QPBackend:
    if name == "osqp":
        kw = {}
        if mpc_cfg is not None:
            o = mpc_cfg.osqp
            kw = dict(eps_abs=o.eps_abs, eps_rel=o.eps_rel, max_iter=o.max_iter, polish=o.polish,
                      rho=o.rho, adaptive_rho=o.adaptive_rho, check_termination=o.check_termination,
                      scaling=o.scaling)
        return OsqpBackend(H, C, **kw)
    if name == "daqp":
        kw = {}
        if mpc_cfg is not None:
            kw = dict(primal_tol=mpc_cfg.daqp.primal_tol, iter_limit=mpc_cfg.daqp.iter_limit,
                      active_set_warm_start=mpc_cfg.daqp.active_set_warm_start)
        return DaqpBackend(H, C, **kw)
    raise ValueError(f"mpc.backend: unknown QP backend {name!r} (osqp or daqp)")
