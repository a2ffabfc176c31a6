"""``roam-mav identify`` on SITL flights with known truth, through a tlog, and on the public logs.

The SITL flights (tests/identify_flights.py) are the SITL's own vehicle in process with a short
manoeuvre (roll and pitch doublets, yaw and thrust steps) on altered airframes; the figures
asserted are looser than what is measured (the closing note of issue 12 has those) only where
the measured error is itself close to the bound.
"""

from __future__ import annotations

import os
import struct
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import PUBLIC_LOGS as LOGS  # noqa: E402
from conftest import public_logs  # noqa: E402
from identify_flights import airframe, fly_manoeuvre, truth  # noqa: E402

from roam_mav.config import load_config  # noqa: E402
from roam_mav.identify import identify  # noqa: E402
from roam_mav.identify.cli import main, preset_text  # noqa: E402
from roam_mav.logs import LogError, read_log  # noqa: E402


def _rel(a, b):
    return abs(a - b) / abs(b)


@pytest.fixture(scope="module")
def flights():
    out = {}
    for kind in ("default", "mass+30", "thrust-20", "slow-loops"):
        cfg = airframe(kind)
        log, raw = fly_manoeuvre(cfg)
        out[kind] = (cfg, log, raw, identify([log], mass_kg=cfg.vehicle.mass_kg))
    return out


@pytest.mark.parametrize("kind", ["default", "mass+30", "thrust-20", "slow-loops"])
def test_sitl_truth_recovered(flights, kind):
    cfg, _, _, r = flights[kind]
    tr = truth(cfg)
    P = r.params
    assert _rel(P["identified.hover_thrust"]["value"], tr["hover_thrust"]) < 0.01
    assert _rel(P["vehicle.thrust_max_n"]["value"], cfg.vehicle.thrust_max_n) < 0.02
    assert P["identified.hover_thrust"]["fit"]["r2"] > 0.95
    for i in (0, 1):  # roll, pitch: the attitude-input model's form (measured: within 2 %)
        assert _rel(P["mpc.attitude_loop.rate_tau_s"]["value"][i], tr["rate_tau_s"][i]) < 0.05
        assert _rel(P["mpc.attitude_loop.attitude_p"]["value"][i], tr["attitude_p"][i]) < 0.05
        assert P["mpc.attitude_loop.rate_tau_s"]["fit"][i]["r2"] > 0.99
    # yaw (measured: tau within 4.2 %, P within 1 %)
    assert _rel(P["mpc.attitude_loop.rate_tau_s"]["value"][2], tr["rate_tau_s"][2]) < 0.08
    assert _rel(P["mpc.attitude_loop.attitude_p"]["value"][2], tr["attitude_p"][2]) < 0.05
    lag = P["mpc.attitude_loop.rotor_lag_s"]["value"]
    assert 0.0 < lag <= 0.03
    # the manoeuvre holds position: too little speed for the drag, and it says so
    assert P["vehicle.drag_n_s_m"]["value"][0] is None
    assert "too little x speed" in P["vehicle.drag_n_s_m"]["fit"][0]["reason"]


@pytest.mark.parametrize("F", [0.3, 0.6])
def test_thrust_curve_truth_recovered(F):
    """The SITL's thrust curve (vehicle.thrust_curve_factor, THR_MDL_FAC form) against the fit
    of the same form (measured: 0.283 and 0.583; -0.02 on the linear airframe)."""
    from sitl.config import load_sitl_config

    cfg = load_sitl_config("sitl_calm", {"vehicle": {"thrust_curve_factor": F}})
    log, _ = fly_manoeuvre(cfg)
    P = identify([log], mass_kg=cfg.vehicle.mass_kg).params
    assert abs(P["identified.thrust_curve_factor"]["value"] - F) < 0.04
    assert _rel(P["identified.hover_thrust"]["value"], cfg.vehicle.hover_thrust_norm) < 0.01


def test_slow_loops_are_told_apart(flights):
    """The slow airframe's identified time constants differ from the default's as the truth does."""
    d = flights["default"][3].params["mpc.attitude_loop.rate_tau_s"]["value"][0]
    s = flights["slow-loops"][3].params["mpc.attitude_loop.rate_tau_s"]["value"][0]
    assert 1.7 < s / d < 2.3


def test_preset_loads_and_names_sources(flights, tmp_path):
    cfg, _, _, r = flights["thrust-20"]
    p = tmp_path / "vehicle.toml"
    p.write_text(preset_text(r))
    c = load_config(p)
    assert abs(c.vehicle.thrust_max_n - cfg.vehicle.thrust_max_n) / cfg.vehicle.thrust_max_n < 0.02
    assert c.mpc.u_max[0] <= c.vehicle.thrust_max_n
    text = p.read_text()
    assert 'base = "attitude"' in text and "r2 " in text and "not identified" in text


def test_drag_from_a_moving_flight():
    cfg = airframe("default")
    log, _ = fly_manoeuvre(cfg, duration_s=20.0, path_speed_m_s=1.5)
    r = identify([log], mass_kg=cfg.vehicle.mass_kg)
    kx = r.params["vehicle.drag_n_s_m"]["value"][0]
    # a slow steady speed tells the drag only roughly (the speed barely varies): within 50 %
    if kx is None:
        pytest.fail(f"drag x not identified: {r.params['vehicle.drag_n_s_m']['fit'][0]}")
    assert abs(kx - cfg.vehicle.drag_n_s_m[0]) < 0.5 * cfg.vehicle.drag_n_s_m[0] + 0.02


def _write_tlog(path, raw, t0_us=1_700_000_000_000_000, offboard_from_s=0.0):
    """The flight as the service logs it: ATTITUDE + LOCAL_POSITION_NED from the autopilot,
    then the SET_ATTITUDE_TARGET answering them from component 191, a 1 Hz HEARTBEAT (in
    POSCTL before ``offboard_from_s``, OFFBOARD after)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    from roam_mav import frames

    ml = mavutil.mavlink
    ap = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    cc = ml.MAVLink(None, srcSystem=1, srcComponent=191)
    with open(path, "wb") as f:
        def rec(t, mav, msg):
            f.write(struct.pack(">Q", int(t0_us + t * 1e6)) + msg.pack(mav))
        last_hb = -1.0
        for row, sp in zip(raw["rows"], raw["setpoints"], strict=True):
            t = row[0]
            tb = int(round(t * 1000))
            if t - last_hb >= 1.0 or (last_hb < offboard_from_s <= t):
                main_mode = 6 if t >= offboard_from_s else 3
                rec(t, ap, ml.MAVLink_heartbeat_message(2, 12, 128 | 1, main_mode << 16, 4, 3))
                last_hb = t
            rec(t, ap, ml.MAVLink_attitude_message(tb, *row[1:7]))
            rec(t, ap, ml.MAVLink_local_position_ned_message(tb, *row[7:13]))
            q = frames.quat_from_euler(*sp[1:4])
            rec(t + 3e-4, cc, ml.MAVLink_set_attitude_target_message(tb, 1, 1, 7, list(q), 0, 0, 0, sp[4]))


def test_tlog_round_trip(flights, tmp_path):
    cfg, log, raw, r0 = flights["mass+30"]
    p = tmp_path / "flight.tlog"
    _write_tlog(p, raw)
    lg = read_log(p)
    assert lg.kind == "tlog" and lg.vehicle == "multirotor" and lg.autopilot == "px4"
    assert "SET_ATTITUDE_TARGET" in lg.sources["attitude_sp"]
    r = identify([lg], mass_kg=cfg.vehicle.mass_kg)
    h0, h = r0.params["identified.hover_thrust"]["value"], r.params["identified.hover_thrust"]["value"]
    assert abs(h - h0) < 1e-3, (h, h0)   # float32 on the wire, nothing else
    assert _rel(h, truth(cfg)["hover_thrust"]) < 0.01
    j = tmp_path / "id.json"
    out = tmp_path / "vehicle.toml"
    assert main([str(p), "--mass-kg", str(cfg.vehicle.mass_kg), "--json", str(j), "--out", str(out),
                 "--plots", str(tmp_path / "plots")]) == 0
    import json

    d = json.loads(j.read_text())
    for key in ("identified.hover_thrust", "vehicle.thrust_max_n", "mpc.attitude_loop.rate_tau_s",
                "mpc.attitude_loop.attitude_p", "mpc.attitude_loop.rotor_lag_s", "vehicle.drag_n_s_m"):
        assert set(d["params"][key]) == {"value", "std", "fit"}, key
    assert d["segments_used"] and isinstance(d["excluded"], list)
    assert (tmp_path / "plots" / "thrust.png").stat().st_size > 1000
    assert (tmp_path / "plots" / "attitude.png").stat().st_size > 1000
    load_config(out)


def test_setpoints_outside_offboard_are_not_used(flights, tmp_path):
    """Sent before the autopilot is in OFFBOARD (the neutral stream, its own takeoff), a
    SET_ATTITUDE_TARGET is not what it flew: left out, and the log says so."""
    cfg, _, raw, _ = flights["default"]
    p = tmp_path / "flight.tlog"
    _write_tlog(p, raw, offboard_from_s=5.0)
    lg = read_log(p)
    sp = lg.get("attitude_sp")
    assert sp[0, 0] >= 5.0 - 1e-6 and len(sp) == pytest.approx(len(raw["setpoints"]) - 250, abs=2)
    assert any("outside the autopilot's offboard mode" in n for n in lg.notes)
    r = identify([lg], mass_kg=cfg.vehicle.mass_kg)
    assert r.segments_used[0]["t0"] >= 5.0 - 1e-6
    assert _rel(r.params["identified.hover_thrust"]["value"], truth(cfg)["hover_thrust"]) < 0.01


def test_ground_segments_are_excluded(flights, tmp_path):
    """Disarmed and idle stretches are not used, and the report says why."""
    cfg, log, raw, _ = flights["default"]
    import numpy as np

    t = log.get("attitude")[:, 0]
    log.set("armed", [t[0], t[0] + 5.0], [[0.0, 1.0]], "test")
    r = identify([log], mass_kg=cfg.vehicle.mass_kg)
    assert r.segments_used[0]["t0"] >= t[0] + 5.0 - 1e-9
    assert any(e["reason"] == "disarmed" for e in r.excluded)
    assert np.isfinite(r.params["identified.hover_thrust"]["value"])
    log.series.pop("armed")


def _one_line(capsys, *needles):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("roam-mav identify: error: ")
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


def test_bad_input_one_line(tmp_path, capsys):
    assert main([str(tmp_path / "nope.tlog")]) == 2
    _one_line(capsys, "nope.tlog", "no such file")
    (tmp_path / "t.txt").write_text("hello\n")
    assert main([str(tmp_path / "t.txt")]) == 2
    _one_line(capsys, "t.txt", "not a tlog")
    (tmp_path / "bad.ulg").write_bytes(b"ULog\x01\x12\x35" + b"\x00" * 50)
    assert main([str(tmp_path / "bad.ulg")]) == 2
    _one_line(capsys, "bad.ulg", "ULog")
    (tmp_path / "bad.bin").write_bytes(b"\xa3\x95" + b"\x00" * 100)
    assert main([str(tmp_path / "bad.bin")]) == 2
    _one_line(capsys, "bad.bin", "DataFlash")
    assert main([str(tmp_path / "t.txt"), "--mass-kg", "-1"]) == 2
    _one_line(capsys, "--mass-kg")


def _shared():
    return public_logs()


EXPECT_REFUSED = {
    "jordinaa_supervisor_px4.tlog": "fixed-wing",
    "marcusuwa_eaics_arduplane.tlog": "fixed-wing",
    "mcconachie_cubeorange.tlog.raw": "raw MAVLink stream",
    "mcconachie_cubeorange.tlog": "no airborne stretch",
    "pyulog_sample_appended_multiple.ulg": "no airborne stretch",
    "uav_sysid_00000002.BIN": "no airborne stretch",
    "uav_sysid_00000002_head256k.BIN": "no airborne stretch",
}


def test_every_public_log(capsys, tmp_path):
    """No traceback (in process: any exception fails), a clear refusal, or sane figures."""
    for p in _shared():
        rc = main([str(p), "--json", str(tmp_path / f"{p.name}.json"),
                   "--out", str(tmp_path / f"{p.name}.toml")])
        cap = capsys.readouterr()
        if p.name in EXPECT_REFUSED:
            assert rc == 2, (p.name, cap.out[-500:])
            lines = cap.err.strip().splitlines()
            assert len(lines) == 1 and p.name in lines[0] and EXPECT_REFUSED[p.name] in lines[0], lines
            continue
        assert rc == 0, (p.name, cap.err)
        import json

        d = json.loads((tmp_path / f"{p.name}.json").read_text())
        h = d["params"]["identified.hover_thrust"]
        assert h["value"] is None or 0.05 < h["value"] < 0.95, (p.name, h)
        assert h["value"] is not None or h["fit"].get("reason"), (p.name, h)
        load_config(tmp_path / f"{p.name}.toml")


def test_px4_ulog_hover_thrust(capsys):
    """The PX4 sample log lifts for about a second on a thrust command of 0.08-0.27 while the
    estimator's vertical acceleration stays near zero: nothing a hover thrust can be fitted to,
    and the report says so beside the log's own MPC_THR_HOVER."""
    if not (LOGS / "pyulog_sample_log_small.ulg").is_file():
        pytest.skip(f"the public logs are not here ({LOGS})")
    r = identify([read_log(LOGS / "pyulog_sample_log_small.ulg")])
    h = r.params["identified.hover_thrust"]
    assert h["value"] is None and "explains too little" in h["fit"]["reason"]
    assert r.params["identified.autopilot_own"]["value"]["MPC_THR_HOVER"] == pytest.approx(0.45)
    assert any("landed" in e["reason"] for e in r.excluded)


def test_not_a_log_raises_logerror(tmp_path):
    with pytest.raises(LogError, match="directory"):
        read_log(tmp_path)


def test_cli_subprocess_one_line(tmp_path):
    """Through the console entry point: a refusal is one line on stderr, exit 2, no traceback."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(root))
    (tmp_path / "zeros.tlog").write_bytes(bytes(4096))
    r = subprocess.run([sys.executable, "-m", "roam_mav.cli", "identify", str(tmp_path / "zeros.tlog")],
                       env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "zeros.tlog" in lines[0] and "all zero" in lines[0], lines


def test_identified_preset_flies_like_the_truth(flights, tmp_path):
    """The paper's path on the slow-loop airframe (under the SITL's disturbance) with the preset
    identified from the manoeuvre: NPE within 1.3x of the same flight with the true parameters,
    and far below the shipped preset's (measured 0.0071 / 0.0076 / 0.128 m)."""
    import dataclasses

    from roam_mav.harness.closedloop import fly
    from sitl.config import load_sitl_config

    cfg, _, _, r = flights["slow-loops"]
    scfg = dataclasses.replace(load_sitl_config(), vehicle=cfg.vehicle, inner_loop=cfg.inner_loop)
    tr = truth(cfg)
    true_p = tmp_path / "true.toml"
    true_p.write_text(
        'base = "attitude"\n[mpc.attitude_loop]\n'
        f"attitude_p = {list(tr['attitude_p'])}\nrate_tau_s = {list(tr['rate_tau_s'])}\n"
        f"rotor_lag_s = {tr['rotor_lag_s']}\n")
    ident_p = tmp_path / "identified.toml"
    ident_p.write_text(preset_text(r))
    npe = {name: fly(load_config(p), "roam", sitl_cfg=scfg, duration_s=30.0).npe_avg_m
           for name, p in (("true", true_p), ("identified", ident_p), ("shipped", "attitude"))}
    assert npe["identified"] <= 1.3 * npe["true"], npe
    assert npe["shipped"] > 5 * npe["identified"], npe


def test_readers_on_public_logs():
    """Each format into the one structure: NED/FRD in rad on the vehicle's clock, sources named."""
    _shared()
    u = read_log(LOGS / "pyulog_sample_log_small.ulg")
    assert (u.kind, u.autopilot, u.vehicle) == ("ulog", "px4", "multirotor")
    assert u.sources["thrust"] == "actuator_controls_0 control[3]"
    assert len(u.get("attitude")) == 1298 and u.params["MC_ROLL_P"] == pytest.approx(6.5)
    b = read_log(LOGS / "uav_sysid_00000002.BIN")
    assert (b.kind, b.autopilot, b.vehicle) == ("dataflash", "ardupilot", "multirotor")
    att = b.get("attitude")
    assert len(att) == 152 and abs(att[:, 1:3]).max() < 0.5   # degrees in the log, rad here
    assert b.sources["position"].startswith("XKF1") and "MOT_THST_HOVER" in b.params
    h = read_log(LOGS / "uav_sysid_00000002_head256k.BIN")
    assert 0 < len(h.get("attitude")) < len(att)              # truncated: read up to its end
    t = read_log(LOGS / "lucagemma_masterthesis_crlf.tlog")
    assert any(n.startswith("damaged:") for n in t.notes) and t.has("attitude")
    assert t.sources["thrust"] == "VFR_HUD throttle (whole percent)"


def test_plots_without_matplotlib_is_one_line(monkeypatch, tmp_path, capsys):
    import roam_mav.extras as extras

    monkeypatch.setattr(extras, "installed", lambda m: m != "matplotlib")
    assert main([str(tmp_path / "any.tlog"), "--plots", str(tmp_path / "p")]) == 2
    _one_line(capsys, "--plots", "roam-mav[plots]")
