"""The identification manoeuvre (``mission.kind = "identify"``, ``[mission.identify]``): flown
closed loop in the service's own offboard mode, for ``roam-mav identify``.

The controller holds the engage point (the mission is a hover there) and, once settled, small
bounded doublets are added to its input: roll, then pitch, then the yaw rate, then two thrust
doublets (up first), one after the other with a hold between. The MPC keeps holding position
around them (it sees what they do to the state and corrects it), and the controller is told
the input that really acted (``Controller.excite``), so that the observer does not take the
doublets for a disturbance. What the log then holds: the attitude setpoint sent against the
attitude flown, per axis, and thrust changes against the vertical acceleration, the same
small-angle regime in which the controller flies: one ~20 s flight identifies the hover
thrust, thrust scale, rotor lag and the attitude loop per axis.

Fail-safe:

* refused (hold only, STATUSTEXT) unless at its start the vehicle is at least
  ``min_altitude_m + altitude_margin_m`` high, tilted less than ``max_tilt_deg - tilt_deg`` and
  within ``max_offset_m`` of the hold point;
* aborted back to the hold (the excitation removed at once, STATUSTEXT) when the height falls
  under ``min_altitude_m``, the tilt exceeds ``max_tilt_deg`` or the vehicle is ``max_offset_m``
  from the hold point;
* an interruption (the service leaves its engaged phase: stale state, pilot override, a
  failsafe, shutdown) ends it for the flight: re-engaged, the service holds; it is flown again
  only from a new start (a new flight, or a new service);
* periods without a fresh state are coasted on the plan, which never holds the excitation.

Units of :meth:`Manoeuvre.step`'s output: the attitude input model's [T (N), roll sp (rad),
pitch sp (rad), yaw-rate sp (rad/s)], deviations added to the MPC's plan.
"""

from __future__ import annotations

import math

import numpy as np

from .. import frames
from ..configio import ConfigError
from .config import IdentifyConfig

WAITING, RUNNING, DONE, ABORTED, REFUSED = "waiting", "running", "done", "aborted", "refused"


class Manoeuvre:
    def __init__(self, icfg: IdentifyConfig, hover_thrust_n: float, builder=None,
                 src: str | None = None):
        """``builder``: the service's ``SetpointBuilder`` (its clamps must hold the manoeuvre)."""
        self.cfg = icfg
        c = icfg
        if builder is not None:
            tilt_clamp = math.degrees(builder.tilt_max)
            if c.max_tilt_deg > tilt_clamp + 1e-9:
                raise ConfigError("mission.identify.max_tilt_deg", f"{c.max_tilt_deg:g} deg is over "
                                  f"the setpoint tilt clamp setpoint.tilt_max_deg {tilt_clamp:g} deg",
                                  src)
            hover = builder.thrust.hover_norm_configured  # the configured map's, at load
            hi = hover * (1.0 + c.thrust_fraction)
            lo = hover * (1.0 - c.thrust_fraction)
            if hi > builder.cfg.thrust_max or lo < builder.cfg.thrust_min:
                side, lim = (("+", "thrust_max") if hi > builder.cfg.thrust_max else ("-", "thrust_min"))
                raise ConfigError("mission.identify.thrust_fraction", f"hover thrust {side} "
                                  f"{c.thrust_fraction:g} of it is {hi if side == '+' else lo:.3f} "
                                  f"normalized, outside the clamp setpoint.{lim} "
                                  f"{getattr(builder.cfg, lim):g}", src)
        amp = (c.thrust_fraction * hover_thrust_n, math.radians(c.tilt_deg),
               math.radians(c.tilt_deg), math.radians(c.yaw_rate_deg_s))
        # (start s after settle, half-width s, input index, amplitude)
        sched, t = [], 0.0
        for axis, widths in ((1, c.doublet_s), (2, c.doublet_s), (3, c.yaw_doublet_s),
                             (0, c.thrust_doublet_s)):
            for w in widths:
                sched.append((t, w, axis, amp[axis]))
                t += 2 * w + c.gap_s
        self.schedule = sched
        self.duration_s = t
        self.state = WAITING
        self.anchor = np.zeros(3)
        self.t_start = None     # mission time the doublets start at
        self.why = ""

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self, anchor_enu) -> None:
        """A new mission start (the engage point ``anchor_enu``): settle, then fly it once."""
        self.anchor = np.array(anchor_enu, float)
        self.state = WAITING
        self.t_start = None
        self.why = ""

    @property
    def active(self) -> bool:
        return self.state in (WAITING, RUNNING)

    def interrupt(self, why: str) -> str | None:
        """The service stopped controlling: the manoeuvre is over for this flight. Returns the
        STATUSTEXT to send, or None if it was not flying."""
        if not self.active:
            return None
        self.state = ABORTED
        self.why = f"interrupted ({why})"
        return f"roam-mav: identify aborted: {why}"

    # -- one control step -----------------------------------------------------------------------
    def margins(self, x: np.ndarray, start: bool) -> str:
        """'' inside the margins, else why not (for a STATUSTEXT)."""
        c = self.cfg
        alt = float(x[2])
        tilt = math.degrees(frames.tilt_of(float(x[9]), float(x[10])))
        off = float(np.linalg.norm(np.asarray(x[:3], float) - self.anchor))
        lo = c.min_altitude_m + (c.altitude_margin_m if start else 0.0)
        tmax = c.max_tilt_deg - (c.tilt_deg if start else 0.0)
        if not alt >= lo:
            return f"alt {alt:.1f}<{lo:.1f} m"
        if not tilt <= tmax:
            return f"tilt {tilt:.0f}>{tmax:.0f} deg"
        if not off <= c.max_offset_m:
            return f"offset {off:.2f}>{c.max_offset_m:.2f} m"
        return ""

    def excitation(self, tau: float) -> np.ndarray:
        """The input deviation ``tau`` seconds after the doublets started (zero outside them)."""
        du = np.zeros(4)
        for t0, w, axis, a in self.schedule:
            if t0 <= tau < t0 + w:
                du[axis] += a
            elif t0 + w <= tau < t0 + 2 * w:
                du[axis] -= a
        return du

    def step(self, t: float, x: np.ndarray) -> tuple[np.ndarray | None, str | None]:
        """The excitation to add at mission time ``t`` from the measured state ``x`` (ENU), or
        None; and a STATUSTEXT when the manoeuvre starts, ends, is refused or aborted."""
        c = self.cfg
        if self.state == WAITING:
            if t < c.settle_s:
                return None, None
            why = self.margins(x, start=True)
            if why:
                self.state, self.why = REFUSED, why
                return None, f"roam-mav: identify refused: {why}"
            self.state, self.t_start = RUNNING, t
            return self._running(t, x, f"roam-mav: identify starts ({self.duration_s:.0f} s)")
        if self.state == RUNNING:
            return self._running(t, x, None)
        return None, None

    def _running(self, t: float, x: np.ndarray, msg: str | None):
        tau = t - self.t_start
        if tau >= self.duration_s:
            self.state = DONE
            return None, "roam-mav: identify done, holding"
        why = self.margins(x, start=False)
        if why:
            self.state, self.why = ABORTED, why
            return None, f"roam-mav: identify aborted: {why}"
        du = self.excitation(tau)
        return (du if np.any(du) else None), msg
