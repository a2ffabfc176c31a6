"""Runtime warm start from a trained policy: Eq. (16), Eq. (17) and the duals.

``WarmStartPolicy.warm_start(x, x0, prob, W, d_hat, u_prev) -> (U0, y0)``:

1. v from Eq. (16) (features.direction) and the observation of features.py;
2. ``mode="sequence"`` (default, Eq. 17): the policy rolled out on the MPC's own nominal model
   x(i+1) = A x(i) + B u(i) + E d_hat over the control horizon M, every action clipped onto the
   box and du bounds (the clipping of :func:`roam_mav.mpc.project_feasible`, so the plan is
   feasible by construction). ``passes=None`` evaluates the rollout as the plain sequential
   loop; ``passes=n`` (default 3) as n batched fixed-point passes (each evaluates the network
   on the whole horizon at the states predicted from the previous pass's plan; pass j makes
   step j - 1 exact, n >= M equals the loop) - a few matrix products instead of M small
   ones, which is what makes inference cheaper than the solver time it saves.
   ``mode="single"`` (Eq. 16): the first action held over the horizon, clipped the same way;
3. the hand-over to the QP backend:

   * OSQP, ``duals="kkt"`` (default): the active set of the plan - every input whose raw
     policy output reached, or came within ``margin`` (x du_max) of, the bound that clipped it,
     box or du - and the equality-constrained QP on that active set (kkt_on_active_set),
     whose multipliers are the dual warm start; with ``primal="kkt"`` (default) the primal is
     that KKT point projected onto the bounds (primal and dual consistent), with
     ``primal="policy"`` the policy's plan itself (``duals="none"``: zero duals).
     What OSQP (ADMM, eps 1e-7) needs, measured on the 50 QPs of the tuned preset's first
     second (median iterations; cold 628): the exact solution with exact duals 5, with zero
     duals 258; primal and duals both off by a relative 1e-3: 140, 1e-2: 270, 1e-1: 458; the
     KKT point of the true active set with one constraint wrong: 168, two: 265. A learnt plan
     (~15 % error against the expert) lands near the 1e-1 row, so the reduction is modest.
     ``duals="predicted"`` uses the optional dual head of a checkpoint trained with it.
   * DAQP: the plan; its clipped entries are DAQP's initial active set (y0 = None).

The network runs on a numpy forward pass (the normalization folded into the first and last
layer, the observation's linear map folded into the first layer, the reference part computed
for the whole horizon in one product) or on torch with the same weights; ``engine="auto"``
times both on a rollout of the config's problem (``calibrate``) and keeps the faster
(``engine_timing_us`` records the figures).
"""

from __future__ import annotations

import time

import numpy as np

from ..model import NU
from .checkpoint import check_compatible, read_checkpoint, to_numpy
from .features import OBS_DIM, direction, linear_maps
from .net import actor_layers, make_actor, numpy_forward


class _ProbCache:
    def __init__(self, pol: WarmStartPolicy, prob):
        self.prob = prob
        M = pol.M
        Tx, Tw, Tu, Td, Tv, Tt = linear_maps(prob.model.yaw, M)
        W1, b1 = pol.l1
        self.Kxu = np.ascontiguousarray(np.hstack([W1 @ Tx, W1 @ Tu]))
        self.Kw = np.ascontiguousarray((W1 @ Tw).T)
        self.Kd = W1 @ Td
        self.Kv = W1 @ Tv
        self.Ct = np.arange(M)[:, None] * (W1 @ Tt)[None, :] + b1[None, :]
        self.KxuT = np.ascontiguousarray(self.Kxu.T)
        self.Fm = prob.F[:12 * (M - 1)]
        self.Gm = prob.G[:12 * (M - 1)]
        self.Hdm = prob.Hd[:12 * (M - 1)]
        self.A = prob.model.A
        self.B = prob.model.B
        self.E = prob.model.E
        self.lb = prob.lb.reshape(M, NU)
        self.ub = prob.ub.reshape(M, NU)
        self.du = prob.du
        n = prob.H.shape[0]
        self.n = n
        self.Aall = np.vstack([np.eye(n), prob.D])
        self.AH = self.Aall @ prob.H_inv
        self.AHA = self.AH @ self.Aall.T
        self._torch = None


class WarmStartPolicy:
    def __init__(self, ck: dict, path=None, engine: str = "auto", mode: str = "sequence",
                 duals: str = "kkt", primal: str = "kkt", margin: float = 0.05,
                 passes: int | None = 3):
        if mode not in ("sequence", "single"):
            raise ValueError(f"warm-start mode must be 'sequence' or 'single', got {mode!r}")
        if duals not in ("predicted", "kkt", "none"):
            raise ValueError(f"duals must be 'predicted', 'kkt' or 'none', got {duals!r}")
        if engine not in ("auto", "numpy", "torch"):
            raise ValueError(f"engine must be auto, numpy or torch, got {engine!r}")
        self.ck = ck
        self.path = path
        self.M = int(ck["M"])
        self.mode, self.duals, self.primal, self.margin = mode, duals, primal, margin
        # rollout evaluation: None = the sequential loop; n = n batched (Jacobi) passes, exact
        # for the first n steps of the horizon (n >= M: identical to the loop)
        self.passes = passes
        self.obs_mean = to_numpy(ck["obs_mean"])
        self.obs_std = to_numpy(ck["obs_std"])
        self.act_mean = to_numpy(ck["act_mean"])
        self.act_std = to_numpy(ck["act_std"])
        layers = actor_layers(ck["actor"])
        self.layers_raw = layers
        # fold the normalization into the first and last layers
        W1, b1 = layers[0]
        W1f = W1 / self.obs_std[None, :]
        self.l1 = (W1f, b1 - W1f @ self.obs_mean)
        self.mid = [(np.ascontiguousarray(W), b) for W, b in layers[1:-1]]
        WL, bL = layers[-1]
        # outputs: 4 actions then 8 duals (features.DUAL_NAMES), de-normalized here
        n_dual = int(ck["outputs"]) - NU  # 8 with the optional dual head, else 0
        self.dual_std = to_numpy(ck["dual_std"])[:n_dual]
        # the dual head predicts t = sign(y) log(1 + |y| / dual_scale) (train.dual_transform)
        self.dual_scale = to_numpy(ck["dual_scale"])[:n_dual]
        osc = np.concatenate([self.act_std, self.dual_std])
        omu = np.concatenate([self.act_mean, to_numpy(ck["dual_mean"])[:n_dual]])
        self.lout = (np.ascontiguousarray(WL * osc[:, None]), bL * osc + omu)
        self.loutT = (np.ascontiguousarray(self.lout[0].T), self.lout[1])
        self.lout_scale_T = np.diag(osc)
        self.lout_shift = omu
        self.midT = [(np.ascontiguousarray(W.T), b) for W, b in layers[1:-1]]
        self.engine = "numpy" if engine == "auto" else engine
        self._auto = engine == "auto"
        self.engine_timing_us: dict = {}
        self._cache: dict[int, _ProbCache] = {}
        self._torch_actor = None
        self.last_active = 0
        self.n_out = int(ck["outputs"])
        if duals == "predicted" and self.n_out == NU:
            raise ValueError(f"{path}: duals='predicted' needs a checkpoint trained with the dual "
                             "head (train option dual_head=True)")

    # ----------------------------------------------------------------- loading
    @classmethod
    def load(cls, path, cfg=None, penalize: str | None = None, **kw) -> WarmStartPolicy:
        """Load a checkpoint; with ``cfg`` refuse it unless trained for that config."""
        ck = read_checkpoint(path)
        if cfg is not None:
            check_compatible(ck, path, cfg, penalize or cfg.controllers.roam.penalize)
        return cls(ck, path=path, **kw)

    # ----------------------------------------------------------------- the network
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (deviation from trim, unclipped; the input model's, ``ck["act_layout"]``)
        for raw observations (N, 29)."""
        return self.act_full(obs)[:, :NU]

    def act_full(self, obs: np.ndarray) -> np.ndarray:
        """Actions and predicted duals (N, 12) for raw observations (N, 29)."""
        z = (np.asarray(obs, float) - self.obs_mean) / self.obs_std
        return numpy_forward(self.layers_raw, z) @ self.lout_scale_T + self.lout_shift

    def torch_actor(self):
        if self._torch_actor is None:
            hidden = tuple(int(h) for h in self.ck["hidden"])
            a = make_actor(OBS_DIM, int(self.ck["outputs"]), hidden).double()
            a.load_state_dict({k: v.double() for k, v in self.ck["actor"].items()})
            a.eval()
            self._torch_actor = a
        return self._torch_actor

    def _cache_for(self, prob) -> _ProbCache:
        c = self._cache.get(id(prob))
        if c is None or c.prob is not prob:
            c = _ProbCache(self, prob)
            self._cache[id(prob)] = c
        return c

    # ----------------------------------------------------------------- rollouts
    def _rollout_numpy(self, c: _ProbCache, x, C, Ed, u_prev, steps):
        M = self.M
        raw = np.zeros((M, self.n_out))
        U = np.empty((M, NU))
        s = np.empty(12 + NU)
        s[:12] = x
        s[12:] = u_prev
        A, B, Kxu, du = c.A, c.B, c.Kxu, c.du
        mid = self.mid
        WL, bL = self.lout
        u = u_prev
        for i in range(steps):
            h = Kxu @ s + C[i]
            np.maximum(h, 0.0, out=h)
            for W, b in mid:
                h = W @ h + b
                np.maximum(h, 0.0, out=h)
            a = WL @ h + bL
            raw[i] = a
            a = a[:NU]
            lo = np.maximum(c.lb[i], u - du)
            hi = np.maximum(lo, np.minimum(c.ub[i], u + du))
            u = np.minimum(np.maximum(a, lo), hi)
            U[i] = u
            s[:12] = A @ s[:12] + B @ u + Ed
            s[12:] = u
        return raw, U

    def _rollout_torch(self, c: _ProbCache, x, C, Ed, u_prev, steps):
        import torch

        if c._torch is None:
            f = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
            c._torch = dict(Kxu=f(c.Kxu), A=f(c.A), B=f(c.B), lb=f(c.lb), ub=f(c.ub), du=f(c.du),
                            mid=[(f(W), f(b)) for W, b in self.mid],
                            WL=f(self.lout[0]), bL=f(self.lout[1]))
        T = c._torch
        M = self.M
        with torch.no_grad():
            Ct = torch.from_numpy(C)
            s = torch.from_numpy(np.concatenate([x, u_prev]))
            Edt = torch.from_numpy(Ed)
            u = torch.from_numpy(np.array(u_prev, float))
            raw = torch.zeros((M, self.n_out), dtype=torch.float64)
            U = torch.empty((M, NU), dtype=torch.float64)
            for i in range(steps):
                h = torch.relu(T["Kxu"] @ s + Ct[i])
                for W, b in T["mid"]:
                    h = torch.relu(W @ h + b)
                a = T["WL"] @ h + T["bL"]
                raw[i] = a
                a = a[:NU]
                lo = torch.maximum(T["lb"][i], u - T["du"])
                hi = torch.maximum(lo, torch.minimum(T["ub"][i], u + T["du"]))
                u = torch.minimum(torch.maximum(a, lo), hi)
                U[i] = u
                s = torch.cat([T["A"] @ s[:12] + T["B"] @ u + Edt, u])
        return raw.numpy(), U.numpy()

    def _rollout_batched(self, c: _ProbCache, x, C, d, u_prev, passes):
        """Eq. (17) by fixed-point passes: every pass evaluates the policy on the whole horizon
        at once, at the states predicted from the previous pass's plan; pass j makes step j - 1
        exact, so ``passes >= M`` reproduces the sequential rollout."""
        M = self.M
        Z = np.empty((M, 12 + NU))
        Z[:, :12] = x
        Z[:, 12:] = u_prev
        mid = self.midT
        WLT, bL = self.loutT
        Fx = c.Fm @ x
        if d is not None:
            Fx = Fx + c.Hdm @ d
        lb, ub, du = c.lb, c.ub, c.du
        for p in range(passes):
            h = Z @ c.KxuT
            h += C
            np.maximum(h, 0.0, out=h)
            for WT, b in mid:
                h = h @ WT
                h += b
                np.maximum(h, 0.0, out=h)
            raw = h @ WLT
            raw += bL
            Up = Z[:, 12:]
            U = np.minimum(np.maximum(raw[:, :NU], np.maximum(lb, Up - du)), np.minimum(ub, Up + du))
            if p + 1 < passes:
                Z[1:, 12:] = U[:-1]
                Z[1:, :12] = (Fx + c.Gm @ U.reshape(-1)).reshape(M - 1, 12)
        # the last pass clipped each step against the previous pass's inputs: make it exact
        inc = np.diff(np.vstack([u_prev[None, :], U]), axis=0)
        if np.any(np.abs(inc) > du + 1e-12) or np.any(U < lb) or np.any(U > ub):
            from ..mpc import project_feasible

            U = project_feasible(U, u_prev, lb.reshape(-1), ub.reshape(-1), du, M).reshape(M, NU)
        return raw, U

    def plan(self, x, x0, prob, W, d_hat, u_prev, engine: str | None = None):
        """The policy's raw outputs and its clipped plan (M, 4) (Eq. 17, or Eq. 16 held)."""
        c = self._cache_for(prob)
        W = np.asarray(W, float).reshape(-1, 12)
        x = np.array(x, float)
        x[11] = W[0, 11] + (x[11] - W[0, 11] + np.pi) % (2 * np.pi) - np.pi
        d = np.zeros(6) if d_hat is None else np.asarray(d_hat, float)
        v = direction(x, x0, W[0])
        M = self.M
        C = W[:M] @ c.Kw + c.Ct + (c.Kd @ d + c.Kv @ v)[None, :]
        Ed = c.E @ d
        u_prev = np.asarray(u_prev, float)
        steps = M if self.mode == "sequence" else 1
        eng = engine or self.engine
        if self._auto and engine is None:
            eng = self._pick_engine(c, x, C, d, Ed, u_prev, steps)
        raw, U = self._run(eng, c, x, C, d if d_hat is not None else None, Ed, u_prev, steps)
        if steps == 1:  # Eq. (16): the single action held, clipped step by step
            lo_all, hi_all = c.lb, c.ub
            u = U[0]
            raw[1:] = raw[0]
            for i in range(1, M):
                lo = np.maximum(lo_all[i], u - c.du)
                hi = np.maximum(lo, np.minimum(hi_all[i], u + c.du))
                u = np.minimum(np.maximum(raw[0, :NU], lo), hi)
                U[i] = u
        return raw, U

    def _run(self, eng, c, x, C, d, Ed, u_prev, steps):
        if steps > 1 and self.passes is not None:
            f = self._rollout_batched if eng == "numpy" else self._rollout_batched_torch
            return f(c, x, C, d, u_prev, min(self.passes, self.M))
        roll = self._rollout_numpy if eng == "numpy" else self._rollout_torch
        return roll(c, x, C, Ed, u_prev, steps)

    def _rollout_batched_torch(self, c: _ProbCache, x, C, d, u_prev, passes):
        """The same passes as :meth:`_rollout_batched` with torch tensors (float64)."""
        import torch

        if getattr(c, "_torchb", None) is None:
            f = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
            c._torchb = dict(KxuT=f(c.KxuT), Fm=f(c.Fm), Gm=f(c.Gm), Hdm=f(c.Hdm), lb=f(c.lb),
                             ub=f(c.ub), du=f(c.du), mid=[(f(W), f(b)) for W, b in self.midT],
                             WLT=f(self.loutT[0]), bL=f(self.loutT[1]))
        T = c._torchb
        M = self.M
        with torch.no_grad():
            xt = torch.from_numpy(np.asarray(x, float))
            Z = torch.empty((M, 12 + NU), dtype=torch.float64)
            Z[:, :12] = xt
            Z[:, 12:] = torch.from_numpy(np.asarray(u_prev, float))
            Ct = torch.from_numpy(C)
            Fx = T["Fm"] @ xt
            if d is not None:
                Fx = Fx + T["Hdm"] @ torch.from_numpy(np.asarray(d, float))
            for p in range(passes):
                h = torch.relu(Z @ T["KxuT"] + Ct)
                for WT, b in T["mid"]:
                    h = torch.relu(h @ WT + b)
                raw = h @ T["WLT"] + T["bL"]
                Up = Z[:, 12:]
                U = torch.minimum(torch.maximum(raw[:, :NU], torch.maximum(T["lb"], Up - T["du"])),
                                  torch.minimum(T["ub"], Up + T["du"]))
                if p + 1 < passes:
                    Z[1:, 12:] = U[:-1]
                    Z[1:, :12] = (Fx + T["Gm"] @ U.reshape(-1)).reshape(M - 1, 12)
        raw, U = raw.numpy(), U.numpy()
        inc = np.diff(np.vstack([np.asarray(u_prev, float)[None, :], U]), axis=0)
        if np.any(np.abs(inc) > c.du + 1e-12) or np.any(U < c.lb) or np.any(U > c.ub):
            from ..mpc import project_feasible

            U = project_feasible(U, u_prev, c.lb.reshape(-1), c.ub.reshape(-1), c.du, M).reshape(M, NU)
        return raw, U

    def _pick_engine(self, c, x, C, d, Ed, u_prev, steps, reps: int = 30) -> str:
        for eng in ("numpy", "torch"):
            self._run(eng, c, x, C, d, Ed, u_prev, steps)
            t0 = time.perf_counter()
            for _ in range(reps):
                self._run(eng, c, x, C, d, Ed, u_prev, steps)
            self.engine_timing_us[eng] = (time.perf_counter() - t0) / reps * 1e6
        self.engine = min(self.engine_timing_us, key=self.engine_timing_us.get)
        self._auto = False
        return self.engine

    # ----------------------------------------------------------------- duals
    def _kkt(self, c: _ProbCache, prob, raw, U, x, W, d_hat, u_prev):
        prev = np.vstack([u_prev[None, :], U[:-1]])
        box_hi = c.ub <= prev + c.du
        box_lo = c.lb >= prev - c.du
        hi = np.minimum(c.ub, prev + c.du)
        lo = np.maximum(c.lb, prev - c.du)
        marg = self.margin * c.du
        up = (raw[:, :NU] >= hi - marg).reshape(-1)
        dn = (raw[:, :NU] <= lo + marg).reshape(-1) & ~up
        bh, bl = box_hi.reshape(-1), box_lo.reshape(-1)
        act_u = np.concatenate([up & bh, up & ~bh])
        act_l = np.concatenate([dn & bl, dn & ~bl])
        f = prob.gradient(x, np.asarray(W, float).reshape(-1), d_hat, u_prev)
        lc, uc = prob.du_bounds(u_prev)
        z, y, S = kkt_on_active_set(c, prob, f, lc, uc, act_u, act_l)
        self.last_active = len(S)
        return z, y


    # ----------------------------------------------------------------- the warm start
    def warm_start(self, x, x0, prob, W, d_hat, u_prev):
        """(U0 (4M,), y0 or None) for the controller (see the module docs)."""
        raw, U = self.plan(x, x0, prob, W, d_hat, u_prev)
        U0 = U.reshape(-1)
        if self.duals == "none" or getattr(prob.backend, "name", "") != "osqp":
            return U0, None
        if self.duals == "predicted":
            t = raw[:, NU:]
            Yd = np.sign(t) * self.dual_scale * np.expm1(np.abs(t))
            return U0, np.concatenate([Yd[:, :NU].reshape(-1), Yd[:, NU:].reshape(-1)])
        c = self._cache_for(prob)
        z, y = self._kkt(c, prob, raw, U, np.asarray(x, float), W, d_hat, np.asarray(u_prev, float))
        if self.primal == "kkt":
            up = np.asarray(u_prev, float)
            Z = z.reshape(self.M, NU)
            inc = np.diff(np.vstack([up[None, :], Z]), axis=0)
            if (np.any(np.abs(inc) > c.du) or np.any(Z < c.lb) or np.any(Z > c.ub)):
                from ..mpc import project_feasible

                z = project_feasible(z, up, prob.lb, prob.ub, prob.du, self.M)
            U0 = z
        return U0, y

    def calibrate(self, cfg, penalize: str | None = None, backend: str | None = None) -> dict:
        """Pick the inference engine (numpy or torch forward pass, whichever is faster on a
        representative rollout of this config's problem); no-op unless ``engine="auto"``."""
        if not self._auto:
            return self.engine_timing_us
        from .inputs import nominal_problem

        # the controller's QP (the config's input model), as the policy will meet it
        prob = nominal_problem(cfg, penalize or cfg.controllers.roam.penalize, backend)
        W = np.zeros((prob.P, 12))
        W[:, 1] = 1.0
        self.plan(np.zeros(12), np.zeros(12), prob, W, None, np.zeros(NU))
        self._cache.pop(id(prob), None)
        return self.engine_timing_us


def kkt_on_active_set(c: _ProbCache, prob, f, lc, uc, act_u, act_l, sign_passes: int = 1):
    """The equality-constrained QP on a guessed active set: min 1/2 z'Hz + f'z s.t. the rows
    act_u at their upper bound, act_l at their lower bound (rows: the n bounds on z, then the n
    increment rows D z). Through the Schur complement: y_S = (A_S H^-1 A_S')^-1 (A_S z_u - b_S),
    z = z_u - H^-1 A_S' y_S with z_u = -H^-1 f. ``sign_passes`` times, rows whose multiplier has
    the wrong sign (OSQP's: >= 0 at an upper, <= 0 at a lower bound) are dropped and the system
    re-solved. Returns (z, y (2n,) in OSQP's layout, S the rows kept)."""
    n = c.n
    act_u = np.array(act_u, bool)
    act_l = np.array(act_l, bool) & ~act_u
    zu = -(prob.H_inv @ f)
    y = np.zeros(2 * n)
    S = np.flatnonzero(act_u | act_l)
    if len(S) == 0:
        return zu, y, S
    bu = np.concatenate([prob.ub, uc])
    bl = np.concatenate([prob.lb, lc])
    Az = c.Aall @ zu
    for p in range(sign_passes + 1):
        S = np.flatnonzero(act_u | act_l)
        if len(S) == 0:
            return zu, y, S
        b = np.where(act_u[S], bu[S], bl[S])
        K = c.AHA[np.ix_(S, S)]
        rhs = Az[S] - b
        try:
            yS = np.linalg.solve(K, rhs)
        except np.linalg.LinAlgError:
            yS = np.linalg.lstsq(K, rhs, rcond=None)[0]
        wrong = (act_u[S] & (yS < 0)) | (act_l[S] & (yS > 0))
        if not wrong.any() or p == sign_passes:
            break
        act_u[S[wrong]] = False
        act_l[S[wrong]] = False
    y[S] = yS
    return zu - c.AH[S].T @ yS, y, S
