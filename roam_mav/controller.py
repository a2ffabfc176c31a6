"""One control step: reference -> observer -> warm start -> MPC -> checked input.

``Controller.step(t, x)`` takes the measured 12-state (ENU/FLU) at time t (seconds since the
reference started) and returns the absolute input with the step's diagnostics: what the input
is depends on the preset's input model (``roam_mav.inputs``, ``Controller.input_model``): the
paper's [T, tau_phi, tau_theta, tau_psi] (N, N m), or with ``mpc.input_model = "attitude"``
[T, phi_sp, theta_sp, r_sp] (N, rad, rad, rad/s), which ``Controller.setpoint(out)`` turns into
the attitude + thrust setpoint to send. The same object runs in the in-process simulation, in
the benchmark and in the MAVLink service.

Timing: t is the state's measured sample time, not a step count. The controller keeps the
inputs it has given with the time each takes effect, so that on a real link

* a gap (lost or late states: more than one period since the previous step) is predicted
  across by the observer with the inputs that were applied in it (``Observer.update``'s
  ``gap_inputs``) and integrated over its real length; a gap longer than ``max_gap_s``
  restarts the observer's differencing instead, keeping its estimate;
* a loop delay (``step(t, x, delay_s)``: from the state's sample time to the moment the
  input computed from it takes effect) is compensated: the state is predicted to that moment
  with the model, the disturbance estimate and the inputs that will act until then (given
  earlier, already on their way), the MPC plans from there against the reference at that
  time, and the observer pairs each measured period with the input that really acted in it.
  The delay need not be a whole number of periods: with nd whole periods and a fraction f,
  an input takes effect f Ts after the period boundary nd periods on, so each period is flown
  by the previous input for f Ts and by the new one for the rest (``acting``: their
  time-weighted mean), and the prediction ends f Ts into its last period. Rounding the delay
  to whole periods instead costs much: in process, a true delay of 5.4 periods compensated as
  6 flew 2.4x the tracking error of the same delay compensated as 5.4 (``SimLink``).
  With no gap and no delay every step is what it was before this existed, to the bit.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from . import kernels
from .config import ConfigError, RoamConfig
from .kernels import all_finite, shift_warm
from .model import NU, NX, Params
from .mpc import MPC, SHIFT, MPCProblem, MPCSolution
from .observers import make_observer
from .paths import Path, full_state_reference

WARM_SOURCES = ("none", "shift", "policy", "policy_then_shift")
ZERO_U = np.zeros(NU)
ZERO_U.flags.writeable = False


@dataclass(slots=True)
class ControlOutput:
    u: np.ndarray            # absolute input (4,)
    u_dev: np.ndarray        # deviation from hover trim (4,)
    d_hat: np.ndarray | None
    solution: MPCSolution
    warm_source: str         # the source used this step: none / shift / policy
    reference: np.ndarray    # (P, 12) reference over the horizon, t + Ts ... t + P Ts (read-only)
    inference_s: float = 0.0
    reference_now: np.ndarray | None = None  # (12,) the reference at t itself (read-only)
    x_start: np.ndarray | None = None        # the state the MPC planned from (x, or x
    #                                          predicted across the loop delay)
    delay_periods: float = 0                 # the loop delay compensated, in control periods
    d_fed: np.ndarray | None = None          # the part of d_hat in the MPC's prediction
    #                                          (controllers.<which>.disturbance_feed)

    @property
    def qp(self):
        return self.solution.qp


def shift_duals(y: np.ndarray | None, n: int) -> np.ndarray | None:
    """Shift OSQP duals [bounds (n); increments (n)] by one input block, like the plan (a new
    array; None for no duals or duals of another size)."""
    if y is None or len(y) != 2 * n:
        return None
    out = np.empty(3 * n)
    shift_warm(np.zeros(n), np.ascontiguousarray(y, float), NU, out)
    return out[n:]


class Controller:
    """ROAM or the baseline, as configured in ``cfg.controllers.<which>``."""

    HISTORY = 64  # inputs kept with the time each takes effect (> the longest delay + gap)

    def __init__(self, cfg: RoamConfig, which: str, path: Path, backend: str | None = None,
                 warm_start: str | None = None, policy=None, accept_inexact: bool = False,
                 policy_steps: int | None = None, max_gap_s: float = 0.5):
        ccfg = cfg.controller(which)
        self.cfg = cfg
        self.which = which
        self.params = Params.from_config(cfg.vehicle)
        self.ts = cfg.mpc.ts_s
        self.P = cfg.mpc.prediction_horizon
        self.M = cfg.mpc.control_horizon
        self.mpc = MPC(self.params, cfg.mpc, ccfg.penalize, backend, accept_inexact)
        self.observer = make_observer(ccfg.observer, cfg.observer, self.ts)
        self._path = path
        self._ref_block: np.ndarray | None = None
        self._ref_k0 = 0
        self._ref_last = -1  # the last block row a horizon can start at (-1: no block)
        self.offsets = self.ts * np.arange(1, self.P + 1)
        self._offsets0 = self.ts * np.arange(0, self.P + 1)
        self.ref_now = np.zeros(12)
        self.feed_linear_only = ccfg.disturbance_feed == "linear"
        self.input_model = self.mpc.input_model  # roam_mav.inputs: what the inputs are
        # the rotors' lag compensated as more loop delay (attitude input, mpc.attitude_loop:
        # rotor_model = "delay"; with "state" the model has rotor states instead, inner_now)
        self.rotor_lag_s = self.input_model.lag_as_delay_s
        self.warm_mode = warm_start or ccfg.warm_start
        if self.warm_mode not in WARM_SOURCES:
            raise ConfigError("warm_start", f"unknown warm start {self.warm_mode!r}")
        self.policy = policy
        self._uses_duals = self.mpc.backend_name == "osqp"
        # DAQP takes a warm start only as an initial active set, and only when configured; a
        # backend that takes none needs no policy (nor torch, nor the checkpoint in memory),
        # but a checkpoint named in the config is still loaded and checked against it
        self._backend_warms = self._uses_duals or cfg.mpc.daqp.active_set_warm_start
        if (self.warm_mode in ("policy", "policy_then_shift") and policy is None
                and (self._backend_warms or ccfg.policy_checkpoint)):
            # ccfg.policy_checkpoint or the shipped default, refused if trained for another
            # config (or a warning and "shift" where configured): roam_mav.warmstart
            from .warmstart import policy_for_controller

            self.policy, self.warm_mode = policy_for_controller(cfg, which, self.warm_mode)
        # policy_then_shift: the policy warm-starts the first steps (early stage), the shifted
        # previous solution afterwards
        self.policy_steps = policy_steps if policy_steps is not None else int(round(1.0 / self.ts))
        self.trim = np.array([self.params.hover_thrust, 0.0, 0.0, 0.0])
        self.max_gap_periods = max(1, int(round(max_gap_s / self.ts)))
        kernels.warm_up()  # compiled now, not at a step in flight
        self.reset()

    def reset(self, x0: np.ndarray | None = None) -> None:
        self.u_prev = np.zeros(NU)
        self.plan: np.ndarray | None = None
        self.dual: np.ndarray | None = None
        self.k = 0
        self.x0 = None if x0 is None else np.array(x0, float)
        self._obs_model = None
        self.observer.reset()
        self.t_prev: float | None = None
        # (the period boundary it takes effect at, u deviation); it really takes effect
        # delay_frac periods after that boundary (the fraction of the loop delay)
        self.inputs: deque = deque(maxlen=self.HISTORY)
        self.delay_frac = 0.0
        self.gaps = 0           # steps that followed more than one period
        self.resyncs = 0        # gaps too long to predict across
        # a model with inner-loop states (rotors, rate integrators): their estimate at the
        # last step's sample time (t_prev) and the state measured then
        self.w: np.ndarray | None = None
        self._x_last: np.ndarray | None = None

    def input_at(self, tau: float) -> np.ndarray:
        """The input (deviation from trim) acting at time ``tau``: the last one given that
        takes effect by then (half a period of timestamp jitter allowed); zeros before any."""
        lim = tau + 0.5 * self.ts
        for t_on, u in reversed(self.inputs):
            if t_on <= lim:
                return u
        return ZERO_U

    def acting(self, t0: float) -> np.ndarray:
        """The input that acts, on average, over the period from ``t0``: the one due at t0
        (``input_at``), with a fractional loop delay f blended with the one before it, which
        still acts for the first f of the period."""
        f = self.delay_frac
        if not f:
            return self.input_at(t0)
        return (1.0 - f) * self.input_at(t0) + f * self.input_at(t0 - self.ts)

    def _split_delay(self, delay_s: float) -> int:
        """Whole periods of ``delay_s`` plus the rotors' lag (returned) and the fraction (kept
        in delay_frac)."""
        delay_s = (delay_s if delay_s > 0 else 0.0) + self.rotor_lag_s
        if not delay_s > 0:
            self.delay_frac = 0.0
            return 0
        q = delay_s / self.ts
        nd = int(math.floor(q + 1e-6))
        f = q - nd
        self.delay_frac = f if f > 1e-6 else 0.0
        return nd

    def _observe(self, t: float, x: np.ndarray, model) -> np.ndarray | None:
        """The observer's update for the interval since the previous step."""
        obs = self.observer
        if self.t_prev is None:
            return obs.update(x, self.u_prev, model)
        ts = self.ts
        w = self.w if model.inner_states else None  # the inner-loop states at t_prev
        n = int(round((t - self.t_prev) / ts))
        if n <= 1:
            if w is None:
                return obs.update(x, self.acting(self.t_prev), model)
            return obs.update(x, self.acting(self.t_prev), model, (), w)
        self.gaps += 1
        if n > self.max_gap_periods:
            self.resyncs += 1
            obs.resync(x)
            return None if obs.name == "none" else obs.estimate
        t0 = self.t_prev
        gap = [self.acting(t0 + j * ts) for j in range(n - 1)]
        if w is None:
            return obs.update(x, self.acting(t0 + (n - 1) * ts), model, gap)
        return obs.update(x, self.acting(t0 + (n - 1) * ts), model, gap, w)

    def inner_now(self, t: float, x: np.ndarray, model, d) -> np.ndarray:
        """The inner-loop states (``LinearModel.n_inner``: the rotors' thrust and torques as
        deviations from trim, then the rate integrators) at ``t``: the previous step's estimate
        carried across the periods since with the inputs that acted and the state measured
        then (the rotors' command and the integrators' input are the attitude loop's, state
        feedback); at the first step and after a gap too long to predict across, settled on
        the command now, the integrators empty. They are never measured: the model is all
        there is to them (the integrators, like the autopilot's, integrate the rate errors of
        the measured states)."""
        tp = self.t_prev
        n = 0 if tp is None or self.w is None else max(1, int(round((t - tp) / self.ts)))
        if not 1 <= n <= self.max_gap_periods:
            return model.inner_settled(x, self.acting(t))
        Ed = model.Ea @ d if d is not None else 0.0
        z = self._carry(model.Aa, model.Ba, Ed, np.concatenate([self._x_last, self.w]), tp, n)
        return z[NX:]

    def _carry(self, A, B, Ed, z, t0: float, n: int, frac: float = 0.0) -> np.ndarray:
        """``z`` carried ``n`` periods from ``t0`` by the model (A, B, the disturbance term Ed)
        with the inputs that act then (``acting``), and the last fraction ``frac`` of a period
        by linear interpolation, with the input then acting."""
        ts = self.ts
        for j in range(n):
            z = A @ z + B @ self.acting(t0 + j * ts) + Ed
        if frac:
            u_old = self.input_at(t0 + (n - 1) * ts)
            z = z + frac * (A @ z + B @ u_old + Ed - z)
        return z

    @property
    def path(self) -> Path:
        return self._path

    @path.setter
    def path(self, p: Path) -> None:
        self._path = p
        self._ref_block = None
        self._ref_last = -1  # no block: the next on-grid reference evaluates one

    REF_BLOCK = 500

    def reference(self, t: float, yaw_now: float) -> np.ndarray:
        """(P, 12) reference at t + Ts, ..., t + P Ts; the reference at t itself is left in
        ``self.ref_now``. On the control grid (t = k Ts, as in the simulation and in lockstep)
        rows come from a block evaluated once per REF_BLOCK steps; elsewhere the path is
        evaluated at the exact times. Both are read-only: on the grid, views of the block."""
        ts = self.ts
        k = round(t / ts)
        if k >= 0 and abs(t - k * ts) < 1e-9:
            i = k - self._ref_k0
            if not 0 <= i <= self._ref_last:
                self._ref_k0 = k
                ks = np.arange(k, k + 1 + self.REF_BLOCK + self.P)
                blk = full_state_reference(self._path, ks * ts, self.params.g)
                blk[:, 11] = np.unwrap(blk[:, 11])
                blk.flags.writeable = False
                self._ref_block = blk
                self._ref_yaw = blk[:, 11].tolist()
                self._ref_last = len(blk) - self.P - 1
                i = 0
            blk = self._ref_block
            # the (continuous) reference yaw on the branch nearest the measured yaw (in Python
            # floats: numpy scalars cost a microsecond here)
            n = round((self._ref_yaw[i + 1] - yaw_now) / (2 * math.pi))
            if not n:
                self.ref_now = blk[i]
                return blk[i + 1:i + 1 + self.P]
            Wf = blk[i:i + self.P + 1]
        else:
            Wf = full_state_reference(self._path, t + self._offsets0, self.params.g)
            Wf[:, 11] = np.unwrap(Wf[:, 11])
            Wf.flags.writeable = False
            n = round((Wf.item(1, 11) - float(yaw_now)) / (2 * math.pi))
        if n:
            Wf = Wf.copy()
            Wf[:, 11] -= 2 * math.pi * n
            Wf.flags.writeable = False
        self.ref_now = Wf[0]
        return Wf[1:]

    def linearization_yaw(self, x: np.ndarray, W: np.ndarray) -> float:
        mode = self.cfg.mpc.linearize_yaw
        if mode == "measured":
            return x.item(11)
        if mode == "reference":
            return W.item(0, 11)
        return 0.0

    def _warm(self, prob: MPCProblem, x: np.ndarray, W: np.ndarray, d_hat):
        mode = self.warm_mode
        if mode == "policy_then_shift":
            mode = "policy" if (self.k < self.policy_steps or self.plan is None) else "shift"
        if mode == "none" or not self._backend_warms:
            return None, "none", 0.0
        if mode == "shift":
            if self.plan is None:
                return None, "none", 0.0
            # the MPC shifts self.plan and self.dual (mpc.shift_plan, shift_duals) itself
            return SHIFT, "shift", 0.0
        t0 = time.perf_counter()
        ws = self.policy.warm_start(x, self.x0 if self.x0 is not None else x, prob, W, d_hat,
                                    self.u_prev)
        U0, y0 = ws if isinstance(ws, tuple) else (ws, None)  # the policy may give duals too
        return (U0, y0), "policy", time.perf_counter() - t0

    def setpoint(self, out: ControlOutput):
        """The autopilot setpoint for a step's output (``roam_mav.inputs.AttitudeTarget``,
        ENU/FLU): an attitude-input preset's plan, the yaw taken from the state the plan starts
        from. A torque preset's inputs are torques, which no autopilot takes as a setpoint."""
        im = self.input_model
        if im.kind != "attitude":
            raise TypeError(f"a {im.kind} preset's inputs ({', '.join(im.names)}) are no "
                            "autopilot setpoint; mpc.input_model = \"attitude\" plans one")
        return im.setpoint(out.solution.U, self.trim[0], out.x_start[11])

    def retract(self) -> None:
        """The last step's input was not sent (the caller failed after the step returned):
        forget it and its plan, so that neither the observer nor the prediction across the
        loop delay takes it for an input that acted."""
        if self.inputs:
            self.inputs.pop()
        self.plan = None
        self.dual = None
        u = self.inputs[-1][1] if self.inputs else ZERO_U
        self.u_prev = np.array(u, dtype=float)
        if not all_finite(self.u_prev):
            self.inputs.clear()
            self.u_prev = np.zeros(NU)

    def excite(self, du: np.ndarray) -> None:
        """The last step's input was sent with ``du`` added (an identification manoeuvre's
        doublet, ``roam_mav.service.manoeuvre``): the observer and the prediction across the
        loop delay take the input that acted, so the doublet is not read as a disturbance.
        The MPC's own previous input (its rate bounds, the warm start) stays the planned one."""
        du = np.asarray(du, float)
        if not self.inputs or du.shape != (NU,) or not all_finite(du):
            raise ValueError(f"excite: no step to add {du!r} to, or not {NU} finite values")
        t_on, u = self.inputs[-1]
        self.inputs[-1] = (t_on, u + du)

    def coast(self, t: float, delay_s: float = 0.0) -> np.ndarray | None:
        """The input for a period whose state did not come (``t``: when it was due): the last
        plan's input for that period, recorded like a step's (it takes effect ``delay_s``
        later), so that the vehicle follows the plan through a short gap instead of holding
        one input. None (send nothing) without a plan, before the last step or beyond the
        control horizon."""
        if self.plan is None or self.t_prev is None:
            return None
        ts = self.ts
        j = int(round((t - self.t_prev) / ts))
        if not 1 <= j < self.M:
            return None
        nd = self._split_delay(delay_s)
        u = self.plan[j * NU:(j + 1) * NU]
        if self.inputs and self.inputs[-1][0] >= t + nd * ts - 0.5 * ts:
            return None  # that period has its input already
        self.inputs.append((t + nd * ts, u))
        self.u_prev = u
        return u + self.trim

    # what the step needs after the QP (acceptance, the fallback, the caller's setpoint): the
    # QP's budget is what is left of the deadline less this
    RESERVE_S = 0.0005

    def step(self, t: float, x: np.ndarray, delay_s: float = 0.0,
             deadline: float | None = None) -> ControlOutput:
        """One step from the state ``x`` sampled at ``t``; the input returned takes effect
        ``delay_s`` later (and the rotors' lag, ``rotor_lag_s``, after that; 0: at once, as the
        model says). ``deadline``: the ``time.perf_counter()`` by which the answer must be
        ready; the QP gets what is left of it less RESERVE_S, and a QP that runs out (or no
        time left) gives the MPC's explicit fallback, flown and counted like any other."""
        x = np.ascontiguousarray(x, dtype=float)
        if x.shape != (NX,) or not all_finite(x):
            raise ValueError(f"state must be 12 finite values, got {x!r}")
        if self.x0 is None:
            self.x0 = x.copy()
        ts = self.ts
        # the observer pairs the period just measured with the split of the delay its inputs
        # were given with; this step's split applies from here on
        frac_before = self.delay_frac
        nd = self._split_delay(delay_s)
        frac = self.delay_frac
        lead = nd + frac
        W = self.reference(t + lead * ts if lead else t, x.item(11))
        prob = self.mpc.problem_for_yaw(self.linearization_yaw(x, W))
        self.delay_frac = frac_before
        d_hat = self._observe(t, x, self._obs_model or prob.model)
        d_fed = d_hat
        if d_hat is not None and self.feed_linear_only:
            d_fed = d_hat.copy()
            d_fed[3:] = 0.0
        m = prob.model
        Wq = W  # the reference the QP is given
        if m.inner_states:  # (across the periods since, with the delay's split of then)
            w = self.inner_now(t, x, m, d_fed)
            if not all_finite(w):
                raise ValueError(f"the inner-loop states estimated are not finite: {w!r}")
            self.w, self._x_last = w, x
        self.delay_frac = frac
        self._obs_model = m
        self.t_prev = t
        xs = x
        if m.inner_states or lead:
            # the state when this step's input takes effect: x (and the inner-loop states)
            # carried with the inputs that act until then (already sent) and the disturbance
            # estimate
            if m.inner_states:
                Ed = m.Ea @ d_fed if d_fed is not None else 0.0
                z = self._carry(m.Aa, m.Ba, Ed, np.concatenate([x, w]), t, nd, frac)
            else:
                Ed = m.E @ d_fed if d_fed is not None else 0.0
                z = self._carry(m.A, m.B, Ed, x, t, nd, frac)
            if not all_finite(z):
                raise ValueError(f"the state predicted across the delay is not finite: {z!r}")
            xs = z[:NX]
            if m.inner_states:
                Wq = prob.reference_for_inner(W, z[NX:])
        warm, source, t_inf = self._warm(prob, xs, Wq, d_fed)
        tl = None if deadline is None else deadline - time.perf_counter() - self.RESERVE_S
        sol = self.mpc.solve(prob, xs, Wq, d_fed, self.u_prev, warm, self.plan,
                             self.dual if self._uses_duals else None, tl)
        self.u_prev = sol.u
        self.plan = sol.U
        self.dual = sol.qp.y if sol.source == "qp" else None
        self.inputs.append((t + nd * ts, sol.u))
        self.k += 1
        # d_hat as the observer returned it: a new array each step, which it does not change
        return ControlOutput(sol.u + self.trim, sol.u, d_hat, sol, source, W, t_inf, self.ref_now,
                             xs, lead, d_fed)
