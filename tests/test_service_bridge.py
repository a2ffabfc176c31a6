"""The service's bridge from the controller's output to the setpoint, without sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roam_mav import frames
from roam_mav.config import load_config
from roam_mav.configio import ConfigError
from roam_mav.controller import Controller
from roam_mav.paths import make_path
from roam_mav.service.bridge import SetpointBridge
from roam_mav.service.config import SetpointConfig
from roam_mav.service.setpoint import IGNORE_RATES


def ctrl_for(preset):
    cfg = load_config(preset)
    return cfg, Controller(cfg, "roam", make_path(cfg.reference))


def test_an_attitude_plan_is_the_setpoint_within_the_clamps():
    cfg, ctrl = ctrl_for("attitude")
    b = SetpointBridge(cfg, SetpointConfig(), ctrl)
    x = np.zeros(12)
    x[11] = 0.3
    out = ctrl.step(0.0, x)
    sp = b.setpoint(out.solution.U, out.x_start)
    tgt = ctrl.setpoint(out)
    q, _ = frames.attitude_setpoint_to_ned(tgt.roll, tgt.pitch, tgt.yaw, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(sp.q, q, atol=1e-12)
    assert sp.thrust == pytest.approx(tgt.thrust_n / cfg.vehicle.thrust_max_n)
    assert sp.type_mask == 0
    spr = SetpointBridge(cfg, SetpointConfig(send_rates=False), ctrl).setpoint(out.solution.U,
                                                                              out.x_start)
    assert spr.type_mask == IGNORE_RATES and spr.q == sp.q


def test_a_torque_preset_is_refused():
    cfg, ctrl = ctrl_for("tuned")
    with pytest.raises(ConfigError) as e:
        SetpointBridge(cfg, SetpointConfig(), ctrl)
    assert e.value.key == "controller_preset"


@pytest.mark.parametrize("spc, key", [
    (SetpointConfig(tilt_max_deg=25.0), "setpoint.tilt_max_deg"),
    (SetpointConfig(thrust_min=0.1), "setpoint.thrust_min"),
])
def test_an_attitude_preset_refuses_what_would_fly_otherwise_than_it_plans(spc, key):
    cfg, ctrl = ctrl_for("attitude")
    with pytest.raises(ConfigError) as e:
        SetpointBridge(cfg, spc, ctrl)
    assert e.value.key == key


def test_the_neutral_setpoint_is_level_at_the_yaw_with_hover_thrust():
    cfg, ctrl = ctrl_for("attitude")
    sp = SetpointBridge(cfg, SetpointConfig(), ctrl).neutral(0.4)
    w, x, y, z = sp.q
    assert abs(x) < 1e-12 and abs(y) < 1e-12
    assert 2 * math.atan2(z, w) == pytest.approx(frames.euler_enu_to_ned(0.0, 0.0, 0.4)[2])
    assert sp.thrust == pytest.approx(cfg.vehicle.hover_thrust_n / cfg.vehicle.thrust_max_n)
