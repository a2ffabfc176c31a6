"""Hand-made tlogs: a scripted flight packed with pymavlink and written with our TlogWriter.

Used by the tests (known positions -> known errors) and by the benchmark (a one-hour 50 Hz
flight with the service's realistic message mix). Sources: the autopilot is system 1
component 1 (PX4-like heartbeat, OFFBOARD = main mode 6 in custom_mode bits 16-23), the
service is component 191 (MAV_TYPE_ONBOARD_CONTROLLER), the SITL truth comes from the
autopilot's component like the SITL's other telemetry.
"""

from __future__ import annotations

import math

from pymavlink import mavutil

from roam_mav import modes
from roam_mav import telemetry as tm
from roam_mav.tlog import TlogWriter

ml = mavutil.mavlink
T0_US = 1_765_600_000_000_000  # 2025-12-13, any epoch time works

PX4_OFFBOARD = modes.by_name(modes.PX4, "OFFBOARD").custom_mode
PX4_POSCTL = modes.by_name(modes.PX4, "POSCTL").custom_mode
ARMED = ml.MAV_MODE_FLAG_SAFETY_ARMED | ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
DISARMED = ml.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def _name(s: str) -> bytes:
    return s.encode()


class FlightLog:
    """Pack messages from the autopilot / service and write them with timestamps (s)."""

    def __init__(self, path_dir, prefix="synth", max_bytes=None, t0_us=T0_US, mavlink1=False):
        self.w = TlogWriter(path_dir, prefix=prefix, max_bytes=max_bytes, flush_interval_s=3600)
        self.ap = ml.MAVLink(None, srcSystem=1, srcComponent=1)
        self.svc = ml.MAVLink(None, srcSystem=1, srcComponent=191)
        self.t0_us = t0_us
        self.v1 = mavlink1

    @property
    def path(self):
        return self.w.path

    def _put(self, t_s: float, msg, mav):
        self.w.write(msg.pack(mav, force_mavlink1=self.v1), t_us=self.t0_us + int(round(t_s * 1e6)))

    # autopilot -> companion
    def heartbeat_ap(self, t, custom_mode, base_mode, system_status=ml.MAV_STATE_ACTIVE):
        self._put(
            t,
            ml.MAVLink_heartbeat_message(
                ml.MAV_TYPE_QUADROTOR, ml.MAV_AUTOPILOT_PX4, base_mode, custom_mode, system_status, 3
            ),
            self.ap,
        )

    def lpn(self, t, pos, vel=(0.0, 0.0, 0.0), boot_ms=None):
        tb = int(t * 1000) if boot_ms is None else boot_ms
        self._put(t, ml.MAVLink_local_position_ned_message(tb, *pos, *vel), self.ap)

    def attitude(self, t, rpy, rates=(0.0, 0.0, 0.0)):
        self._put(t, ml.MAVLink_attitude_message(int(t * 1000), *rpy, *rates), self.ap)

    def statustext(self, t, text, severity=ml.MAV_SEVERITY_INFO, mav=None):
        self._put(t, ml.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0), mav or self.ap)

    def truth(self, t, lin, ang):
        us = int(t * 1e6)
        self._put(t, ml.MAVLink_debug_vect_message(_name(tm.DTRU_LIN), us, *lin), self.ap)
        self._put(t, ml.MAVLink_debug_vect_message(_name(tm.DTRU_ANG), us, *ang), self.ap)

    # companion -> autopilot
    def heartbeat_svc(self, t):
        self._put(
            t,
            ml.MAVLink_heartbeat_message(
                ml.MAV_TYPE_ONBOARD_CONTROLLER, ml.MAV_AUTOPILOT_INVALID, 0, 0, ml.MAV_STATE_ACTIVE, 3
            ),
            self.svc,
        )

    def set_attitude_target(self, t, thrust=0.5):
        self._put(
            t,
            ml.MAVLink_set_attitude_target_message(
                int(t * 1000), 1, 1, 0, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust
            ),
            self.svc,
        )

    def attitude_target(self, t, thrust, boot_ms=None):
        """The autopilot's echo of the setpoint it flies (ATTITUDE_TARGET)."""
        self._put(t, ml.MAVLink_attitude_target_message(
            int(t * 1000) if boot_ms is None else boot_ms, 0, [1, 0, 0, 0], 0.0, 0.0, 0.0, thrust),
            self.ap)

    def set_position_target(self, t, pos):
        self._put(
            t,
            ml.MAVLink_set_position_target_local_ned_message(
                int(t * 1000), 1, 1, ml.MAV_FRAME_LOCAL_NED, 0b110111111000, *pos, 0, 0, 0, 0, 0, 0, 0, 0
            ),
            self.svc,
        )

    def debug_vect(self, t, name, vec):
        self._put(t, ml.MAVLink_debug_vect_message(_name(name), int(t * 1e6), *vec), self.svc)

    def nvf(self, t, name, value):
        self._put(t, ml.MAVLink_named_value_float_message(int(t * 1000), _name(name), float(value)), self.svc)

    def close(self):
        self.w.close()
        return self.w.path


def circle_flight(
    path_dir,
    duration_s=60.0,
    rate_hz=50.0,
    radius=2.0,
    period_s=20.0,
    offset_e=0.1,
    internals=True,
    truth=True,
    standard_only=False,
    prefix="synth",
    prime_s=1.0,
    tail_s=1.0,
    nvf_every=1,
):
    """A flight around a horizontal circle at 2 m altitude, the vehicle ``offset_e`` metres
    outside the circle (so the nearest-point error is exactly ``offset_e`` while engaged).

    Timeline: ``prime_s`` of setpoints in POSCTL (RM_FS priming), then OFFBOARD/engaged for
    ``duration_s``, then ``tail_s`` in POSCTL (RM_FS stopped). Returns the tlog path.
    """
    fl = FlightLog(path_dir, prefix=prefix)
    dt = 1.0 / rate_hz
    n_prime = int(round(prime_s * rate_hz))
    n_eng = int(round(duration_s * rate_hz))
    n_tail = int(round(tail_s * rate_hz))
    n = n_prime + n_eng + n_tail
    w = 2 * math.pi / period_s
    hb_every = int(round(rate_hz))
    fs_code = tm.FAILSAFE_CODES
    svc = internals and not standard_only
    for k in range(n):
        t = k * dt
        phase = "prime" if k < n_prime else ("engaged" if k < n_prime + n_eng else "tail")
        if k % hb_every == 0:
            mode = PX4_OFFBOARD if phase == "engaged" else PX4_POSCTL
            fl.heartbeat_ap(t, mode, ARMED)
            if svc:
                fl.heartbeat_svc(t + 1e-4)
        te = max(0.0, (k - n_prime) * dt)
        a = w * te
        ref = (radius * math.cos(a), radius * math.sin(a), -2.0)
        r_out = radius + offset_e
        pos = (r_out * math.cos(a), r_out * math.sin(a), -2.0)
        vel = (-radius * w * math.sin(a), radius * w * math.cos(a), 0.0)
        fl.lpn(t, pos, vel)
        fl.attitude(t + 2e-4, (0.01, -0.02, a))
        if truth and not standard_only:
            fl.truth(t + 3e-4, (0.5, -0.2, 0.1 * math.sin(a)), (0.01, 0.0, -0.02))
        # the service answers ~1.2 ms after the state arrived
        ts = t + 1.2e-3
        fl.set_attitude_target(ts)
        if svc:
            fl.debug_vect(ts, tm.REF_NED, ref)
            fl.debug_vect(ts, tm.DHAT_LIN, (0.5 + 0.05 * math.sin(7 * a), -0.2, 0.1 * math.sin(a)))
            fl.debug_vect(ts, tm.DHAT_ANG, (0.01, 0.002, -0.02))
            if k % nvf_every == 0:
                fl.nvf(ts, tm.SOLVE_US, 800 + 200 * math.sin(0.37 * k))
                fl.nvf(ts, tm.ITERS, 5 + (k % 4))
                fl.nvf(ts, tm.STEP_US, 1200.0)
                fl.nvf(ts, tm.WARM_START, tm.WARM_START_CODES["policy" if k % 3 else "shift"])
                fl.nvf(
                    ts,
                    tm.FAILSAFE,
                    fs_code[
                        "priming" if phase == "prime" else ("engaged" if phase == "engaged" else "stopped")
                    ],
                )
                fl.nvf(ts, tm.QP_STATUS, tm.QP_STATUS_CODES["solved"])
                fl.nvf(ts, tm.NPE, offset_e)
        if k == n_prime:
            fl.statustext(t + 5e-4, "Offboard engaged")
    return fl.close()
