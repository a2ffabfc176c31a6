"""MAVLINK20 is set once, by the roam_mav package (sitl imports it): every entry point gets
pymavlink's MAVLink 2 module without MAVLINK20 in its environment."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[1]
REPORT = "from pymavlink import mavutil; print('wire', mavutil.mavlink.WIRE_PROTOCOL_VERSION)"


def _run(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def _console_scripts() -> dict[str, str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def test_the_tests_run_on_mavlink2():
    assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "2.0"


def test_console_scripts_are_the_ones_checked():
    assert set(_console_scripts()) == {"roam-mav", "roam-sitl"}


@pytest.mark.parametrize("name", sorted(_console_scripts()))
def test_console_script_gets_mavlink2(name):
    """What the installed script does: import the entry's module, call its function."""
    module, func = _console_scripts()[name].split(":")
    r = _run(f"import sys; from {module} import {func} as main\n"
             f"sys.argv = [{name!r}, '--help']\n"
             "try:\n    main()\nexcept SystemExit:\n    pass\n" + REPORT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "wire 2.0"


@pytest.mark.parametrize("module", ["sitl.main", "roam_mav.cli", "roam_mav.analyze",
                                    "roam_mav.harness.sitlbench"])
def test_python_dash_m_gets_mavlink2(module):
    """``python -m MODULE --help`` (runpy imports the package first, as -m does)."""
    r = _run("import runpy, sys\n"
             f"sys.argv = [{module!r}, '--help']\n"
             f"try:\n    runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n"
             "except SystemExit:\n    pass\n" + REPORT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "wire 2.0"


@pytest.mark.parametrize("module", ["roam_mav", "sitl", "roam_mav.service.link", "sitl.server",
                                    "roam_mav.analyze.reader", "roam_mav.modes"])
def test_importing_any_package_module_first_gets_mavlink2(module):
    r = _run(f"import {module}\n" + REPORT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "wire 2.0"


def test_pymavlink_imported_first_is_a_clear_error():
    r = _run("from pymavlink import mavutil\nimport roam_mav.service.link")
    assert r.returncode != 0
    assert "imported before roam_mav" in r.stderr and "MAVLINK20" in r.stderr
