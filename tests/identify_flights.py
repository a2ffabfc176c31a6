"""In-process SITL flights with a short identification manoeuvre, for tests/test_identify.py.

``fly_manoeuvre(cfg)`` flies the SITL's own vehicle (sitl.env.QuadrotorEnv: the rotors, motor
lag, mixer and PX4-like inner loop of roam-sitl) under a weak position hold, with roll and
pitch doublets, yaw steps and thrust steps on top, and returns a
:class:`roam_mav.logs.FlightLog` of what a tlog of it holds (ATTITUDE, LOCAL_POSITION_NED and
the attitude setpoint + thrust sent, each setpoint stamped with the state it answers).
``truth(cfg)`` gives the figures the identification should recover.
"""

from __future__ import annotations

import math

import numpy as np

from roam_mav.logs import FlightLog
from sitl import airframe as sitl_airframe
from sitl.env import QuadrotorEnv


def airframe(kind: str = "default"):
    """The SITL config of an altered airframe (sitl/airframe.py: default, mass+30, thrust-20,
    slow-loops), in calm air: drag is identified from still-air accelerations."""
    return sitl_airframe.config(kind, "sitl_calm")


def truth(cfg) -> dict:
    """The figures the identification should recover (sitl.airframe.truth, the one place)."""
    tr = sitl_airframe.truth(cfg)
    d, v, il = tr["derived"], tr["vehicle"], tr["inner_loop"]
    return {"hover_thrust": d["hover_thrust"], "thrust_accel": d["thrust_accel_m_s2"],
            "attitude_p": il["attitude_p"], "rate_tau_s": d["rate_tau_s"],
            "rotor_lag_s": v["motor_tau_s"], "drag_per_mass": d["drag_per_mass"]}


def manoeuvre(t: float) -> tuple[float, float, float, float]:
    """Extra roll, pitch (rad), yaw (rad) and thrust (normalized) at time t: doublets and steps."""
    def doublet(t0, width, amp):
        if t0 <= t < t0 + width:
            return amp
        if t0 + width <= t < t0 + 2 * width:
            return -amp
        return 0.0
    roll = doublet(2.0, 0.4, 0.15) + doublet(4.0, 0.25, 0.1)
    pitch = doublet(6.0, 0.4, 0.15) + doublet(8.0, 0.25, 0.1)
    # 0.1 rad: a 0.3 rad yaw doublet saturates the yaw torque (rotor drag: 0.05 N m), and the
    # saturated response reads as a slower loop (rate tau +35 % on the default airframe)
    yaw = doublet(10.0, 1.0, 0.1)
    thrust = doublet(13.0, 0.5, 0.06) + doublet(15.0, 0.3, 0.08)
    return roll, pitch, yaw, thrust


def fly_manoeuvre(cfg, duration_s: float = 20.0, seed: int = 0, hover_guess: float | None = None,
                  path_speed_m_s: float = 0.0) -> tuple[FlightLog, dict]:
    env = QuadrotorEnv(cfg, max_steps=10**9)
    obs, _ = env.reset(seed=seed)
    p0 = obs[0:3].copy()
    g = cfg.vehicle.gravity_m_s2
    if hover_guess is None:  # the stabilizer's feed-forward (the identification never sees it)
        hover_guess = cfg.vehicle.hover_thrust_norm
    n = int(round(duration_s / env.period))
    rows, sps = [], []
    iz = 0.0
    for k in range(n):
        t = k * env.period
        # a back-and-forth along north at up to path_speed_m_s (0: hold the start)
        w = 0.5
        target = p0 + np.array([path_speed_m_s / w * math.sin(w * t), 0.0, 0.0])
        e = obs[0:3] - target
        v = obs[3:6] - np.array([path_speed_m_s * math.cos(w * t), 0.0, 0.0])
        iz += env.period * e[2]
        acc = -1.0 * e - 1.5 * v                      # weak position hold (NED)
        acc[2] -= 1.5 * iz                            # and an integrator on the height
        droll, dpitch, dyaw, dthr = manoeuvre(t)
        yaw = obs[11]
        cy, sy = math.cos(yaw), math.sin(yaw)
        ax_b, ay_b = cy * acc[0] + sy * acc[1], -sy * acc[0] + cy * acc[1]
        roll_sp = float(np.clip(ay_b / g, -0.3, 0.3)) + droll
        pitch_sp = float(np.clip(-ax_b / g, -0.3, 0.3)) + dpitch
        yaw_sp = dyaw
        thr = hover_guess * (1.0 - float(np.clip(acc[2], -3, 3)) / g) / (math.cos(obs[9]) * math.cos(obs[10]))
        thr = float(np.clip(thr + dthr, 0.0, 1.0))
        rows.append([env.vehicle.t, *obs[9:12], *obs[6:9], *obs[0:6]])
        sps.append([env.vehicle.t, roll_sp, pitch_sp, yaw_sp, thr])
        obs, _, term, _, _ = env.step((roll_sp, pitch_sp, yaw_sp, thr))
        if term:
            raise RuntimeError(f"the manoeuvre flight ended at {t:.2f} s (ground or tilt)")
    a, s = np.array(rows), np.array(sps)
    log = FlightLog(path=f"<sitl {cfg.vehicle.mass_kg:g} kg>", kind="sitl", vehicle="multirotor")
    log.set("attitude", a[:, 0], a[:, 1:7].T, "in-process SITL")
    log.set("position", a[:, 0], a[:, 7:13].T, "in-process SITL")
    log.set("attitude_sp", s[:, 0], s[:, 1:5].T, "in-process SITL")
    log.set("thrust", s[:, 0], [s[:, 4]], "in-process SITL")
    return log, {"rows": a, "setpoints": s}
