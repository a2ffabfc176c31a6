"""The input models (roam_mav.inputs): one place for what the MPC's inputs are."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.controller import Controller
from roam_mav.inputs import AttitudeInput, TorqueInput, input_model
from roam_mav.metrics import PathDistance
from roam_mav.model import Params, attitude_loop_torques, linearize
from roam_mav.paths import make_path

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def att():
    return load_config("attitude")


@pytest.fixture(scope="module")
def tuned():
    return load_config("tuned")


def test_the_config_chooses_the_model_with_its_names_and_units(att, tuned):
    a, t = input_model(att.mpc), input_model(tuned.mpc)
    assert isinstance(a, AttitudeInput) and isinstance(t, TorqueInput)
    assert a.names == ("T", "phi_sp", "theta_sp", "r_sp") and a.units == ("N", "rad", "rad", "rad/s")
    assert t.names == ("T", "tau_phi", "tau_theta", "tau_psi") and t.units[1] == "N m"
    assert a.rotor_lag_s == att.mpc.attitude_loop.rotor_lag_s == 0.02 and t.rotor_lag_s == 0.0
    ctrl = Controller(att, "roam", make_path(att.reference))
    assert ctrl.input_model.kind == "attitude" and ctrl.mpc.input_model is ctrl.input_model


def test_each_linearizes_as_the_model_does(att, tuned):
    p = Params.from_config(att.vehicle)
    a = input_model(att.mpc).linearize(p, 0.3)
    ref = linearize(p, 0.3, att.mpc.ts_s, att.mpc.attitude_loop)
    np.testing.assert_array_equal(a.A, ref.A)
    np.testing.assert_array_equal(a.B, ref.B)
    t = input_model(tuned.mpc).linearize(p, 0.3)
    np.testing.assert_array_equal(t.B, linearize(p, 0.3, tuned.mpc.ts_s).B)
    assert not np.allclose(a.B, t.B)


def test_plant_wrench_is_the_loop_or_the_clip(att, tuned):
    p = Params.from_config(att.vehicle)
    lo, hi = np.array([0.4, -0.27, -0.27, -0.05]), np.array([12.75, 0.27, 0.27, 0.05])
    x = np.zeros(12)
    x[9], x[6] = 0.05, -0.2
    u = np.array([20.0, 0.1, -0.05, 0.2])
    w = input_model(att.mpc).plant_wrench(x, u, p, lo, hi)
    assert w[0] == 12.75
    np.testing.assert_array_equal(w[1:], np.clip(attitude_loop_torques(x, u, p, att.mpc.attitude_loop),
                                                 lo[1:], hi[1:]))
    np.testing.assert_array_equal(input_model(tuned.mpc).plant_wrench(x, u, p, lo, hi),
                                  np.clip(u, lo, hi))


def test_an_attitude_plan_becomes_the_setpoint(att):
    im = input_model(att.mpc)
    U = np.array([0.5, 0.1, -0.2, 0.3, 0.0, 0.14, -0.18, 0.3])
    sp = im.setpoint(U, 6.4, 1.0)
    assert sp.thrust_n == pytest.approx(6.9) and (sp.roll, sp.pitch) == (0.1, -0.2)
    assert sp.yaw == pytest.approx(1.0 + 0.3 / att.mpc.attitude_loop.attitude_p[2])
    assert (sp.p, sp.q, sp.r) == pytest.approx((0.04 / 0.02, 0.02 / 0.02, 0.3))


def test_a_torque_preset_has_no_setpoint(tuned):
    ctrl = Controller(tuned, "roam", make_path(tuned.reference))
    out = ctrl.step(0.0, np.zeros(12))
    with pytest.raises(TypeError, match="mpc.input_model"):
        ctrl.setpoint(out)


def test_the_readme_library_example_flies():
    """The README's example, as written there: the controller on another simulator."""
    text = (ROOT / "README.md").read_text()
    sec = text[text.index("## The controller as a library"):]
    code = re.search(r"```python\n(.*?)```", sec, re.S).group(1)
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    xs = []
    ctrl, env, start, frames = ns["ctrl"], ns["env"], ns["start"], ns["frames"]
    for k in range(250, 500):  # 5 s more, recording the track
        o = env._obs()
        x = frames.state_from_ned(o[0:3], o[3:6], o[6:9], *o[9:12])
        x[:3] -= start
        xs.append(x[:3])
        out = ctrl.step(k * ctrl.ts, x)
        sp = ctrl.setpoint(out)
        r, p, y = frames.euler_enu_to_ned(sp.roll, sp.pitch, sp.yaw)
        env.step((r, p, y, sp.thrust_n / ns["cfg"].vehicle.thrust_max_n))
    verts = ctrl.path.sample(15.0, 0.005)
    npe = float(np.mean(PathDistance(verts)(np.array(xs))))
    print(f"README example, 5-10 s: NPE {npe:.4f} m")
    assert npe < 0.01
