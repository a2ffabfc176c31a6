"""The autopilot's own gains (roam_mav/service/gains.py): read over the parameter protocol,
compared with the controller's model, and taken with mpc.attitude_loop.from_autopilot.
Unit tests without sockets, then the service against the SITL over UDP."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from roam_mav.service.gains import PARAMS, AutopilotGains


def gains(kind="px4", tol=0.2):
    return AutopilotGains(kind, (6.5, 6.5, 2.8), 0.5, tol)


def test_every_name_is_asked_for_and_the_report_says_what_came():
    g = gains()
    assert set(g.names) == set(PARAMS["px4"]) and "MC_ROLLRATE_D" in g.names
    g.requested(10.0)
    assert not g.due(10.5, 5.0)
    for n in g.names:
        assert g.on_param_value(n + "\x00" * 3, 1.0)  # MAVLink pads param_id with NULs
    assert g.due(10.5, 5.0) and g.missing() == []
    assert g.report().startswith("autopilot gains: MC_ROLL_P 1")


def test_differences_beyond_the_tolerance_are_found_and_within_it_not():
    g = gains()
    g.on_param_value("MC_ROLL_P", 6.5 * 1.1)     # 10 % off: within 20 %
    g.on_param_value("MC_PITCH_P", 3.25)         # half: reported
    g.on_param_value("MPC_THR_HOVER", 0.65)      # 30 % over the map's 0.5: reported
    g.on_param_value("MC_ROLLRATE_P", 0.15)      # the autopilot's own units: never compared
    d = {name: (v, ref) for name, v, ref, _ in g.differences()}
    assert set(d) == {"MC_PITCH_P", "MPC_THR_HOVER"}
    assert d["MC_PITCH_P"] == (3.25, 6.5) and d["MPC_THR_HOVER"] == (0.65, 0.5)


def test_ardupilot_names_map_to_the_same_figures():
    g = gains("ardupilot")
    assert "ATC_ANG_RLL_P" in g.names and "MOT_THST_HOVER" in g.names and "MC_ROLL_P" not in g.names
    for n, v in (("ATC_ANG_RLL_P", 4.5), ("ATC_ANG_PIT_P", 4.5), ("ATC_ANG_YAW_P", 4.5)):
        g.on_param_value(n, v)
    assert g.attitude_p() == (4.5, 4.5, 4.5)
    assert {n for n, *_ in g.differences()} == {"ATC_ANG_RLL_P", "ATC_ANG_PIT_P", "ATC_ANG_YAW_P"}
    with pytest.raises(ValueError, match="px4 or ardupilot"):
        AutopilotGains("betaflight", (1, 1, 1), 0.5, 0.2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_answers_are_refused_and_said(bad):
    g = gains()
    assert not g.on_param_value("MC_ROLL_P", bad)
    assert "MC_ROLL_P" in g.missing() and "refused: MC_ROLL_P" in g.report()


def test_attitude_p_only_when_all_three_came_and_are_plausible():
    g = gains()
    g.on_param_value("MC_ROLL_P", 5.0)
    g.on_param_value("MC_PITCH_P", 5.0)
    assert g.attitude_p() is None                     # the yaw P missing
    g.on_param_value("MC_YAW_P", 1e6)                 # absurd
    assert g.attitude_p() is None
    g.on_param_value("MC_YAW_P", 2.0)
    assert g.attitude_p() == (5.0, 5.0, 2.0)


def test_unknown_names_and_late_answers_change_nothing():
    g = gains()
    assert not g.on_param_value("COM_OF_LOSS_T", 1.0)
    g.requested(0.0)
    assert g.due(5.0, 5.0)  # the timeout: final with what came (nothing)
    g.final = True
    assert not g.on_param_value("MC_ROLL_P", 5.0) and g.values == {}
    assert "not answered: MC_ROLL_P" in g.report()


# -- over UDP ---------------------------------------------------------------------------------
def _fly(tmp_path, controller_toml: str, sitl_args: list, seconds: float):
    from pymavlink import mavutil

    from roam_mav.harness.demo import Flight
    tmp_path.mkdir(parents=True, exist_ok=True)
    ctrl = tmp_path / "controller.toml"
    ctrl.write_text(controller_toml)
    svc = tmp_path / "service.toml"
    svc.write_text(f'base = "service_demo"\ncontroller_preset = {json.dumps(str(ctrl))}\n')
    with Flight("roam", tmp_path, sitl_config="sitl", service_config=str(svc),
                extra_sitl=sitl_args) as f:
        f.start()
        f.takeoff()
        f.wait_engaged()
        f.fly(seconds)
        assert f.stop_service() == 0
        out = f.svc.output()
        tlog = f.tlog()
    # the service's tlog: the autopilot's answers, our STATUSTEXTs, the live NPE
    conn = mavutil.mavlink_connection(str(tlog))
    params, texts, npe = {}, [], []
    while (m := conn.recv_msg()) is not None:
        mt, src = m.get_type(), (m.get_srcSystem(), m.get_srcComponent())
        if mt == "PARAM_VALUE" and src == (1, 1):
            params[m.param_id] = m.param_value
        elif mt == "STATUSTEXT" and src == (1, 191):
            texts.append(m.text)
        elif mt == "NAMED_VALUE_FLOAT" and m.name == "RM_NPE":
            npe.append(m.value)
    return out, texts, params, float(np.mean(npe[len(npe) // 3:])) if npe else float("nan")


def test_gains_that_differ_are_reported_and_with_from_autopilot_taken(tmp_path):
    """A SITL whose attitude P (4.0, 4.0, 1.8) differs from the preset's (6.5, 6.5, 2.8), its
    rate loop as the preset models it: the service reads the gains (they land in its tlog),
    says the difference in its log and a STATUSTEXT; with from_autopilot it flies the
    autopilot's attitude P, and tracks better than with the preset's."""
    sitl = ["--set", "inner_loop.attitude_p=[4.0, 4.0, 1.8]"]
    base = 'base = "attitude"\n'
    out0, texts0, params0, npe0 = _fly(tmp_path / "preset", base, sitl, 12.0)
    take = base + "\n[mpc.attitude_loop]\nfrom_autopilot = true\n"
    out1, texts1, params1, npe1 = _fly(tmp_path / "taken", take, sitl, 12.0)
    print(f"attitude P 4.0, 4.0, 1.8, 12 s: NPE {npe0:.4f} m with the preset's 6.5, 6.5, 2.8, "
          f"{npe1:.4f} m with the autopilot's")
    assert params0["MC_ROLL_P"] == pytest.approx(4.0) and params0["MC_YAWRATE_P"] > 0
    assert "autopilot gains: MC_ROLL_P 4" in out0
    assert "autopilot MC_PITCH_P = 4, mpc.attitude_loop.attitude_p[1] = 6.5" in out0
    assert any("MC_ROLL_P 4 vs model 6.5" in t for t in texts0), texts0
    assert "the autopilot's" not in out0
    assert "mpc.attitude_loop.attitude_p = (4.0, 4.0, 1.8), the autopilot's" in out1
    assert any("attitude P 4 4 1.8 taken" in t for t in texts1), texts1
    assert npe1 < npe0


def test_a_model_that_matches_is_not_reported(tmp_path):
    out, texts, params, _ = _fly(tmp_path, 'base = "attitude"\n', [], 4.0)
    assert "autopilot gains: MC_ROLL_P 6.5" in out and "apart" not in out
    assert not any("vs model" in t for t in texts), texts


def test_ardupilot_needs_guid_options_bit_3_and_follows_its_changes():
    g = gains("ardupilot")
    assert "GUID_OPTIONS" in g.names and "MOT_THST_HOVER" in g.names
    only = AutopilotGains("ardupilot", (6.5, 6.5, 2.8), 0.5, 0.2, read_gains=False)
    assert only.names == ["GUID_OPTIONS", "MOT_THST_HOVER"]              # read_gains false
    assert AutopilotGains("px4", (6.5, 6.5, 2.8), 0.5, 0.2, read_gains=False).names == []
    assert gains("px4").thrust_block() is None and gains("px4").hover_start() is None
    g.requested(0.0)
    assert g.thrust_block() == "waiting for GUID_OPTIONS"
    g.on_param_value("GUID_OPTIONS", 0.0)
    assert g.thrust_block() == "waiting for the autopilot's parameters"   # not final yet
    g.final = True
    assert g.thrust_block() == "GUID_OPTIONS 0 lacks bit 3 (8): thrust would be a climb rate"
    assert g.on_param_value("GUID_OPTIONS", 12.0)                        # followed after final
    assert g.thrust_block() is None
    assert not g.on_param_value("ATC_ANG_RLL_P", 3.0)                    # the gains are not
    g2 = gains("ardupilot")
    g2.requested(0.0)
    assert g2.due(5.0, 5.0)
    g2.final = True
    assert "not answered" in g2.thrust_block()                          # timed out: refused
    for v, want in ((0.42, 0.42), (0.01, None), (math.nan, None)):
        g3 = gains("ardupilot")
        g3.on_param_value("MOT_THST_HOVER", v)
        assert g3.hover_start() == want
