"""SITL physics, inner loop, frames and the in-process env (no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roam_mav.configio import ConfigError, from_dict
from roam_mav.frames import euler_from_quat, quat_from_euler, rot_from_quat
from sitl.config import SitlConfig, load_sitl_config
from sitl.env import QuadrotorEnv
from sitl.plant import Airframe, Plant
from sitl.vehicle import HOLD, SetpointError, Vehicle, validate_attitude_target

PAPER_DIST = {"amplitude": [0.75, 0.75, 0.75, 0.5, 0.5, 0.5],
              "frequency_hz": [0.3, 0.3, 0.3, 0.5, 0.5, 0.5],
              "noise_std": [0.02, 0.02, 0.02, 0.015, 0.015, 0.015]}


def calm(**over) -> SitlConfig:
    return from_dict(SitlConfig, over)


def test_default_config_is_the_tuned_vehicle_with_the_paper_disturbance():
    c = load_sitl_config()
    v = c.vehicle
    assert (v.mass_kg, v.inertia_kg_m2, v.drag_n_s_m) == (0.65, (8e-3, 8e-3, 1.5e-2), (0.05,) * 3)
    assert (v.thrust_min_n, v.thrust_max_n) == (0.4, 12.75)
    assert (v.arm_length_m, v.yaw_moment_n_m_per_n) == (0.12, 0.016)
    assert c.disturbance.amplitude == tuple(PAPER_DIST["amplitude"])
    assert c.disturbance.frequency_hz == tuple(PAPER_DIST["frequency_hz"])
    assert c.disturbance.noise_std == tuple(PAPER_DIST["noise_std"])
    assert v.hover_thrust_norm == pytest.approx(0.65 * 9.81 / 12.75)
    assert c.timing.physics_rate_hz >= 250
    calm_cfg = load_sitl_config("configs/sitl_calm.toml")
    assert not any(calm_cfg.disturbance.amplitude) and not any(calm_cfg.disturbance.noise_std)


def test_config_errors_name_the_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('base = "sitl"\n[vehicle]\nmass_kgs = 1.0\n')
    with pytest.raises(ConfigError, match=r"vehicle\.mass_kgs: unknown key"):
        load_sitl_config(p)
    p.write_text('[timing]\nlockstep_period_s = 0.021\n')
    with pytest.raises(ConfigError, match="lockstep_period_s"):
        load_sitl_config(p)
    p.write_text('[faults]\ntelemetry_dropout_start_s = [1.0]\n')
    with pytest.raises(ConfigError, match="telemetry_dropout_duration_s"):
        load_sitl_config(p)
    p.write_text('[vehicle]\nthrust_max_n = 5.0\n')
    with pytest.raises(ConfigError, match="cannot hover"):
        load_sitl_config(p)
    p.write_text('[autopilot]\noffboard_loss_action = "dance"\n')
    with pytest.raises(ConfigError, match="offboard_loss_action"):
        load_sitl_config(p)


# ---------------------------------------------------------------------- rotors and mixer
def test_mixer_inverts_the_allocation_and_respects_rotor_limits():
    fr = Airframe(calm())
    T, tx, ty, tz = 6.0, 0.05, -0.03, 0.01
    f = fr.mix(T, tx, ty, tz)
    assert fr.wrench(f) == pytest.approx((T, tx, ty, tz), abs=1e-12)
    # saturation: roll/pitch keep priority over yaw, every rotor stays within its limits
    f = fr.mix(12.0, 0.2, 0.0, 0.05)
    assert all(fr.f_min - 1e-12 <= x <= fr.f_max + 1e-12 for x in f)
    Tw, txw, _tyw, tzw = fr.wrench(f)
    assert txw == pytest.approx(0.2, rel=1e-9)
    assert abs(tzw) < 0.05
    f = fr.mix(-5.0, 0.0, 0.0, 0.0)
    assert f == [fr.f_min] * 4


def test_rotor_geometry_px4_quad_x():
    """Rotor 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW (FRD)."""
    fr = Airframe(calm())
    _T, tx, ty, tz = fr.wrench([1.0, 0.0, 0.0, 0.0])
    assert tx < 0 and ty > 0 and tz > 0     # front-right pushes the right side up, nose up
    _T, tx, ty, tz = fr.wrench([0.0, 0.0, 1.0, 0.0])
    assert tx > 0 and ty > 0 and tz < 0     # front-left: left side up, nose up, CW
    assert fr.l == pytest.approx(0.12 / math.sqrt(2))


def test_motor_first_order_lag():
    p = Plant(calm(), seed=0)
    p.reset(pos_ned=(0, 0, -50))
    tau = calm().vehicle.motor_tau_s
    for _ in range(int(round(tau / 0.004))):
        p.step(0.004, [2.0] * 4)
    assert p.f[0] == pytest.approx(2.0 * (1 - math.exp(-1)), rel=1e-6)
    for _ in range(250):
        p.step(0.004, [99.0] * 4)
    assert p.f[0] == pytest.approx(12.75 / 4, rel=1e-6)  # per-rotor thrust limit


# ---------------------------------------------------------------------- rigid body
def test_free_fall_accelerates_at_g():
    cfg = calm(vehicle={"drag_n_s_m": [0.0, 0.0, 0.0]})
    p = Plant(cfg, seed=0)
    p.reset(pos_ned=(0.0, 0.0, -100.0))
    for _ in range(250):
        p.step(0.004)
    assert p.v == pytest.approx([0.0, 0.0, 9.81], abs=1e-9)
    assert p.p[2] == pytest.approx(-100 + 0.5 * 9.81, abs=1e-9)
    # with drag the initial acceleration is g, the terminal velocity m g / k
    p = Plant(calm(), seed=0)
    p.reset(pos_ned=(0.0, 0.0, -20000.0))
    p.step(0.004)
    assert p.accel_ned[2] == pytest.approx(9.81, rel=1e-2)
    for _ in range(250 * 100):  # 100 s = 7.7 time constants m / k
        p.step(0.004)
    assert p.v[2] == pytest.approx(0.65 * 9.81 / 0.05, rel=1e-3)


def test_hover_at_the_hover_thrust_stays_put():
    env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml"))
    obs, _ = env.reset(seed=0)
    a = np.array([0.0, 0.0, 0.0, env.hover_thrust])
    for _ in range(250):  # 5 s
        obs, _r, term, trunc, info = env.step(a)
        assert not term and not trunc
    assert np.linalg.norm(obs[0:3] - np.array([0.0, 0.0, -2.5])) < 1e-3
    assert np.linalg.norm(obs[3:6]) < 1e-3
    assert info["mode"] == "OFFBOARD" and info["armed"]


def test_gyroscopic_coupling_of_eq3():
    """omega' = I^-1 (tau - omega x I omega): p and r spinning make q accelerate."""
    cfg = calm(vehicle={"inertia_kg_m2": [8e-3, 1e-2, 1.5e-2]})
    p = Plant(cfg, seed=0)
    p.reset(pos_ned=(0, 0, -100))
    p.w = [1.0, 0.0, 1.0]
    p.step(0.0001)
    Ix, Iy, Iz = 8e-3, 1e-2, 1.5e-2
    assert (p.w[1] / 0.0001) == pytest.approx((Iz - Ix) / Iy * 1.0 * 1.0, rel=1e-3)


# ---------------------------------------------------------------------- frames
def test_ned_frd_conventions_with_known_poses():
    # q from quat_from_euler(roll, pitch, yaw) rotates NED into FRD: R(q) maps FRD to NED
    q = quat_from_euler(0.0, 0.0, math.pi / 2)       # facing east
    R = rot_from_quat(q)
    assert R @ np.array([1.0, 0, 0]) == pytest.approx([0, 1, 0], abs=1e-12)   # nose points east
    assert R @ np.array([0, 0, 1.0]) == pytest.approx([0, 0, 1], abs=1e-12)   # body z down

    def accel_after(rpy, thrust_scale=1.2):
        env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml"))
        env.reset(seed=0, options={"yaw": rpy[2]})
        a = np.array([*rpy, env.hover_thrust * thrust_scale])
        for _ in range(40):
            obs, *_ = env.step(a)
        return obs

    obs = accel_after((0.0, 0.2, 0.0))      # nose up (positive pitch): accelerates south
    assert obs[3] < -0.3 and abs(obs[4]) < 1e-6 and obs[10] == pytest.approx(0.2, abs=0.01)
    obs = accel_after((0.2, 0.0, 0.0))      # right side down (positive roll): accelerates east
    assert obs[4] > 0.3 and abs(obs[3]) < 1e-6 and obs[9] == pytest.approx(0.2, abs=0.01)
    obs = accel_after((0.0, -0.2, math.pi / 2))  # facing east, nose down: accelerates east
    assert obs[4] > 0.3 and abs(obs[3]) < 1e-6 and obs[11] == pytest.approx(math.pi / 2, abs=0.02)
    obs = accel_after((0.0, 0.0, 0.0), 1.3)  # more thrust, level: climbs (z decreases)
    assert obs[5] < -0.3 and obs[2] < -2.5


def test_disturbance_channels_are_converted_from_enu_flu():
    cfg = calm(vehicle={"drag_n_s_m": [0.0, 0.0, 0.0]},
               disturbance={"constant": [1.0, 0.0, 0.0, 0.0, 0.0, 2.0]})
    p = Plant(cfg, seed=0)
    p.reset(pos_ned=(0, 0, -100))
    for _ in range(250):
        p.step(0.004)
    assert p.v[1] == pytest.approx(1.0, abs=1e-9)   # ENU east -> NED y
    assert p.v[0] == pytest.approx(0.0, abs=1e-9)
    assert p.w[2] == pytest.approx(-2.0, abs=1e-6)  # FLU z (yaw left) -> FRD z negative
    assert p.d_enu_flu[0] == 1.0 and p.d_enu_flu[5] == 2.0


# ---------------------------------------------------------------------- inner loop
def step_response(axis: int, amp: float):
    env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml"))
    env.reset(seed=0)
    v = env.vehicle
    rpy = [0.0, 0.0, 0.0]
    rpy[axis] = amp
    q_sp = quat_from_euler(*rpy)
    thr = env.hover_thrust / (math.cos(rpy[0]) * math.cos(rpy[1]))
    ts, ys = [], []
    for _ in range(int(1.5 / 0.004)):
        v.set_attitude_target(7, q_sp, (0, 0, 0), thr)
        v.step()
        ts.append(v.t - 0.0)
        ys.append(euler_from_quat(v.plant.q)[axis])
    ts, ys = np.array(ts) - ts[0] + 0.004, np.array(ys)
    t10 = ts[np.argmax(ys >= 0.1 * amp)]
    t90 = ts[np.argmax(ys >= 0.9 * amp)]
    overshoot = (ys.max() - amp) / amp
    settled = np.all(np.abs(ys[ts >= 1.0] - amp) < 0.02 * amp)
    return t90 - t10, overshoot, settled


def test_attitude_step_settles_like_a_tuned_px4_inner_loop():
    """Roll/pitch: 10-90 % rise about 0.2 s, overshoot < 10 %, within 2 % after 1 s."""
    for axis in (0, 1):
        rise, overshoot, settled = step_response(axis, 0.2)
        assert 0.08 < rise < 0.3, rise
        assert overshoot < 0.10, overshoot
        assert settled
    rise, overshoot, settled = step_response(2, 0.5)   # yaw: slower (MC_YAW_P 2.8)
    assert rise < 0.9 and overshoot < 0.15 and settled


# ---------------------------------------------------------------------- setpoint validation
def test_setpoint_validation_names_the_field():
    validate_attitude_target(0, (1, 0, 0, 0), (0, 0, 0), 0.5)
    with pytest.raises(SetpointError, match="q: not a unit"):
        validate_attitude_target(0, (1, 1, 0, 0), (0, 0, 0), 0.5)
    with pytest.raises(SetpointError, match="q: not finite"):
        validate_attitude_target(0, (math.nan, 0, 0, 0), (0, 0, 0), 0.5)
    with pytest.raises(SetpointError, match="thrust"):
        validate_attitude_target(0, (1, 0, 0, 0), (0, 0, 0), 1.5)
    with pytest.raises(SetpointError, match="thrust"):
        validate_attitude_target(0, (1, 0, 0, 0), (0, 0, 0), math.nan)
    with pytest.raises(SetpointError, match="body_pitch_rate"):
        validate_attitude_target(0, (1, 0, 0, 0), (0, math.inf, 0), 0.5)
    # ignored fields are not checked: 128 ignores q, 64 thrust, 1/2/4 the rates
    assert validate_attitude_target(128, (9, 9, 9, 9), (0.1, 0.2, 0.3), 0.5)[0] is None
    assert validate_attitude_target(64 | 7, (1, 0, 0, 0), (math.nan,) * 3, 7.0)[2] is None
    with pytest.raises(SetpointError, match="type_mask"):
        validate_attitude_target(255, (1, 0, 0, 0), (0, 0, 0), 0.5)


def test_rejected_setpoint_changes_nothing():
    env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml"))
    env.reset(seed=0)
    v = env.vehicle
    before = v.sp
    assert not v.set_attitude_target(7, (0.9, 0.0, 0.0, 0.0), (0, 0, 0), 0.5)
    assert not v.set_attitude_target(7, (1.0, 0.0, 0.0, 0.0), (0, 0, 0), -0.1)
    assert v.sp is before and v.counters["setpoints_rejected"] == 2
    obs, _r, _t, _tr, info = env.step([math.nan, 0, 0, 0.5])
    assert info["rejected"] and v.sp is before


def test_body_rate_setpoints_with_attitude_ignored():
    env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml"))
    env.reset(seed=0)
    v = env.vehicle
    for _ in range(100):
        assert v.set_attitude_target(128 | 1 | 2, (0, 0, 0, 0), (0, 0, 0.5), env.hover_thrust)
        v.step()
    assert v.plant.w[2] == pytest.approx(0.5, abs=0.02)   # yaw rate followed (FRD: turning right)


# ---------------------------------------------------------------------- autopilot logic (sim time)
def hover_stream(v: Vehicle, seconds: float, period: float = 0.02):
    for _ in range(int(round(seconds / period))):
        v.set_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), v.cfg.vehicle.hover_thrust_norm)
        v.advance(period)


def test_offboard_needs_more_than_one_second_of_a_stream_above_2hz():
    v = Vehicle(load_sitl_config("configs/sitl_calm.toml"))
    assert v.command_arm(1, 0) == 0 and v.mode.name == "POSCTL"
    v.advance(3.0)
    assert v.plant.p[2] == pytest.approx(-2.5, abs=0.2)       # took off to takeoff_alt_m
    assert v.command_set_mode(1, 6, 0) == 1                    # TEMPORARILY_REJECTED: no stream
    hover_stream(v, 0.9)
    assert v.command_set_mode(1, 6, 0) == 1                    # TEMPORARILY_REJECTED: < 1 s
    for _ in range(10):                                        # 1 Hz: not a stream
        v.set_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), 0.5)
        v.advance(1.0)
    assert v.command_set_mode(1, 6, 0) == 1                    # TEMPORARILY_REJECTED: 1 Hz
    hover_stream(v, 1.1)
    assert v.command_set_mode(1, 6, 0) == 0 and v.mode.name == "OFFBOARD"
    assert v.mode.custom_mode == 0x60000


@pytest.mark.parametrize("action,mode", [("hold", "AUTO.LOITER"), ("land", "AUTO.LAND")])
def test_offboard_loss_failsafe_after_com_of_loss_t(action, mode):
    cfg = load_sitl_config("configs/sitl_calm.toml", {"autopilot": {"offboard_loss_timeout_s": 0.5,
                                                                    "offboard_loss_action": action}})
    v = Vehicle(cfg)
    v.command_arm(1, 0)
    v.advance(3.0)
    hover_stream(v, 1.2)
    assert v.command_set_mode(1, 6, 0) == 0
    t_last = v.last_sp_t
    while v.mode.name == "OFFBOARD" and v.t < t_last + 2:
        v.step()
    assert v.mode.name == mode and v.failsafe
    # detected on the first physics step later than COM_OF_LOSS_T after the last setpoint
    assert 0.5 < v.t - t_last <= 0.5 + 2 * v.dt_us * 1e-6
    assert any("Failsafe" in text for _s, text in v.events)
    z = v.plant.p[2]
    v.advance(1.0)
    if action == "hold":
        assert v.plant.p[2] == pytest.approx(z, abs=0.1)
    else:
        assert v.plant.p[2] > z + 0.4                           # descending
        v.advance(6.0)
        assert v.plant.on_ground and not v.armed                # landed and auto-disarmed


def test_disarm_in_air_is_denied_unless_forced():
    v = Vehicle(load_sitl_config("configs/sitl_calm.toml"))
    v.command_arm(1, 0)
    v.advance(2.0)
    assert v.command_arm(0, 0) == 2 and v.armed
    assert v.command_arm(0, math.nan) == 2 and v.command_arm(math.nan, 0) == 2 and v.armed
    assert v.command_arm(0, 21196) == 0 and not v.armed


def test_armed_on_the_ground_without_takeoff_disarms_after_com_disarm_prflt():
    v = Vehicle(load_sitl_config("configs/sitl_calm.toml"))
    hover_stream(v, 1.2)
    assert v.command_set_mode(1, 6, 0) == 0 and v.command_arm(1, 0) == 0
    for _ in range(int(9.9 / 0.02)):                           # OFFBOARD at zero thrust: stays down
        v.set_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), 0.0)
        v.advance(0.02)
    assert v.armed and v.plant.on_ground
    hover_stream(v, 0.2)
    assert not v.armed and any("no takeoff" in t for _s, t in v.events)


def test_takeoff_command_then_hold():
    v = Vehicle(load_sitl_config("configs/sitl_calm.toml"))
    assert v.command_takeoff(math.nan) == 2                    # disarmed
    assert v.command_set_mode(1, 4, 3) == 0                    # HOLD while on the ground
    assert v.command_arm(1, 0) == 0
    v.advance(0.1)
    assert v.command_takeoff(488.0 + 4.0) == 0 and v.mode.name == "AUTO.TAKEOFF"
    v.advance(5.0)
    assert v.mode.name == "AUTO.LOITER"
    v.advance(3.0)
    assert v.plant.p[2] == pytest.approx(-4.0, abs=0.03)      # holds at the takeoff height


# ---------------------------------------------------------------------- faults, determinism
def test_motor_failure_and_thrust_scale():
    base = load_sitl_config("configs/sitl_calm.toml")
    env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml",
                                        {"faults": {"motor_failure_index": 1, "motor_failure_time_s": 0.5}}))
    env.reset(seed=0)
    for _ in range(50):
        obs, _r, term, *_ = env.step([0, 0, 0, env.hover_thrust])
    assert env.vehicle.plant.rotor_efficiency()[0] == 0.0
    assert abs(obs[9]) > 0.3 or term or obs[5] > 0.5          # the vehicle loses attitude or height
    env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml", {"thrust_scale": {"initial": 0.9}}))
    env.reset(seed=0)
    for _ in range(50):
        obs, *_ = env.step([0, 0, 0, base.vehicle.hover_thrust_norm])
    assert obs[5] > 0.3                                        # sinks at the nominal hover thrust


def test_same_seed_same_trajectory_different_seed_differs():
    def run(seed):
        env = QuadrotorEnv(load_sitl_config("configs/sitl.toml"))
        env.reset(seed=seed)
        xs = []
        for _ in range(100):
            obs, _r, _t, _tr, info = env.step([0, 0, 0, env.hover_thrust])
            xs.append(obs)
        return np.array(xs), info["d_true"]

    a, da = run(3)
    b, db = run(3)
    c, dc = run(4)
    assert np.array_equal(a, b) and np.array_equal(da, db)
    assert not np.array_equal(a, c)
    assert np.abs(a[-1, 0:3] - a[0, 0:3]).max() > 0.01          # the disturbance moves it
    # Gymnasium semantics: without a seed every episode differs, a seed restarts the sequence
    env = QuadrotorEnv(load_sitl_config("configs/sitl.toml"))
    seeds = []
    for s in (7, None, None, 7, None):
        env.reset(seed=s)
        seeds.append(env.episode_seed)
    assert seeds[0] == seeds[3] == 7 and seeds[1] == seeds[4] and len({seeds[0], seeds[1], seeds[2]}) == 3


def test_env_interface():
    env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml"), max_steps=3)
    obs, info = env.reset(seed=1)
    assert obs.shape == (12,) and info["d_true"].shape == (6,) and info["t"] == 0.0
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step([0, 0, 0, env.hover_thrust])
        assert isinstance(reward, float) and not terminated
    assert truncated and info["t"] == pytest.approx(0.06)
    with pytest.raises(ValueError, match="action"):
        env.step([0, 0, 0])
    env = QuadrotorEnv(load_sitl_config("configs/sitl_calm.toml"))
    env.reset(seed=1)
    term = False
    for _ in range(200):
        _o, _r, term, _t, _i = env.step([0, 0, 0, 0.0])
        if term:
            break
    assert term   # zero thrust: falls to the ground


def test_wind_acts_through_drag_and_turbulence_is_seeded():
    cfg = calm(wind={"mean_ned_m_s": [2.0, 0.0, 0.0]})
    p = Plant(cfg, seed=0)
    p.reset(pos_ned=(0, 0, -1000))
    for _ in range(250):
        p.step(0.004)
    tau = 0.65 / 0.05
    assert p.v[0] == pytest.approx(2.0 * (1 - math.exp(-1.0 / tau)), rel=1e-6)   # pushed downwind
    cfg = calm(wind={"turbulence_std_m_s": [1.0, 1.0, 0.0], "turbulence_tau_s": 0.5})
    runs = []
    for seed in (1, 1, 2):
        p = Plant(cfg, seed=seed)
        p.reset(pos_ned=(0, 0, -1000))
        w = []
        for _ in range(2500):
            p.step(0.004)
            w.append(p.wind_ned()[0])
        runs.append(np.array(w))
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])
    assert 0.5 < runs[0].std() < 1.5


def test_sensor_noise_is_on_the_published_state_only():
    cfg = load_sitl_config("configs/sitl_calm.toml", {"sensors": {"position_std_m": 0.05}})
    v = Vehicle(cfg, seed=0)
    v.reset(pos_ned=(0.0, 0.0, -3.0))
    assert v.measured() is v.measured()                      # one draw per sim instant
    xs = []
    for _ in range(2000):
        v.plant.t_us += 1000
        xs.append(v.measured()["pos"][0])
    assert np.std(xs) == pytest.approx(0.05, rel=0.1) and v.plant.p[0] == 0.0


def test_odometry_velocity_frames():
    from sitl import telemetry as tm

    class Rec:
        def odometry_send(self, *a):
            self.args = a

    for frame, child, expect in (("ned", 1, (1.0, 0.0, 0.0)), ("body_frd", 12, (0.0, -1.0, 0.0))):
        cfg = load_sitl_config("configs/sitl_calm.toml", {"telemetry": {"odometry_velocity_frame": frame}})
        v = Vehicle(cfg)
        v.reset(pos_ned=(0, 0, -5), yaw_rad=math.pi / 2)     # facing east
        v.plant.v = [1.0, 0.0, 0.0]                          # moving north = to the left
        r = Rec()
        assert tm.send_message(r, tm.ODOMETRY, v)
        assert r.args[1] == 1 and r.args[2] == child         # frame_id LOCAL_NED
        assert r.args[7:10] == pytest.approx(expect, abs=1e-12)


def test_published_ground_truth_is_the_disturbance_model_at_sim_time():
    from roam_mav.disturbance import Disturbance
    cfg = load_sitl_config("configs/sitl.toml")
    env = QuadrotorEnv(cfg)
    _obs, info = env.reset(seed=11)
    ref = Disturbance(cfg.disturbance, seed=11)
    for _ in range(60):
        _o, _r, _t, _tr, info = env.step([0, 0, 0, env.hover_thrust])
        assert np.array_equal(info["d_true"], ref(info["t"]))
    assert np.abs(info["d_true"]).max() > 0.1


def test_rotor_drag_opposes_airspeed_in_the_body_plane():
    def speed_after(c_rotor):
        cfg = calm(vehicle={"rotor_drag_n_s_m": c_rotor, "drag_n_s_m": [0.0, 0.0, 0.0]})
        p = Plant(cfg, seed=0)
        p.reset(pos_ned=(0, 0, -50), vel_ned=(2.0, 0.0, 0.0))
        hover = 0.65 * 9.81 / 4
        p.f = [hover] * 4
        for _ in range(250):
            p.step(0.004, [hover] * 4)
        return p.v[0]

    assert speed_after(0.0) == pytest.approx(2.0, abs=1e-9)
    # F = -c T v / m per unit: dv/dt = -c (m g) v / m = -c g v, so v = 2 exp(-c g t)
    assert speed_after(0.02) == pytest.approx(2.0 * math.exp(-0.02 * 9.81 * 1.0), rel=1e-3)


def test_attitude_target_is_stamped_when_the_setpoint_was_set_as_px4_does():
    """PX4's ATTITUDE_TARGET carries the vehicle_attitude_setpoint's timestamp (an offboard
    setpoint's arrival), not the report's time: the service's loop delay is measured from it."""
    from pymavlink.dialects.v20 import common as mavlink

    from sitl.telemetry import ATTITUDE_TARGET, send_message

    class Capture:
        def __init__(self):
            self.sent = []

        def attitude_target_send(self, *args):
            self.sent.append(args)

    env = QuadrotorEnv(calm())
    env.reset(seed=0)
    v = env.vehicle
    v.advance(0.1)
    t_set = v.t
    assert v.set_attitude_target(7, quat_from_euler(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.55)
    v.advance(0.037)   # reported 37 ms later
    cap = Capture()
    assert send_message(cap, ATTITUDE_TARGET, v)
    (tb, _mask, _q, *_rates, thrust), = cap.sent
    assert thrust == pytest.approx(0.55)
    assert tb == round(t_set * 1e6) // 1000 and v.t_us // 1000 - tb >= 36
    assert mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET == ATTITUDE_TARGET
    # outside OFFBOARD the position loop sets one at each physics step: stamped at the last
    v.set_mode(HOLD)
    v.advance(0.05)
    cap.sent.clear()
    assert send_message(cap, ATTITUDE_TARGET, v)
    assert 0 <= v.t_us // 1000 - cap.sent[0][0] <= 1000 // v.cfg.timing.physics_rate_hz + 1
