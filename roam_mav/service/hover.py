"""The online hover-thrust estimate (issue 12, deliverable 3): the normalized thrust that holds
the vehicle level in the air, learnt in flight from the vertical acceleration against the thrust
commanded, the way PX4's ``mc_hover_thrust_estimator`` does (one state, a Kalman filter with
an innovation gate and a recovery when the gate keeps rejecting), here for the companion's
newton-to-normalized thrust map (``setpoint.ThrustModel``).

Model (the vertical channel of Eq. 3 without drag, as ``roam_mav.identify.fit`` fits it
offline): a_up = g u cos(roll) cos(pitch) / h - g, with u the normalized thrust in effect and h
the hover thrust. The state h is a random walk (``process_noise``, per sqrt(s)).

Measurement (:class:`HoverThrustEstimator`): the acceleration is the change of the measured
vertical velocity over a window of ``window_s`` (the time between the samples' own stamps,
time_boot_ms; no nominal period), against the mean over that window of the tilted thrust in
effect: each setpoint takes effect ``delay_s`` after the state it answers (the loop delay and
the rotors' lag). A gap between samples over ``max_gap_s``, a sample that goes back in time,
a non-finite or absurd value (|a| over ``max_accel_m_s2``, tilt over 60 deg), no thrust
known in effect, or a thrust at the setpoint's clamps (there the rotors' mixer gives up the
collective for the torques) restarts the window: nothing is fused across it and nothing
raises.

Bounds: the estimate is plausible within ``max_deviation`` (a fraction) of the configured
hover thrust; outside, the configured value is used and :attr:`HoverThrustEstimator.events`
gets a line for a STATUSTEXT (and another when the estimate comes back).

    est = HoverThrustEstimator(scfg.hover_thrust, h0=0.5, g=9.81)
    est.on_state(t_s, vz_up, roll, pitch)          # each state, in the air, while engaged
    est.on_setpoint(t_s + delay_s, thrust_norm)    # each setpoint sent, when it takes effect
    bridge.set_hover_norm(est.used)
"""

from __future__ import annotations

import math
from collections import Counter, deque

from .config import HoverThrustConfig

H_MIN, H_MAX = 0.02, 1.0       # the filter's state is kept here whatever the bounds (H finite)
TILT_COS_MIN = 0.5             # over 60 deg of tilt the vertical thrust says too little
THRUST_HISTORY = 64            # setpoints kept for the thrust-in-effect look-up
LIMIT_MARGIN = 0.02            # normalized thrust this near a clamp counts as at it


class HoverThrustKF:
    """The one-state filter. ``h`` normalized hover thrust, ``P`` its variance."""

    def __init__(self, h0: float, std0: float, process_noise: float, accel_noise: float,
                 gate_sigma: float, g: float, recover_s: float):
        self.h = h0
        self.P = std0 * std0
        self.P0 = self.P
        self.q2 = process_noise * process_noise
        self.R = accel_noise * accel_noise
        self.gate2 = gate_sigma * gate_sigma
        self.g = g
        self.recover_s = recover_s
        self.rejected_s = 0.0   # time of consecutive gate rejections
        self.last_innov = 0.0

    def predict(self, dt: float) -> None:
        self.P = min(self.P + self.q2 * dt, 1.0)

    def fuse(self, a_up: float, u_vert: float, dt: float) -> bool:
        """One measurement: the mean upward acceleration a_up (m/s^2) over ``dt`` s under the
        mean vertical normalized thrust u_vert. False: rejected (by the gate, or as absurd)."""
        if not (math.isfinite(a_up) and math.isfinite(u_vert) and math.isfinite(dt)) \
                or u_vert <= 0.0 or dt <= 0.0:
            return False
        h = self.h
        g = self.g
        H = -g * u_vert / (h * h)
        innov = a_up - (g * u_vert / h - g)
        S = H * self.P * H + self.R
        self.last_innov = innov
        if innov * innov > self.gate2 * S:
            # the gate rejects: a disturbance, or the hover thrust moved more than the filter
            # believes; rejected for recover_s in a row, it opens up again (PX4 does the same)
            self.rejected_s += dt
            if self.rejected_s >= self.recover_s:
                self.P = max(self.P, self.P0)
                self.rejected_s = 0.0
            return False
        self.rejected_s = 0.0
        K = self.P * H / S
        self.h = min(max(h + K * innov, H_MIN), H_MAX)
        self.P = max((1.0 - K * H) * self.P, 1e-12)
        return True


class HoverThrustEstimator:
    def __init__(self, cfg: HoverThrustConfig, h0: float, g: float,
                 thrust_range: tuple[float, float] = (0.0, 1.0)):
        self.cfg = cfg
        # a setpoint at the thrust clamp (within LIMIT_MARGIN) is not learnt from: there the
        # rotors' mixer keeps the torques at the cost of the collective, and the thrust in
        # effect is not the one commanded
        self.u_lo = thrust_range[0] + LIMIT_MARGIN
        self.u_hi = thrust_range[1] - LIMIT_MARGIN
        self.h0 = float(h0)
        start = cfg.initial if cfg.initial > 0 else self.h0
        self.kf = HoverThrustKF(start, cfg.initial_std, cfg.process_noise, cfg.accel_noise_m_s2,
                                cfg.gate_sigma, g, cfg.recover_s)
        self.thrust: deque = deque(maxlen=THRUST_HISTORY)  # (t in effect from, u)
        self.counters: Counter = Counter()
        self.events: list[tuple[str, bool]] = []  # (STATUSTEXT line, is a warning)
        self.in_bounds = self._plausible(self.kf.h)
        if not self.in_bounds:  # hover_thrust.initial outside the bounds: never used
            self.in_bounds = True
            self._check_bounds()
        self.restart()

    # -- inputs ------------------------------------------------------------------------------
    def restart(self) -> None:
        """No window and no thrust in effect (the estimate itself is kept): an engagement
        starts or ends, the state went stale."""
        self.thrust.clear()
        self._win = None       # [t_start, vz_start, sum u_vert dt, t_last, vz_last]

    def on_setpoint(self, t_effect: float, u: float) -> None:
        if not math.isfinite(t_effect) or not math.isfinite(u):
            return
        th = self.thrust
        while th and th[-1][0] >= t_effect:  # a re-sent or coasted period replaces its twin
            th.pop()
        th.append((t_effect, u))

    def _thrust_at(self, t: float):
        for te, u in reversed(self.thrust):
            if te <= t:
                return u
        return None

    def on_state(self, t_s: float, vz_up: float, roll: float, pitch: float) -> bool:
        """A state (its own time stamp, s; vertical velocity up, m/s; attitude, rad). True if
        it closed a window and the filter fused it."""
        c = self.cfg
        ok = all(math.isfinite(v) for v in (t_s, vz_up, roll, pitch))
        ct = math.cos(roll) * math.cos(pitch) if ok else 0.0
        w = self._win
        if not ok or ct < TILT_COS_MIN:
            self.counters["rejected_samples"] += 1
            self._win = None
            return False
        if w is None:
            self._win = [t_s, vz_up, 0.0, t_s, vz_up]
            return False
        dt = t_s - w[3]
        if dt <= 0.0 or dt > c.max_gap_s:
            self.counters["gaps" if dt > 0 else "reordered"] += 1
            self._win = [t_s, vz_up, 0.0, t_s, vz_up]
            return False
        u = self._thrust_at(0.5 * (w[3] + t_s))
        if u is None or not self.u_lo <= u <= self.u_hi:
            self.counters["no_thrust" if u is None else "thrust_at_limit"] += 1
            self._win = [t_s, vz_up, 0.0, t_s, vz_up]
            return False
        w[2] += u * ct * dt
        w[3], w[4] = t_s, vz_up
        span = t_s - w[0]
        if span < c.window_s:
            return False
        a_up = (vz_up - w[1]) / span
        u_vert = w[2] / span
        self._win = [t_s, vz_up, 0.0, t_s, vz_up]
        if abs(a_up) > c.max_accel_m_s2:
            self.counters["rejected_samples"] += 1
            return False
        self.kf.predict(span)
        fused = self.kf.fuse(a_up, u_vert, span)
        self.counters["fused" if fused else "gated"] += 1
        self._check_bounds()
        return fused

    # -- outputs -----------------------------------------------------------------------------
    def _plausible(self, h: float) -> bool:
        return abs(h / self.h0 - 1.0) <= self.cfg.max_deviation

    def _check_bounds(self) -> None:
        h = self.kf.h
        inside = self._plausible(h)
        if inside == self.in_bounds:
            return
        self.in_bounds = inside
        lo, hi = self.h0 * (1 - self.cfg.max_deviation), self.h0 * (1 + self.cfg.max_deviation)
        if inside:
            self.events.append((f"roam-mav: hover {h:.3f} back in {lo:.2f}..{hi:.2f}", False))
        else:
            self.counters["out_of_bounds"] += 1
            # a STATUSTEXT holds 50 characters: this is 50
            self.events.append((f"roam-mav: hover {h:.3f} out of {lo:.2f}..{hi:.2f}, "
                                f"use {self.h0:.3f}", True))

    @property
    def estimate(self) -> float:
        """The filter's estimate (normalized), in bounds or not."""
        return self.kf.h

    @property
    def std(self) -> float:
        return math.sqrt(self.kf.P)

    @property
    def used(self) -> float:
        """What the thrust map uses: the estimate while plausible, else the configured value."""
        return self.kf.h if self.in_bounds else self.h0

    def summary(self) -> dict:
        return {"configured": self.h0, "estimate": self.kf.h, "std": self.std, "used": self.used,
                "in_bounds": self.in_bounds, "counters": dict(self.counters)}
