"""The RL warm start end to end: tiny training, checkpoint, refusal, bounds, rollout, duals."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest
import torch  # a dependency: its absence must fail the tests, not skip them

from roam_mav.config import load_config
from roam_mav.model import NU, Params, linearize
from roam_mav.mpc import build_problem, is_feasible, project_feasible
from roam_mav.warmstart import CheckpointMismatch, load_policy, policy_for_controller
from roam_mav.warmstart.checkpoint import SHIPPED, CheckpointError, read_checkpoint
from roam_mav.warmstart.features import observations
from roam_mav.warmstart.policy import WarmStartPolicy, kkt_on_active_set
from roam_mav.warmstart.train import Task, Trainer
from roam_mav.warmstart.train import main as train_main

# a small MPC so that the tiny training takes a few seconds
SMALL = {"mpc": {"prediction_horizon": 20, "control_horizon": 5}}
TINY = ["--steps", "300", "--rounds", "2", "--directions", "8", "--episodes", "1",
        "--hidden", "64", "64", "--quiet"]


@pytest.fixture(scope="module")
def small_cfg():
    return load_config("tuned", overrides=SMALL)


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory, small_cfg, capsys_module=None):
    """Train a tiny policy through the real command (`roam-mav train`)."""
    out = tmp_path_factory.mktemp("ws") / "tiny.pt"
    cfg_path = tmp_path_factory.mktemp("cfg") / "small.toml"
    cfg_path.write_text('base = "tuned"\n[mpc]\nprediction_horizon = 20\ncontrol_horizon = 5\n')
    assert train_main(["--config", str(cfg_path), "--out", str(out), "--seed", "3", *TINY]) == 0
    return out, cfg_path


def _problem(cfg, yaw=0.0, backend="osqp"):
    """The QP, with DAQP taking warm starts (as an initial active set; off in the presets)."""
    p = Params.from_config(cfg.vehicle)
    mpc = dataclasses.replace(cfg.mpc, daqp=dataclasses.replace(cfg.mpc.daqp, active_set_warm_start=True))
    return build_problem(linearize(p, yaw, cfg.mpc.ts_s), mpc, cfg.controllers.roam.penalize, backend)


def test_checkpoint_carries_everything(tiny_ckpt):
    path, cfg_path = tiny_ckpt
    ck = read_checkpoint(path)
    cfg = load_config(cfg_path)
    assert ck["model_hash"] == cfg.model_hash()
    for k in ("actor", "critic", "obs_mean", "obs_std", "act_mean", "act_std", "obs_layout",
              "act_layout", "action_bounds", "penalize", "P", "M", "trained", "config"):
        assert k in ck, k
    assert ck["trained"]["seed"] == 3 and ck["trained"]["command"].startswith("roam-mav train")
    assert ck["trained"]["version"]
    rep = ck["trained"]["report"]
    assert rep["imitation_rmse_normalized_first"] < 1.0  # learnt something (std units)
    assert math.isfinite(rep["critic_td_loss_final"]) and rep["wall_s"] > 0
    np.testing.assert_allclose(ck["action_bounds"]["du"], cfg.mpc.du_max)


def test_training_is_reproducible(small_cfg):
    from roam_mav.warmstart.train import train

    kw = dict(steps=40, rounds=1, directions=4, episodes=1, episode_steps=20, hidden=(16,),
              progress=False)
    a, _ = train(small_cfg, seed=5, **kw)
    b, _ = train(small_cfg, seed=5, **kw)
    for k in a["actor"]:
        assert torch.equal(a["actor"][k], b["actor"][k]), k


def test_tiny_policy_cuts_iterations_on_its_training_task(tiny_ckpt):
    """Along training tasks (goal x_g = x0 + alpha v), DAQP warm-started by the policy (its
    plan's active set) needs fewer iterations in total than DAQP started cold. (DAQP: its
    iteration count has no history; OSQP's carries the adapted rho from solve to solve.)"""
    from roam_mav.warmstart.train import DEFAULTS

    path, cfg_path = tiny_ckpt
    cfg = load_config(cfg_path)
    pol = WarmStartPolicy.load(path, cfg, engine="numpy")
    tr = Trainer(cfg, 3, dict(DEFAULTS))
    prob = _problem(cfg, backend="daqp")
    rng = np.random.default_rng(3)
    cold = warm = 0
    for v in tr.dirs[:4]:
        task = Task(rng, v, cfg, cfg.mpc.ts_s)
        x, u_prev = task.x0.copy(), np.zeros(NU)
        for k in range(25):
            W = task.reference(k, prob.P)
            f = prob.gradient(x, W.reshape(-1), task.d, u_prev)
            lc, uc = prob.du_bounds(u_prev)
            rc = prob.backend.solve(f, prob.lb, prob.ub, lc, uc)
            U0, y0 = pol.warm_start(x, task.x0, prob, W, task.d, u_prev)
            rw = prob.backend.solve(f, prob.lb, prob.ub, lc, uc, U0, y0)
            assert rc.ok and rw.ok
            np.testing.assert_allclose(rw.x, rc.x, atol=1e-6)  # same QP, same answer
            cold += rc.iterations
            warm += rw.iterations
            u = rc.x[:NU]
            x = prob.model.A @ x + prob.model.B @ u + prob.model.E @ task.d
            u_prev = u
    assert warm < cold, (warm, cold)


def test_mismatched_checkpoint_is_refused(tiny_ckpt):
    path, cfg_path = tiny_ckpt
    other = load_config(cfg_path, overrides={"vehicle": {"mass_kg": 0.7}})
    with pytest.raises(CheckpointMismatch) as e:
        WarmStartPolicy.load(path, other)
    msg = str(e.value)
    assert str(path) in msg and "vehicle.mass_kg" in msg and "0.65" in msg and "0.7" in msg
    cfg = load_config(cfg_path)
    with pytest.raises(CheckpointMismatch, match="penalize"):
        WarmStartPolicy.load(path, cfg, penalize="u")
    for ov in ({"mpc": {"r_diag": [0.5, 1.0, 1.0, 2.0]}}, {"mpc": {"du_max": [1.5, 0.05, 0.05, 0.02]}},
               {"mpc": {"control_horizon": 6}}):
        with pytest.raises(CheckpointMismatch):
            WarmStartPolicy.load(path, load_config(cfg_path, overrides=ov))
    # solver settings change how the QP is solved, not its solution: still compatible
    WarmStartPolicy.load(path, load_config(cfg_path, overrides={
        "mpc": {"backend": "osqp", "osqp": {"eps_abs": 1e-5}}}))


def test_controller_refuses_or_falls_back(tiny_ckpt, monkeypatch):
    from roam_mav.controller import Controller
    from roam_mav.paths import make_path

    path, cfg_path = tiny_ckpt
    other = load_config(cfg_path, overrides={
        "vehicle": {"mass_kg": 0.7}, "controllers": {"roam": {"policy_checkpoint": str(path)}}})
    monkeypatch.delenv("ROAM_MAV_POLICY_ON_MISMATCH", raising=False)
    with pytest.raises(CheckpointMismatch, match="mass_kg"):
        Controller(other, "roam", make_path(other.reference), warm_start="policy")
    monkeypatch.setenv("ROAM_MAV_POLICY_ON_MISMATCH", "shift")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        c = Controller(other, "roam", make_path(other.reference), warm_start="policy_then_shift")
    assert c.warm_mode == "shift" and c.policy is None
    assert any("falling back to the shift warm start" in str(x.message) for x in w)
    # no checkpoint named and none shipped for this config: a warning and shift, or (=error)
    # the error naming what is shipped
    unknown = load_config("tuned", overrides={"vehicle": {"mass_kg": 0.7}})
    monkeypatch.delenv("ROAM_MAV_POLICY_ON_MISMATCH")
    with pytest.warns(RuntimeWarning, match="no shipped checkpoint"):
        assert policy_for_controller(unknown, "roam", "policy") == (None, "shift")
    monkeypatch.setenv("ROAM_MAV_POLICY_ON_MISMATCH", "error")
    with pytest.raises(CheckpointMismatch, match="no shipped checkpoint"):
        policy_for_controller(unknown, "roam", "policy")


def test_unreadable_checkpoint(tmp_path):
    p = tmp_path / "junk.pt"
    p.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="cannot read"):
        read_checkpoint(p)
    with pytest.raises(CheckpointError, match="no such"):
        read_checkpoint(tmp_path / "missing.pt")


def _reference_rollout(pol, prob, x, x0, W, d, u_prev):
    """Eq. (17) written out plainly: obs -> policy -> clip -> nominal model, step by step."""
    from roam_mav.warmstart.features import direction

    M = prob.M
    v = direction(x, x0, W[0])
    xs, up, U = np.array(x, float), np.array(u_prev, float), []
    for i in range(M):
        o = observations(xs[None], W[i:i + 1], up[None], d[None], v[None], np.array([i]), M,
                         prob.model.yaw)
        a = pol.act(o)[0]
        u = project_feasible(a, up, prob.lb[:NU], prob.ub[:NU], prob.du, 1)
        U.append(u)
        xs = prob.model.A @ xs + prob.model.B @ u + prob.model.E @ d
        up = u
    return np.array(U)


@pytest.mark.parametrize("engine", ["numpy", "torch"])
def test_rollout_matches_plain_eq17(tiny_ckpt, engine):
    path, cfg_path = tiny_ckpt
    cfg = load_config(cfg_path)
    rng = np.random.default_rng(0)
    prob = _problem(cfg, yaw=0.6)
    for passes in (None, prob.M):
        pol = WarmStartPolicy.load(path, cfg, engine=engine, passes=passes)
        for _ in range(5):
            x = rng.normal(0, 0.2, 12)
            x[11] = 0.6 + rng.normal(0, 0.05)
            W = np.zeros((prob.P, 12))
            W[:, :3] = rng.normal(0, 1, 3)
            W[:, 11] = 0.8
            d = rng.normal(0, 0.3, 6)
            up = rng.uniform(prob.lb[:NU], prob.ub[:NU]) * 0.2
            _, U = pol.plan(x, np.zeros(12), prob, W, d, up)
            np.testing.assert_allclose(U, _reference_rollout(pol, prob, x, np.zeros(12), W, d, up),
                                       atol=1e-9)


@pytest.mark.parametrize("preset", ["tuned", "paper"])
def test_warm_start_never_violates_bounds(tiny_ckpt, preset):
    """Any state, any previous input (at the bounds too), every mode and engine: feasible."""
    path, cfg_path = tiny_ckpt
    cfg = load_config(cfg_path)
    ck = read_checkpoint(path)
    rng = np.random.default_rng(1)
    pcfg = load_config(preset, overrides=SMALL)
    prob = _problem(pcfg)
    # a policy with random weights and huge outputs, on this preset's problem
    ck = dict(ck, act_std=torch.full((4,), 1e3, dtype=torch.float64))
    variants = [dict(engine="numpy"), dict(engine="torch"), dict(engine="numpy", passes=None),
                dict(engine="numpy", mode="single"), dict(engine="numpy", duals="none")]
    for kw in variants:
        pol = WarmStartPolicy(ck, **kw)
        for _ in range(20):
            x = rng.normal(0, 1.0, 12)
            W = rng.normal(0, 2.0, (prob.P, 12))
            up = rng.uniform(prob.lb[:NU], prob.ub[:NU])
            if rng.random() < 0.5:
                up = np.where(rng.random(4) < 0.5, prob.lb[:NU], prob.ub[:NU])
            U0, y0 = pol.warm_start(x, np.zeros(12), prob, W, rng.normal(0, 1, 6), up)
            assert is_feasible(U0, up, prob.lb, prob.ub, prob.du, prob.M, tol=1e-9), kw
    assert cfg.model_hash() == ck["model_hash"]


def test_kkt_reconstruction_on_the_true_active_set():
    """Given the exact active set (from DAQP), the reconstruction is the QP's solution and its
    multipliers: OSQP warm-started from it stops at its first termination check."""
    cfg = load_config("tuned", overrides=SMALL)
    prob = _problem(cfg)
    dq = _problem(cfg, backend="daqp")
    from roam_mav.warmstart.policy import _ProbCache

    class P_:  # minimal stand-in for the policy fields _ProbCache reads
        M = prob.M
        l1 = (np.zeros((1, 29)), np.zeros(1))

    c = _ProbCache(P_, prob)
    rng = np.random.default_rng(2)
    n = prob.H.shape[0]
    hits = 0
    for _ in range(10):
        x = rng.normal(0, 0.3, 12)
        W = np.zeros((prob.P, 12))
        W[:, :3] = rng.normal(0, 1.0, 3)
        up = np.zeros(NU)
        f = prob.gradient(x, W.reshape(-1), None, up)
        lc, uc = prob.du_bounds(up)
        z_star = dq.backend.solve(f, prob.lb, prob.ub, lc, uc).x
        Az = np.concatenate([z_star, prob.D @ z_star])
        bu, bl = np.concatenate([prob.ub, uc]), np.concatenate([prob.lb, lc])
        au, al = Az >= bu - 1e-8, Az <= bl + 1e-8
        hits += int(au.sum() + al.sum() > 0)
        z, y, S = kkt_on_active_set(c, prob, f, lc, uc, au, al)
        np.testing.assert_allclose(z, z_star, atol=1e-6)
        # KKT stationarity with OSQP's sign convention
        np.testing.assert_allclose(prob.H @ z + f + y[:n] + prob.D.T @ y[n:], 0, atol=1e-6)
        assert np.all(y[au] >= -1e-9) and np.all(y[al] <= 1e-9)
        r = prob.backend.solve(f, prob.lb, prob.ub, lc, uc, z, y)
        assert r.ok and r.iterations <= cfg.mpc.osqp.check_termination
    assert hits >= 5  # the test exercised binding constraints


@pytest.mark.parametrize("preset", sorted(SHIPPED))
def test_shipped_checkpoint_matches_its_preset(preset):
    """The shipped checkpoints load for their presets with no set-up (retrain with
    `roam-mav train --config <preset>` after changing a preset's vehicle or MPC)."""
    cfg = load_config(preset)
    pol = load_policy(cfg)
    ck = pol.ck
    assert ck["model_hash"] == cfg.model_hash() and ck["config_name"] == preset
    assert ck["trained"]["command"].startswith("roam-mav train")
    json.dumps(ck["trained"]["report"])


def test_bench_layout():
    """The ``warmstart`` bench section's layout, on a short run (the real figures come from
    ``roam-mav bench``)."""
    from roam_mav.harness.warmstartbench import anytime_bench, checks, preset_bench

    r = preset_bench("tuned", backends=("daqp",), duration=0.4)
    for stage in ("early", "whole"):
        for src in ("cold", "shift", "policy"):
            e = r["daqp"][stage][src]
            for k in ("qp_iterations_median", "qp_iterations_p99", "solve_us_median", "solve_us_p99"):
                assert math.isfinite(e[k]), (stage, src, k)
        assert "inference_us_median" in r["daqp"][stage]["policy"]
    a, info = anytime_bench(budgets=(5,), duration=0.4)
    assert {"cold", "shift", "policy"} <= set(a["5"]) and info["backend"] == "osqp"
    c = checks({"anytime": a})
    assert "anytime_tight_policy_better_ok" in c
