"""The controller on the SITL's vehicle in process (sitl.closedloop): the same figures as the
model's own plant where the two plants agree, and what the model leaves out where not."""

from __future__ import annotations

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.metrics import PathDistance
from roam_mav.sim import SimLink, simulate
from sitl.closedloop import fly
from sitl.config import load_sitl_config

DUR = 12.0


@pytest.fixture(scope="module")
def cfg():
    return load_config("attitude")


def sim_npe(cfg, link):
    r = simulate(cfg, "roam", duration_s=DUR, link=link)
    return float(np.mean(PathDistance(r.path_vertices)(r.x[100:, :3])))


def test_clean_flight_tracks_as_the_service_does(cfg):
    f = fly(cfg, duration_s=DUR)
    print(f"clean on the SITL plant: {f.npe_avg_m:.4f} m, {f.clamped} clamped")
    assert f.npe_avg_m < 0.008
    assert f.sent.sum() == len(f.t)  # one setpoint per period reached the vehicle


def test_the_two_plants_agree_with_and_without_the_rotor_lag(cfg):
    """``simulate``'s plant (the attitude loop and, with mpc.attitude_loop.rotor_lag_s, the
    rotors' lag) and the SITL's (rate PID, rotors, mixer): a compensated 5-period delay costs
    about the same on both, with the preset's 20 ms lag and with none. With the lag as rotor
    states (the preset) it costs little beside no lag at all (12 s: 0.0139 against 0.0125 m);
    taken as 20 ms more delay (rotor_model = "delay", what the 12-state model did) it cost
    most of a long delay's price."""
    assert cfg.mpc.attitude_loop.rotor_model == "state"
    instant_sitl = load_sitl_config(overrides={"vehicle": {"motor_tau_s": 0.0005}})
    no_lag_cfg = load_config("attitude", {"mpc": {"attitude_loop": {"rotor_lag_s": 0.0}}})
    as_delay = load_config("attitude", {"mpc": {"attitude_loop": {"rotor_model": "delay"}}})
    sim_lag = sim_npe(cfg, SimLink(delay_steps=5))
    sim_none = sim_npe(no_lag_cfg, SimLink(delay_steps=5))
    sitl_lag = fly(cfg, duration_s=DUR, state_delay=2, command_delay=3).npe_avg_m
    sitl_none = fly(no_lag_cfg, sitl_cfg=instant_sitl, duration_s=DUR, state_delay=2,
                    command_delay=3).npe_avg_m
    sitl_delay = fly(as_delay, duration_s=DUR, state_delay=2, command_delay=3).npe_avg_m
    print(f"5 periods, 20 ms rotor lag: simulate {sim_lag:.4f} m, SITL plant {sitl_lag:.4f} m "
          f"(the lag as delay: {sitl_delay:.4f} m); no lag: {sim_none:.4f} m, {sitl_none:.4f} m")
    assert 0.5 < sitl_lag / sim_lag < 2.0
    assert 0.67 < sitl_none / sim_none < 1.5
    assert sitl_lag < 1.3 * sitl_none
    assert sitl_lag < 0.7 * sitl_delay


def test_an_uncompensated_delay_is_worse_than_a_compensated_one(cfg):
    comp = fly(cfg, duration_s=DUR, state_delay=1, command_delay=1).npe_avg_m
    blind = fly(cfg, duration_s=DUR, state_delay=1, command_delay=1, told_periods=0).npe_avg_m
    print(f"2 periods: compensated {comp:.4f} m, uncompensated {blind:.4f} m")
    assert comp < blind


def test_a_torque_preset_is_refused_naming_the_key():
    with pytest.raises(ValueError, match="mpc.input_model"):
        fly(load_config("tuned"), duration_s=0.1)


def test_the_linear_disturbance_feed_holds_up_under_delay_where_all_six_do_not(cfg):
    """The attitude preset feeds the MPC only the linear channels of the estimate (the
    autopilot's rate loop rejects angular disturbances): better than all six, clean and on a
    2-period loop delay (0.0049 against 0.0053 m, 0.0079 against 0.0088 m; without the rotor
    lag compensated it was 0.0063 against 0.0275 m at 2 periods)."""
    assert cfg.controller("roam").disturbance_feed == "linear"
    six = load_config("attitude", {"controllers": {"roam": {"disturbance_feed": "all"}}})
    lin_d = fly(cfg, duration_s=DUR, state_delay=1, command_delay=1).npe_avg_m
    six_d = fly(six, duration_s=DUR, state_delay=1, command_delay=1).npe_avg_m
    lin_c = fly(cfg, duration_s=DUR).npe_avg_m
    six_c = fly(six, duration_s=DUR).npe_avg_m
    print(f"2 periods: linear {lin_d:.4f} m, all six {six_d:.4f} m; clean {lin_c:.4f} / {six_c:.4f} m")
    assert lin_d < six_d
    assert lin_c < six_c


def test_the_hover_thrust_estimate_flies_in_process_on_an_airframe_30_percent_off():
    """The service's estimator fed as the service feeds it (sitl.closedloop.fly's
    ``hover_thrust``), the baseline (no observer) hovering on the SITL's plant in calm air with
    rotors that give 1/1.3 of the thrust commanded: without the estimate it hovers low, with
    it the map's hover thrust is within 3 % of the truth within 5 s and the altitude holds."""
    import dataclasses

    from roam_mav.service.config import HoverThrustConfig

    cfg = load_config("attitude")
    cfg = dataclasses.replace(cfg, reference=dataclasses.replace(cfg.reference, kind="hover"))
    sitl = load_sitl_config("sitl_calm", {"thrust_scale": {"initial": 1 / 1.3}})
    h_true = sitl.vehicle.hover_thrust_norm * 1.3
    z_ref = cfg.reference.center_m[2]
    errs = {}
    for on in (False, True):
        f = fly(cfg, "baseline", sitl, duration_s=10.0, hover_thrust=HoverThrustConfig(enabled=on))
        errs[on] = float(np.mean(f.x[f.t > 7.0, 2]) - z_ref)
        if on:
            off = np.flatnonzero(np.abs(f.hover / h_true - 1.0) > 0.03)
            t_conv = f.t[off[-1] + 1] if len(off) else 0.0
    print(f"baseline altitude error 7-10 s: {errs[False] * 100:+.2f} cm without the estimate, "
          f"{errs[True] * 100:+.2f} cm with (within 3 % from {t_conv:.2f} s)")
    assert errs[False] < -0.05            # hovers low on the configured map
    assert abs(errs[True]) < 0.005 and t_conv < 5.0
