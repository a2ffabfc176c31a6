"""The controller on the SITL's vehicle in process (roam_mav.harness.closedloop): the same figures as the
model's own plant where the two plants agree, and what the model leaves out where not."""

from __future__ import annotations

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.harness.closedloop import fly
from roam_mav.metrics import PathDistance
from roam_mav.sim import SimLink, simulate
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
    states (the preset) it costs little beside no lag at all (12 s: 0.0144 against 0.0127 m);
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
    autopilot's rate loop, with its integrator, rejects angular disturbances): with the rate
    integrator modelled the two are alike clean and on short delays, and the linear feed is
    better on long ones (12 s: 5 periods 0.0153 against 0.0157 m, 10 periods 0.043 against
    0.045 m; with the attitude slew at 0.1 rad a period, before issue 10's 0.05, 0.0144
    against 0.0158 and 0.028 against 0.055 m)."""
    assert cfg.controller("roam").disturbance_feed == "linear"
    six = load_config("attitude", {"controllers": {"roam": {"disturbance_feed": "all"}}})
    lin5 = fly(cfg, duration_s=DUR, state_delay=2, command_delay=3).npe_avg_m
    six5 = fly(six, duration_s=DUR, state_delay=2, command_delay=3).npe_avg_m
    lin10 = fly(cfg, duration_s=DUR, state_delay=5, command_delay=5).npe_avg_m
    six10 = fly(six, duration_s=DUR, state_delay=5, command_delay=5).npe_avg_m
    print(f"5 periods: linear {lin5:.4f} m, all six {six5:.4f} m; 10 periods {lin10:.4f} / "
          f"{six10:.4f} m")
    assert lin5 < six5
    assert lin10 < six10


@pytest.mark.parametrize("seed", [0, 1])
def test_engaged_from_the_autopilots_hold_a_long_delay_does_not_limit_cycle(cfg, seed):
    """Issue 10: engaged as on a link (the vehicle in the autopilot's HOLD under the paper's
    disturbance, the neutral setpoints in flight at the switch) with 5 + 5 periods of loop
    delay (100 ms each way), the attitude preset with a 0.1 rad-per-period attitude slew
    limit-cycled at its tilt bounds for the whole flight (0.067-0.117 m, seeds 0-2); with
    0.05 rad it tracks to 0.035 m, about what 5 + 5 periods cost from rest (0.038 m)."""
    hold = fly(cfg, duration_s=DUR, state_delay=5, command_delay=5, seed=seed,
               engage_after_s=3.0)
    rest = fly(cfg, duration_s=DUR, state_delay=5, command_delay=5, seed=seed)
    print(f"5 + 5 periods, seed {seed}: engaged from hold {hold.npe_avg_m:.4f} m "
          f"({hold.longest_at_limit_s:.2f} s at a limit), from rest {rest.npe_avg_m:.4f} m")
    assert hold.npe_avg_m < 0.045
    assert hold.npe_avg_m < 1.3 * rest.npe_avg_m
    assert abs(hold.x[0, 0]) < 1e-9 and abs(hold.x[0, 1]) < 1e-9  # records from the switch


def test_engagement_from_hold_is_checked():
    with pytest.raises(ValueError, match="engage_after_s"):
        fly(load_config("attitude"), duration_s=0.1, engage_after_s=-1.0)
