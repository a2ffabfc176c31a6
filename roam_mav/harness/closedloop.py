"""The controller flying the SITL's vehicle in process: the same plant, rotors, inner loop and
setpoint validation as ``roam-sitl``, and the service's setpoint conversion
(``roam_mav.service.bridge.SetpointBridge``), without sockets, processes or real time.

    r = fly(load_config("attitude"), "roam", state_delay=2, command_delay=3)
    r.npe_avg_m

One step is one control period, as in lockstep: the state measured at period k reaches the
controller ``state_delay`` periods later, and the setpoint computed from it reaches the vehicle
``command_delay`` periods after that (the controller is told the sum, or ``told_periods``).
It is what ``roam_mav.sim.simulate`` is for the controller's own model, on the SITL's plant:
the place to find what the model leaves out (rotor lag, the rate loop's D term, drag) and what
that costs on a link, seconds per flight instead of a real-time flight per figure.

Measured with it (attitude preset, the paper's path and disturbance, 12 s): 0.0049 m clean;
with 2 + 3 periods of loop delay compensated, 0.026 m while the 12-state model took the SITL's
20 ms rotor lag for that much more delay (``mpc.attitude_loop.rotor_model = "delay"``), and
0.0134 m with the lag as four rotor states (``"state"``, the preset), as against 0.012 m when
the lag is made instant (``vehicle.motor_tau_s``, ``rotor_lag_s`` = 0). In calm air the same
delay costs nothing with rotor states (0.0002 m against 0.0094 m as delay); what is left in the
wind is the disturbance's change over the delay, which the prediction holds constant.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from roam_mav import frames
from roam_mav.config import RoamConfig
from roam_mav.controller import Controller
from roam_mav.harness.faultbench import limits_of, saturation
from roam_mav.metrics import PathDistance
from roam_mav.paths import make_path
from roam_mav.service.bridge import SetpointBridge
from roam_mav.service.config import HoverThrustConfig, SetpointConfig
from roam_mav.service.hover import HoverThrustEstimator
from sitl.config import SitlConfig, load_sitl_config
from sitl.env import QuadrotorEnv
from sitl.vehicle import HOLD, OFFBOARD

SETTLE_S = 2.0  # the NPE average leaves out the move onto the path


@dataclass
class Flight:
    t: np.ndarray            # (N,) s
    x: np.ndarray            # (N, 12) measured state, ENU/FLU, relative to the start
    sent: np.ndarray         # (N,) setpoints that reached the vehicle in each period
    clamped: int             # setpoints at a clamp of the setpoint builder
    npe_avg_m: float         # nearest-point error after SETTLE_S
    hover: np.ndarray | None = None  # (N,) the thrust map's hover thrust each period (estimator)
    hover_estimate: np.ndarray | None = None  # (N,) the estimator's own estimate
    longest_at_limit_s: float = 0.0  # the longest run of its setpoints at a tilt or thrust
    #                                  limit (faultbench.saturation, as the fault bench counts)


def fly(cfg: RoamConfig, which: str = "roam", sitl_cfg: SitlConfig | None = None,
        duration_s: float = 30.0, state_delay: int = 0, command_delay: int = 0,
        told_periods: float | None = None, seed: int = 0,
        setpoint: SetpointConfig | None = None,
        hover_thrust: HoverThrustConfig | None = None, engage_after_s: float = 0.0) -> Flight:
    """``engage_after_s`` > 0: the engagement as on a link. The vehicle first holds in its own
    HOLD mode for that long under the disturbance while the neutral setpoint streams, then
    switches to OFFBOARD and flies the neutral setpoints in flight until the controller's
    reach it; the controller engages when the switch's state reaches it, anchored there (as
    the service engages on the autopilot's answer). The flight's records start at the switch."""
    if cfg.mpc.input_model != "attitude":
        raise ValueError("fly() sends attitude setpoints: it needs an attitude-input preset "
                         f"(mpc.input_model = \"attitude\"), not {cfg.mpc.input_model!r}")
    if state_delay < 0 or command_delay < 0:
        raise ValueError(f"delays are whole periods >= 0, got {state_delay}, {command_delay}")
    scfg = sitl_cfg or load_sitl_config()
    ts = cfg.mpc.ts_s
    if abs(scfg.timing.lockstep_period_s - ts) > 1e-12:
        raise ValueError(f"the SITL's period timing.lockstep_period_s = "
                         f"{scfg.timing.lockstep_period_s} s is not the MPC's ts_s = {ts} s")
    if not engage_after_s >= 0.0:
        raise ValueError(f"engage_after_s must be >= 0, got {engage_after_s}")
    env = QuadrotorEnv(scfg, start_ned=(0.0, 0.0, -2.5), max_steps=10**9)
    obs, _ = env.reset(seed=seed)
    v = env.vehicle
    k_switch = int(round(engage_after_s / ts))
    if k_switch:
        v.set_mode(HOLD)
    path = make_path(cfg.reference)
    ctrl = Controller(cfg, which, path)
    bridge = SetpointBridge(cfg, setpoint or SetpointConfig(), ctrl)  # the service's bridge
    told = (state_delay + command_delay) if told_periods is None else told_periods
    # the service's online hover-thrust estimate, fed as the service feeds it: each setpoint
    # takes effect the loop delay and the rotors' lag after the state it answers
    spc = bridge.spc
    est = (HoverThrustEstimator(hover_thrust, bridge.hover_norm, cfg.vehicle.gravity_m_s2,
                                (spc.thrust_min, spc.thrust_max))
           if hover_thrust is not None and hover_thrust.enabled else None)
    lead_s = (state_delay + command_delay) * ts + ctrl.input_model.rotor_lag_s
    n = int(round(duration_s / ts))

    def state(o):
        return frames.state_from_ned(o[0:3], o[3:6], o[6:9], o[9], o[10], o[11])

    anchor = None if k_switch else state(obs)[:3].copy()  # the engage position
    states: deque = deque()    # (period it reaches the controller, period sampled, state)
    commands: deque = deque()  # (period it reaches the vehicle, setpoint, the controller's)
    X = np.zeros((n, 12))
    sent = np.zeros(n, dtype=int)
    clamped = 0
    H = np.full(n, np.nan) if est is not None else None
    HE = np.full(n, np.nan) if est is not None else None
    flown = []  # (time since the switch, roll, pitch ENU/FLU, normalized thrust) of ours
    for kk in range(k_switch + n):
        k = kk - k_switch  # periods since the switch (the records' index)
        if k == 0 and k_switch:
            v.set_mode(OFFBOARD)  # flies the last setpoint it got: a neutral one
        x = state(obs)
        states.append((k + state_delay, k, x))
        if k >= 0:
            X[k] = x
        while states and states[0][0] <= k:
            _, ks, xk = states.popleft()
            if ks < 0:  # before the switch: the service primes with the neutral setpoint
                commands.append((ks + state_delay + command_delay, bridge.neutral(float(xk[11])), False))
                continue
            if anchor is None:
                anchor = xk[:3].copy()
            xk = xk.copy()
            xk[:3] -= anchor
            if est is not None:
                est.on_state(ks * ts, float(xk[5]), float(xk[9]), float(xk[10]))
                bridge.set_hover_norm(est.used)
                H[k], HE[k] = est.used, est.estimate
            out = ctrl.step(ks * ts, xk, told * ts)
            sp = bridge.setpoint(out.solution.U, out.x_start)
            if est is not None:
                est.on_setpoint(ks * ts + lead_s, sp.thrust)
            clamped += sp.clamped
            commands.append((ks + state_delay + command_delay, sp, True))
        while commands and commands[0][0] <= k:
            _, sp, ours = commands.popleft()
            v.set_attitude_target(sp.type_mask, sp.q, sp.rates_frd, sp.thrust)
            if ours:
                sent[k] += 1
                r_n, p_n, y_n = frames.euler_from_quat(sp.q)
                flown.append((k * ts, *frames.euler_ned_to_enu(r_n, p_n, y_n)[:2], sp.thrust))
        v.advance(ts)
        obs = env._obs()
    X[:, :3] -= anchor
    t = np.arange(n) * ts
    verts = path.sample(duration_s + 5.0, cfg.metrics.path_resolution_s)
    k0 = int(round(SETTLE_S / ts))
    npe = float(np.mean(PathDistance(verts)(X[k0:, :3])))
    sat = (saturation(*np.array(flown).T, limits_of(bridge.spc, cfg)) if flown
           else {"max_saturation_run_s": 0.0})
    return Flight(t, X, sent, clamped, npe, H, HE, sat["max_saturation_run_s"])
