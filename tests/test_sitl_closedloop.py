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


def test_with_instant_rotors_a_delay_costs_what_it_costs_on_the_model(cfg):
    """The SITL's plant without its rotor lag is the attitude-input model's plant: a
    compensated 5-period delay then tracks as ``simulate`` does. With the rotor lag it does
    not (printed; README and issue 10's note): the missing lag is what the delay compensation
    meets."""
    instant = load_sitl_config(overrides={"vehicle": {"motor_tau_s": 0.0005}})
    on_model = sim_npe(cfg, SimLink(delay_steps=5))
    no_lag = fly(cfg, sitl_cfg=instant, duration_s=DUR, state_delay=2, command_delay=3).npe_avg_m
    lag = fly(cfg, duration_s=DUR, state_delay=2, command_delay=3).npe_avg_m
    print(f"5 periods: model plant {on_model:.4f} m, SITL plant instant rotors {no_lag:.4f} m, "
          f"20 ms rotor lag {lag:.4f} m")
    assert no_lag < 1.5 * on_model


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
    autopilot's rate loop rejects angular disturbances): on a 2-period loop delay that is
    several times better than all six, and clean it is no worse."""
    assert cfg.controller("roam").disturbance_feed == "linear"
    six = load_config("attitude", {"controllers": {"roam": {"disturbance_feed": "all"}}})
    lin_d = fly(cfg, duration_s=DUR, state_delay=1, command_delay=1).npe_avg_m
    six_d = fly(six, duration_s=DUR, state_delay=1, command_delay=1).npe_avg_m
    lin_c = fly(cfg, duration_s=DUR).npe_avg_m
    six_c = fly(six, duration_s=DUR).npe_avg_m
    print(f"2 periods: linear {lin_d:.4f} m, all six {six_d:.4f} m; clean {lin_c:.4f} / {six_c:.4f} m")
    assert lin_d < 0.5 * six_d
    assert lin_c < 1.1 * six_c
