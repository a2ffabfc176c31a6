"""Gymnasium-style in-process interface to the SITL plant (no sockets, no gymnasium needed).

    env = QuadrotorEnv(cfg)            # cfg: SitlConfig (default: configs/sitl.toml)
    obs, info = env.reset(seed=0)      # vehicle hovering at ``start_ned`` in OFFBOARD
                                       # (no seed: a new one per episode, as Gymnasium)
    obs, reward, terminated, truncated, info = env.step(action)

action: (roll, pitch, yaw, thrust) -- the attitude setpoint as ZYX Euler angles of NED -> FRD
(rad, the same attitude a SET_ATTITUDE_TARGET q would encode) and the normalized thrust 0..1
(total thrust = thrust * thrust_max_n; hover = ``env.hover_thrust``). It goes through the same
validation, inner loop, mixer, rotors and physics as a MAVLink setpoint; one step is one
control period (``timing.lockstep_period_s``, 0.02 s by default).

obs (12,), NED/FRD: [x, y, z, vx, vy, vz, p, q, r, roll, pitch, yaw] (m, m/s, rad/s, rad),
the published (noisy, if sensor noise is configured) state.
reward: -(|p - target| + 0.1 |v|) per step; terminated when the vehicle touches the ground,
tilts beyond 80 deg or leaves a 50 m box; truncated after ``max_steps``.
info: t (s), the true disturbance d(t) ``d_true`` (6, ENU/FLU, as DEBUG_VECT DTRU_*), the true state
``x_true`` (12, NED/FRD), ``mode``, ``armed``, and ``rejected`` (True if the action was invalid
and not applied).
"""

from __future__ import annotations

import math

import numpy as np

from roam_mav.frames import euler_from_quat, quat_from_euler

from .config import SitlConfig, load_sitl_config
from .vehicle import OFFBOARD, Vehicle


class QuadrotorEnv:
    def __init__(self, cfg: SitlConfig | None = None, start_ned=(0.0, 0.0, -2.5),
                 target_ned=None, max_steps: int = 1500):
        self.cfg = cfg if cfg is not None else load_sitl_config()
        self.start_ned = tuple(float(x) for x in start_ned)
        self.target_ned = np.asarray(target_ned if target_ned is not None else start_ned, float)
        self.max_steps = int(max_steps)
        self.period = self.cfg.timing.lockstep_period_s
        self.hover_thrust = self.cfg.vehicle.hover_thrust_norm
        self.vehicle = Vehicle(self.cfg)
        self.observation_shape = (12,)
        self.action_low = np.array([-math.pi / 2, -math.pi / 2, -math.pi, 0.0])
        self.action_high = np.array([math.pi / 2, math.pi / 2, math.pi, 1.0])
        self.k = 0
        self._seeds: np.random.Generator | None = None
        self.episode_seed: int | None = None

    def _obs(self) -> np.ndarray:
        s = self.vehicle.measured()
        return np.array([*s["pos"], *s["vel"], *s["rates"], *s["rpy"]], float)

    def _true(self) -> np.ndarray:
        p = self.vehicle.plant
        return np.array([*p.p, *p.v, *p.w, *euler_from_quat(p.q)], float)

    def _info(self, rejected: bool = False) -> dict:
        v = self.vehicle
        return {"t": v.t, "d_true": v.plant.true_disturbance(), "x_true": self._true(),
                "mode": v.mode.name, "armed": v.armed, "rejected": rejected}

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start airborne at ``start_ned``, level, armed, in OFFBOARD with a hover setpoint."""
        v = self.vehicle
        yaw = float((options or {}).get("yaw", 0.0))
        # Gymnasium semantics: a seed restarts the sequence (and the episode then equals a
        # roam-sitl process run with --seed N); without one, each episode gets a new seed.
        if seed is not None:
            self._seeds = np.random.default_rng(seed)
            ep = int(seed)
        elif self._seeds is None:
            self._seeds = np.random.default_rng(self.cfg.seed)
            ep = self.cfg.seed
        else:
            ep = int(self._seeds.integers(0, 2**31 - 1))
        self.episode_seed = ep
        v.reset(seed=ep, pos_ned=self.start_ned, yaw_rad=yaw)
        v.plant.on_ground = False
        hover_rotor = self.cfg.vehicle.hover_thrust_n / 4.0
        v.plant.f = [hover_rotor] * 4
        v.armed = True
        v.has_flown = True
        q0 = quat_from_euler(0.0, 0.0, yaw)
        v.set_attitude_target(7, q0, (0.0, 0.0, 0.0), self.hover_thrust)
        v.mode = OFFBOARD
        v.stream_start = v.t - 2.0  # as if the stream had been running: OFFBOARD is established
        self.k = 0
        return self._obs(), self._info()

    def step(self, action):
        a = np.asarray(action, float).reshape(-1)
        if a.shape != (4,):
            raise ValueError(f"action must be (roll, pitch, yaw, thrust), got shape {a.shape}")
        v = self.vehicle
        if np.all(np.isfinite(a)):
            q = quat_from_euler(float(a[0]), float(a[1]), float(a[2]))
            ok = v.set_attitude_target(7, q, (0.0, 0.0, 0.0), float(a[3]))
        else:
            ok = v.set_attitude_target(7, (math.nan,) * 4, (0.0, 0.0, 0.0), 0.0)
        if not ok:
            v.last_sp_t = v.t  # an invalid action is not a lost link: keep the last setpoint
        v.advance(self.period)
        self.k += 1
        x = self._true()
        err = np.linalg.norm(x[0:3] - self.target_ned)
        reward = -(err + 0.1 * np.linalg.norm(x[3:6]))
        tilt = math.acos(max(-1.0, min(1.0, math.cos(x[9]) * math.cos(x[10]))))
        terminated = bool(v.plant.on_ground or tilt > math.radians(80) or np.any(np.abs(x[0:3]) > 50))
        truncated = self.k >= self.max_steps and not terminated
        return self._obs(), float(reward), terminated, bool(truncated), self._info(rejected=not ok)
