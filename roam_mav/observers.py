"""Disturbance observers: the paper's AST-SMO (Eq. 20-24) and a Kalman-filter comparison.

Convention (the paper's Eqs. 19/22 and Eq. 26 disagree on the sign; d_hat -> d is the one
chosen): the plant is dx/dt = f(x, u) + E d and the estimate converges to d itself (d_hat -> d);
the MPC adds +E d_hat to its prediction.

AST-SMO, per control step k with the measured state x(k) and the input u(k-1) applied over
the last period:

* acceleration-level states x_d (Eq. 20) by numerical differentiation of the measured
  velocities and body rates, a_meas = (v(k) - v(k-1)) / Ts;
* their model counterpart from the same linear discrete model the MPC uses, including the
  current estimate (Eq. 19): a_hat = (v_hat(k) - v(k-1)) / Ts,
  v_hat(k) = [A x(k-1) + B u(k-1) + E d_hat]_v;
* the residual a_meas - a_hat, optionally low-pass filtered (time constant ``diff_tau_s``,
  the "smoothed" differentiation), s = Lambda (a_meas - a_hat);
* Eq. (22)-(24) with the sign that moves d_hat towards d:
  k1 = k1_base (1 + gamma |s|), delta = +k1 |s|^1/2 tanh(a s) + k2 xi,
  d_hat += delta Ts, xi += Ts tanh(a s).

Because the residual is about d - d_hat, this is a super-twisting estimator of d; the paper's
literal gains are slow for its own disturbance (k1 = 0.52 at Ts lets d_hat move ~0.75 units/s,
the disturbance moves up to 1.4), see the tuned preset.
"""

from __future__ import annotations

import numpy as np

from . import kernels
from .config import AstSmoConfig, KalmanConfig
from .model import LinearModel

ACC = slice(3, 9)



class Observer:
    name = "none"

    def reset(self) -> None:
        pass

    def update(self, x: np.ndarray, u_prev: np.ndarray, model: LinearModel,
               gap_inputs=(), w_prev: np.ndarray | None = None) -> np.ndarray | None:
        """Fold in the state measured now and the input applied over the last period
        (deviation from trim); return the estimate (6,) or None when there is none. The
        estimate is handed out as it is (``ControlOutput.d_hat``): an array the observer does
        not change afterwards (a new one each update).

        ``gap_inputs``: when more than one control period has passed since the previous
        update (lost or late states), the inputs applied over the earlier periods, oldest
        first; ``u_prev`` is the one applied over the last period. The observer then
        predicts across the whole gap with them and integrates over its real length.
        ``w_prev``: with a model that has inner-loop states (``LinearModel.inner_states``), their
        estimate at the previous update, for an observer that predicts with them."""
        return None

    def resync(self, x: np.ndarray) -> None:
        """Restart the differencing at ``x`` (after a gap too long to predict across),
        keeping the estimate."""

    @property
    def estimate(self) -> np.ndarray:
        return np.zeros(6)


class NullObserver(Observer):
    pass


class AstSmo(Observer):
    name = "ast_smo"

    def __init__(self, cfg: AstSmoConfig, ts: float):
        self.cfg = cfg
        self.ts = ts
        self.a = np.asarray(cfg.a, float)
        self.lam = np.asarray(cfg.lam, float)
        self.k1b = np.asarray(cfg.k1_base, float)
        self.k2 = np.asarray(cfg.k2, float)
        self.gamma = np.asarray(cfg.gamma, float)
        self.dmax = np.asarray(cfg.d_max, float)
        self._xi_max = self.dmax / np.maximum(self.k2, 1e-9)
        # the kernel's workspace (kernels.ast_smo_update): [A B E] of the model in use, the
        # coefficients with Delta t folded into the gains, then the observer's state
        ws = np.zeros((kernels.SMO_ROWS, kernels.SMO_COLS))
        c = ws[kernels.SMO_COEF:kernels.SMO_COEF + 9, :6]
        c[0], c[1], c[2] = self.a, self.lam, self.lam / ts
        c[3], c[4], c[5] = self.k1b * ts, self.k1b * self.gamma * ts, self.k2 * ts
        c[6], c[7], c[8] = self.dmax, self._xi_max, 1.0 / ts
        self._ws = ws
        self._model = None
        self._inner = False
        self.alpha = 1.0 if cfg.diff_tau_s <= 0 else ts / (cfg.diff_tau_s + ts)
        self.reset()

    def reset(self) -> None:
        ws = self._ws
        ws[kernels.SMO_D:] = 0.0
        self.d_hat = np.zeros(6)
        # views of the workspace, updated in place
        self.xi = ws[kernels.SMO_XI, :6]
        self.res_f = ws[kernels.SMO_RES, :6]
        self.s = ws[kernels.SMO_S, :6]
        self.x_prev: np.ndarray | None = None

    @property
    def estimate(self) -> np.ndarray:
        return self.d_hat

    def resync(self, x) -> None:
        if self.x_prev is not None:
            self.x_prev[:] = x

    def update(self, x, u_prev, model, gap_inputs=(), w_prev=None):
        """``x`` must be finite (the controller checks it before calling). The estimate
        returned is a new array each step (the previous one is left as it was). ``w_prev``: a
        model with inner-loop states (rotors, rate integrators), their estimate at the previous
        update; the prediction is then the model's with them (else with rotors that follow at
        once, no integrator)."""
        ws = self._ws
        if self.x_prev is None:
            self.x_prev = xp = ws[kernels.SMO_XPREV, :12]
            xp[:] = x
            return self.d_hat
        inner = w_prev is not None and model.inner_states
        if model is not self._model or inner != self._inner:
            self._model, self._inner = model, inner
            ws[:6] = 0.0
            if inner:  # x(k-1) and the inner-loop states then, the model with them
                ws[:6, :12] = model.Aa[ACC, :12]
                ws[:6, 12:16] = model.Ba[ACC]
                ws[:6, 16:16 + model.n_inner] = model.Aa[ACC, 12:]
                ws[:6, kernels.SMO_E:] = model.Ea[ACC]
            else:
                ws[:6, :16] = np.hstack([model.A[ACC], model.B[ACC]])  # kernels.SMO_ABE
                ws[:6, kernels.SMO_E:] = model.E[ACC]
        scale = 1.0
        if gap_inputs:
            # a gap of n periods: x(k-1) becomes the last state propagated to one period
            # before now with the inputs applied meanwhile and the current estimate; the
            # kernel then takes the residual per period and makes one period's correction
            xp = self.x_prev
            if inner:
                z = np.concatenate([xp, w_prev])
                Ed = model.Ea @ self.d_hat
                for u in gap_inputs:
                    z = model.Aa @ z + model.Ba @ u + Ed
                xp[:], w_prev = z[:12], z[12:]
            else:
                Ed = model.E @ self.d_hat
                for u in gap_inputs:
                    xp[:] = model.A @ xp + model.B @ u + Ed
            scale = float(len(gap_inputs) + 1)
        if inner:
            u_prev = np.concatenate([u_prev, w_prev])
        # Eq. (19)-(20): s = Lambda (a_meas - a_hat) with a = (v(k) - v(k-1)) / Ts, so that
        # s = Lambda / Ts (v(k) - v_hat(k)), v_hat(k) = [A x(k-1) + B u(k-1) + E d_hat]_v;
        # optionally filtered: res_f += alpha ((v(k) - v_hat(k)) / Ts - res_f), s = Lambda res_f.
        # Eq. (21): h = tanh(a s). Eq. (22)-(24), Delta t folded into the gains:
        # d_hat += (k1_base + k1_base gamma |s|) |s|^1/2 h + k2 xi, clamped to +-d_max;
        # xi += Ts h, clamped to +-d_max / k2 (anti-windup: the integral term alone may not
        # push past the clamp). kernels.ast_smo_update, in place in the workspace
        d = np.empty(6)
        kernels.ast_smo_update(x if type(x) is np.ndarray else np.asarray(x, float),
                               u_prev if type(u_prev) is np.ndarray else np.asarray(u_prev, float),
                               ws, self.ts, self.alpha, scale, d)
        self.d_hat = d
        return d

    @property
    def gain_k1(self) -> np.ndarray:
        """The adaptive first-stage gain of the last update, Eq. (24)."""
        return self.k1b * (1.0 + self.gamma * np.abs(self.s))


class KalmanDisturbanceObserver(Observer):
    """Augmented-state Kalman filter (filterpy): x_a = [x (12); d (6)], d a random walk.

    The kind of disturbance observer ETH's mav_control_rw runs beside its linear MPC.
    """

    name = "kf"

    def __init__(self, cfg: KalmanConfig, ts: float):
        from .extras import require

        require("filterpy", "observer", 'observer = "kf" (the Kalman-filter observer)',
                instead='observer = "ast_smo"')
        self.cfg = cfg
        self.ts = ts
        self._model_yaw: float | None = None
        self.reset()

    def _build(self, model: LinearModel):
        from filterpy.kalman import KalmanFilter

        kf = KalmanFilter(dim_x=18, dim_z=12, dim_u=4)
        F = np.eye(18)
        F[:12, :12] = model.A
        F[:12, 12:] = model.E
        kf.F = F
        kf.B = np.vstack([model.B, np.zeros((6, 4))])
        kf.H = np.hstack([np.eye(12), np.zeros((12, 6))])
        q = np.concatenate([np.full(12, self.cfg.process_std**2),
                            np.asarray(self.cfg.d_random_walk, float) ** 2 * self.ts])
        kf.Q = np.diag(q)
        kf.R = np.diag(np.asarray(self.cfg.meas_std, float) ** 2)
        kf.P = np.diag(np.concatenate([np.full(12, 1e-2), np.full(6, 1.0)]))
        return kf

    def reset(self) -> None:
        self.kf = None
        self._started = False

    @property
    def estimate(self) -> np.ndarray:
        return np.zeros(6) if self.kf is None else self.kf.x[12:, 0].copy()

    def resync(self, x) -> None:
        if self.kf is not None:
            self.kf.x[:12, 0] = x

    def update(self, x, u_prev, model, gap_inputs=(), w_prev=None):
        if not np.all(np.isfinite(x)):
            return self.estimate
        if self.kf is None:
            self.kf = self._build(model)
            self._model_yaw = model.yaw
            self.kf.x[:12, 0] = x
            return self.estimate
        if model.yaw != self._model_yaw:
            P, xa = self.kf.P, self.kf.x
            self.kf = self._build(model)
            self.kf.P, self.kf.x = P, xa
            self._model_yaw = model.yaw
        for u in gap_inputs:  # a gap: predict across each period with its input
            self.kf.predict(u=np.asarray(u, float).reshape(4, 1))
        self.kf.predict(u=np.asarray(u_prev, float).reshape(4, 1))
        self.kf.update(np.asarray(x, float).reshape(12, 1))
        return self.estimate


def make_observer(kind: str, cfg, ts: float) -> Observer:
    """``cfg`` is the ObserverConfig section."""
    if kind == "none":
        return NullObserver()
    if kind == "ast_smo":
        return AstSmo(cfg.ast_smo, ts)
    if kind == "kf":
        return KalmanDisturbanceObserver(cfg.kf, ts)
    raise ValueError(f"observer: unknown kind {kind!r} (none, ast_smo or kf)")
