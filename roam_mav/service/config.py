"""The companion service's own settings (the ``service`` preset, ``roam_mav/presets/service.toml``).

The controller itself (vehicle, MPC, observer, warm start) stays in its preset
(``controller_preset``, ``attitude`` by default, ``roam_mav/presets/attitude.toml``: the tuned
controller with its MPC's inputs an attitude + thrust setpoint); this file says how the
service talks to the autopilot, when it engages, what it flies, its limits and failsafes,
signing and logging. Load with :func:`load_service_config`; a file may say
``base = "service"`` (a preset name, from any directory, or a ``.toml`` path relative to it) and
override only some keys. Unknown keys are an error naming the key and the file.

Frames: MAVLink's (local NED, body FRD) for everything that goes on the link; waypoint files
name their frame.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from ..configio import ConfigError, config_path, field, load_typed


@dataclass(frozen=True, kw_only=True)
class LinkConfig:
    connect: str = field("udpin:127.0.0.1:14540", doc="pymavlink connection string (udpin:, udpout:, "
                         "tcp:, tcpin:, serial device[,baud]); PX4's onboard link sends to 14540")
    baud: int = field(921600, doc="serial baud rate (serial devices only)", positive=True)
    system_id: int = field(1, doc="our MAVLink system id: the vehicle's", min=1, max=255)
    component_id: int = field(191, doc="our component id (MAV_COMP_ID_ONBOARD_COMPUTER)", min=1,
                              max=255)
    autopilot_system: int = field(1, doc="the autopilot's system id; state and ACKs only from it",
                                  min=1, max=255)
    autopilot_component: int = field(1, doc="the autopilot's component id", min=1, max=255)
    heartbeat_timeout_s: float = field(3.0, doc="autopilot counts as lost after this long without "
                                       "its HEARTBEAT", positive=True)
    command_timeout_s: float = field(1.0, doc="COMMAND_LONG resent when no COMMAND_ACK within this",
                                     positive=True)
    command_retries: int = field(6, doc="COMMAND_LONG attempts before giving up (at 40 % loss "
                                 "each way 7 % of commands still fail after 6, 26 % after 3)", min=1)
    peer: str = field("", doc="UDP: the autopilot's address HOST:PORT; only datagrams from it "
                      "count and everything goes to it ('': the udpout address, or with udpin "
                      "the source of the first valid HEARTBEAT of autopilot_system/"
                      "autopilot_component, signed when require_signed; it moves only on such a "
                      "heartbeat from a new address after heartbeat_timeout_s of silence)")

    def __post_init__(self):
        if self.peer:
            host, sep, port = self.peer.rpartition(":")
            if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
                raise ConfigError("peer", f"{self.peer!r}: expected HOST:PORT")


@dataclass(frozen=True, kw_only=True)
class AutopilotConfig:
    kind: str = field("px4", doc="offboard semantics: px4 (OFFBOARD) or ardupilot (GUIDED_NOGPS, "
                      "GUID_OPTIONS bit 3 'thrust as thrust' required)", choices=("px4", "ardupilot"))
    read_gains: bool = field(True, doc="read the autopilot's attitude and rate-loop gains and "
                             "hover thrust at start (parameter protocol), log them and compare "
                             "them with the controller's model (roam_mav/service/gains.py)")
    gain_tolerance: float = field(0.2, doc="a model value further than this fraction from the "
                                  "autopilot's is reported (STATUSTEXT and log line)",
                                  positive=True, max=10.0)
    params_timeout_s: float = field(5.0, doc="the gains not all answered this long after they "
                                    "were asked for are reported as missing", positive=True)


@dataclass(frozen=True, kw_only=True)
class StateConfig:
    source: str = field("redundant", doc="state messages: local_position_ned+attitude, odometry, "
                        "or redundant (both streams: a state is whichever complete one comes "
                        "first for a period, so a lost message costs that period only when "
                        "its twin is lost too)",
                        choices=("redundant", "local_position_ned+attitude", "odometry"))
    rate_hz: float = field(0.0, doc="SET_MESSAGE_INTERVAL rate of the state messages (0: the "
                           "control rate 1 / mpc.ts_s)", min=0.0)
    stale_periods: float = field(10.0, doc="no fresh state for this many control periods (wall "
                                 "time since one was received) is stale: stop streaming. Until "
                                 "then each period without a state is flown on the plan (coasted). "
                                 "5 periods failed 40 % loss flights (a stale failsafe every few "
                                 "seconds); 10 leave them flying", positive=True)
    max_skew_s: float = field(0.009, doc="LOCAL_POSITION_NED and ATTITUDE are one state only if "
                              "their time_boot_ms differ by at most this; must be under half a "
                              "control period, so that a pair never spans two periods",
                              positive=True)
    backwards_tolerance_s: float = field(0.5, doc="time_boot_ms back by more than this is another "
                                         "timeline (an autopilot reboot, once `evidence` states "
                                         "confirm it); smaller steps back are reordered packets "
                                         "(dropped)", positive=True)
    max_forward_s: float = field(0.3, doc="time_boot_ms ahead of the last state by more than this "
                                 "is another timeline too (adopted once `evidence` states confirm "
                                 "it while the current one is silent): one odd frame never locks "
                                 "out the stream", positive=True)
    evidence: int = field(3, doc="complete states in a row that confirm a new timeline, or re-seed "
                          "the innovation gate after `reseed_s` without a state", min=1)
    max_position_m: float = field(10000.0, doc="plausibility bound on each local position axis",
                                  positive=True)
    max_speed_m_s: float = field(50.0, doc="plausibility bound on the speed", positive=True)
    max_rate_rad_s: float = field(35.0, doc="plausibility bound on each body rate (a 2000 deg/s "
                                  "gyro's range)", positive=True)
    gate_accel_m_s2: float = field(40.0, doc="innovation gate: the largest acceleration the vehicle "
                                   "can have between two states", positive=True)
    gate_pos_margin_m: float = field(0.5, doc="innovation gate: position noise allowance",
                                     positive=True)
    gate_vel_margin_m_s: float = field(1.0, doc="innovation gate: velocity noise allowance",
                                       positive=True)
    reseed_s: float = field(1.0, doc="without an accepted state for this long the gate re-seeds "
                            "(see evidence)", positive=True)


@dataclass(frozen=True, kw_only=True)
class SetpointConfig:
    # the torque bridge's keys (a torque preset flown through the autopilot's attitude loop by
    # its own predicted attitude): gone with it (issue 11), each named when a config still has it
    REMOVED: ClassVar[dict[str, str]] = {
        k: "the torque bridge is gone: the service flies an attitude-input controller preset "
           "(mpc.input_model = \"attitude\", e.g. controller_preset = \"attitude\"), which "
           "steps from the measured attitude and sends attitude + rates + thrust; delete the key"
        for k in ("mode", "attitude_state", "resync_rad", "lead_steps")}
    send_rates: bool = field(True, doc="send the predicted body rates too (type_mask 0); false "
                             "sets the ignore-rate bits 1|2|4, as always to ArduPilot (it adds "
                             "them as feed-forward, which the model does not have)")
    thrust_model: str = field("linear", doc="normalized thrust from newtons: linear = T / "
                              "thrust_max_n (PX4 SITL, ArduPilot with MOT_THST_EXPO linearised); "
                              "hover = hover_throttle * T / (m g)", choices=("linear", "hover"))
    thrust_max_n: float = field(0.0, doc="linear model: the total thrust at normalized 1.0 (0: the "
                                "controller preset's vehicle.thrust_max_n)", min=0.0)
    hover_throttle: float = field(0.5, doc="hover model: the normalized thrust that hovers "
                                  "(MPC_THR_HOVER / MOT_THST_HOVER)", positive=True, max=1.0)
    thrust_min: float = field(0.05, doc="normalized thrust clamp, low", min=0.0, max=1.0)
    thrust_max: float = field(0.95, doc="normalized thrust clamp, high", min=0.0, max=1.0)
    tilt_max_deg: float = field(35.0, doc="tilt clamp of the attitude setpoint", positive=True,
                                max=89.0)
    rate_max_rad_s: tuple[float, ...] = field((3.0, 3.0, 1.5), doc="body rate clamp roll, pitch, "
                                              "yaw", length=3, positive=True)
    deadline_s: float = field(0.012, doc="state-received to setpoint-ready budget, given to the "
                              "step: the QP gets what is left of it (less 0.5 ms), and a QP that "
                              "runs out gives the MPC's explicit fallback (the previous plan "
                              "shifted), counted", positive=True)

    def __post_init__(self):
        if self.thrust_min >= self.thrust_max:
            raise ConfigError("thrust_min", "must be below thrust_max")


@dataclass(frozen=True, kw_only=True)
class EngageConfig:
    auto_engage: bool = field(False, doc="true: stream, then ask for OFFBOARD / GUIDED_NOGPS "
                              "ourselves; false: wait for the pilot to switch")
    arm: bool = field(False, doc="with auto_engage: arm the vehicle if it is disarmed")
    prime_s: float = field(1.2, doc="setpoint stream (vehicle time) before asking for the mode (PX4 "
                           "needs > 1 s; not waited on ArduPilot, which needs none)",
                           min=0.0)
    min_altitude_m: float = field(1.0, doc="auto_engage only above this height over the local "
                                  "origin (0: anywhere, also on the ground)", min=0.0)
    max_speed_m_s: float = field(0.5, doc="auto_engage only below this speed (after the takeoff, "
                                 "not during it)", positive=True)
    override_holdoff_s: float = field(2.0, doc="after the pilot switches away: silence before "
                                      "the ready stream resumes (no auto re-engage until the "
                                      "pilot engages again)", min=0.0)
    mode_request_interval_s: float = field(1.0, doc="mode request repeated this often while "
                                           "not granted", positive=True)
    max_consecutive_errors: int = field(3, doc="control-step exceptions or non-finite setpoints "
                                        "in a row before disengaging", min=1)
    after_outage: str = field("continue", doc="re-engaged after a failsafe or an override within "
                              "the same flight: continue (the mission where it stopped, at its "
                              "anchor) or restart (from its start, anchored where the vehicle is)",
                              choices=("continue", "restart"))
    reengage_holdoff_s: float = field(2.0, doc="with auto_engage: after a failsafe, no automatic "
                                      "re-engage for this long", min=0.0)
    on_stale: str = field("hold", doc="when our state goes stale while engaged, besides stopping "
                          "the stream: hold (ask for the autopilot's own position hold, PX4 "
                          "AUTO.LOITER / ArduPilot BRAKE, so it brakes at once instead of flying our "
                          "last setpoint until its stream-loss timeout) or silent (only stop)",
                          choices=("hold", "silent"))


@dataclass(frozen=True, kw_only=True)
class DelayConfig:
    mode: str = field("measured", doc="loop delay compensated: measured (from the autopilot's "
                      "ATTITUDE_TARGET echoes, fixed_s until measured) or fixed (fixed_s)",
                      choices=("measured", "fixed"))
    fixed_s: float = field(0.0, doc="loop delay to compensate when not measured (s, state "
                          "sample to setpoint in effect, beyond the one period the model has)",
                          min=0.0, max=1.0)
    max_s: float = field(0.3, doc="a measured loop delay above this is a failsafe (setpoints "
                         "stop)", positive=True)
    window_s: float = field(2.0, doc="the loop delay is the smallest echo sample in this much "
                            "autopilot time", positive=True)
    echo_hz: float = field(10.0, doc="ATTITUDE_TARGET rate asked for (0: do not ask)", min=0.0)
    timesync_hz: float = field(2.0, doc="TIMESYNC requests a second, from the start: the link's "
                               "round trip, compensated until the first echo of an engagement "
                               "(0: none, fixed_s until then)", min=0.0)


@dataclass(frozen=True, kw_only=True)
class HoverThrustConfig:
    """The online hover-thrust estimate (``roam_mav.service.hover``): a one-state Kalman filter
    on the vertical acceleration against the thrust commanded, used in the thrust map."""
    enabled: bool = field(False, doc="estimate the hover thrust in flight and use it in the "
                          "newton-to-normalized thrust map (false: the configured map only)")
    initial: float = field(0.0, doc="the estimate's start, normalized thrust (0: the configured "
                           "hover thrust, vehicle.hover_thrust_n through setpoint.thrust_model)",
                           min=0.0, max=1.0)
    initial_std: float = field(0.1, doc="its standard deviation at the start (normalized); also "
                               "what the filter opens up to after recover_s of rejections",
                               positive=True, max=1.0)
    process_noise: float = field(0.005, doc="random walk of the hover thrust, normalized per "
                                 "sqrt(s) (battery sag; larger follows faster, wobbles more)",
                                 positive=True, max=1.0)
    accel_noise_m_s2: float = field(1.0, doc="standard deviation of one window's vertical "
                                    "acceleration about the model (sensor noise, the unmodelled "
                                    "disturbance)", positive=True)
    gate_sigma: float = field(3.0, doc="innovation gate: a window further than this many "
                              "standard deviations from the model is not fused", positive=True)
    recover_s: float = field(1.0, doc="rejected by the gate for this long in a row, the filter "
                             "opens up again (its variance back to initial_std^2)", positive=True)
    window_s: float = field(0.1, doc="the acceleration is the velocity change over this much "
                            "vehicle time (time_boot_ms), the thrust its mean over it",
                            positive=True, max=2.0)
    max_gap_s: float = field(0.1, doc="states further apart than this (vehicle time) restart "
                             "the window: nothing is fused across a gap", positive=True)
    max_accel_m_s2: float = field(20.0, doc="a window's vertical acceleration over this is absurd "
                                  "and dropped", positive=True)
    max_deviation: float = field(0.5, doc="the estimate is plausible within this fraction of the "
                                 "configured hover thrust; outside, the configured one is used "
                                 "and a STATUSTEXT says so", positive=True, max=0.95)


@dataclass(frozen=True, kw_only=True)
class IdentifyConfig:
    """``mission.kind = "identify"``: hold the engage point and, once settled, add small
    doublets to the roll, pitch and yaw-rate setpoints and thrust steps to the thrust
    (``roam_mav.service.manoeuvre``), for ``roam-mav identify``. Refused (hold only) unless
    the vehicle starts inside the margins; aborted back to the hold when it leaves them."""
    settle_s: float = field(3.0, doc="hold before the first doublet (the move onto the hold "
                            "point and its yaw)", min=0.0)
    tilt_deg: float = field(8.0, doc="roll and pitch doublet amplitude added to the setpoint",
                            positive=True, max=20.0)
    yaw_rate_deg_s: float = field(20.0, doc="yaw-rate doublet amplitude added to the yaw-rate "
                                  "setpoint (the yaw setpoint leads the yaw by it / MC_YAW_P); "
                                  "more saturates the yaw torque of a small quad", positive=True,
                                  max=90.0)
    thrust_fraction: float = field(0.12, doc="thrust step amplitude, a fraction of the hover "
                                   "thrust", positive=True, max=0.3)
    doublet_s: tuple[float, ...] = field((0.4, 0.25), doc="half-widths of the roll and pitch "
                                         "doublets, one doublet per entry and axis", positive=True,
                                         max=2.0)
    yaw_doublet_s: tuple[float, ...] = field((0.6,), doc="half-widths of the yaw-rate doublets",
                                             positive=True, max=2.0)
    thrust_doublet_s: tuple[float, ...] = field((0.5, 0.3), doc="half-widths of the thrust "
                                                "doublets (up, then down)", positive=True, max=2.0)
    gap_s: float = field(1.5, doc="hold between two doublets", positive=True)
    min_altitude_m: float = field(1.5, doc="aborted below this height over the local origin",
                                  positive=True)
    altitude_margin_m: float = field(0.5, doc="refused unless the vehicle is at least this "
                                     "much above min_altitude_m when it would start", min=0.0)
    max_tilt_deg: float = field(25.0, doc="aborted when the measured tilt exceeds this; refused "
                                "unless the tilt is under max_tilt_deg - tilt_deg at the start",
                                positive=True, max=60.0)
    max_offset_m: float = field(1.5, doc="aborted when the vehicle is this far from the hold "
                                "point", positive=True)

    def __post_init__(self):
        if self.tilt_deg >= self.max_tilt_deg:
            raise ConfigError("tilt_deg", f"{self.tilt_deg:g} deg leaves no margin under "
                              f"max_tilt_deg {self.max_tilt_deg:g} deg")


@dataclass(frozen=True, kw_only=True)
class MissionAutopilotConfig:
    """``mission.kind = "autopilot"``: the autopilot's mission, read over the mission protocol
    and flown through the reference governor (roam_mav/service/mission_client.py)."""
    acceptance_radius_m: float = field(0.5, doc="a waypoint whose param2 (acceptance radius) is 0 "
                                       "or NaN is reached within this distance (m, 3D)",
                                       positive=True)
    yaw_tolerance_deg: float = field(12.0, doc="a waypoint that gives a yaw (param4) is reached "
                                     "only with the yaw within this (PX4 MIS_YAW_ERR)",
                                     positive=True, max=180.0)
    list_timeout_s: float = field(1.5, doc="MISSION_REQUEST_LIST asked again when no MISSION_COUNT "
                                  "came within this (wall time; the protocol's 1500 ms)",
                                  positive=True)
    item_timeout_s: float = field(0.25, doc="an item asked again when it has not come within "
                                  "this (the protocol's 250 ms)", positive=True)
    retries: int = field(5, doc="requests repeated this often before the read has failed",
                         min=0, max=50)
    origin_timeout_s: float = field(3.0, doc="global items wait this long after the read for "
                                    "GPS_GLOBAL_ORIGIN / HOME_POSITION (asked for at the start)",
                                    positive=True)
    reload_s: float = field(5.0, doc="while not engaged the mission is read again this often "
                            "(wall s), so that a mission uploaded or changed later is the one "
                            "flown (0: read once)", min=0.0)


@dataclass(frozen=True, kw_only=True)
class MissionConfig:
    kind: str = field("preset", doc="reference: preset (the controller preset's [reference]), "
                      "paper, hover, figure8, waypoints, identify (hold with an excitation "
                      "manoeuvre: [mission.identify]), all anchored at the engage position; or "
                      "autopilot (the autopilot's own mission, its NAV_WAYPOINTs in its local "
                      "frame: [mission.autopilot])",
                      choices=("preset", "paper", "hover", "figure8", "waypoints", "identify",
                               "autopilot"))
    identify: IdentifyConfig = field(IdentifyConfig, doc="kind = identify: the excitation "
                                     "manoeuvre and its margins")
    autopilot: MissionAutopilotConfig = field(MissionAutopilotConfig, doc="kind = autopilot: "
                                              "reading and flying the autopilot's mission")
    waypoint_file: str = field("", doc="waypoints: TOML file (frame, speed_m_s, points), relative "
                               "to this config file")
    duration_s: float = field(0.0, doc="after this long engaged, hold the reference's end point "
                              "(0: no limit)", min=0.0)


@dataclass(frozen=True, kw_only=True)
class ReferenceConfig:
    """What the MPC is asked to track at run time (roam_mav/service/targets.py): the mission or
    a stream of SET_POSITION_TARGET_LOCAL_NED, through the reference governor
    (roam_mav/reference/governor.py) and the geofence (roam_mav/reference/fence.py)."""
    input: str = field("mission", doc="the source: mission (the [mission] path, anchored at the "
                       "engagement; streamed targets are counted and ignored) or stream "
                       "(SET_POSITION_TARGET_LOCAL_NED addressed to our system and component; "
                       "before the first target and after a timeout: hold) or trajectory "
                       "(trajectory_file and/or TRAJECTORY_REPRESENTATION_WAYPOINTS from "
                       "reference.sources, queued, interpolated and spliced: "
                       "roam_mav/reference/trajectory.py; after its last point: hold it)",
                       choices=("mission", "stream", "trajectory"))
    trajectory_file: str = field("", doc="input = trajectory: a CSV file (header t,x,y,z[,vx,vy,vz"
                                 "[,ax,ay,az]][,yaw[,yaw_rate]]; s from the engagement, NED m, "
                                 "m/s, m/s^2, rad, rad/s), relative to this config file; queued "
                                 "at each engagement (in mission time), messages splice into it")
    trajectory_origin: str = field("engage", doc="the file's positions: from the engage position "
                                   "(engage) or the local NED origin (absolute)",
                                   choices=("engage", "absolute"))
    trajectory_dt_s: float = field(0.2, doc="TRAJECTORY_REPRESENTATION_WAYPOINTS carries no time "
                                   "per point: point i is at time_usec (vehicle boot time) + i x "
                                   "this (s; the sender uses the same)", positive=True, max=10.0)
    governor: bool = field(True, doc="shape every source with the reference governor (false: the "
                           "source as it is, from wherever the vehicle is: the behaviour before "
                           "issue 13)")
    speed_max_m_s: float = field(2.0, doc="governor: speed limit (m/s); also the clamp of a "
                                 "target's velocity feed-forward", positive=True)
    accel_max_m_s2: float = field(1.5, doc="governor: acceleration limit (m/s^2; the attitude "
                                  "preset's 0.43 rad tilt per axis gives 4.5, but the linear "
                                  "model loses the thrust's cos(tilt): braking from 2 m/s at 2.5 "
                                  "kept the observer's error over 0.5 m/s^2 for 1.1-1.2 s, at 1.5 "
                                  "for 0.0-0.3 s)", positive=True)
    jerk_max_m_s3: float = field(5.0, doc="governor: jerk limit (m/s^3; on a 5 m step in the "
                                 "SITL, 8 held the MPC at its tilt bound for 0.2 s, 5 for 0.12 s, "
                                 "3 for 0.06 s)", positive=True)
    yaw_rate_max_rad_s: float = field(0.4, doc="governor: yaw rate limit (rad/s; the attitude "
                                      "preset's yaw-rate input is within 0.5)", positive=True)
    bandwidth_rad_s: float = field(3.0, doc="governor: the triple pole of its linear region (rad/s): "
                                   "position gain w/3, velocity w, acceleration 3w (above 3 small "
                                   "steps overshoot: 4 % at 4)", positive=True, max=3.0)
    jump_m: float = field(1.0, doc="a target further than this from where the previous one "
                          "predicted is a jump: the governor restarts from the measured state",
                          positive=True)
    timeout_s: float = field(1.0, doc="stream: no valid target for this long (vehicle time) is a "
                             "loss: a smooth stop and hold at the last target, with a STATUSTEXT "
                             "(must exceed 0.5: a 2 Hz stream)", min=0.55, max=10.0)
    sources: tuple[str, ...] = field(("255", "own"), doc="who may send targets: system ids "
                                     "('SYS', any component, or 'SYS/COMP'); 'own' is link.system_id "
                                     "(the companion's system; the autopilot's component excluded). "
                                     "Others are counted and ignored")
    echo_hz: float = field(10.0, doc="POSITION_TARGET_LOCAL_NED with the active target (vehicle "
                           "time, engaged; 0: off)", min=0.0, max=50.0)
    fence: str = field("none", doc="geofence on every reference: none, box (north_m, east_m, "
                       "down_m) or cylinder (radius_m about the origin, down_m)",
                       choices=("none", "box", "cylinder"))
    fence_origin: str = field("engage", doc="the fence's origin: engage (the engage position) or "
                              "absolute (the local NED origin)", choices=("engage", "absolute"))
    fence_north_m: tuple[float, ...] = field((-20.0, 20.0), doc="box: north range (m, NED, from "
                                             "the origin)", length=2)
    fence_east_m: tuple[float, ...] = field((-20.0, 20.0), doc="box: east range (m)", length=2)
    fence_down_m: tuple[float, ...] = field((-10.0, 10.0), doc="box and cylinder: down range (m; "
                                            "negative is up)", length=2)
    fence_radius_m: float = field(20.0, doc="cylinder: horizontal radius (m)", positive=True)
    statustext_every_s: float = field(2.0, doc="one STATUSTEXT per kind of refused or clamped "
                                      "target at most this often (vehicle time)", positive=True)

    def __post_init__(self):
        if self.jerk_max_m_s3 < 2.0 * self.accel_max_m_s2:
            raise ConfigError("jerk_max_m_s3", f"must be at least 2 x accel_max_m_s2 "
                              f"({2.0 * self.accel_max_m_s2:g}): with less the governor's braking "
                              f"overshoots (13 % of a 2 m step at 1.2 x), got {self.jerk_max_m_s3}")
        for key in ("fence_north_m", "fence_east_m", "fence_down_m"):
            lo, hi = getattr(self, key)
            if not lo < hi:
                raise ConfigError(key, f"[min, max] with min < max, got {[lo, hi]}")
        if self.trajectory_file and self.input != "trajectory":
            raise ConfigError("trajectory_file", f"needs input = \"trajectory\" (input is "
                              f"{self.input!r})")
        for i, s in enumerate(self.sources):
            if parse_source(s) is None:
                raise ConfigError(f"sources[{i}]", f"'SYS', 'SYS/COMP' (1..255) or 'own', got {s!r}")


def parse_source(s: str):
    """'255' -> (255, None), '1/192' -> (1, 192), 'own' -> ('own', None); None if malformed."""
    if s == "own":
        return ("own", None)
    sys_s, sep, comp_s = s.partition("/")
    try:
        sysid = int(sys_s)
        comp = int(comp_s) if sep else None
    except ValueError:
        return None
    if not 1 <= sysid <= 255 or (comp is not None and not 1 <= comp <= 255):
        return None
    return (sysid, comp)


@dataclass(frozen=True, kw_only=True)
class SigningConfig:
    key_file: str = field("", doc="32-byte key (raw, or 64 hex digits); must not be readable by "
                          "group or others")
    passphrase: str = field("", doc="or a passphrase, key = SHA-256(passphrase) as MAVProxy")
    require_signed: bool = field(False, doc="drop unsigned incoming messages (counted)")
    link_id: int = field(0, doc="signing link id of our outgoing messages", min=0, max=255)
    timestamp_file: str = field("", doc="where the last accepted signing timestamp of each stream "
                                "and our outgoing one persist across restarts (JSON, replaced "
                                "atomically about once a second and at exit; relative to this "
                                "file); '': $STATE_DIRECTORY/signing-timestamps.json under "
                                "systemd, else signing-timestamps.json beside the tlogs")

    def __post_init__(self):
        if self.key_file and self.passphrase:
            raise ConfigError("passphrase", "give key_file or passphrase, not both")
        if self.require_signed and not (self.key_file or self.passphrase):
            raise ConfigError("require_signed", "needs a key_file or passphrase")

    @property
    def enabled(self) -> bool:
        return bool(self.key_file or self.passphrase)


@dataclass(frozen=True, kw_only=True)
class LoggingConfig:
    log_dir: str = field("", doc="tlog directory ('': $LOGS_DIRECTORY or $STATE_DIRECTORY from "
                         "systemd, else ./logs)")
    tlog_max_bytes: int = field(256 * 1024 * 1024, doc="a tlog continues in a new file beyond this",
                                positive=True)
    telemetry_every: int = field(1, doc="send the internals (REF_NED, DHAT_*, RM_*) every N "
                                 "control steps", min=1)
    status_every_s: float = field(5.0, doc="summary line on stdout every so often (0: off)",
                                  min=0.0)
    level: str = field("info", doc="log level", choices=("debug", "info", "warning", "error"))
    tlog_flush_s: float = field(0.05, doc="the tlog buffer goes to the file at least this often "
                                "(what a kill -9 can lose)", positive=True)
    summary_every_s: float = field(1.0, doc="<tlog>.summary.json rewritten this often during the "
                                   "flight (and at exit)", positive=True)


@dataclass(frozen=True, kw_only=True)
class ServiceConfig:
    controller_preset: str = field("attitude", doc="controller config: a preset name or a .toml "
                                   "path (relative to this file); attitude: the tuned controller "
                                   "taking attitude + thrust (mpc.input_model)")
    controller: str = field("roam", doc="which controller of the preset", choices=("roam", "baseline"))
    link: LinkConfig = field(LinkConfig, doc="MAVLink link and ids")
    autopilot: AutopilotConfig = field(AutopilotConfig, doc="autopilot semantics")
    state: StateConfig = field(StateConfig, doc="state input")
    setpoint: SetpointConfig = field(SetpointConfig, doc="setpoint output and limits")
    engage: EngageConfig = field(EngageConfig, doc="engagement")
    mission: MissionConfig = field(MissionConfig, doc="the reference flown")
    reference: ReferenceConfig = field(ReferenceConfig, doc="the reference at run time: source, "
                                       "governor, geofence, position-target input")
    delay: DelayConfig = field(DelayConfig, doc="loop delay: measured, compensated, limited")
    hover_thrust: HoverThrustConfig = field(HoverThrustConfig, doc="online hover-thrust "
                                            "estimate in the thrust map")
    signing: SigningConfig = field(SigningConfig, doc="MAVLink 2 signing")
    logging: LoggingConfig = field(LoggingConfig, doc="tlogs and log lines")
    source: str = field("", doc="the file this was loaded from")

    def resolve(self, rel: str) -> Path:
        """A path from this config, relative to the config file's directory."""
        p = Path(rel).expanduser()
        if p.is_absolute() or not self.source:
            return p
        return Path(self.source).resolve().parent / p

    def controller_config(self):
        """The RoamConfig of ``controller_preset`` (a preset name, or a .toml path relative to
        this file)."""
        from ..config import load_config

        preset = self.controller_preset
        return load_config(str(self.resolve(preset)) if preset.endswith(".toml") else preset)


def load_service_config(path: str | os.PathLike | None = None, overrides: dict | None = None
                        ) -> ServiceConfig:
    """Load ``path``, a file or a preset name (default: the ``service`` preset)."""
    return load_typed(ServiceConfig, config_path("service" if path is None else path), overrides)
