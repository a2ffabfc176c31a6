"""The identification manoeuvre end to end (issue 12, deliverables 2 and 6): roam-sitl
(lockstep, calm air, an altered airframe through --set) and roam-mav run with
mission.kind = "identify" as two processes over loopback UDP; roam-mav identify on the
service's tlog against the SITL's truth (sitl.airframe.truth); the paper's path flown in
process with the identified preset. And the manoeuvre's refusal, abort and interruption on the
real link. The figures: python -m roam_mav.harness.sitlcheck --npe."""

from __future__ import annotations

import json

import pytest

from roam_mav.harness.demo import Flight
from roam_mav.harness.sitlcheck import AIRFRAMES, fly_identification, npe_figures, rows


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    out = tmp_path_factory.mktemp("idmission")
    res = {}
    for name in AIRFRAMES:
        r = fly_identification(name, out)
        r["npe"] = npe_figures(r, out)
        res[name] = r
    return res


@pytest.mark.parametrize("name", AIRFRAMES)
def test_truth_recovered_from_one_manoeuvre(flights, name):
    r = flights[name]
    assert any(t.startswith("identify starts") for t in r["statustexts"]), r["statustexts"]
    assert any(t.startswith("identify done") for t in r["statustexts"]), r["statustexts"]
    for fig, truth, val, err, bound in rows(r):
        if bound is not None:
            assert val is not None and abs(err) <= bound, (name, fig, truth, val)
    P = r["identified"]
    for i in range(3):  # and the fits are good ones, not a lucky figure
        assert P["mpc.attitude_loop.attitude_p"]["fit"][i]["r2"] > 0.99
    assert P["identified.hover_thrust"]["fit"]["r2"] > 0.95


@pytest.mark.parametrize("name", AIRFRAMES)
def test_identified_preset_flies_the_paper_path_like_the_truth(flights, name):
    n = flights[name]["npe"]
    assert n["identified"] <= 1.3 * n["true"], n
    if name == "slow-loops":  # the airframe the shipped preset does not fit
        assert n["default"] > 5 * n["identified"], n


def test_slow_loops_told_apart(flights):
    p = [flights[k]["identified"]["mpc.attitude_loop.attitude_p"]["value"][0]
         for k in ("mass+30", "slow-loops")]
    assert 1.7 < p[0] / p[1] < 2.3


def _service_config(tmp_path, identify: str) -> str:
    p = tmp_path / "service.toml"
    p.write_text(f'base = "service_demo"\n\n[mission]\nkind = "identify"\n\n[mission.identify]\n{identify}\n')
    return str(p)


def _summary(tlog):
    return json.loads(tlog.with_name(f"{tlog.stem}.summary.json").read_text())


# the MPC holds the point against the doublets: the vehicle tilts some 3 deg for an 8 deg doublet
# and stays within 2 cm, so a tight offset margin is what trips the abort here (the tilt and
# altitude ones: tests/test_service_manoeuvre.py)
@pytest.mark.parametrize("identify, text, counter", [
    ("min_altitude_m = 3.0", "identify refused: alt 2.", "identify_refused"),
    ("max_offset_m = 0.01", "identify aborted: offset", "identify_aborted")])
def test_refused_or_aborted_on_the_link_and_the_hold_goes_on(tmp_path, identify, text, counter):
    with Flight("roam", tmp_path, sitl_config="sitl_calm",
                service_config=_service_config(tmp_path, identify)) as f:
        f.start()
        f.takeoff()
        f.wait_engaged()
        f.fly(8.0)  # fly() fails if the vehicle left OFFBOARD: the service holds on
        p0 = f.gcs.pos
        f.fly(22.0)  # past the manoeuvre's end (engaged + 3 s settle + 16 s)
        p1 = f.gcs.pos
        assert f.stop_service() == 0
        log = f.svc.output()
        tlog = f.tlog()
    assert text in log, log[-3000:]
    c = _summary(tlog)["counters"]
    assert c.get(counter) == 1 and c.get("step_errors", 0) == 0
    assert c.get("identify_setpoints", 0) < 270  # the whole manoeuvre has 270 (5.4 s)
    assert max(abs(a - b) for a, b in zip(p0, p1, strict=True)) < 0.1
    # and the STATUSTEXT went out (the service's own tlog: it sent it)
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    texts = []
    while (msg := m.recv_match(type="STATUSTEXT")) is not None:
        if msg.get_srcComponent() == 191:
            texts.append(msg.text)
    assert any(text in t for t in texts), texts


def test_interrupted_by_stale_telemetry_is_not_resumed(tmp_path):
    extra = ["--set", "faults.telemetry_dropout_start_s=[7.0]",
             "--set", "faults.telemetry_dropout_duration_s=[1.5]"]
    with Flight("roam", tmp_path, sitl_config="sitl_calm", extra_sitl=extra,
                service_config=_service_config(tmp_path, "")) as f:
        f.start()
        f.takeoff()
        t_eng = f.wait_engaged()
        assert t_eng + 3.0 < 7.0, "the manoeuvre must be running when the dropout comes"
        gcs = f.gcs
        gcs.wait(lambda: gcs.sim_t > 9.0 and gcs.offboard(), 60, "the re-engagement")
        gcs.wait(lambda: gcs.sim_t > 27.0, 60, "the rest of the manoeuvre's time")
        assert gcs.offboard()
        assert f.stop_service() == 0
        log = f.svc.output()
        tlog = f.tlog()
    assert "identify starts" in log and "identify aborted: state stale" in log, log[-3000:]
    assert log.count("identify starts") == 1 and "identify done" not in log
    c = _summary(tlog)["counters"]
    assert 0 < c["identify_setpoints"] < 150 and c["identify_aborted"] == 1
