"""Campaigns (roam_mav.campaign): the episode function, the campaign schema, a Ray run against a
serial one, a killed campaign resumed, a failed episode recorded."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from roam_mav.campaign import runner, summary
from roam_mav.campaign.episode import METRICS, run_episode
from roam_mav.campaign.spec import campaign_from_dict, spec_from_table
from roam_mav.configio import ConfigError

ROOT = Path(__file__).resolve().parent.parent

TINY = {"name": "tiny", "controllers": ["baseline", "roam"], "seeds": 4,
        "episode": {"preset": "attitude", "duration_s": 2.0, "noise_pos_m": 0.002, "start": "on_path"},
        "grid": {"wind_m_s2": [0.0, 1.5], "mass_scale": [1.0, 1.2]}}


def deterministic(table) -> list[dict]:
    keep = ["episode_id", "index", "label", "controller", "seed", "spec", "status", "error",
            *(c for c in table.column_names if c.startswith("factor.")), *METRICS]
    rows = table.select(keep).to_pylist()
    return sorted(rows, key=lambda r: r["episode_id"])


@pytest.fixture(scope="module")
def serial_table(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    t = runner.run_campaign(campaign_from_dict(TINY), out, serial=True, progress=False)
    return out, t


def test_episode_is_a_pure_function_of_spec_and_seed():
    spec = spec_from_table({"controller": "roam", "duration_s": 2.0, "mass_scale": 1.2,
                            "thrust_scale": 0.9, "attitude_tau_scale": 1.5, "wind_m_s2": 1.0,
                            "noise_pos_m": 0.005, "noise_att_rad": 0.002, "delay_steps": 1.5,
                            "state_loss": 0.1})
    a, b = run_episode(spec, 3), run_episode(spec, 3)
    assert a["status"] == "ok", a["error"]
    assert {k: a[k] for k in METRICS} == {k: b[k] for k in METRICS}
    c = run_episode(spec, 4)  # another seed: other noise, other losses
    assert c["npe_avg_m"] != a["npe_avg_m"]


def test_airframe_mismatch_reaches_the_plant_only():
    base = {"controller": "baseline", "duration_s": 3.0, "disturbance": "none", "path": "hover"}
    same = run_episode(spec_from_table(base), 0)
    heavy = run_episode(spec_from_table({**base, "mass_scale": 1.3}), 0)
    weak = run_episode(spec_from_table({**base, "thrust_scale": 0.8}), 0)
    # the baseline (no observer) hovers low on a plant heavier or weaker than its model
    assert heavy["npe_terminal_m"] > 10 * same["npe_terminal_m"]
    assert weak["npe_terminal_m"] > 10 * same["npe_terminal_m"]


@pytest.mark.parametrize("patch, key", [
    ({"grid": {"wind": [1.0]}}, "grid.wind"),
    ({"grid": {"wind_m_s2": [0.0, -1.0]}}, "grid.wind_m_s2[1]"),
    ({"grid": {"mpc.prediction_horizon": [20, 0]}}, "grid.mpc.prediction_horizon[1]"),
    ({"episode": {"overrides": {"mpc": {"prediction_horizon": 0}}}},
     "episode.overrides.mpc.prediction_horizon"),
    ({"episode": {"duration": 2.0}}, "episode.duration"),
    ({"episode": {"preset": "nope"}}, "episode.preset"),
    ({"controllers": ["roam", "pid"]}, "controllers[1]"),
    ({"seeds": 0}, "seeds"),
    ({"random": {"samples": 2, "factors": {"thrust_scale": {"uniform": [1.2, 0.8]}}}},
     "random.factors.thrust_scale.uniform"),
    ({"random": {"samples": 2, "factors": {"thrust_scale": {"normal": [1, 0.1]}}}},
     "random.factors.thrust_scale"),
    ({"repeats": 3}, "repeats"),
])
def test_campaign_errors_name_the_key(patch, key):
    raw = {**TINY, **patch}
    with pytest.raises(ConfigError) as e:
        campaign_from_dict(raw, "c.toml")
    assert e.value.key == key, str(e.value)
    assert str(e.value).startswith("c.toml: ")


def test_random_factors_and_vector_keys_expand():
    c = campaign_from_dict({"controllers": ["roam"], "seeds": 2,
                            "grid": {"mpc.q_diag[0,1,2]": [1.0, 50.0]},
                            "random": {"samples": 3, "seed": 5,
                                       "factors": {"mass_scale": {"uniform": [0.9, 1.1]}}}})
    eps = c.episodes()
    assert len(eps) == 1 * 2 * 3 * 2
    q = eps[-1].spec.overrides["mpc"]["q_diag"]
    assert q[:3] == [50.0] * 3 and len(q) == 12
    assert len({e.spec.mass_scale for e in eps}) == 3
    assert [e.id for e in eps] == [e.id for e in c.episodes()]  # the draws are seeded


def test_ray_run_gives_the_serial_table(serial_table, tmp_path):
    import ray

    _, serial = serial_table
    # the paper preset's ROAM (OSQP's 120-variable QP, the policy's warm start): in a Ray worker
    # (one BLAS thread) and here the same only because an episode runs on one BLAS thread anywhere
    paper = spec_from_table({"controller": "roam", "preset": "paper", "duration_s": 3.0})
    try:
        runner.init_ray(None, 2)
        t = runner.run_campaign(campaign_from_dict(TINY), tmp_path, workers=2, progress=False)
        in_ray = ray.get(ray.remote(num_cpus=1)(runner._task).remote(paper, 0))
    finally:
        ray.shutdown()
    here = run_episode(paper, 0)
    assert {k: here[k] for k in METRICS} == {k: in_ray[k] for k in METRICS}
    assert t.num_rows == 2 * 2 * 2 * 4
    assert deterministic(t) == deterministic(serial)
    s1 = summary.summarize(t.to_pylist(), ["wind_m_s2", "mass_scale"])
    s2 = summary.summarize(serial.to_pylist(), ["wind_m_s2", "mass_scale"])
    assert s1["controllers"] == s2["controllers"]


def test_killed_campaign_resumes_to_the_same_table(serial_table, tmp_path):
    _, whole = serial_table
    camp = tmp_path / "tiny.toml"
    camp.write_text(toml(TINY))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-m", "roam_mav.cli", "sweep", str(camp), "--serial",
                          "--out", str(out), "--no-progress", "--no-plots"], env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    parts = out / runner.PARTS
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list(parts.glob("part-*.parquet"))) < 6:
        assert p.poll() is None, p.stderr.read().decode()
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    done = len(runner.Table(out, ["wind_m_s2", "mass_scale"]).done_ids())
    assert 6 <= done < 32  # killed halfway
    with pytest.raises(ConfigError) as e:  # the results are not overwritten without --resume
        runner.run_campaign(campaign_from_dict(TINY), out, serial=True, progress=False)
    assert e.value.key == "--out"
    t = runner.run_campaign(campaign_from_dict(TINY), out, serial=True, resume=True, progress=False)
    assert deterministic(t) == deterministic(whole)
    other = {**TINY, "seeds": 3}
    with pytest.raises(ConfigError) as e:
        runner.run_campaign(campaign_from_dict(other), out, serial=True, resume=True, progress=False)
    assert e.value.key == "--resume"


def test_failed_episode_is_recorded_and_the_campaign_goes_on(tmp_path):
    # a plant 30 times the model's mass cannot hover on this vehicle: that episode fails
    c = campaign_from_dict({"controllers": ["roam"], "seeds": 1,
                            "episode": {"duration_s": 1.0},
                            "grid": {"mass_scale": [1.0, 30.0]}})
    rows = runner.run_campaign(c, tmp_path, serial=True, progress=False).to_pylist()
    assert [r["status"] for r in rows] == ["ok", "failed"]
    assert "mass_scale" in rows[1]["error"] and rows[1]["npe_avg_m"] is None
    s = summary.summarize(rows, c.factors)
    assert s["failed"] == 1 and s["episodes"] == 2
    summary.write_summary(s, tmp_path)
    js = json.loads((tmp_path / "summary.json").read_text())
    assert js["controllers"]["roam"]["npe_avg_m"]["median"] == rows[0]["npe_avg_m"]
    assert js["controllers"]["roam"]["by_factor"]["mass_scale"]["30"]["failed"] == 1


def test_sweep_cli_writes_the_summary(tmp_path, capsys):
    from roam_mav.campaign.sweep import main

    camp = tmp_path / "c.toml"
    camp.write_text(toml({"controllers": ["baseline", "roam"], "seeds": 2,
                          "episode": {"duration_s": 1.0}, "grid": {"wind_m_s2": [0.0, 1.0]}}))
    assert main([str(camp), "--serial", "--out", str(tmp_path / "o"), "--no-progress",
                 "--no-plots"]) == 0
    js = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert js["episodes"] == 8 and js["failed"] == 0
    for name in ("baseline", "roam"):
        c = js["controllers"][name]
        assert set(c["npe_avg_m"]) == {"median", "p10", "p90", "p99"}
        assert c["divergence_rate"] == 0.0
        assert set(c["by_factor"]["wind_m_s2"]) == {"0", "1"}
    out = capsys.readouterr().out
    assert "--replay" in out
    rid = js["worst"][0]["episode_id"]
    assert main([str(camp), "--replay", rid]) == 0
    assert json.loads(capsys.readouterr().out.split("\n", 2)[2])["status"] == "ok"


def toml(d: dict, prefix: str = "") -> str:
    """A small TOML writer for the tests' campaigns."""
    from roam_mav.campaign.tomlout import dumps

    return dumps(d)


STUDY = {"name": "t", "base": "attitude", "controller": "roam", "trials": 3, "parallel": 2,
         "campaign": {"seeds": 1, "episode": {"duration_s": 1.0, "start": "on_path"},
                      "grid": {"wind_m_s2": [0.0, 1.0]}},
         "holdout": {"seeds": 1, "seed_start": 50},
         "space": {"mpc.prediction_horizon": {"int": [20, 40]},
                   "mpc.q_diag[0,1]": {"loguniform": [50.0, 500.0]}}}


@pytest.mark.parametrize("patch, key", [
    ({"objective": "npe.p90"}, "objective"),
    ({"space": {"mpc.prediction_horizon": {"int": [40, 20]}}}, "space.mpc.prediction_horizon.int"),
    ({"space": {"mpc.prediction_horizon": {"int": [0, 20]}}}, "space.mpc.prediction_horizon.int[0]"),
    ({"space": {"wind_m_s2": {"uniform": [0, 1]}}}, "space.wind_m_s2"),
    ({"campaign": {"controllers": ["roam"]}}, "campaign.controllers"),
    ({"holdout": {"seeds": 0}}, "holdout.seeds"),
    ({"trails": 3}, "trails"),
])
def test_study_errors_name_the_key(tmp_path, patch, key):
    from roam_mav.campaign.tune import load_study

    p = tmp_path / "s.toml"
    p.write_text(toml({**STUDY, **patch}))
    with pytest.raises(ConfigError) as e:
        load_study(p)
    assert e.value.key == key, str(e.value)


def test_tune_writes_a_preset_that_loads(tmp_path):
    import ray

    from roam_mav.campaign.tune import main
    from roam_mav.config import load_config

    p = tmp_path / "s.toml"
    p.write_text(toml(STUDY))
    try:
        assert main([str(p), "--workers", "2", "--out", str(tmp_path / "o"), "--no-plots"]) == 0
    finally:
        ray.shutdown()
    best = load_config(tmp_path / "o" / "best.toml")
    assert 20 <= best.mpc.prediction_horizon <= 40
    assert best.mpc.q_diag[0] == best.mpc.q_diag[1] and 50 <= best.mpc.q_diag[0] <= 500
    assert best.mpc.q_diag[2] == load_config("attitude").mpc.q_diag[2]  # the rest: the base's
    hist = json.loads((tmp_path / "o" / "history.json").read_text())
    assert len(hist) == 3 and all(h["state"] == "COMPLETE" for h in hist)
    res = json.loads((tmp_path / "o" / "result.json").read_text())
    assert set(res["holdout"]) == {"tuned", "attitude"}
    assert res["best"]["value"] == min(h["value"] for h in hist)


def test_sitl_engine_flies_the_sitl_plant():
    spec = spec_from_table({"controller": "roam", "engine": "sitl", "duration_s": 3.0,
                            "delay_steps": 2})
    r = run_episode(spec, 0)
    assert r["status"] == "ok", r["error"]
    assert 0 < r["npe_avg_m"] < 0.5 and r["npe_max_m"] >= r["npe_terminal_m"]
    with pytest.raises(ConfigError) as e:
        spec_from_table({"controller": "roam", "engine": "sitl", "mass_scale": 1.2})
    assert e.value.key == "episode.mass_scale"
    with pytest.raises(ConfigError) as e:
        spec_from_table({"controller": "roam", "engine": "sitl", "preset": "tuned"})
    assert e.value.key == "episode.engine"


def test_missing_extra_is_one_line_naming_it(tmp_path, monkeypatch, capsys):
    from roam_mav import cli, extras

    camp = tmp_path / "c.toml"
    camp.write_text(toml({"controllers": ["roam"], "seeds": 1, "episode": {"duration_s": 1.0}}))
    real = extras.installed
    monkeypatch.setattr(extras, "installed", lambda m: m != "ray" and real(m))
    assert cli.main(["sweep", str(camp), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "needs ray" in err and "roam-mav[campaign]" in err and "--serial" in err


def test_shipped_campaigns_load():
    from roam_mav.campaign.spec import load_campaign
    from roam_mav.campaign.sweep import campaign_path
    from roam_mav.campaign.tune import load_study

    assert len(load_campaign(campaign_path("paper")).episodes()) == 2 * 2 * 100
    assert len(load_campaign(campaign_path("robustness")).episodes()) == 2 * 4 * 3 * 3 * 10
    study = load_study(campaign_path("tune-attitude"))
    assert study.cfg.base == "attitude" and len(study.trial_campaign({}).episodes()) == 6
    assert (ROOT / "configs" / "campaigns" / "paper.toml").is_file()  # configs/ links there


def test_sweep_on_a_running_cluster_by_address(serial_table, tmp_path):
    """The cluster path: another driver joins a running Ray instance by its address (here the
    one this test starts, so that no other instance on the machine is touched)."""
    import ray

    _, serial = serial_table
    camp = tmp_path / "tiny.toml"
    camp.write_text(toml({**TINY, "seeds": 1}))
    try:
        runner.init_ray(None, 2)
        address = ray.get_runtime_context().gcs_address
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        env.pop("RAY_ADDRESS", None)
        r = subprocess.run([sys.executable, "-m", "roam_mav.cli", "sweep", str(camp), "--address",
                            address, "--out", str(tmp_path / "o"), "--no-progress", "--no-plots"],
                           env=env, capture_output=True, text=True, timeout=120)
    finally:
        ray.shutdown()
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"Ray at {address}" in r.stdout
    import pyarrow.parquet as pq

    t = pq.read_table(tmp_path / "o" / runner.TABLE)
    assert t.num_rows == 8
    # the same episodes as the serial run's seed 0 (their index in the smaller campaign differs)
    seed0 = [{**row, "index": None} for row in deterministic(serial) if row["seed"] == 0]
    assert [{**row, "index": None} for row in deterministic(t)] == seed0


def test_service_engine_flies_the_spec_preset_end_to_end():
    """roam-sitl and roam-mav run as processes over loopback UDP, the service on the spec's
    preset with its overrides: soft position weights show in the tlog's NPE."""
    base = {"controller": "roam", "engine": "service", "duration_s": 4.0}
    soft = {**base, "overrides": {"mpc": {"q_diag": [2.0, 2.0, 2.0, 20.0, 20.0, 30.0, 0.05, 0.05,
                                                     0.05, 0.1, 0.1, 2.0]}}}
    a, b = run_episode(spec_from_table(base), 0), run_episode(spec_from_table(soft), 0)
    assert a["status"] == b["status"] == "ok", a["error"] + b["error"]
    assert 0 < a["npe_avg_m"] < 0.02 and b["npe_avg_m"] > 2 * a["npe_avg_m"]
    with pytest.raises(ConfigError) as e:
        spec_from_table({**base, "delay_steps": 2})
    assert e.value.key == "episode.delay_steps"
