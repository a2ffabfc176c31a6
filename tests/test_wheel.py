"""The package as a user gets it: a wheel built from this tree, installed into a fresh venv in
a temporary directory away from the checkout, with no extras (no torch, no matplotlib), then
with the ``plots`` extra.

From that venv, in a directory that is not the checkout and with no PYTHONPATH: the presets
resolve as package data (``config show attitude``), ``reproduce --preset tuned`` runs
(shortened), a config that needs torch is a one-line error naming its key, and ``demo
--controller roam`` flies (SITL and ``roam-mav run`` as processes of the wheel's install).

Kept lean: the wheel is built once (build isolation: setuptools from the index, cached), the
venv is made without pip and filled by this interpreter's pip (``pip --python``), pip's cache
serves the dependencies; torch is never installed (it is not a dependency, only the ``train``
extra's).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from conftest import PRESETS

REPO = Path(__file__).resolve().parent.parent
TIMES: dict[str, float] = {}


def _run(cmd, cwd, env, timeout=300, check=True):
    t0 = time.monotonic()
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    label = " ".join([Path(cmd[0]).name, *(str(c) for c in cmd[1:3])])
    TIMES[label] = TIMES.get(label, 0.0) + time.monotonic() - t0
    if check and p.returncode != 0:
        raise AssertionError(f"{cmd} exited {p.returncode}\nstdout:\n{p.stdout[-3000:]}\n"
                             f"stderr:\n{p.stderr[-3000:]}")
    return p


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory):
    """(venv's bin, work dir away from the checkout, env, wheel path)."""
    t0 = time.monotonic()
    root = tmp_path_factory.mktemp("wheel")
    assert not root.resolve().is_relative_to(REPO)
    src = root / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    for pkg in ("roam_mav", "sitl"):
        shutil.copytree(REPO / pkg, src / pkg, ignore=ignore)
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "ROAM_MAV_CONFIG_DIR", "VIRTUAL_ENV", "PYTHONHOME")}
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(root / "dist"), str(src)],
         root, env)
    (wheel,) = (root / "dist").glob("roam_mav-*.whl")
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], root, env)
    py = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", str(wheel)], root, env,
         timeout=600)
    work = root / "work"
    work.mkdir()
    env = dict(env, PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    TIMES["setup (build, venv, install)"] = time.monotonic() - t0
    yield venv / "bin", work, env, wheel
    print("\nwheel test times (s): " + ", ".join(f"{k}: {v:.1f}" for k, v in TIMES.items()))


def test_wheel_carries_presets_and_policies(wheel_env):
    *_, wheel = wheel_env
    names = set(zipfile.ZipFile(wheel).namelist())
    for p in PRESETS:
        assert f"roam_mav/presets/{p}.toml" in names
    assert {"roam_mav/data/policy_tuned.pt", "roam_mav/data/policy_paper.pt"} <= names
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith(".dist-info/METADATA")))
    requires = [ln for ln in meta.decode().splitlines() if ln.startswith("Requires-Dist:")]
    base = [r for r in requires if "extra ==" not in r]
    assert not any(m in r for r in base for m in ("torch", "matplotlib", "filterpy")), base


def test_no_extras_installed(wheel_env):
    bin_, work, env, _ = wheel_env
    p = _run([bin_ / "python", "-c", "import importlib.util as u, roam_mav; print(roam_mav.__file__, "
              "[m for m in ('torch', 'matplotlib', 'filterpy') if u.find_spec(m)])"], work, env)
    where, found = p.stdout.split(" ", 1)
    assert "site-packages" in where and not Path(where).resolve().is_relative_to(REPO)
    assert found.strip() == "[]"


def test_config_show_from_the_wheel(wheel_env):
    bin_, work, env, _ = wheel_env
    out = _run([bin_ / "roam-mav", "config", "show", "attitude"], work, env).stdout
    head = out.splitlines()[0]
    assert "site-packages/roam_mav/presets/attitude.toml" in head, head
    assert any(ln.startswith("input_model = \"attitude\"") and ln.endswith("# attitude.toml")
               for ln in out.splitlines())
    user = work / "site.toml"
    user.write_text('base = "attitude"\n[mpc]\nprediction_horizon = 40\n')
    out = _run([bin_ / "roam-mav", "config", "show", "site.toml"], work, env).stdout
    assert any(ln.startswith("prediction_horizon = 40") and ln.endswith("# site.toml")
               for ln in out.splitlines())


def test_reproduce_without_extras(wheel_env):
    bin_, work, env, _ = wheel_env
    p = _run([bin_ / "roam-mav", "reproduce", "--preset", "tuned", "--duration", "3", "--no-plots",
              "--json", "r.json"], work, env)
    doc = json.loads((work / "r.json").read_text())
    assert doc["preset"] == "tuned" and "site-packages" in doc["config"]
    for c in ("baseline", "roam"):
        assert math.isfinite(doc["controllers"][c]["npe_avg_m"])
    # the figures need the plots extra: one line, before any run
    p = _run([bin_ / "roam-mav", "reproduce", "--preset", "tuned", "--duration", "3"], work, env,
             check=False)
    err = p.stderr.strip()
    assert p.returncode == 2 and "\n" not in err, p.stderr
    assert "matplotlib" in err and "roam-mav[plots]" in err and "--no-plots" in err
    # a config whose warm start needs the policy (OSQP takes it) needs torch: one line, its key
    (work / "osqp.toml").write_text('base = "tuned"\n[mpc]\nbackend = "osqp"\n')
    p = _run([bin_ / "roam-mav", "reproduce", "--config", "osqp.toml", "--duration", "1", "--no-plots"],
             work, env, check=False)
    err = p.stderr.strip()
    assert p.returncode == 2 and "\n" not in err, p.stderr
    assert "controllers.roam.warm_start" in err and "torch" in err and "osqp.toml" in err


def test_demo_flies_without_extras(wheel_env):
    """SITL and `roam-mav run` as processes of the wheel's install; no torch, no matplotlib.
    Without --out the run goes under the current directory, not into site-packages."""
    bin_, work, env, _ = wheel_env
    _run([bin_ / "roam-mav", "demo", "--controller", "roam", "--duration", "4", "--no-in-process",
          "--json", str(work / "demo.json")], work, env, timeout=400)
    r = json.loads((work / "demo.json").read_text())["controllers"]["roam"]
    assert r["engaged_samples"] > 100 and r["npe_avg_m"] < 0.5, r
    assert Path(r["service_log"]).resolve().is_relative_to((work / "out" / "demo").resolve())
    log = Path(r["service_log"]).read_text()
    assert "roam-mav roam on " in log


def test_reproduce_with_the_plots_extra(wheel_env):
    bin_, work, env, wheel = wheel_env
    _run([sys.executable, "-m", "pip", "--python", str(bin_ / "python"), "install", "-q",
          f"{wheel}[plots]"], work, env, timeout=600)
    out = work / "figs"
    _run([bin_ / "roam-mav", "reproduce", "--preset", "tuned", "--duration", "3", "--out", str(out)],
         work, env)
    assert (out / "fig3.png").stat().st_size > 10_000 and (out / "fig4.png").stat().st_size > 10_000
