"""The flight daemon's footprint: `roam-mav run`'s path imports neither torch nor matplotlib
(nor filterpy) unless its configuration needs them, even where they are installed; a config
that needs a missing extra is a one-line ConfigError naming its key."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from roam_mav import extras
from roam_mav.config import load_config
from roam_mav.configio import ConfigError

REPO = Path(__file__).resolve().parent.parent

RUN_PATH = """
import json, os, sys
os.environ["MAVLINK20"] = "1"
from roam_mav.service import run
from roam_mav.service.config import load_service_config
from roam_mav.service.service import Service
scfg = load_service_config(None)
svc = Service(scfg, scfg.controller_config(), connect="udpin:127.0.0.1:0")
print(json.dumps(sorted({m.split(".")[0] for m in sys.modules} & {"torch", "matplotlib", "filterpy"})))
"""


def test_run_path_imports_no_extra():
    """What `roam-mav run` builds before its loop (the service preset, the attitude
    controller with its QPs and observer) in a fresh interpreter where all extras exist."""
    p = subprocess.run([sys.executable, "-c", RUN_PATH], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1]) == []


def _missing(monkeypatch, *modules):
    real = extras.installed
    monkeypatch.setattr(extras, "installed", lambda m: m not in modules and real(m))


def test_policy_without_torch_names_the_key(monkeypatch, tmp_path):
    from roam_mav.controller import Controller
    from roam_mav.paths import make_path

    _missing(monkeypatch, "torch")
    f = tmp_path / "osqp.toml"
    f.write_text('base = "tuned"\n[mpc]\nbackend = "osqp"\n')
    cfg = load_config(str(f))
    with pytest.raises(ConfigError) as e:
        Controller(cfg, "roam", make_path(cfg.reference))
    assert e.value.key == "controllers.roam.warm_start" and e.value.file == str(f)
    assert "torch" in e.value.message and "roam-mav[train]" in e.value.message
    assert "torch==2.13.0" in e.value.message and "\n" not in str(e.value)
    named = load_config(str(f), {"controllers": {"roam": {"policy_checkpoint": "my.pt"}}})
    with pytest.raises(ConfigError) as e:
        Controller(named, "roam", make_path(cfg.reference))
    assert e.value.key == "controllers.roam.policy_checkpoint"
    # the shift warm start needs no policy, and DAQP (the tuned preset's) takes none
    Controller(load_config(str(f), {"controllers": {"roam": {"warm_start": "shift"}}}), "roam",
               make_path(cfg.reference))
    Controller(load_config("tuned"), "roam", make_path(cfg.reference))


def test_kf_without_filterpy_names_the_key(monkeypatch):
    from roam_mav.observers import make_observer

    _missing(monkeypatch, "filterpy")
    cfg = load_config("tuned")
    with pytest.raises(ConfigError, match=r"observer: observer = \"kf\" .*needs filterpy.*roam-mav\[kf\]"):
        make_observer("kf", cfg.observer, cfg.mpc.ts_s)


def test_cli_names_the_extra_of_a_missing_module(monkeypatch, capsys):
    """Any command that reaches a missing extra: one line with the pip command, exit 2."""
    from roam_mav import cli

    def boom(argv):
        raise ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib")

    fake = type(sys)("fake_cmd")
    fake.main = boom
    monkeypatch.setitem(sys.modules, "fake_cmd", fake)
    monkeypatch.setitem(cli.COMMANDS, "fake", ("fake_cmd", "x"))
    assert cli.main(["fake"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "roam-mav fake: needs matplotlib, which is not installed: pip install 'roam-mav[plots]'"

    def other(argv):
        raise ModuleNotFoundError("No module named 'nosuchthing'", name="nosuchthing")

    fake.main = other
    with pytest.raises(ModuleNotFoundError):  # not an extra: a real bug, not hidden
        cli.main(["fake"])


FLIGHT_PATH = """
import json, sys
import roam_mav.service.run, roam_mav.service.service, roam_mav.analyze, roam_mav.identify.cli
import roam_mav.reproduce, sitl.main, sitl.server
print(json.dumps(sorted(m for m in sys.modules if m.startswith("roam_mav.harness"))))
"""


def test_the_flight_packages_do_not_import_the_harness():
    """Issue 11, deliverable 7: the demo, the benchmarks, the synthetic tlogs and the
    ground-station client live in roam_mav.harness; the service, the SITL, analyze, identify
    and reproduce run without it."""
    p = subprocess.run([sys.executable, "-c", FLIGHT_PATH], cwd=REPO, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1]) == []


CORE_PATH = """
import json, sys
import roam_mav.service.core
print(json.dumps(sorted(m for m in sys.modules if m in ("roam_mav.service.link", "roam_mav.tlog",
                                                         "roam_mav.service.sdnotify",
                                                         "roam_mav.service.service"))))
"""


def test_the_flight_core_has_no_transport():
    """Issue 11, deliverable 2: the service's logic (roam_mav.service.core) is the same
    without the link, the tlog and systemd, which only its edge (service.py) imports."""
    p = subprocess.run([sys.executable, "-c", CORE_PATH], cwd=REPO, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1]) == []
