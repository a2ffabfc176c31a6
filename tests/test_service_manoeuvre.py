"""The identification manoeuvre (mission.kind = "identify", roam_mav.service.manoeuvre) without
sockets: bounded doublets, refusal and abort outside the margins, never resumed after an
interruption, the controller told what acted, config errors naming the key."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.configio import ConfigError
from roam_mav.service.config import IdentifyConfig, load_service_config
from roam_mav.service.manoeuvre import ABORTED, DONE, REFUSED, RUNNING, WAITING, Manoeuvre

HOVER_N = 0.65 * 9.81


def hover_state(alt=2.5, roll=0.0, pitch=0.0, pos=(0.0, 0.0)):
    x = np.zeros(12)
    x[0], x[1], x[2] = pos[0], pos[1], alt
    x[9], x[10] = roll, pitch
    return x


def started(**kw):
    m = Manoeuvre(IdentifyConfig(**kw), HOVER_N)
    m.start((0.0, 0.0, 2.5))
    return m


def test_schedule_is_bounded_zero_mean_and_one_axis_at_a_time():
    c = IdentifyConfig()
    m = started()
    ts = np.arange(0.0, m.duration_s + 1.0, 0.02)
    du = np.array([m.excitation(t) for t in ts])
    amp = np.array([c.thrust_fraction * HOVER_N, math.radians(c.tilt_deg), math.radians(c.tilt_deg),
                    math.radians(c.yaw_rate_deg_s)])
    assert np.all(np.abs(du) <= amp + 1e-12) and np.all(np.isfinite(du))
    for i in range(4):  # every axis excited, to its amplitude, and back to zero on average
        assert np.isclose(np.abs(du[:, i]).max(), amp[i])
        assert abs(du[:, i].sum()) * 0.02 < 0.05 * amp[i]
    assert np.all((du != 0).sum(axis=1) <= 1)
    assert not np.any(du[-25:])  # ends in the hold
    # the order: roll, pitch, yaw, thrust
    first = [ts[np.flatnonzero(du[:, i])[0]] for i in (1, 2, 3, 0)]
    assert first == sorted(first)
    assert 10.0 < m.duration_s < 25.0  # one short flight


def test_runs_after_settling_then_holds():
    m = started()
    assert m.step(1.0, hover_state()) == (None, None) and m.state == WAITING
    du, msg = m.step(3.0, hover_state())
    assert m.state == RUNNING and "identify starts" in msg
    seen = 0
    t = 3.0
    while m.state == RUNNING:
        t += 0.02
        du, msg = m.step(t, hover_state())
        seen += du is not None
    assert m.state == DONE and "done" in msg and seen > 100
    assert m.step(t + 1.0, hover_state()) == (None, None)


@pytest.mark.parametrize("x, why", [(hover_state(alt=1.8), "alt 1.8<2.0 m"),
                                    (hover_state(roll=math.radians(20)), "tilt 20>17 deg"),
                                    (hover_state(pos=(2.0, 0.0)), "offset 2.00>1.50 m")])
def test_refused_outside_the_margins_at_its_start(x, why):
    m = started()
    du, msg = m.step(3.0, x)
    assert du is None and m.state == REFUSED
    assert msg == f"roam-mav: identify refused: {why}" and len(msg) <= 50
    assert m.step(5.0, hover_state()) == (None, None)  # and stays refused


@pytest.mark.parametrize("x, why", [(hover_state(alt=1.4), "alt 1.4<1.5 m"),
                                    (hover_state(pitch=math.radians(26)), "tilt 26>25 deg"),
                                    (hover_state(pos=(0.0, 1.6)), "offset 1.60>1.50 m")])
def test_aborted_back_to_the_hold_when_it_leaves_them(x, why):
    m = started()
    m.step(3.0, hover_state())
    du, _ = m.step(3.1, hover_state())
    assert du is not None
    du, msg = m.step(3.12, x)
    assert du is None and m.state == ABORTED and msg == f"roam-mav: identify aborted: {why}"
    assert m.step(3.2, hover_state()) == (None, None)  # the excitation is gone for good


def test_an_interruption_ends_it_and_only_a_new_start_flies_it_again():
    m = started()
    m.step(3.0, hover_state())
    assert m.interrupt("state stale") == "roam-mav: identify aborted: state stale"
    assert m.state == ABORTED and m.interrupt("again") is None
    assert m.step(3.5, hover_state()) == (None, None)
    m.start((0.0, 0.0, 2.5))
    assert m.state == WAITING
    assert started(settle_s=0.0).interrupt("x") is not None  # waiting counts as flying it


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="tilt_deg"):
        load_service_config(None, {"mission": {"identify": {"tilt_deg": 10.0, "max_tilt_deg": 9.0}}})
    with pytest.raises(ConfigError, match="mission.identify.thrust_fraction"):
        load_service_config(None, {"mission": {"identify": {"thrust_fraction": 0.5}}})
    with pytest.raises(ConfigError, match="mission.kind"):
        load_service_config(None, {"mission": {"kind": "identfy"}})
    from roam_mav.service.core import FlightCore, MemoryOutbox

    s = load_service_config(None, {"mission": {"kind": "identify", "identify": {"max_tilt_deg": 40.0}}})
    with pytest.raises(ConfigError, match="mission.identify.max_tilt_deg"):
        FlightCore(s, load_config("attitude"), MemoryOutbox())
    # the setpoint clamps must hold the thrust steps (the bridge makes them hold the MPC's
    # range, wider than the steps with the shipped presets: checked here on a builder)
    from roam_mav.service.config import SetpointConfig
    from roam_mav.service.setpoint import SetpointBuilder

    for spc, lim in ((SetpointConfig(thrust_max=0.6), "setpoint.thrust_max"),
                     (SetpointConfig(thrust_min=0.4), "setpoint.thrust_min")):
        b = SetpointBuilder(spc, 12.75, HOVER_N)
        with pytest.raises(ConfigError, match=f"mission.identify.thrust_fraction.*{lim}"):
            Manoeuvre(IdentifyConfig(thrust_fraction=0.3), HOVER_N, b)
    Manoeuvre(IdentifyConfig(thrust_fraction=0.1), HOVER_N, SetpointBuilder(SetpointConfig(), 12.75, HOVER_N))


def test_service_adds_it_to_the_plan_and_tells_the_controller():
    from roam_mav.service.core import FlightCore, MemoryOutbox

    s = load_service_config(None, {"mission": {"kind": "identify"}})
    svc = FlightCore(s, load_config("attitude"), MemoryOutbox())
    x = hover_state()
    svc.engage(x, 0.0, "start")
    ctrl = svc.ctrl
    out = ctrl.step(3.1, x)
    U0 = out.solution.U.copy()
    U = svc.excite(out.solution.U, 3.1, x)  # starts; 0.1 s in: the first roll doublet
    du = U - U0
    assert svc.manoeuvre.state == RUNNING and svc.counters["identify_setpoints"] == 1
    assert np.allclose(du[1::4], math.radians(8.0)) and not np.any(du[0::4])
    assert np.allclose(ctrl.inputs[-1][1] - out.solution.u, du[:4])   # what acted
    assert np.allclose(ctrl.u_prev, out.solution.u)                    # the MPC's own
    sp = svc.bridge.setpoint(U, out.x_start)
    assert all(math.isfinite(v) for v in (*sp.q, *sp.rates_frd, sp.thrust))
    # the mission is the hold at the engage point
    pos = ctrl.path.eval(np.array([0.0, 10.0]))[0]
    np.testing.assert_allclose(pos, [x[:3], x[:3]])
    # tilted beyond the margin: the plan goes out as planned, and it stays so
    bad = hover_state(roll=math.radians(30))
    out = ctrl.step(3.12, bad)
    assert svc.excite(out.solution.U, 3.12, bad) is out.solution.U
    assert svc.manoeuvre.state == ABORTED and svc.counters["identify_aborted"] == 1
    # a later start of the mission (a new flight) flies it again
    svc.engage(x, 0.0, "continue")
    assert svc.manoeuvre.state == ABORTED
    svc.engage(x, 0.0, "start")
    assert svc.manoeuvre.state == WAITING

