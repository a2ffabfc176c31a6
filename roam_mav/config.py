"""The configuration schema: vehicle, MPC, observer, disturbance, reference, simulation.

Presets are package data, ``roam_mav/presets/`` (``paper.toml``, ``tuned.toml``,
``attitude.toml``; ``configs/`` in a checkout links there). ``load_config(path)`` reads a TOML
file; a file may name ``base = "tuned"`` (a preset name or a path relative to it) and then
only override keys. Units are in the field names.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from .configio import (  # noqa: F401  (config_dirs, preset_path: used by importers)
    ConfigError,
    config_dirs,
    config_path,
    field,
    load_typed,
    preset_path,
    to_dict,
)

ZERO6 = (0.0,) * 6


@dataclass(frozen=True, kw_only=True)
class VehicleConfig:
    mass_kg: float = field(doc="vehicle mass", positive=True)
    gravity_m_s2: float = field(9.81, doc="gravitational acceleration", positive=True)
    inertia_kg_m2: tuple[float, ...] = field(doc="principal inertia Ixx, Iyy, Izz", length=3,
                                             positive=True)
    drag_n_s_m: tuple[float, ...] = field(
        doc="linear drag k_x, k_y, k_z of Eq. (3) (force per velocity; the paper leaves it unstated)",
        length=3, min=0.0)
    thrust_min_n: float = field(doc="actuator limit: least total thrust the rotors give")
    thrust_max_n: float = field(doc="actuator limit: most total thrust the rotors give", positive=True)
    torque_max_n_m: tuple[float, ...] = field(doc="actuator limit: |tau_phi|, |tau_theta|, |tau_psi|",
                                              length=3, positive=True)

    def __post_init__(self):
        if self.thrust_max_n <= self.thrust_min_n:
            raise ConfigError("thrust_max_n", "must exceed thrust_min_n")
        if self.thrust_max_n <= self.mass_kg * self.gravity_m_s2:
            raise ConfigError("thrust_max_n", f"{self.thrust_max_n} N cannot hover "
                              f"{self.mass_kg} kg (needs > {self.mass_kg * self.gravity_m_s2:.2f} N)")

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2


@dataclass(frozen=True, kw_only=True)
class OsqpConfig:
    eps_abs: float = field(1e-6, doc="OSQP absolute tolerance", positive=True)
    eps_rel: float = field(1e-6, doc="OSQP relative tolerance", positive=True)
    max_iter: int = field(4000, doc="OSQP iteration limit (the anytime budget when small)", min=1)
    polish: bool = field(False, doc="OSQP solution polishing. Off: OSQP 1.x prints a line on every "
                         "solve without active constraints whatever verbose says (osqp#785), and a "
                         "polished answer can be far off while reported solved (osqp#790)")
    rho: float = field(0.1, doc="OSQP ADMM step rho", positive=True)
    adaptive_rho: bool = field(True, doc="OSQP adaptive rho")
    check_termination: int = field(5, doc="OSQP: check termination every N iterations", min=1)
    scaling: int = field(10, doc="OSQP: Ruiz equilibration iterations", min=0)


@dataclass(frozen=True, kw_only=True)
class DaqpConfig:
    primal_tol: float = field(1e-6, doc="DAQP primal feasibility tolerance", positive=True)
    iter_limit: int = field(1000, doc="DAQP iteration limit", min=1)
    active_set_warm_start: bool = field(
        False, doc="hand a warm start to DAQP as an initial active set. Off: measured on both "
        "presets it left the iterations unchanged and made each solve slower (tuned, whole run: "
        "19 us shifted against 12 us cold)")


@dataclass(frozen=True, kw_only=True)
class AttitudeLoopConfig:
    """The autopilot's attitude loop as the MPC models it with ``input_model = "attitude"``:
    roll and pitch, rate setpoint = attitude_p (angle setpoint - angle) as PX4's mc_att_control;
    yaw, the yaw rate setpoint is the input itself; each rate follows its setpoint to first order,
    d(omega)/dt = (rate setpoint - omega) / rate_tau_s, the closed rate loop (PX4's rate PID with
    P gain kp and D gain kd on the measured rate gives rate_tau_s = (1 + kd) / kp)."""
    attitude_p: tuple[float, ...] = field((6.5, 6.5, 2.8), doc="attitude P roll, pitch, yaw, rate "
                                          "setpoint per rad of error (PX4 MC_ROLL_P, MC_PITCH_P, "
                                          "MC_YAW_P); the yaw gain turns the yaw rate input into "
                                          "the yaw of the attitude setpoint", length=3, positive=True)
    rate_tau_s: tuple[float, ...] = field((0.07, 0.07, 0.1), doc="response time of the closed "
                                          "rate loop roll, pitch, yaw", length=3, positive=True)
    rotor_lag_s: float = field(0.0, doc="first-order lag of the rotors' thrust and torques "
                               "(ESC and motor), compensated as rotor_model says; the in-process "
                               "simulation flies it", min=0.0, max=0.2)
    rate_i: tuple[float, ...] = field((0.0, 0.0, 0.0), doc="the rate loop's integral gain roll, "
                                      "pitch, yaw: angular acceleration per rad/s of rate error "
                                      "and second (PX4's rate PID I, the SITL's inner_loop.rate_i), "
                                      "modelled as three more states of the MPC's model (0: no "
                                      "integrator modelled)", length=3, min=0.0)
    from_autopilot: bool = field(False, doc="the service takes attitude_p from the autopilot's "
                                 "own parameters (PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P; ArduPilot "
                                 "ATC_ANG_*_P) when they come, before it engages "
                                 "(roam_mav/service/gains.py); the rest of this table stays")
    rotor_model: str = field("delay", doc="how the controller compensates rotor_lag_s: delay, "
                             "as that much more loop delay (a first-order lag delays a slow "
                             "signal by its time constant); state, as four more states of the "
                             "MPC's model (thrust and torques following the attitude loop's "
                             "command to first order), which the controller tracks from the "
                             "inputs it sent", choices=("delay", "state"))


@dataclass(frozen=True, kw_only=True)
class MPCConfig:
    ts_s: float = field(doc="control period (the paper: 0.02 s, 50 Hz)", positive=True)
    prediction_horizon: int = field(doc="P, steps predicted", min=1)
    control_horizon: int = field(doc="M <= P, free inputs; held constant after M", min=1)
    q_diag: tuple[float, ...] = field(doc="diagonal of Q (12 states)", length=12, min=0.0)
    r_diag: tuple[float, ...] = field(doc="diagonal of R (4 inputs), on u or du", length=4,
                                      positive=True)
    bounds_on: str = field("absolute", doc="u bounds on the absolute input or on the deviation "
                           "from hover trim", choices=("absolute", "deviation"))
    u_min: tuple[float, ...] = field(doc="input lower bounds [N, N m, N m, N m] (input_model "
                                     "attitude: [N, rad, rad, rad/s])", length=4)
    u_max: tuple[float, ...] = field(doc="input upper bounds, units as u_min", length=4)
    du_max: tuple[float, ...] = field(doc="|u(k) - u(k-1)| per control period", length=4,
                                      positive=True)
    linearize_yaw: str = field("reference", doc="yaw of the linearization: zero (the paper's "
                               "Eq. 4), reference or measured", choices=("zero", "reference", "measured"))
    yaw_bin_deg: float = field(5.0, doc="models are cached per yaw bin of this width", positive=True)
    backend: str = field("daqp", doc="QP solver", choices=("osqp", "daqp"))
    input_model: str = field("torque", doc="what the MPC's inputs are: torque, the paper's "
                             "[T, tau_phi, tau_theta, tau_psi] of Eq. (3); or attitude, "
                             "[T, phi_sp, theta_sp, r_sp] through the autopilot's attitude loop "
                             "(attitude_loop), what an attitude + thrust setpoint commands",
                             choices=("torque", "attitude"))
    attitude_loop: AttitudeLoopConfig = field(AttitudeLoopConfig)
    bounds_within_vehicle: bool = field(True, doc="the input bounds must lie within the "
                                        "vehicle's limits ([vehicle] thrust_min_n, thrust_max_n, "
                                        "torque_max_n_m), checked at load; false only for bounds "
                                        "that never bind (the paper's literal |u| <= 400)")
    osqp: OsqpConfig = field(OsqpConfig)
    daqp: DaqpConfig = field(DaqpConfig)

    def __post_init__(self):
        if self.control_horizon > self.prediction_horizon:
            raise ConfigError("control_horizon", f"M = {self.control_horizon} exceeds the prediction "
                              f"horizon P = {self.prediction_horizon} (the control horizon cannot be "
                              "longer than the prediction horizon)")
        for i in range(4):
            if self.u_min[i] >= self.u_max[i]:
                raise ConfigError(f"u_min[{i}]", f"must be below u_max[{i}]")


@dataclass(frozen=True, kw_only=True)
class AstSmoConfig:
    a: tuple[float, ...] = field(doc="tanh slope a of Eq. (21)", length=6, positive=True)
    lam: tuple[float, ...] = field(doc="diagonal of Lambda, Eq. (20)", length=6, positive=True)
    k1_base: tuple[float, ...] = field(doc="k1,base of Eq. (24)", length=6, positive=True)
    k2: tuple[float, ...] = field(doc="integral gain k2 of Eq. (22)", length=6, min=0.0)
    gamma: tuple[float, ...] = field(doc="gain adaptation gamma of Eq. (24)", length=6, min=0.0)
    diff_tau_s: float = field(0.0, doc="time constant of the first-order smoothing of the "
                              "differentiated velocities (0: raw finite difference)", min=0.0)
    d_max: tuple[float, ...] = field((20.0, 20.0, 20.0, 50.0, 50.0, 50.0),
                                     doc="estimate clamp per channel (safety)", length=6, positive=True)


@dataclass(frozen=True, kw_only=True)
class KalmanConfig:
    d_random_walk: tuple[float, ...] = field(doc="disturbance random walk, std per sqrt(s)", length=6,
                                             positive=True)
    meas_std: tuple[float, ...] = field(doc="measurement noise std of the 12 states", length=12,
                                        positive=True)
    process_std: float = field(1e-3, doc="state process noise std per step", positive=True)


@dataclass(frozen=True, kw_only=True)
class ObserverConfig:
    ast_smo: AstSmoConfig = field(doc="adaptive super-twisting sliding-mode observer gains")
    kf: KalmanConfig = field(doc="Kalman-filter disturbance observer (comparison)")


@dataclass(frozen=True, kw_only=True)
class ControllerConfig:
    penalize: str = field(doc="input penalty on u (Eq. 12) or du (Eq. 25)", choices=("u", "du"))
    observer: str = field(doc="disturbance observer", choices=("none", "ast_smo", "kf"))
    warm_start: str = field("shift", doc="QP warm start source",
                            choices=("none", "shift", "policy", "policy_then_shift"))
    disturbance_feed: str = field(
        "all", doc="the estimated channels that enter the MPC's prediction: all six, or the "
        "three linear (with an attitude-input model: the autopilot's rate loop, with its "
        "integrator, rejects angular disturbances that the model's P + first-order rate loop "
        "would carry into the plan; the observer still estimates all six)",
        choices=("all", "linear"))
    policy_checkpoint: str = field("", doc="policy checkpoint path ('' = the shipped default)")
    policy_on_mismatch: str = field(
        "auto", doc="a checkpoint that does not fit this config: error, or shift (a warning and "
        "the shift warm start); auto: error for a named checkpoint, shift when none is shipped "
        "for this config ($ROAM_MAV_POLICY_ON_MISMATCH overrides auto)",
        choices=("auto", "error", "shift"))


@dataclass(frozen=True, kw_only=True)
class ControllersConfig:
    baseline: ControllerConfig = field(doc="the baseline MPC (Eq. 9-15)")
    roam: ControllerConfig = field(doc="ROAM: observer + disturbance-aware MPC (+ warm start)")


@dataclass(frozen=True, kw_only=True)
class DisturbanceConfig:
    """The sum of a sinusoid with Gaussian noise, a constant and a step gust (6 channels)."""
    amplitude: tuple[float, ...] = field(ZERO6, doc="sinusoid amplitude A_i", length=6)
    frequency_hz: tuple[float, ...] = field(ZERO6, doc="sinusoid frequency f_i", length=6, min=0.0)
    phase_rad: tuple[float, ...] = field(ZERO6, doc="sinusoid phase", length=6)
    noise_std: tuple[float, ...] = field(ZERO6, doc="Gaussian noise sigma_i, drawn once per "
                                         "noise_hold_s and held", length=6, min=0.0)
    noise_hold_s: float = field(0.02, doc="noise sample-and-hold period", positive=True)
    constant: tuple[float, ...] = field(ZERO6, doc="constant part (e.g. steady wind)", length=6)
    gust: tuple[float, ...] = field(ZERO6, doc="step gust added between gust_start_s and "
                                    "gust_start_s + gust_duration_s", length=6)
    gust_start_s: float = field(0.0, doc="gust start time", min=0.0)
    gust_duration_s: float = field(0.0, doc="gust duration", min=0.0)


@dataclass(frozen=True, kw_only=True)
class ReferenceConfig:
    kind: str = field(doc="reference path", choices=("paper", "hover", "figure8"))
    yaw_deg: float = field(45.0, doc="reference yaw (ENU, from East, counter-clockwise)")
    # paper: x = ax sin(wx t), y = ay cos(wy t), z = vz t
    paper_amp_m: tuple[float, ...] = field((1.0, 1.0), doc="paper path amplitudes ax, ay", length=2)
    paper_omega_rad_s: tuple[float, ...] = field((0.035, 0.045), doc="paper path wx, wy", length=2)
    paper_climb_m_s: float = field(0.2, doc="paper path climb rate vz")
    # hover / figure-eight
    center_m: tuple[float, ...] = field((0.0, 0.0, 1.0), doc="hover point / figure-eight centre",
                                        length=3)
    fig8_radius_m: tuple[float, ...] = field((1.0, 0.5), doc="figure-eight half-widths", length=2,
                                             positive=True)
    fig8_period_s: float = field(12.0, doc="figure-eight period", positive=True)


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    duration_s: float = field(30.0, doc="simulated time", positive=True)
    substeps: int = field(10, doc="RK4 sub-steps per control period", min=1)
    initial_state: tuple[float, ...] = field((0.0,) * 12, doc="initial 12-state (rest at the origin)",
                                             length=12)
    seed: int = field(0, doc="random seed", min=0)


@dataclass(frozen=True, kw_only=True)
class MetricsConfig:
    converge_threshold_m: float = field(0.1, doc="converged once the error stays within this",
                                        positive=True)
    path_resolution_s: float = field(0.005, doc="reference path sampling for the nearest point",
                                     positive=True)
    observer_skip_s: float = field(2.0, doc="observer RMSE ignores the first seconds", min=0.0)


@dataclass(frozen=True, kw_only=True)
class RoamConfig:
    vehicle: VehicleConfig = field(doc="vehicle parameters")
    mpc: MPCConfig = field(doc="MPC")
    observer: ObserverConfig = field(doc="observer gains")
    controllers: ControllersConfig = field(doc="baseline and ROAM")
    disturbance: DisturbanceConfig = field(DisturbanceConfig, doc="external disturbance")
    reference: ReferenceConfig = field(doc="reference path")
    sim: SimConfig = field(SimConfig, doc="in-process simulation")
    metrics: MetricsConfig = field(MetricsConfig, doc="metrics")
    name: str = field("", doc="preset name")
    source: str = field("", doc="the file this was loaded from")

    def __post_init__(self):
        if self.mpc.bounds_within_vehicle:
            self._check_bounds()

    def _check_bounds(self) -> None:
        from .inputs import input_model  # (inputs needs the model, which needs this module)

        input_model(self.mpc).check_bounds(self.vehicle, self.mpc.bounds_on, self.source or None)

    def controller(self, name: str) -> ControllerConfig:
        if name not in ("baseline", "roam"):
            raise ConfigError("controllers", f"unknown controller {name!r} (baseline or roam)")
        return getattr(self.controllers, name)

    def model_hash(self) -> str:
        """Hash of what a warm-start policy depends on: the vehicle and the QP (model, horizons,
        weights, bounds), not the choice or settings of the solver, which leave its answer be."""
        skip = ("backend", "osqp", "daqp", "bounds_within_vehicle")  # the last: a load check
        if self.mpc.input_model == "torque":  # the attitude loop's keys leave this QP be
            skip += ("input_model", "attitude_loop")
        mpc = {k: v for k, v in to_dict(self.mpc).items() if k not in skip}
        if "attitude_loop" in mpc:
            loop = mpc["attitude_loop"]
            # keys that leave the QP be: the rotors' lag compensated as delay, no integrator
            out = ("from_autopilot",)  # a service setting: the gains it takes are in the QP
            out += ("rotor_lag_s", "rotor_model") if loop["rotor_model"] == "delay" else ()
            out += ("rate_i",) if not any(loop["rate_i"]) else ()
            mpc["attitude_loop"] = {k: v for k, v in loop.items() if k not in out}
        blob = json.dumps({"vehicle": to_dict(self.vehicle), "mpc": mpc}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_config(path_or_preset: str | Path, overrides: dict | None = None) -> RoamConfig:
    """Load a preset by name (``paper``, ``tuned``) or a TOML file by path."""
    path = config_path(path_or_preset)
    return load_typed(RoamConfig, path, overrides, defaults={"name": path.stem})
