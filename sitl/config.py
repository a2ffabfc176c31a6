"""Configuration schema of the SITL plant (the ``sitl`` preset, ``roam_mav/presets/sitl.toml``).

Frames: everything in this file is in MAVLink's frames (local NED, body FRD) except the
``disturbance`` section, which reuses the controller's :class:`roam_mav.config.DisturbanceConfig`
(linear channels world ENU in m/s^2, angular channels body FLU in rad/s^2) so that the same
disturbance description means the same thing in the in-process simulation and here; the plant
converts it with :func:`roam_mav.frames.disturbance_enu_flu_to_ned_frd`.

Load with :func:`load_sitl_config`; a file may say ``base = "sitl"`` (a preset name, from any
directory, or a path ending in ``.toml`` relative to the file) and override only some keys.
Unknown keys, wrong types and out-of-range values raise :class:`ConfigError` naming the key.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from roam_mav.config import DisturbanceConfig
from roam_mav.configio import ConfigError, config_path, field, load_typed

ZERO3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class SitlVehicleConfig:
    """The simulated airframe: a 4-rotor X in PX4's motor order (see sitl/plant.py)."""
    mass_kg: float = field(0.65, doc="vehicle mass", positive=True)
    gravity_m_s2: float = field(9.81, doc="gravitational acceleration", positive=True)
    inertia_kg_m2: tuple[float, ...] = field((8e-3, 8e-3, 1.5e-2), doc="principal inertia Ixx, Iyy, "
                                             "Izz (body FRD)", length=3, positive=True)
    drag_n_s_m: tuple[float, ...] = field((0.05, 0.05, 0.05), doc="linear drag k_x, k_y, k_z of "
                                          "Eq. (3), force per airspeed, world axes", length=3, min=0.0)
    thrust_min_n: float = field(0.4, doc="least total thrust of the 4 rotors (idle)", min=0.0)
    thrust_max_n: float = field(12.75, doc="most total thrust of the 4 rotors; the normalized "
                                "thrust 1.0 of SET_ATTITUDE_TARGET", positive=True)
    thrust_curve_factor: float = field(0.0, doc="thrust curve (PX4 THR_MDL_FAC form): total thrust "
                                       "= thrust_max_n (F t^2 + (1 - F) t) of the normalized thrust "
                                       "t; 0 = linear", min=0.0, max=1.0)
    arm_length_m: float = field(0.12, doc="rotor distance from the centre (X: 45 deg to the axes)",
                                positive=True)
    yaw_moment_n_m_per_n: float = field(0.016, doc="rotor drag torque per newton of thrust",
                                        positive=True)
    motor_tau_s: float = field(0.02, doc="first-order lag of each rotor's thrust", positive=True)
    rotor_drag_n_s_m: float = field(0.0, doc="rotor (blade-flapping) drag per rotor, body x/y, "
                                    "force per airspeed per newton of rotor thrust", min=0.0)

    def __post_init__(self):
        if self.thrust_max_n <= self.thrust_min_n:
            raise ConfigError("thrust_max_n", "must exceed thrust_min_n")
        if self.thrust_max_n <= self.mass_kg * self.gravity_m_s2:
            raise ConfigError("thrust_max_n", f"{self.thrust_max_n} N cannot hover {self.mass_kg} kg "
                              f"(needs > {self.mass_kg * self.gravity_m_s2:.2f} N)")

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    def thrust_n(self, t: float) -> float:
        """Total thrust (N) of the normalized thrust t (0..1): the thrust curve."""
        F = self.thrust_curve_factor
        return self.thrust_max_n * (F * t * t + (1.0 - F) * t)

    def thrust_norm(self, thrust_n: float) -> float:
        """The normalized thrust (0..1, clipped) that gives ``thrust_n``: the curve's inverse."""
        y = min(max(thrust_n / self.thrust_max_n, 0.0), 1.0)
        F = self.thrust_curve_factor
        if F < 1e-9:
            return y
        b = 1.0 - F
        return (-b + math.sqrt(b * b + 4.0 * F * y)) / (2.0 * F)

    @property
    def hover_thrust_norm(self) -> float:
        """The normalized SET_ATTITUDE_TARGET thrust that hovers (m g / thrust_max_n when linear)."""
        return self.thrust_norm(self.hover_thrust_n)


@dataclass(frozen=True, kw_only=True)
class WindConfig:
    """Air motion (NED, m/s). Drag acts on the airspeed v - wind."""
    mean_ned_m_s: tuple[float, ...] = field(ZERO3, doc="steady wind, NED", length=3)
    turbulence_std_m_s: tuple[float, ...] = field(ZERO3, doc="std of a first-order (Gauss-Markov) "
                                                  "turbulence per NED axis", length=3, min=0.0)
    turbulence_tau_s: float = field(2.0, doc="correlation time of the turbulence", positive=True)
    gust_ned_m_s: tuple[float, ...] = field(ZERO3, doc="step gust added to the wind", length=3)
    gust_start_s: float = field(0.0, doc="gust start (sim time)", min=0.0)
    gust_duration_s: float = field(0.0, doc="gust duration (0: no gust)", min=0.0)


@dataclass(frozen=True, kw_only=True)
class ThrustScaleConfig:
    """Model mismatch in the rotors, e.g. battery sag: real thrust = scale(t) * commanded."""
    initial: float = field(1.0, doc="thrust scale at t = 0", positive=True)
    rate_per_s: float = field(0.0, doc="linear change of the scale per second (battery sag < 0)")
    minimum: float = field(0.5, doc="the scale never falls below this", positive=True)


@dataclass(frozen=True, kw_only=True)
class SensorNoiseConfig:
    """White noise on the published state (the physics itself is not affected)."""
    position_std_m: float = field(0.0, doc="LOCAL_POSITION_NED / ODOMETRY position", min=0.0)
    velocity_std_m_s: float = field(0.0, doc="velocity", min=0.0)
    attitude_std_rad: float = field(0.0, doc="roll, pitch, yaw", min=0.0)
    rate_std_rad_s: float = field(0.0, doc="body rates", min=0.0)


@dataclass(frozen=True, kw_only=True)
class InnerLoopConfig:
    """PX4-like attitude P -> rate PID -> torque, then mixing (see sitl/control.py)."""
    attitude_p: tuple[float, ...] = field((6.5, 6.5, 2.8), doc="attitude P, rate setpoint per "
                                          "rad of error (PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P)",
                                          length=3, min=0.0)
    rate_max_rad_s: tuple[float, ...] = field((3.8, 3.8, 3.5), doc="rate setpoint limits "
                                              "(PX4 MC_ROLLRATE_MAX 220 deg/s ...)", length=3,
                                              positive=True)
    rate_p: tuple[float, ...] = field((18.0, 18.0, 10.0), doc="rate P: angular acceleration per "
                                      "rad/s of rate error (1/s)", length=3, min=0.0)
    rate_i: tuple[float, ...] = field((10.0, 10.0, 5.0), doc="rate I (1/s^2)", length=3, min=0.0)
    rate_d: tuple[float, ...] = field((0.25, 0.25, 0.0), doc="rate D on the measured rate (1)",
                                      length=3, min=0.0)
    rate_i_limit: tuple[float, ...] = field((3.0, 3.0, 3.0), doc="rate integrator limit, rad/s^2",
                                            length=3, min=0.0)


@dataclass(frozen=True, kw_only=True)
class PositionLoopConfig:
    """The plant's own simple position controller (POSCTL, HOLD, takeoff, LAND, failsafe)."""
    pos_p: tuple[float, ...] = field((1.0, 1.0, 1.2), doc="position P, velocity per m (NED)",
                                     length=3, min=0.0)
    vel_p: tuple[float, ...] = field((2.5, 2.5, 4.0), doc="velocity P, m/s^2 per m/s", length=3,
                                     min=0.0)
    vel_i: tuple[float, ...] = field((0.6, 0.6, 1.5), doc="velocity I, m/s^3 per m/s", length=3,
                                     min=0.0)
    vel_max_xy_m_s: float = field(3.0, doc="horizontal speed limit", positive=True)
    vel_max_up_m_s: float = field(1.5, doc="climb speed limit", positive=True)
    vel_max_down_m_s: float = field(1.0, doc="descent speed limit", positive=True)
    tilt_max_rad: float = field(0.6, doc="tilt limit of the position loop", positive=True, max=1.5)
    land_speed_m_s: float = field(0.7, doc="descent speed in LAND (PX4 MPC_LAND_SPEED)",
                                  positive=True)


@dataclass(frozen=True, kw_only=True)
class AutopilotConfig:
    """Autopilot behaviour and parameters (PX4 names in parentheses; the ArduPilot face's
    names: sitl/params.py)."""
    kind: str = field("px4", doc="the autopilot the SITL speaks as: px4 (OFFBOARD, PX4's modes "
                      "and parameters) or ardupilot (ArduPilot Copter: GUIDED_NOGPS, its modes, "
                      "GUID_OPTIONS, GUID_TIMEOUT; sitl/arducopter.py)", choices=("px4", "ardupilot"))
    guid_options: int = field(0, doc="ArduPilot GUID_OPTIONS: bit 3 (8) set, "
                              "SET_ATTITUDE_TARGET.thrust is thrust, clear a climb rate", min=0,
                              max=2 ** 31 - 1)
    guided_timeout_s: float = field(3.0, doc="ArduPilot GUID_TIMEOUT: without an attitude "
                                    "target this long, GUIDED_NOGPS levels and holds altitude",
                                    positive=True, max=60.0)
    system_id: int = field(1, doc="MAVLink system id of the vehicle", min=1, max=255)
    component_id: int = field(1, doc="MAVLink component id of the autopilot", min=1, max=255)
    offboard_loss_timeout_s: float = field(1.0, doc="setpoint-stream loss before the failsafe "
                                           "(COM_OF_LOSS_T)", positive=True)
    offboard_loss_action: str = field("hold", doc="failsafe after offboard loss (COM_OBL_RC_ACT: "
                                      "5 Hold or 4 Land)", choices=("hold", "land"))
    offboard_min_rate_hz: float = field(2.0, doc="a setpoint stream counts only above this rate",
                                        positive=True)
    offboard_min_stream_s: float = field(1.0, doc="OFFBOARD is granted after more than this long "
                                         "of a stream", min=0.0)
    takeoff_alt_m: float = field(2.5, doc="takeoff height above home (MIS_TAKEOFF_ALT)",
                                 positive=True)
    auto_disarm_s: float = field(2.0, doc="disarm after this long landed (COM_DISARM_LAND)",
                                 min=0.0)
    disarm_preflight_s: float = field(10.0, doc="disarm when armed this long without taking off "
                                      "(COM_DISARM_PRFLT; 0 = never)", min=0.0)
    home_lat_deg: float = field(47.397742, doc="latitude of the local NED origin, where the "
                                "vehicle boots (home; GPS_GLOBAL_ORIGIN, HOME_POSITION, "
                                "GLOBAL_POSITION_INT, GPS_RAW_INT, global mission items)",
                                min=-90.0, max=90.0)
    home_lon_deg: float = field(8.545594, doc="home longitude", min=-180.0, max=180.0)
    home_alt_m: float = field(488.0, doc="home altitude AMSL", min=-1000.0, max=10000.0)
    battery_cells: int = field(3, doc="battery cells (SYS_STATUS voltage)", min=1, max=14)


@dataclass(frozen=True, kw_only=True)
class TelemetryConfig:
    """Default stream rates in Hz of sim time (0 = off). SET_MESSAGE_INTERVAL changes them."""
    heartbeat_hz: float = field(1.0, doc="HEARTBEAT", min=0.0)
    sys_status_hz: float = field(5.0, doc="SYS_STATUS", min=0.0)
    extended_sys_state_hz: float = field(5.0, doc="EXTENDED_SYS_STATE", min=0.0)
    attitude_hz: float = field(50.0, doc="ATTITUDE", min=0.0)
    attitude_quaternion_hz: float = field(10.0, doc="ATTITUDE_QUATERNION", min=0.0)
    local_position_ned_hz: float = field(50.0, doc="LOCAL_POSITION_NED", min=0.0)
    global_position_int_hz: float = field(5.0, doc="GLOBAL_POSITION_INT", min=0.0)
    odometry_hz: float = field(0.0, doc="ODOMETRY", min=0.0)
    odometry_velocity_frame: str = field("ned", doc="ODOMETRY velocity: local NED with child_frame_id "
                                         "LOCAL_NED (PX4 v1.14+) or body FRD with child_frame_id "
                                         "BODY_FRD (older PX4)", choices=("ned", "body_frd"))
    attitude_target_hz: float = field(10.0, doc="ATTITUDE_TARGET", min=0.0)
    home_position_hz: float = field(0.5, doc="HOME_POSITION", min=0.0)
    gps_global_origin_hz: float = field(0.5, doc="GPS_GLOBAL_ORIGIN (the EKF origin)", min=0.0)
    gps_raw_int_hz: float = field(5.0, doc="GPS_RAW_INT (a 3D fix)", min=0.0)
    vfr_hud_hz: float = field(4.0, doc="VFR_HUD", min=0.0)
    ground_truth_hz: float = field(50.0, doc="DEBUG_VECT DTRU_LIN / DTRU_ANG (simulation only)",
                                   min=0.0)


@dataclass(frozen=True, kw_only=True)
class LinkFaultConfig:
    """Faults on every link (or only on the links listed in ``links``), in both directions, from
    sim time ``start_s`` on, decided per packet by a seeded generator (one per link)."""
    loss: float = field(0.0, doc="probability that a packet is dropped", min=0.0, max=1.0)
    duplicate: float = field(0.0, doc="probability that a packet is sent twice", min=0.0, max=1.0)
    reorder: float = field(0.0, doc="probability that a packet is held back behind the next one",
                           min=0.0, max=1.0)
    delay_s: float = field(0.0, doc="constant extra latency (sim time)", min=0.0, max=10.0)
    jitter_s: float = field(0.0, doc="uniform extra latency 0..jitter_s", min=0.0, max=10.0)
    links: tuple[int, ...] = field((), doc="indices of the links the faults act on (0-based, in "
                                   "the order of ``links`` or --link); empty = every link", min=0)
    start_s: float = field(0.0, doc="sim time from which the faults act (0 = from the start)",
                           min=0.0)

    def applies_to(self, index: int) -> bool:
        return not self.links or index in self.links


def check_fault_links(faults: LinkFaultConfig, n_links: int) -> None:
    """``faults.link.links`` must name links that exist (ConfigError naming the key)."""
    bad = [i for i in faults.links if i >= n_links]
    if bad:
        raise ConfigError("faults.link.links", f"link index {bad[0]} does not exist: "
                          f"{n_links} link(s) configured (indices 0..{n_links - 1})")


@dataclass(frozen=True, kw_only=True)
class FaultConfig:
    link: LinkFaultConfig = field(LinkFaultConfig, doc="link faults")
    telemetry_dropout_start_s: tuple[float, ...] = field((), doc="telemetry dropout windows: starts "
                                                         "(sim time); no telemetry but HEARTBEAT",
                                                         min=0.0)
    telemetry_dropout_duration_s: tuple[float, ...] = field((), doc="telemetry dropout windows: "
                                                            "durations", min=0.0)
    motor_failure_index: int = field(0, doc="rotor that fails (1..4, PX4 order; 0 = none)",
                                     min=0, max=4)
    motor_failure_time_s: float = field(0.0, doc="sim time of the motor failure", min=0.0)
    motor_failure_efficiency: float = field(0.0, doc="thrust fraction left on the failed rotor "
                                            "(0 = dead, 0.5 = saturating at half)", min=0.0, max=1.0)
    offboard_entry_velocity_ned_m_s: tuple[float, ...] = field(
        (0.0, 0.0, 0.0), doc="the vehicle's velocity (NED, m/s) is set to this when it first "
        "enters OFFBOARD and held there until the companion's first control setpoint (a thrust "
        "unlike its neutral stream's): the test of a "
        "pilot engaging while the vehicle moves (0: off)", length=3)

    def __post_init__(self):
        if len(self.telemetry_dropout_start_s) != len(self.telemetry_dropout_duration_s):
            raise ConfigError("telemetry_dropout_duration_s",
                              f"needs one duration per start ({len(self.telemetry_dropout_start_s)}"
                              f" starts, {len(self.telemetry_dropout_duration_s)} durations)")


@dataclass(frozen=True, kw_only=True)
class TimingConfig:
    physics_rate_hz: float = field(250.0, doc="integration rate (RK4) and inner-loop rate",
                                   min=250.0, max=10000.0)
    lockstep_period_s: float = field(0.02, doc="lockstep: sim time advanced per fresh setpoint",
                                     positive=True, max=1.0)
    lockstep_timeout_s: float = field(0.05, doc="lockstep: wall time without a setpoint after which "
                                      "the plant advances one period anyway", positive=True)

    def __post_init__(self):
        n = self.lockstep_period_s * self.physics_rate_hz
        if abs(n - round(n)) > 1e-6:
            raise ConfigError("lockstep_period_s", f"{self.lockstep_period_s} s must be a whole "
                              f"number of physics steps (1/{self.physics_rate_hz} s)")


@dataclass(frozen=True, kw_only=True)
class SigningConfig:
    """MAVLink 2 signing on every link (roam_mav.mavsign, the service's implementation)."""
    key_file: str = field("", doc="32-byte key (raw, or 64 hex digits), mode 0600; relative to "
                          "this file")
    passphrase: str = field("", doc="or a passphrase, key = SHA-256(passphrase) as MAVProxy")
    require_signed: bool = field(False, doc="drop unsigned incoming frames (counted); frames with "
                                 "a wrong signature or an old timestamp are always dropped")
    link_id: int = field(0, doc="signing link id of the first link; link i signs as link_id + i",
                         min=0, max=255)

    def __post_init__(self):
        if self.key_file and self.passphrase:
            raise ConfigError("passphrase", "give key_file or passphrase, not both")
        if self.require_signed and not (self.key_file or self.passphrase):
            raise ConfigError("require_signed", "needs a key_file or passphrase")


@dataclass(frozen=True, kw_only=True)
class SitlConfig:
    vehicle: SitlVehicleConfig = field(SitlVehicleConfig, doc="airframe")
    disturbance: DisturbanceConfig = field(DisturbanceConfig, doc="external disturbance "
                                           "(linear ENU m/s^2, angular FLU rad/s^2)")
    wind: WindConfig = field(WindConfig, doc="wind")
    thrust_scale: ThrustScaleConfig = field(ThrustScaleConfig, doc="thrust-scale mismatch")
    sensors: SensorNoiseConfig = field(SensorNoiseConfig, doc="sensor noise")
    inner_loop: InnerLoopConfig = field(InnerLoopConfig, doc="attitude and rate control")
    position_loop: PositionLoopConfig = field(PositionLoopConfig, doc="position control")
    autopilot: AutopilotConfig = field(AutopilotConfig, doc="autopilot behaviour")
    telemetry: TelemetryConfig = field(TelemetryConfig, doc="stream rates")
    faults: FaultConfig = field(FaultConfig, doc="fault injection")
    timing: TimingConfig = field(TimingConfig, doc="time stepping")
    signing: SigningConfig = field(SigningConfig, doc="MAVLink 2 signing (off without a key)")
    links: tuple[str, ...] = field(("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550"),
                                   doc="pymavlink connection strings (companion, ground station)")
    seed: int = field(0, doc="seed of disturbance noise, turbulence, sensor noise and link faults",
                      min=0)
    source: str = field("", doc="the file this was loaded from")

    def __post_init__(self):
        check_fault_links(self.faults.link, len(self.links))


def load_sitl_config(path: str | os.PathLike | None = None, overrides: dict | None = None) -> SitlConfig:
    """Load ``path``, a file or a preset name (default: the ``sitl`` preset, package data)."""
    return load_typed(SitlConfig, config_path("sitl" if path is None else path), overrides)
