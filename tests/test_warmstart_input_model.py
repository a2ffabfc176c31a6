"""Training, calibration and the checkpoint follow the config's input model (issue 11, defect 1)."""

from __future__ import annotations

import numpy as np
import pytest

from roam_mav.config import load_config
from roam_mav.model import Params, linearize
from roam_mav.mpc import MPC
from roam_mav.warmstart import CheckpointMismatch, load_policy
from roam_mav.warmstart.checkpoint import (
    DATA_DIR,
    SHIPPED,
    InputModelMismatch,
    read_checkpoint,
    save_checkpoint,
)
from roam_mav.warmstart.features import OBS_NAMES, obs_names
from roam_mav.warmstart.policy import WarmStartPolicy
from roam_mav.warmstart.train import DEFAULTS, Trainer
from roam_mav.warmstart.train import main as train_main

SMALL_TOML = "[mpc]\nprediction_horizon = 20\ncontrol_horizon = 5\n"
TINY = ["--steps", "200", "--rounds", "2", "--directions", "6", "--episodes", "1",
        "--hidden", "32", "32", "--quiet"]
ATT_NAMES = ["T", "phi_sp", "theta_sp", "r_sp"]


def _write_cfg(path, base):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'base = "{base}"\n' + SMALL_TOML)
    return path


@pytest.fixture(scope="module")
def cfg_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cfg")
    return {"attitude": _write_cfg(d / "small_attitude.toml", "attitude"),
            "tuned": _write_cfg(d / "small_tuned.toml", "tuned")}


@pytest.fixture(scope="module")
def att_ckpt(tmp_path_factory, cfg_files):
    """A tiny policy for the attitude preset, trained through the real command."""
    out = tmp_path_factory.mktemp("ws") / "att.pt"
    assert train_main(["--config", str(cfg_files["attitude"]), "--out", str(out), "--seed", "1",
                       *TINY]) == 0
    return out


@pytest.fixture(scope="module")
def torque_ckpt(tmp_path_factory, cfg_files):
    out = tmp_path_factory.mktemp("ws") / "torque.pt"
    assert train_main(["--config", str(cfg_files["tuned"]), "--out", str(out), "--seed", "1",
                       *TINY]) == 0
    return out


def _controller_problem(cfg, yaw=0.0):
    """The QP the controller's MPC builds for this config (roam_mav.mpc, from the config)."""
    return MPC(Params.from_config(cfg.vehicle), cfg.mpc, cfg.controllers.roam.penalize,
               "daqp").problem_for_yaw(yaw)


@pytest.mark.parametrize("base", ["attitude", "tuned"])
def test_trainer_learns_the_controllers_qp(cfg_files, base):
    """The trainer's nominal model and expert QP are the ones the controller solves: with
    mpc.input_model = "attitude", linearized through mpc.attitude_loop."""
    cfg = load_config(cfg_files[base])
    tr = Trainer(cfg, 0, dict(DEFAULTS), progress=False)
    ref = _controller_problem(cfg)
    for k in ("A", "B", "E"):
        np.testing.assert_allclose(getattr(tr.model, k), getattr(ref.model, k), atol=1e-12, err_msg=k)
    np.testing.assert_allclose(tr.prob.H, ref.H, rtol=1e-12)
    np.testing.assert_allclose(tr.prob.lb, ref.lb)
    np.testing.assert_allclose(tr.prob.ub, ref.ub)
    torque_B = linearize(Params.from_config(cfg.vehicle), 0.0, cfg.mpc.ts_s).B
    assert np.allclose(tr.model.B, torque_B) == (base == "tuned")
    # the expert's plan is the controller's QP solution at the same state
    x = np.zeros(12)
    x[:3] = [0.3, -0.2, 0.1]
    W = np.zeros((tr.P, 12))
    u_prev = np.zeros(4)
    U, _ = tr.expert(x, W, None, u_prev)
    f = ref.gradient(x, W.reshape(-1), None, u_prev)
    lc, uc = ref.du_bounds(u_prev)
    r = ref.backend.solve(f, ref.lb, ref.ub, lc, uc)
    np.testing.assert_allclose(U.reshape(-1), np.clip(r.x, ref.lb, ref.ub), atol=1e-7)


def test_attitude_tasks_feed_only_the_linear_channels(cfg_files):
    """controllers.roam.disturbance_feed = "linear" (the attitude preset): the controller feeds
    the MPC, and the policy, zeros on the angular channels; training draws what it will see."""
    cfg = load_config(cfg_files["attitude"])
    assert cfg.controllers.roam.disturbance_feed == "linear"
    tr = Trainer(cfg, 0, dict(DEFAULTS), progress=False)
    tasks = tr.tasks(np.random.default_rng(0), 2)
    D = np.array([t.d for t in tasks])
    assert np.all(D[:, 3:] == 0.0) and np.any(D[:, :3] != 0.0)
    tuned = Trainer(load_config(cfg_files["tuned"]), 0, dict(DEFAULTS), progress=False)
    assert np.any(np.array([t.d for t in tuned.tasks(np.random.default_rng(0), 2)])[:, 3:] != 0)


def test_attitude_checkpoint_names_its_inputs(att_ckpt, cfg_files):
    ck = read_checkpoint(att_ckpt)
    cfg = load_config(cfg_files["attitude"])
    assert ck["input_model"] == "attitude"
    assert ck["act_layout"] == ATT_NAMES
    assert ck["act_units"] == ["N", "rad", "rad", "rad/s"]
    assert ck["obs_layout"] == obs_names("attitude") != OBS_NAMES
    assert [f"u_prev_{n}" for n in ATT_NAMES] == ck["obs_layout"][18:22]
    rep = ck["trained"]["report"]
    assert list(rep["imitation_rmse_first"]) == ATT_NAMES
    assert ck["model_hash"] == cfg.model_hash()
    np.testing.assert_allclose(ck["action_bounds"]["du"], cfg.mpc.du_max)
    WarmStartPolicy.load(att_ckpt, cfg)  # accepted by its own config


def test_checkpoint_refused_for_the_other_input_model(att_ckpt, torque_ckpt, cfg_files):
    att, tuned = load_config(cfg_files["attitude"]), load_config(cfg_files["tuned"])
    with pytest.raises(InputModelMismatch) as e:
        WarmStartPolicy.load(att_ckpt, tuned)
    msg = str(e.value)
    assert str(att_ckpt) in msg and "mpc.input_model = 'attitude'" in msg
    assert "mpc.input_model = 'torque'" in msg and "phi_sp rad" in msg and "tau_phi N m" in msg
    with pytest.raises(InputModelMismatch, match="tau_phi N m") as e:
        WarmStartPolicy.load(torque_ckpt, att)
    assert str(cfg_files["attitude"]) in str(e.value)  # the running config's file is named
    assert isinstance(e.value, CheckpointMismatch)  # ROAM_MAV_POLICY_ON_MISMATCH=shift applies
    with pytest.raises(InputModelMismatch):  # the shipped (torque) checkpoint, too
        load_policy(load_config("attitude"), DATA_DIR / SHIPPED["tuned"])


def test_checkpoint_without_input_model_stamped_attitude_is_refused(att_ckpt, cfg_files, tmp_path):
    """A checkpoint made by the trainer before the input model was recorded carries the attitude
    config's hash but was trained on the torque model: refused, saying so."""
    ck = read_checkpoint(att_ckpt)
    del ck["input_model"], ck["act_units"]
    ck["act_layout"], ck["obs_layout"] = ["T", "tau_phi", "tau_theta", "tau_psi"], list(OBS_NAMES)
    old = tmp_path / "old.pt"
    save_checkpoint(old, ck)
    cfg = load_config(cfg_files["attitude"])
    assert read_checkpoint(old)["model_hash"] == cfg.model_hash()
    with pytest.raises(InputModelMismatch, match="records no input model"):
        WarmStartPolicy.load(old, cfg)
    # the shipped torque checkpoints, made before the key too, still load for their presets
    for preset in SHIPPED:
        assert "input_model" not in read_checkpoint(DATA_DIR / SHIPPED[preset])
        load_policy(load_config(preset))


def test_calibrate_rolls_out_on_the_config_input_model(att_ckpt, cfg_files):
    cfg = load_config(cfg_files["attitude"])
    pol = WarmStartPolicy.load(att_ckpt, cfg)  # engine="auto": calibrate times a rollout
    seen = []
    plan = pol.plan

    def spy(x, x0, prob, *a, **kw):
        seen.append(prob)
        return plan(x, x0, prob, *a, **kw)

    pol.plan = spy
    timing = pol.calibrate(cfg)
    assert set(timing) == {"numpy", "torch"} and len(seen) == 1
    np.testing.assert_allclose(seen[0].model.B, _controller_problem(cfg).model.B, atol=1e-12)
    np.testing.assert_allclose(seen[0].H, _controller_problem(cfg).H, rtol=1e-12)


def test_attitude_policy_warm_starts_the_controller(att_ckpt, cfg_files):
    """The attitude preset's controller takes the attitude checkpoint (OSQP, policy every step)
    and its warm start is feasible for the controller's QP."""
    from roam_mav.controller import Controller
    from roam_mav.paths import make_path
    from roam_mav.sim import simulate

    cfg = load_config(cfg_files["attitude"],
                      overrides={"controllers": {"roam": {"policy_checkpoint": str(att_ckpt)}}})
    ctrl = Controller(cfg, "roam", make_path(cfg.reference), backend="osqp", warm_start="policy")
    assert ctrl.policy is not None and ctrl.policy.ck["input_model"] == "attitude"
    r = simulate(cfg, "roam", controller=ctrl, duration_s=0.3)
    assert len(r.iters) == 15 and set(r.warm_sources) == {"policy"}
    assert set(r.sources) == {"qp"}  # every warm-started QP solved


def test_bench_measures_a_checkpoint_that_is_not_shipped(att_ckpt, cfg_files):
    """What decides whether a checkpoint is worth shipping: the warm-start bench on its config."""
    from roam_mav.harness.warmstartbench import preset_bench

    r = preset_bench(str(cfg_files["attitude"]), backends=("daqp",), duration=0.2,
                     checkpoint=str(att_ckpt))
    assert r["checkpoint"] == str(att_ckpt)
    assert r["daqp"]["early"]["policy"]["steps"] == 10


def test_mismatch_names_only_keys_of_the_qp():
    """A checkpoint made before mpc.bounds_within_vehicle existed (the shipped ones): a real
    mismatch names the differing QP keys, not that load check (outside the model hash too)."""
    cfg = load_config("tuned", overrides={"vehicle": {"mass_kg": 0.7}})
    with pytest.raises(CheckpointMismatch) as e:
        WarmStartPolicy.load(DATA_DIR / SHIPPED["tuned"], cfg)
    assert "vehicle.mass_kg" in str(e.value) and "bounds_within_vehicle" not in str(e.value)
