"""Presets as package data, base chains from anywhere, and ``roam-mav config show``."""

from __future__ import annotations

import importlib.resources
import json
from pathlib import Path

import pytest
from conftest import PRESETS

from roam_mav.cli import main as cli
from roam_mav.config import load_config
from roam_mav.configcmd import resolve
from roam_mav.configio import ConfigError, config_dirs, load_chain, preset_names, preset_path
from roam_mav.service.config import load_service_config
from sitl.config import load_sitl_config

REPO = Path(__file__).resolve().parent.parent


def test_presets_are_package_data():
    pkg = importlib.resources.files("roam_mav") / "presets"
    for name in PRESETS:
        p = preset_path(name)
        assert p == pkg / f"{name}.toml" and p.is_file()
    assert set(PRESETS) <= set(preset_names())
    assert config_dirs()[0] == pkg


def test_configs_dir_is_the_package_presets():
    """configs/, where users look in a checkout, is the package's presets, not a copy."""
    configs = REPO / "configs"
    assert configs.resolve() == (REPO / "roam_mav" / "presets").resolve()
    assert sorted(p.name for p in configs.glob("*.toml")) == sorted(f"{n}.toml" for n in PRESETS)


def test_user_file_with_a_preset_base_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # far from the checkout: the base is found as package data
    (tmp_path / "site").mkdir()
    user = tmp_path / "site" / "mine.toml"
    user.write_text('base = "attitude"\n[mpc]\nbackend = "osqp"\n[sim]\nduration_s = 5.0\n')
    top = tmp_path / "top.toml"
    top.write_text('base = "site/mine.toml"\n[vehicle]\nmass_kg = 0.7\n')
    cfg = load_config(str(top))
    assert (cfg.mpc.backend, cfg.mpc.input_model, cfg.vehicle.mass_kg) == ("osqp", "attitude", 0.7)
    res = resolve(str(top))
    src = {k: s for k, _, s in res["values"]}
    assert res["kind"] == "controller"
    assert res["chain"] == [str(top), str(user), *(str(preset_path(n)) for n in ("attitude", "tuned",
                                                                                  "paper"))]
    assert src["vehicle.mass_kg"] == str(top)
    assert src["mpc.backend"] == str(user) and src["sim.duration_s"] == str(user)
    assert src["mpc.input_model"] == str(preset_path("attitude"))
    assert src["mpc.prediction_horizon"] == str(preset_path("tuned"))
    assert src["vehicle.gravity_m_s2"] == str(preset_path("paper"))
    assert src["mpc.yaw_bin_deg"] == "default"  # set by no file: the schema's default
    assert src["name"] == "(the file's name)" and dict((k, v) for k, v, _ in res["values"])["name"] == "top"


def test_service_and_sitl_files_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    s = tmp_path / "svc.toml"
    s.write_text('base = "service"\n[link]\nconnect = "udpin:0.0.0.0:14540"\n')
    assert load_service_config(str(s)).link.connect == "udpin:0.0.0.0:14540"
    assert load_service_config(str(s)).controller_config().name == "attitude"
    v = tmp_path / "plant.toml"
    v.write_text('base = "sitl_calm"\nseed = 4\n')
    assert load_sitl_config(str(v)).seed == 4
    assert resolve(str(s))["kind"] == "service" and resolve(str(v))["kind"] == "sitl"
    src = {k: x for k, _, x in resolve(str(v))["values"]}
    assert src["seed"] == str(v)
    assert src["disturbance.amplitude"] == str(preset_path("sitl_calm"))
    assert src["links"] == str(preset_path("sitl")) and src["telemetry.sys_status_hz"] == "default"


def test_chain_sources_where_a_file_replaces_a_table(tmp_path):
    (tmp_path / "a.toml").write_text("x = 1\n[t]\nu = 1\nv = 2\n")
    (tmp_path / "b.toml").write_text('base = "a.toml"\nt = 5\n[x]\nw = 3\n')
    raw, src, chain = load_chain(tmp_path / "b.toml")
    assert raw == {"x": {"w": 3}, "t": 5}
    assert src == {"t": str(tmp_path / "b.toml"), "x.w": str(tmp_path / "b.toml")}
    assert chain == [tmp_path / "b.toml", tmp_path / "a.toml"]


def test_bad_base_names_the_key_and_file(tmp_path):
    f = tmp_path / "f.toml"
    f.write_text('base = "nosuch"\n')
    with pytest.raises(ConfigError) as e:
        load_config(str(f))
    assert e.value.key == "base" and e.value.file == str(f) and "attitude" in e.value.message
    f.write_text("base = 3\n")
    with pytest.raises(ConfigError, match="base: expected a preset name"):
        load_config(str(f))
    loop = tmp_path / "loop.toml"
    loop.write_text('base = "loop.toml"\n')
    with pytest.raises(ConfigError, match="base chain too deep"):
        load_config(str(loop))


def test_cli_config_show_text(capsys):
    assert cli(["config", "show", "attitude"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].startswith("# attitude: a controller config, ") and lines[0].endswith("attitude.toml")
    assert "[mpc.attitude_loop]" in lines
    row = {ln.split(" = ")[0]: ln for ln in lines if " = " in ln and not ln.startswith("#")}
    assert row["input_model"].endswith("# attitude.toml")
    assert row["mass_kg"].endswith("# paper.toml") and row["prediction_horizon"].endswith("# tuned.toml")
    assert row["yaw_bin_deg"].endswith("# default")


def test_cli_config_show_json_and_list(capsys):
    assert cli(["config", "show", "service_demo", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "service"
    assert doc["chain"] == [str(preset_path("service_demo")), str(preset_path("service"))]
    assert doc["values"]["engage.auto_engage"] == {"value": True, "source": str(preset_path("service_demo"))}
    assert doc["values"]["link.connect"]["source"] == str(preset_path("service"))
    assert cli(["config", "show"]) == 0
    out = capsys.readouterr().out
    for name in PRESETS:
        assert f"  {name} " in out
    assert cli(["config", "show", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["presets"]["tuned"] == str(preset_path("tuned"))


def test_cli_config_show_errors(tmp_path, capsys):
    assert cli(["config", "show", "nosuch"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "preset: no preset 'nosuch'" in err and "tuned" in err
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "tuned"\n[mpc]\nhorizon = 3\n')
    assert cli(["config", "show", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{bad}: mpc.horizon: unknown key" in err
    amb = tmp_path / "amb.toml"
    amb.write_text("[disturbance]\nconstant = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n")
    assert cli(["config", "show", str(amb), "--kind", "sitl"]) == 0
    capsys.readouterr()
    empty = tmp_path / "empty.toml"
    empty.write_text("")
    assert cli(["config", "show", str(empty)]) == 2
    assert "--kind: " in capsys.readouterr().err
