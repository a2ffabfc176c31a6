"""Closed loop: hover stability, determinism, and the reproduce command end to end."""

import json
import subprocess
import sys

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.sim import simulate


@pytest.mark.parametrize("preset", ["tuned", "attitude"])
def test_hover_is_stable_without_disturbance(preset):
    cfg = load_config(preset, {"reference": {"kind": "hover", "center_m": [0.0, 0.0, 0.0],
                                              "yaw_deg": 0.0},
                                "disturbance": {"amplitude": [0.0] * 6, "noise_std": [0.0] * 6},
                                "sim": {"initial_state": [0.05, -0.05, 0.02] + [0.0] * 9}})
    for which in ("baseline", "roam"):
        r = simulate(cfg, which, duration_s=6.0)
        assert np.linalg.norm(r.x[-1, :3]) < 2e-3, which
        assert np.abs(r.x[-50:, 3:9]).max() < 1e-2


def test_same_seed_same_result_and_seed_matters():
    cfg = load_config("tuned")
    a = simulate(cfg, "roam", duration_s=2.0, seed=7)
    b = simulate(cfg, "roam", duration_s=2.0, seed=7)
    c = simulate(cfg, "roam", duration_s=2.0, seed=8)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


@pytest.mark.parametrize("preset", ["tuned", "attitude"])
def test_roam_beats_baseline_on_the_paper_scenario(preset):
    cfg = load_config(preset)
    b = simulate(cfg, "baseline", duration_s=10.0).metrics(cfg)
    r = simulate(cfg, "roam", duration_s=10.0).metrics(cfg)
    assert r["npe_avg_m"] < b["npe_avg_m"]
    assert r["npe_terminal_m"] < 0.5 * b["npe_terminal_m"]


def test_reproduce_command_writes_table_json_and_figures(tmp_path):
    js = tmp_path / "r.json"
    out = subprocess.run([sys.executable, "-m", "roam_mav.cli", "reproduce", "--preset", "tuned",
                          "--duration", "3", "--json", str(js), "--out", str(tmp_path / "figs")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "Nearest point error (avg.)" in out.stdout and "0.0532 m" in out.stdout
    rep = json.loads(js.read_text())
    for name in ("baseline", "roam"):
        c = rep["controllers"][name]
        for key in ("npe_avg_m", "npe_terminal_m", "solve_us_median", "qp_iterations_median"):
            assert isinstance(c[key], float), key
    assert len(rep["controllers"]["roam"]["observer_rmse"]) == 6
    assert len(rep["controllers"]["roam"]["disturbance_rms"]) == 6
    assert set(rep["improvement"]) == {"npe_avg_pct", "npe_terminal_pct"}
    assert (tmp_path / "figs" / "fig3.png").stat().st_size > 10_000
    assert (tmp_path / "figs" / "fig4.png").stat().st_size > 10_000


def test_reproduce_bad_config_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "tuned"\n[mpc]\ncontrol_horizon = 99\n')
    out = subprocess.run([sys.executable, "-m", "roam_mav.cli", "reproduce", "--config", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "mpc.control_horizon" in out.stderr and str(bad) in out.stderr
    assert "Traceback" not in out.stderr


def test_divergence_is_reported_not_a_crash():
    """Tuned weights with the paper's unbounded actuators, linearized at the reference yaw while
    the vehicle starts at yaw 0 and the KF observer absorbs the mismatch: the loop flips."""
    import pytest

    from roam_mav.sim import SimulationDiverged

    tuned = load_config("tuned")
    cfg = load_config("paper", {"mpc": {"linearize_yaw": "reference", "q_diag": list(tuned.mpc.q_diag),
                                        "r_diag": list(tuned.mpc.r_diag), "prediction_horizon": 50,
                                        "control_horizon": 10},
                                "controllers": {"roam": {"observer": "kf", "warm_start": "shift"}}})
    with pytest.raises(SimulationDiverged, match="flipped|diverged"):
        simulate(cfg, "roam", backend="daqp", duration_s=10.0)
