"""The SITL's airframe from one place (sitl/airframe.py, issue 12 deliverable 6): the altered
airframes, the true values ``roam-sitl --print-airframe`` reports, and the thrust curve."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from roam_mav.configio import ConfigError
from sitl import airframe
from sitl.config import load_sitl_config
from sitl.control import InnerLoop, PositionLoop
from sitl.env import QuadrotorEnv
from sitl.main import main
from sitl.plant import Airframe

ROOT = Path(__file__).resolve().parent.parent


def test_variants_in_process_and_as_set_args_are_the_same_airframe():
    base = load_sitl_config("sitl_calm")
    for name in airframe.VARIANTS:
        cfg = airframe.config(name, "sitl_calm")
        args = airframe.set_args(name, base)
        o = {}
        assert args[0::2] == ["--set"] * (len(args) // 2)
        for v in args[1::2]:
            key, val = v.split("=", 1)
            sec, fld = key.split(".")
            o.setdefault(sec, {})[fld] = json.loads(val)
        again = load_sitl_config("sitl_calm", o)
        assert (again.vehicle, again.inner_loop) == (cfg.vehicle, cfg.inner_loop), name
    m = airframe.config("mass+30")
    assert m.vehicle.mass_kg == pytest.approx(0.65 * 1.3)
    s = airframe.config("slow-loops")
    assert s.inner_loop.attitude_p == (3.25, 3.25, 1.4) and s.inner_loop.rate_p == (9.0, 9.0, 5.0)
    with pytest.raises(ConfigError, match="airframe"):
        airframe.overrides("heavy")


def test_print_airframe_json_reports_the_true_and_derived_values(capsys):
    assert main(["--print-airframe", "json", "--set", "vehicle.thrust_max_n=10.2"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["vehicle"]["thrust_max_n"] == 10.2 and d["vehicle"]["mass_kg"] == 0.65
    assert d["derived"]["hover_thrust"] == pytest.approx(0.65 * 9.81 / 10.2)
    assert d["derived"]["thrust_accel_m_s2"] == pytest.approx(10.2 / 0.65)
    assert d["derived"]["rate_tau_s"][0] == pytest.approx(1.25 / 18.0)
    assert d["inner_loop"]["attitude_p"] == [6.5, 6.5, 2.8]


def test_print_airframe_toml_loads_back_as_the_same_airframe(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sitl.main", "--print-airframe",
                        *airframe.set_args("slow-loops")], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    doc = tomllib.loads(r.stdout)
    doc.pop("derived")
    p = tmp_path / "airframe.toml"
    p.write_text(r.stdout.split("# derived")[0])
    cfg = load_sitl_config(p)
    want = airframe.config("slow-loops")
    assert (cfg.vehicle, cfg.inner_loop) == (want.vehicle, want.inner_loop)
    r = subprocess.run([sys.executable, "-m", "sitl.main", "--print-airframe", "--set",
                        "vehicle.thrust_curve_factor=1.5"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "vehicle.thrust_curve_factor" in r.stderr


@pytest.mark.parametrize("F", [0.0, 0.3, 1.0])
def test_thrust_curve_inverse_and_hover(F):
    cfg = load_sitl_config("sitl_calm", {"vehicle": {"thrust_curve_factor": F}})
    v = cfg.vehicle
    for t in (0.0, 0.1, 0.5, 0.9, 1.0):
        assert v.thrust_norm(v.thrust_n(t)) == pytest.approx(t, abs=1e-12)
    assert v.thrust_n(v.hover_thrust_norm) == pytest.approx(v.mass_kg * v.gravity_m_s2)
    if F:
        assert v.hover_thrust_norm > v.mass_kg * v.gravity_m_s2 / v.thrust_max_n
    # the inner loop's collective and the position loop's inverse read the same curve
    inner = InnerLoop(cfg, Airframe(cfg))
    f = inner.update(0.004, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), v.hover_thrust_norm,
                     q_sp=(1.0, 0.0, 0.0, 0.0))
    assert sum(f) == pytest.approx(v.mass_kg * v.gravity_m_s2, rel=1e-9)
    _, thr = PositionLoop(cfg).update(0.004, (0, 0, -2), (0, 0, 0), (0, 0, -2), 0.0)
    assert thr == pytest.approx(v.hover_thrust_norm, rel=1e-9)
    # level at the hover throttle it stays (2 s)
    env = QuadrotorEnv(cfg, max_steps=10**6)
    obs, _ = env.reset(seed=0)
    for _ in range(100):
        obs, _, term, _, _ = env.step((0.0, 0.0, 0.0, env.hover_thrust))
        assert not term
    assert abs(obs[2] + 2.5) < 0.01 and math.isfinite(obs[5])
