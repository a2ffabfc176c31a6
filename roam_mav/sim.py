"""In-process closed loop: the nonlinear plant of Eq. (3) integrated with RK4 (sub-steps inside
each control period), a controller, a disturbance, and the metrics.

The plant saturates the input at the vehicle's actuator limits (``[vehicle]``); the MPC's own
bounds are separate (``[mpc]``). The disturbance is evaluated at every RK4 sub-step (its
noise part is held per ``noise_hold_s``).

With ``mpc.input_model = "attitude"`` the controller's input is [T, phi_sp, theta_sp, r_sp]
and an ideal autopilot attitude loop (``mpc.attitude_loop``, :func:`attitude_loop_torques`)
turns it into torques at every sub-step, saturated at the vehicle's torque limits; the SITL
plant (``sitl/``) is the realistic counterpart.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .config import RoamConfig
from .controller import Controller
from .disturbance import Disturbance
from .metrics import PathDistance, percentile_summary, rmse, time_to_converge
from .model import Params, rk4_step
from .paths import make_path


@dataclass(frozen=True)
class SimLink:
    """An imperfect link between the controller and the plant, in-process: each state is
    lost with ``state_loss``, each input with ``input_loss`` (the plant holds the last one
    received), and an input takes effect ``delay_steps`` control periods after the state it
    was computed from; a fraction of a period switches the input at the RK4 sub-step where it
    arrives, as on a real link. ``compensate``: the controller is told that delay (or
    ``told_steps``, when set: a delay measured wrong); otherwise it believes the link is
    perfect. The default is a perfect link."""

    delay_steps: float = 0
    told_steps: float | None = None
    state_loss: float = 0.0
    input_loss: float = 0.0
    seed: int = 0
    compensate: bool = True
    coast: bool = True       # a lost state's period gets the last plan's input for it


class SimulationDiverged(FloatingPointError):
    """The closed loop left any physically meaningful state (a fly-away or a flip)."""


DIVERGED_POS_M = 1e3
DIVERGED_ANGLE_RAD = 1.5  # roll or pitch beyond ~86 deg: Eq. (3)'s Euler angles break down


@dataclass
class SimResult:
    name: str
    t: np.ndarray          # (N+1,)
    x: np.ndarray          # (N+1, 12)
    u: np.ndarray          # (N, 4) applied input (torque model: saturated; attitude: as commanded)
    d_true: np.ndarray     # (N+1, 6) at the sample times
    d_hat: np.ndarray      # (N+1, 6) estimate available at the sample times (nan: none)
    ref: np.ndarray        # (N+1, 12) time-indexed reference
    solve_s: np.ndarray    # (N,)
    step_s: np.ndarray     # (N,)
    iters: np.ndarray      # (N,)
    sources: list          # (N,) solution source per step
    warm_sources: list     # (N,) warm-start source per step
    inference_s: np.ndarray
    path_vertices: np.ndarray
    mpc_stats: dict = field(default_factory=dict)
    wall_s: float = 0.0

    def metrics(self, cfg: RoamConfig) -> dict:
        npe = PathDistance(self.path_vertices)(self.x[:, :3])
        ts = cfg.mpc.ts_s
        skip = int(round(cfg.metrics.observer_skip_s / ts))
        out = {
            "npe_avg_m": float(np.mean(npe)),
            "npe_terminal_m": float(npe[-1]),
            "npe_max_m": float(np.max(npe)),
            "rmse_m": dict(zip("xyz", map(float, rmse(self.x[:, :3], self.ref[:, :3])), strict=True)),
            "time_to_converge_s": time_to_converge(self.t, npe, cfg.metrics.converge_threshold_m),
            "solve_us": percentile_summary(self.solve_s, 1e6),
            "step_us": percentile_summary(self.step_s, 1e6),
            "solve_us_median": float(np.median(self.solve_s) * 1e6),
            "qp_iterations_median": float(np.median(self.iters)),
            "qp_iterations_p99": float(np.percentile(self.iters, 99)),
            "solution_sources": {s: self.sources.count(s) for s in sorted(set(self.sources))},
            "mpc": self.mpc_stats,
            "wall_s": self.wall_s,
        }
        if np.all(np.isfinite(self.d_hat[skip:])) and len(self.d_hat) > skip:
            err = rmse(self.d_hat[skip:], self.d_true[skip:])
            drms = np.sqrt(np.mean(self.d_true[skip:] ** 2, axis=0))
            out["observer_rmse"] = [float(v) for v in err]
            out["disturbance_rms"] = [float(v) for v in drms]
            out["observer_rmse_ratio"] = [float(e / r) if r > 0 else None for e, r in zip(err, drms,
                                                                                        strict=True)]
        return out


def simulate(cfg: RoamConfig, which: str, *, backend: str | None = None,
             duration_s: float | None = None, seed: int | None = None,
             controller: Controller | None = None, warm_start: str | None = None,
             policy=None, link: SimLink | None = None) -> SimResult:
    params = Params.from_config(cfg.vehicle)
    ts = cfg.mpc.ts_s
    duration = cfg.sim.duration_s if duration_s is None else duration_s
    seed = cfg.sim.seed if seed is None else seed
    path = make_path(cfg.reference)
    ctrl = controller or Controller(cfg, which, path, backend=backend, warm_start=warm_start,
                                    policy=policy)
    dist = Disturbance(cfg.disturbance, seed)
    n = int(round(duration / ts))
    sub = cfg.sim.substeps
    h = ts / sub
    v = cfg.vehicle
    u_lo = np.array([v.thrust_min_n, -v.torque_max_n_m[0], -v.torque_max_n_m[1], -v.torque_max_n_m[2]])
    u_hi = np.array([v.thrust_max_n, *v.torque_max_n_m])

    X = np.zeros((n + 1, 12))
    U = np.zeros((n, 4))
    Dt = np.zeros((n + 1, 6))
    Dh = np.full((n + 1, 6), np.nan)
    solve_s = np.zeros(n)
    step_s = np.zeros(n)
    inf_s = np.zeros(n)
    iters = np.zeros(n, dtype=int)
    sources, warm_sources = [], []
    x = np.array(cfg.sim.initial_state, float)
    im = ctrl.input_model  # roam_mav.inputs: what the rotors are asked for an input
    attitude = im.kind == "attitude"  # its torques are state feedback: every sub-step
    u_asked = None
    # the rotors' lag (attitude input: mpc.attitude_loop.rotor_lag_s; 0: they follow at once)
    lag = im.rotor_lag_s
    lag_a = 1.0 - math.exp(-h / lag) if lag > 0 else 0.0
    act = np.array([params.hover_thrust, 0.0, 0.0, 0.0])
    # the attitude loop's rate integrators, where the input model has them (rate_i)
    integ = np.zeros(3) if attitude and any(im.rate_i) else None
    ctrl.reset(x)
    stepped = np.ones(n, dtype=bool)
    if link is not None:
        rng = np.random.default_rng([link.seed, 7])
        pending: list = []                 # (period it takes effect, input)
        u_cmd = ctrl.trim.copy()           # what the plant holds: hover until the first input
        told = link.delay_steps if link.told_steps is None else link.told_steps
        delay_s = told * ts if link.compensate else 0.0
    wall0 = time.perf_counter()
    for k in range(n):
        t = k * ts
        X[k] = x
        Dt[k] = dist(t)
        if link is None or rng.random() >= link.state_loss:
            t0 = time.perf_counter()
            out = ctrl.step(t, x) if link is None else ctrl.step(t, x, delay_s)
            step_s[k] = time.perf_counter() - t0
            if out.d_hat is not None:
                Dh[k] = out.d_hat
            solve_s[k] = out.qp.solve_time_s
            iters[k] = out.qp.iterations
            inf_s[k] = out.inference_s
            sources.append(out.solution.source)
            warm_sources.append(out.warm_source)
            if link is not None and rng.random() >= link.input_loss:
                pending.append((k + link.delay_steps, out.u))
        else:
            stepped[k] = False
            Dh[k] = Dh[k - 1] if k else np.nan
            uc = ctrl.coast(t, delay_s) if link.coast else None
            if uc is not None and rng.random() >= link.input_loss:
                pending.append((k + link.delay_steps, uc))
        if link is None:
            u_now = out.u
        else:
            while pending and pending[0][0] <= k + 1e-9:
                u_cmd = pending.pop(0)[1]
            u_now = u_cmd
        U[k] = u_now if attitude else np.clip(u_now, u_lo, u_hi)
        for i in range(sub):
            if link is not None and pending and pending[0][0] <= k + i / sub + 1e-9:
                while pending and pending[0][0] <= k + i / sub + 1e-9:  # arrives mid-period
                    u_now = u_cmd = pending.pop(0)[1]
            # what the rotors are asked for (the attitude loop's torques are state feedback:
            # each sub-step); the torque model's input is only clipped, once per input
            if attitude or i == 0 or u_now is not u_asked:
                u = im.plant_wrench(x, u_now, params, u_lo, u_hi, integ)
                u_asked = u_now
            if integ is not None:
                im.integrate(integ, x, u_now, h)
            if lag_a:  # the rotors follow the thrust and torques asked of them to first order
                act += lag_a * (u - act)
                x = rk4_step(x, act, params, dist(t + i * h), h)
            else:
                x = rk4_step(x, u, params, dist(t + i * h), h)
            if not (abs(x[9]) < DIVERGED_ANGLE_RAD and abs(x[10]) < DIVERGED_ANGLE_RAD):
                raise SimulationDiverged(f"{which}: the vehicle flipped (roll {x[9]:.2f}, pitch "
                                         f"{x[10]:.2f} rad) at t = {t + i * h:.2f} s")
        if not (np.all(np.isfinite(x)) and np.abs(x[:3]).max() < DIVERGED_POS_M):
            raise SimulationDiverged(f"{which}: the closed loop diverged at t = {t:.2f} s "
                                     f"(position {x[:3]})")
    X[n] = x
    solve_s, step_s, iters, inf_s = solve_s[stepped], step_s[stepped], iters[stepped], inf_s[stepped]
    Dt[n] = dist(n * ts)
    Dh[n] = Dh[n - 1]
    wall = time.perf_counter() - wall0
    tgrid = np.arange(n + 1) * ts
    from .paths import full_state_reference

    ref = full_state_reference(path, tgrid, params.g)
    verts = path.sample(duration + 5.0, cfg.metrics.path_resolution_s)
    st = ctrl.mpc.stats
    stats = {"steps": st.steps, "solved": st.solved, "inexact": st.inexact,
             "fallback_shift": st.fallback_shift, "fallback_unconstrained": st.fallback_unconstrained,
             "status_counts": dict(st.status_counts)}
    return SimResult(which, tgrid, X, U, Dt, Dh, ref, solve_s, step_s, iters, sources, warm_sources,
                     inf_s, verts, stats, wall)
