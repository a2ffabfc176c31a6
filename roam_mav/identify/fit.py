"""The fits of ``roam-mav identify``: each parameter with its standard deviation and fit quality.

All on the attitude's time stamps (the vehicle's clock), NED/FRD, one sample per attitude row,
in *segments*: runs in the air (armed, not landed, thrust commanded above 0.05 where the log
tells) without gaps over 3 sample periods, at least ``MIN_SEGMENT_S`` long.

* **Thrust** (hover thrust, thrust scale, rotor lag, vertical drag). The vertical acceleration
  (NED, down) a_z = g - s f(u_lag) cos(roll) cos(pitch) - k_z' v_z, with u the normalized thrust
  command, u_lag it through the rotors' first-order lag, s = thrust_max / mass (m/s^2 per unit
  of command) and k_z' = k_z / mass. a_z is the log's (IMU or estimator) or the forward
  difference of the vertical velocity (then the regressors are the means over each interval).
  Linear least squares in s (and k_z' when the vertical speed varies) for each lag on a grid
  (0 to 0.15 s); the lag with the smallest residual is taken when the thrust command moves
  enough to tell. Linear curve f(u) = u: hover thrust = g / s. PX4's THR_MDL_FAC / ArduPilot's
  MOT_THST_EXPO form f(u) = F u^2 + (1 - F) u is fitted beside it (F: the curvature left in
  the command). Samples at the command's limits (< 0.02 or > 0.98) or tilted over 45 deg are
  left out.
* **Attitude loop** per axis, the form of ``roam_mav.model.attitude_loop_torques``: rate
  setpoint = attitude_p (angle setpoint - angle), the rate following it to first order with
  rate_tau_s, through the rotors' lag (the thrust fit's, else fitted here): angular
  acceleration alpha' = ((e + k_i z) / rate_tau_s - alpha) / rotor_lag, with the rate error
  e = attitude_p (sp - angle) - rate and its integral z (z' = e, 0 at trim): PX4's rate loop
  has an integrator, whose ratio k_i to its proportional gain is fitted as a nuisance
  parameter (the MPC's model has none; left out, it reads as a stiffer attitude loop).
  Output error: the model is simulated from the logged setpoint (held between samples) from
  each segment's measured angle and rate, and (attitude_p, rate_tau_s) fitted to the measured
  angle and rate by nonlinear least squares (scipy). Yaw the same, on the yaw angle (the
  service's yaw input is a yaw-rate setpoint through MC_YAW_P, which this identifies).
* **Drag** (x, y): with s and the lag from the thrust fit, a + s u_lag (R e_z) = -k' v per
  horizontal axis (still air assumed), least squares where the speed varies.

Standard deviations are the least-squares ones, inflated for the residuals' correlation from
sample to sample (effective sample count n (1 - rho) / (1 + rho), rho the lag-1
autocorrelation): 50 Hz residuals of a model error are far from independent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares
from scipy.signal import lfilter

from roam_mav.logs import FlightLog, step_lookup

G = 9.81
MIN_SEGMENT_S = 1.0
THRUST_LIMITS = (0.02, 0.98)
MAX_TILT_RAD = math.radians(45)
LAG_GRID_S = np.round(np.arange(0.0, 0.1501, 0.005), 4)
MIN_THRUST_STD = 0.01       # command std below which the lag and the curve are not told
MIN_VZ_STD = 0.1            # m/s: below it the vertical drag is not told
MIN_V_STD = 0.3             # m/s: below it the horizontal drag is not told
MIN_SP_STD = 0.02           # rad: a segment whose setpoint moves less is not excitation
SETPOINT_STALE_S = 0.5      # a setpoint older than this is not in force
# the attitude fit's stretches are cut to this length; each restarts the model with the rate
# integral at trim, wrong in the middle of a manoeuvre: cut at 10 s, the service's identify
# manoeuvre came out +17 % in attitude P on the slow-loop airframe, -1 to -2 % at 30 s
MAX_STRETCH_S = 30.0
AXES = ("roll", "pitch", "yaw")


@dataclass
class Param:
    value: float | None
    std: float | None
    fit: dict
    source: str = ""

    def to_dict(self) -> dict:
        return {"value": self.value, "std": self.std, "fit": self.fit}


@dataclass
class Samples:
    """The log on the attitude's time stamps."""
    t: np.ndarray
    dt: float
    att: np.ndarray         # (N, 6): roll pitch yaw p q r (yaw unwrapped)
    sp: np.ndarray          # (N, 3): roll pitch yaw setpoints (yaw on the measured yaw's branch)
    sp_ok: np.ndarray       # (N,) bool: a setpoint in force
    u: np.ndarray           # (N,) thrust command (nan where none)
    vel: np.ndarray         # (N, 3) NED velocity (nan where none)
    acc: np.ndarray | None  # (N, 3) NED acceleration from the log, or None
    seg: np.ndarray         # (N,) segment index, -1 = not used
    segments: list = field(default_factory=list)   # dicts: t0, t1, n
    excluded: list = field(default_factory=list)   # dicts: t0, t1, reason


def _runs(mask: np.ndarray):
    """(start, end) index pairs of the True runs of ``mask`` (end exclusive)."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def prepare(log: FlightLog) -> Samples:
    att = log.get("attitude")
    if len(att) < 10:
        raise ValueError("fewer than 10 attitude samples")
    t = att[:, 0]
    dts = np.diff(t)
    dt = float(np.median(dts))
    a = att[:, 1:].copy()
    a[:, 2] = np.unwrap(a[:, 2])
    n = len(t)
    sps = log.get("attitude_sp")
    if len(sps):
        i = np.searchsorted(sps[:, 0], t, side="right") - 1
        ok = (i >= 0)
        ii = np.clip(i, 0, None)
        ok &= (t - sps[ii, 0]) <= SETPOINT_STALE_S
        sp = sps[ii, 1:4].copy()
        sp[:, 2] = a[:, 2] + (sp[:, 2] - a[:, 2] + math.pi) % (2 * math.pi) - math.pi
        ok &= np.all(np.isfinite(sp), axis=1)
    else:
        sp = np.full((n, 3), np.nan)
        ok = np.zeros(n, bool)
    thr = log.get("thrust")
    u = step_lookup(thr, t) if len(thr) else np.full(n, np.nan)
    if len(thr):
        i = np.clip(np.searchsorted(thr[:, 0], t, side="right") - 1, 0, None)
        u[(t - thr[i, 0]) > SETPOINT_STALE_S] = np.nan
    pos = log.get("position")
    if len(pos) > 1:
        vel = np.column_stack([np.interp(t, pos[:, 0], pos[:, k], left=np.nan, right=np.nan)
                               for k in (4, 5, 6)])
    else:
        vel = np.full((n, 3), np.nan)
    acc = None
    ac = log.get("accel")
    if len(ac) > 1:
        acc = np.column_stack([np.interp(t, ac[:, 0], ac[:, k], left=np.nan, right=np.nan)
                               for k in (1, 2, 3)])

    # ---- in the air? ----------------------------------------------------------------------
    s = Samples(t, dt, a, sp, ok, u, vel, acc, np.full(n, -1))
    reasons = np.full(n, "", dtype=object)
    if log.has("armed"):
        reasons[step_lookup(log.get("armed"), t, 0.0) < 0.5] = "disarmed"
    if log.has("airborne"):
        m = (step_lookup(log.get("airborne"), t, 0.0) < 0.5) & (reasons == "")
        reasons[m] = "on the ground (the autopilot's landed state)"
    if len(thr):
        m = np.isnan(u) & (reasons == "")
        reasons[m] = (f"no thrust command in force (none in the last {SETPOINT_STALE_S:g} s, or "
                      "sent outside the autopilot's offboard mode)")
        m = (np.nan_to_num(u, nan=1.0) < 0.05) & (reasons == "")
        reasons[m] = "on the ground or idle (thrust command below 0.05)"
    gap = np.r_[False, dts > 3 * dt]
    air = reasons == ""
    k = 0
    change = np.flatnonzero(reasons[1:] != reasons[:-1]) + 1
    for i0, i1 in zip(np.r_[0, change], np.r_[change, n], strict=True):
        if reasons[i0]:
            s.excluded.append({"t0": float(t[i0]), "t1": float(t[i1 - 1]), "reason": reasons[i0],
                               "for": "all"})
    # split the airborne runs at gaps
    starts = np.flatnonzero(gap)
    for i0, i1 in _runs(air):
        cuts = [i0, *[c for c in starts if i0 < c < i1], i1]
        for c0, c1 in zip(cuts[:-1], cuts[1:], strict=True):
            if t[c1 - 1] - t[c0] < MIN_SEGMENT_S:
                s.excluded.append({"t0": float(t[c0]), "t1": float(t[c1 - 1]), "for": "all",
                                   "reason": f"airborne for less than {MIN_SEGMENT_S:g} s"})
                continue
            s.seg[c0:c1] = k
            s.segments.append({"index": k, "t0": float(t[c0]), "t1": float(t[c1 - 1]),
                               "n": int(c1 - c0)})
            k += 1
    return s


# ---------------------------------------------------------------------------------------------
def _ols(X: np.ndarray, y: np.ndarray):
    """beta, cov (inflated for correlated residuals), r2, nrmse, residuals."""
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = y - X @ beta
    n, p = X.shape
    s2 = float(res @ res) / max(n - p, 1)
    cov = s2 * np.linalg.pinv(X.T @ X) * _inflation(res)
    sst = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(res @ res) / sst if sst > 0 else float("nan")
    nrmse = float(np.sqrt(np.mean(res ** 2)) / np.std(y)) if np.std(y) > 0 else float("nan")
    return beta, cov, r2, nrmse, res


def _inflation(res: np.ndarray) -> float:
    """n / n_eff for residuals with lag-1 autocorrelation rho (AR(1))."""
    if len(res) < 3 or not np.any(res):
        return 1.0
    r = res - res.mean()
    rho = float(np.dot(r[:-1], r[1:]) / np.dot(r, r))
    rho = min(max(rho, 0.0), 0.999)
    return (1 + rho) / (1 - rho)


def _lagged(u: np.ndarray, seg: np.ndarray, dt: float, tau: float):
    """u through a first-order lag (per segment, starting settled), at each sample and as the
    mean over each interval [t_k, t_k+1] (the command u_k held over it)."""
    x = np.array(u, float)
    mean = np.array(u, float)
    if tau <= 0:
        return x, mean
    a = math.exp(-dt / tau)
    for k in np.unique(seg[seg >= 0]):
        idx = np.flatnonzero(seg == k)
        uu = u[idx]
        xs, _ = lfilter([0.0, 1.0 - a], [1.0, -a], uu, zi=[uu[0]])  # x_0 = u_0: settled
        x[idx] = xs
        # mean of x over [t_k, t_k+1] with u_k held: u_k + (x_k - u_k) tau / dt (1 - a)
        mean[idx] = uu + (xs - uu) * tau / dt * (1 - a)
    return x, mean


def _vertical_data(s: Samples):
    """(y = g - a_z, tilt factor c, v_z, index of the command per row, usable mask)."""
    c = np.cos(s.att[:, 0]) * np.cos(s.att[:, 1])
    if s.acc is not None and np.any(np.isfinite(s.acc[:, 2])):
        y, cz, vz, idx = G - s.acc[:, 2], c, s.vel[:, 2], np.arange(len(s.t))
        mid = False
    else:
        same = s.seg[:-1] == s.seg[1:]
        y = np.full(len(s.t), np.nan)
        y[:-1] = np.where(same, G - (s.vel[1:, 2] - s.vel[:-1, 2]) / np.diff(s.t), np.nan)
        cz = np.r_[0.5 * (c[:-1] + c[1:]), c[-1]]
        vz = np.r_[0.5 * (s.vel[:-1, 2] + s.vel[1:, 2]), s.vel[-1, 2]]
        idx = np.arange(len(s.t))
        mid = True
    return y, cz, vz, idx, mid


def fit_thrust(s: Samples, excluded: list) -> dict:
    """hover_thrust, thrust_accel (s), rotor_lag, kz_per_mass, curve_factor: Params."""
    out = {}
    if not np.any(np.isfinite(s.u)):
        why = "no thrust command in the log"
        return {k: Param(None, None, {"reason": why}) for k in
                ("hover_thrust", "thrust_accel", "rotor_lag", "kz_per_mass", "curve_factor")}
    y, c, vz, _, mid = _vertical_data(s)
    u = s.u
    tilt = np.arccos(np.clip(np.cos(s.att[:, 0]) * np.cos(s.att[:, 1]), -1, 1))
    use = (s.seg >= 0) & np.isfinite(y) & np.isfinite(u) & np.isfinite(vz)
    sat = use & ((u < THRUST_LIMITS[0]) | (u > THRUST_LIMITS[1]))
    steep = use & (tilt > MAX_TILT_RAD)
    for m, why in ((sat, f"thrust command at its limits (< {THRUST_LIMITS[0]} or > {THRUST_LIMITS[1]})"),
                   (steep, "tilted over 45 deg")):
        for i0, i1 in _runs(m):
            excluded.append({"t0": float(s.t[i0]), "t1": float(s.t[i1 - 1]), "for": "thrust",
                             "reason": why})
    use &= ~sat & ~steep
    n = int(use.sum())
    if n < 50:
        why = f"only {n} usable airborne samples with a thrust command and vertical acceleration"
        return {k: Param(None, None, {"reason": why}) for k in
                ("hover_thrust", "thrust_accel", "rotor_lag", "kz_per_mass", "curve_factor")}
    u_std = float(np.std(u[use]))
    vz_std = float(np.std(vz[use]))
    with_vz = vz_std >= MIN_VZ_STD
    uu = np.nan_to_num(u)
    grid = LAG_GRID_S if u_std >= MIN_THRUST_STD else np.array([0.0])
    best = None
    sse = []
    for tau in grid:
        x, xm = _lagged(uu, s.seg, s.dt, tau)
        ul = xm if mid else x
        cols = [ul[use] * c[use]] + ([vz[use]] if with_vz else [])
        X = np.column_stack(cols)
        beta, cov, r2, nrmse, res = _ols(X, y[use])
        e = float(res @ res)
        sse.append(e)
        if best is None or e < best[0]:
            best = (e, tau, beta, cov, r2, nrmse, ul, X)
    e, tau, beta, cov, r2, nrmse, ul, X = best
    sa, sa_std = float(beta[0]), float(math.sqrt(cov[0, 0]))
    rms = float(np.sqrt(np.mean((y[use] - X @ beta) ** 2)))
    fitd = {"r2": round(r2, 5), "nrmse": round(nrmse, 5), "rms_m_s2": round(rms, 4), "n": n,
            "u_std": round(u_std, 4),
            "accel_from": "log" if not mid else "velocity differences",
            "method": "least squares of g - a_z on u_lag cos(roll) cos(pitch)"
                      + (" and v_z" if with_vz else "")}
    out["thrust_accel"] = Param(sa, sa_std, fitd)
    h = G / sa if sa > 0 else None
    out["hover_thrust"] = Param(h, h * sa_std / sa if h else None, fitd)
    if with_vz:
        out["kz_per_mass"] = Param(float(beta[1]), float(math.sqrt(cov[1, 1])), fitd)
    else:
        out["kz_per_mass"] = Param(None, None, {"reason": f"too little vertical speed (std "
                                                          f"{vz_std:.3f} m/s < {MIN_VZ_STD})"})
    if len(grid) > 1:
        sse = np.array(sse)
        # profile: the lags whose residual is within one sigma-equivalent of the best
        n_eff = n / _inflation(y[use] - (ul[use] * c[use]) * sa)
        within = grid[sse <= e * (1 + 1.0 / max(n_eff, 1.0))]
        lag_std = max(float(within.max() - within.min()) / 2, 0.0025)
        edge = tau in (grid[0], grid[-1])
        out["rotor_lag"] = Param(float(tau), lag_std, {**fitd, "grid_s": [float(grid[0]), float(grid[-1])],
                                                       "at_grid_edge": bool(edge)})
        # the THR_MDL_FAC / MOT_THST_EXPO form at the same lag
        cols = [ul[use] ** 2 * c[use], ul[use] * c[use]] + ([vz[use]] if with_vz else [])
        b2, cov2, r22, nrmse2, _ = _ols(np.column_stack(cols), y[use])
        s2 = b2[0] + b2[1]
        F = b2[0] / s2
        jac = np.array([[b2[1] / s2 ** 2, -b2[0] / s2 ** 2]])
        F_std = float(math.sqrt(max((jac @ cov2[:2, :2] @ jac.T)[0, 0], 0.0)))
        out["curve_factor"] = Param(float(F), F_std, {"r2": round(r22, 5), "nrmse": round(nrmse2, 5),
                                                      "n": n, "thrust_accel_m_s2": float(s2),
                                                      "method": "least squares, f(u) = F u^2 + (1 - F) u"})
    else:
        why = f"too little thrust excitation (command std {u_std:.4f} < {MIN_THRUST_STD})"
        out["rotor_lag"] = Param(None, None, {"reason": why})
        out["curve_factor"] = Param(None, None, {"reason": why})
    out["_series"] = {"t": s.t[use], "y": y[use], "pred": (ul[use] * c[use]) * sa
                      + (beta[1] * vz[use] if with_vz else 0.0)}
    return out


# ---------------------------------------------------------------------------------------------
def _discrete(kp: float, tau: float, lag: float, dt: float, ki: float = 0.0):
    """The attitude-input model per axis, states (angle, rate, angular acceleration, rate-error
    integral z), zero-order hold over dt: rate error e = kp (sp - angle) - rate, the rate
    following (e + ki z) / rate_tau through the rotors' lag, z' = e (``ki``: the rate loop's
    integral-to-proportional ratio, 1/s; 0 is the MPC's model exactly)."""
    if lag > 1e-4:
        c = 1.0 / (tau * lag)
        A = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [-kp * c, -c, -1 / lag, ki * c],
                      [-kp, -1, 0, 0]])
        B = np.array([0, 0, kp * c, kp])
    else:
        A = np.array([[0, 1, 0, 0], [-kp / tau, -1 / tau, 0, ki / tau], [0, 0, 0, 0],
                      [-kp, -1, 0, 0]])
        B = np.array([0, kp / tau, 0, kp])
    M = np.zeros((5, 5))
    M[:4, :4], M[:4, 4] = A * dt, B * dt
    E = expm(M)
    return E[:4, :4], E[:4, 4]


def _simulate(Ad, Bd, sp, theta, omega, starts):
    """Angle and rate of the model driven by sp, restarted at each segment start (from the
    measured angle and rate, no angular acceleration, the integral at its trim)."""
    n = len(sp)
    out = np.empty((n, 2))
    start = np.zeros(n, bool)
    start[starts] = True
    (a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23,
     a30, a31, a32, a33) = Ad.reshape(-1).tolist()
    b0, b1, b2, b3 = Bd.tolist()
    x0 = x1 = x2 = x3 = 0.0
    for k in range(n):
        if start[k]:
            x0, x1, x2, x3 = float(theta[k]), float(omega[k]), 0.0, 0.0
        out[k, 0], out[k, 1] = x0, x1
        u = float(sp[k])
        x0, x1, x2, x3 = (a00 * x0 + a01 * x1 + a02 * x2 + a03 * x3 + b0 * u,
                          a10 * x0 + a11 * x1 + a12 * x2 + a13 * x3 + b1 * u,
                          a20 * x0 + a21 * x1 + a22 * x2 + a23 * x3 + b2 * u,
                          a30 * x0 + a31 * x1 + a32 * x2 + a33 * x3 + b3 * u)
    return out


RATE_WEIGHT_S = 0.05  # rate residuals count as angle residuals times this
# the rate loop's integral / proportional ratio (1/s) is fitted beside attitude_p and
# rate_tau_s: left out, an autopilot's rate integrator reads as a stiffer attitude loop (the
# SITL's slow-loop airframe, rate I / P = 1.1 /s, came out +17 % in attitude P without it)
RATE_I_RATIO_MAX = 5.0


def fit_attitude(s: Samples, lag: float | None, excluded: list, max_samples: int = 15000) -> dict:
    """Per axis: attitude_p, rate_tau_s (and the lag if not given) as Params."""
    out = {}
    for ax, name in enumerate(AXES):
        sp_ok = s.sp_ok & (s.seg >= 0)
        if not np.any(s.sp_ok):
            why = "no attitude setpoint in the log"
            out[name] = {"attitude_p": Param(None, None, {"reason": why}),
                         "rate_tau_s": Param(None, None, {"reason": why})}
            continue
        # segments: runs of setpoints in force inside airborne segments, with excitation
        idx_runs = []
        for i0, i1 in _runs(sp_ok):
            # split at segment boundaries
            segs = s.seg[i0:i1]
            cuts = [i0, *list(i0 + np.flatnonzero(np.diff(segs)) + 1), i1]
            # and into pieces of at most MAX_STRETCH_S (the most excited are fitted)
            step = max(int(MAX_STRETCH_S / s.dt), 1)
            cuts = sorted({c for a, b in zip(cuts[:-1], cuts[1:], strict=True)
                           for c in range(a, b, step)} | {i1})
            for c0, c1 in zip(cuts[:-1], cuts[1:], strict=True):
                if s.t[c1 - 1] - s.t[c0] < MIN_SEGMENT_S:
                    continue
                sd = float(np.std(s.sp[c0:c1, ax]))
                if sd < MIN_SP_STD:
                    excluded.append({"t0": float(s.t[c0]), "t1": float(s.t[c1 - 1]), "for": name,
                                     "reason": f"too little excitation ({name} setpoint std "
                                               f"{math.degrees(sd):.2f} deg < "
                                               f"{math.degrees(MIN_SP_STD):.2f} deg)"})
                    continue
                idx_runs.append((c0, c1))
        if not idx_runs:
            why = f"no airborne stretch of {MIN_SEGMENT_S:g} s with a moving {name} setpoint"
            out[name] = {"attitude_p": Param(None, None, {"reason": why}),
                         "rate_tau_s": Param(None, None, {"reason": why})}
            continue
        # the most excited runs up to max_samples
        idx_runs.sort(key=lambda r: -np.std(s.sp[r[0]:r[1], ax]))
        chosen, total = [], 0
        for r in idx_runs:
            if total >= max_samples:
                break
            chosen.append(r)
            total += r[1] - r[0]
        chosen.sort()
        idx = np.concatenate([np.arange(a, b) for a, b in chosen])
        starts = np.cumsum([0] + [b - a for a, b in chosen])[:-1]
        sp = s.sp[idx, ax]
        th = s.att[idx, ax]
        om = s.att[idx, 3 + ax]
        free_lag = lag is None

        def resid(p, sp=sp, th=th, om=om, starts=starts, free_lag=free_lag):
            kp, tau, ki = p[0], p[1], p[2]
            lg = p[3] if free_lag else lag
            Ad, Bd = _discrete(kp, tau, lg, s.dt, ki)
            y = _simulate(Ad, Bd, sp, th, om, starts)
            return np.r_[y[:, 0] - th, RATE_WEIGHT_S * (y[:, 1] - om)]

        p0 = [5.0, 0.08, 0.5] + ([0.02] if free_lag else [])
        lo = [0.2, 0.005, 0.0] + ([0.0] if free_lag else [])
        hi = [40.0, 1.0, RATE_I_RATIO_MAX] + ([0.15] if free_lag else [])
        try:
            r = least_squares(resid, p0, bounds=(lo, hi),
                              x_scale=[1.0, 0.05, 0.5] + ([0.02] if free_lag else []))
        except (ValueError, np.linalg.LinAlgError) as e:
            why = f"the fit failed ({e})"
            out[name] = {"attitude_p": Param(None, None, {"reason": why}),
                         "rate_tau_s": Param(None, None, {"reason": why})}
            continue
        n = len(idx)
        res = r.fun
        J = r.jac
        dof = max(2 * n - len(r.x), 1)
        s2 = float(res @ res) / dof
        try:
            cov = np.linalg.inv(J.T @ J) * s2 * _inflation(res[:n])
            std = np.sqrt(np.maximum(np.diag(cov), 0.0))
        except np.linalg.LinAlgError:
            std = np.full(len(r.x), np.nan)
        e = res[:n]
        sst = float(np.sum((th - th.mean()) ** 2))
        r2 = 1 - float(e @ e) / sst if sst > 0 else float("nan")
        nrmse = float(np.sqrt(np.mean(e ** 2)) / np.std(th)) if np.std(th) > 0 else float("nan")
        at_bound = [bool(abs(r.x[i] - lo[i]) < 1e-6 or abs(r.x[i] - hi[i]) < 1e-6) for i in range(len(r.x))]
        fitd = {"r2": round(r2, 5), "nrmse": round(nrmse, 5), "n": int(n), "stretches": len(chosen),
                "rotor_lag_s": float(r.x[3]) if free_lag else lag,
                "rate_i_ratio_per_s": round(float(r.x[2]), 4),
                "rotor_lag_from": "fitted here" if free_lag else "the thrust fit",
                "method": "output error: the attitude-input model simulated from the setpoint",
                "at_bound": any(at_bound)}
        out[name] = {"attitude_p": Param(float(r.x[0]), float(std[0]), fitd),
                     "rate_tau_s": Param(float(r.x[1]), float(std[1]), fitd)}
        if free_lag:
            out[name]["rotor_lag"] = Param(float(r.x[3]), float(std[3]), fitd)
        Ad, Bd = _discrete(r.x[0], r.x[1], r.x[3] if free_lag else lag, s.dt, r.x[2])
        out[name]["_series"] = {"t": s.t[idx], "sp": sp, "meas": th,
                                "pred": _simulate(Ad, Bd, sp, th, om, starts)[:, 0]}
    return out


# ---------------------------------------------------------------------------------------------
def fit_drag(s: Samples, thrust_accel: float | None, lag: float | None) -> dict:
    """k'_x, k'_y (drag per mass, 1/s) as Params."""
    out = {}
    if thrust_accel is None:
        for name in ("x", "y"):
            out[name] = Param(None, None, {"reason": "needs the thrust fit"})
        return out
    x, xm = _lagged(np.nan_to_num(s.u), s.seg, s.dt, lag or 0.0)
    r, p, y = s.att[:, 0], s.att[:, 1], s.att[:, 2]
    ez = np.column_stack([np.cos(r) * np.sin(p) * np.cos(y) + np.sin(r) * np.sin(y),
                          np.cos(r) * np.sin(p) * np.sin(y) - np.sin(r) * np.cos(y)])
    if s.acc is not None and np.any(np.isfinite(s.acc[:, 0])):
        acc, ul, ezz, v = s.acc[:, :2], x, ez, s.vel[:, :2]
    else:
        same = (s.seg[:-1] == s.seg[1:])[:, None]
        acc = np.full((len(s.t), 2), np.nan)
        acc[:-1] = np.where(same, np.diff(s.vel[:, :2], axis=0) / np.diff(s.t)[:, None], np.nan)
        ul = xm
        ezz = np.r_[0.5 * (ez[:-1] + ez[1:]), ez[-1:]]
        v = np.r_[0.5 * (s.vel[:-1, :2] + s.vel[1:, :2]), s.vel[-1:, :2]]
    for k, name in enumerate(("x", "y")):
        yk = acc[:, k] + thrust_accel * ul * ezz[:, k]
        use = (s.seg >= 0) & np.isfinite(yk) & np.isfinite(v[:, k]) & np.isfinite(s.u)
        vs = float(np.std(v[use, k])) if np.any(use) else 0.0
        if use.sum() < 50 or vs < MIN_V_STD:
            out[name] = Param(None, None, {"reason": f"too little {name} speed (std {vs:.3f} m/s < "
                                                     f"{MIN_V_STD} m/s, {int(use.sum())} samples)"})
            continue
        beta, cov, r2, nrmse, _ = _ols(-v[use, k:k + 1], yk[use])
        out[name] = Param(float(beta[0]), float(math.sqrt(cov[0, 0])),
                          {"r2": round(r2, 5), "nrmse": round(nrmse, 5), "n": int(use.sum()),
                           "speed_std_m_s": round(vs, 3),
                           "method": "least squares of a + s u_lag (R e_z) on -v (still air)"})
    return out
