"""The warm-start checkpoint: everything needed to use a trained policy, and its validation.

A checkpoint is a ``torch.save`` of plain data (tensors, numbers, strings, lists, dicts), so
``torch.load(weights_only=True)`` reads it without executing code. Keys:

``format``/``format_version``   ``"roam-mav-warmstart"`` / 1
``actor``/``critic``            state dicts; ``hidden`` the hidden layer widths
``obs_mean``/``obs_std``        input normalization (29,); ``act_mean``/``act_std`` (4,)
``input_model``                 ``mpc.input_model`` the policy was trained on (inputs.py):
                                ``torque`` or ``attitude``; absent in checkpoints made before
                                it was recorded, which were all trained on ``torque``
``obs_layout``/``act_layout``   names of the observation and action entries (features.py, per
                                input model); ``act_units`` the actions' units
``dual_layout``/``dual_std``    the dual head's entries and scale (the actor has 4 + 8 outputs)
``action_bounds``               ``lb``, ``ub`` (4,) deviation from trim, ``du`` (4,), ``frame``
``model_hash``                  ``RoamConfig.model_hash()`` of the vehicle/MPC it was trained for
``config``                      that vehicle and MPC config as plain data (to name differences)
``penalize``/``P``/``M``        the MPC cost and horizons the expert used
``trained``                     command, seed, package version, steps, wall time, final report

Loading against a running config checks the input model first (a policy's actions are the
MPC's inputs: torques cannot warm-start an attitude setpoint's QP, nor the other way round;
:class:`InputModelMismatch`), then the hash and the input penalty; any mismatch is a
:class:`CheckpointMismatch` naming the checkpoint and the differing keys.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..configio import ConfigError, to_dict
from .features import act_names, dual_names, obs_names
from .inputs import INPUT_NAMES, LEGACY_INPUT_MODEL, describe, input_model

FORMAT = "roam-mav-warmstart"
FORMAT_VERSION = 1
DATA_DIR = Path(__file__).resolve().parent.parent / "data"
SHIPPED = {"paper": "policy_paper.pt", "tuned": "policy_tuned.pt"}


class CheckpointError(ConfigError):
    """A checkpoint is missing, unreadable or not a roam-mav warm-start checkpoint."""

    def __init__(self, path, message):
        super().__init__("policy_checkpoint", message, str(path))


class CheckpointMismatch(CheckpointError):
    """The checkpoint was trained for another vehicle/MPC config than the running one."""

    def __init__(self, path, differences: list[str], trained_hash: str, running_hash: str):
        self.differences = differences
        msg = (f"trained for config hash {trained_hash}, the running config hashes to "
               f"{running_hash}; differing: " + ("; ".join(differences) or "unknown")
               + " (retrain with `roam-mav train --config ...`, or set "
               "ROAM_MAV_POLICY_ON_MISMATCH=shift to fall back to the shift warm start)")
        super().__init__(path, msg)


class InputModelMismatch(CheckpointMismatch):
    """The checkpoint was trained for another ``mpc.input_model`` than the running config's."""

    def __init__(self, path, trained: str, running: str, source: str = "", legacy: bool = False):
        self.differences = [f"mpc.input_model: checkpoint {trained!r} vs running {running!r}"]
        self.trained_input_model, self.running_input_model = trained, running
        how = (" (the checkpoint records no input model: made before it was recorded, when "
               "training always linearized the torque model, whatever its config said)"
               if legacy else "")
        src = f" ({source})" if source else ""
        CheckpointError.__init__(
            self, path, f"trained for mpc.input_model = {trained!r}{how}, actions "
            f"{describe(trained)}; the running config{src} has mpc.input_model = {running!r}, "
            f"inputs {describe(running)}: a policy trained for one input model cannot "
            "warm-start the other (retrain with `roam-mav train --config <this config> --out "
            "<path>`, or set ROAM_MAV_POLICY_ON_MISMATCH=shift to fall back to the shift warm "
            "start)")


# MPC keys that choose or tune the QP solver but do not change the QP (its solution) - the
# policy imitates the solution, so a checkpoint stays valid across these
SOLVER_ONLY = ("backend", "osqp", "daqp")
# MPC keys that only check the config at load time (RoamConfig.model_hash leaves them out too)
LOAD_CHECKS = ("bounds_within_vehicle",)


class NoShippedCheckpoint(CheckpointMismatch):
    """No checkpoint named, and none shipped for the running vehicle/MPC config."""

    def __init__(self, cfg):
        self.differences = []
        known = ", ".join(f"{n} ({DATA_DIR / f})" for n, f in SHIPPED.items())
        CheckpointError.__init__(
            self, DATA_DIR, f"no shipped checkpoint for this vehicle/MPC config (hash "
            f"{cfg.model_hash()}; shipped: {known}); train one with `roam-mav train --config "
            "<this config> --out <path>` and name it in controllers.<name>.policy_checkpoint")


def config_blob(cfg) -> dict:
    return {"vehicle": to_dict(cfg.vehicle), "mpc": to_dict(cfg.mpc)}


def policy_blob(blob: dict) -> dict:
    """The part of a config blob the policy depends on (the vehicle, the QP)."""
    return {"vehicle": blob.get("vehicle"),
            "mpc": {k: v for k, v in (blob.get("mpc") or {}).items()
                    if k not in SOLVER_ONLY + LOAD_CHECKS}}


def _diff(a, b, prefix="") -> list[str]:
    out = []
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}.{k}" if prefix else k)
        return out
    if a != b:
        out.append(f"{prefix}: checkpoint {a!r} vs running {b!r}")
    return out


def save_checkpoint(path, payload: dict) -> None:
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def read_checkpoint(path) -> dict:
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "no such checkpoint file")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is the same error to the user
        raise CheckpointError(path, f"cannot read checkpoint: {e}") from e
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(path, f"not a {FORMAT} checkpoint")
    if ck.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(path, f"checkpoint format version {ck.get('format_version')} "
                              f"(this package reads {FORMAT_VERSION})")
    im = checkpoint_input_model(ck)
    if im not in INPUT_NAMES:
        raise CheckpointError(path, f"checkpoint input_model {im!r} is not one this package "
                              f"knows ({', '.join(INPUT_NAMES)})")
    if (list(ck["obs_layout"]) != obs_names(im) or list(ck["act_layout"]) != act_names(im)
            or list(ck.get("dual_layout", [])) not in ([], dual_names(im))):
        raise CheckpointError(path, "observation/action layout differs from this package's "
                              f"for input model {im!r} (checkpoint obs {list(ck['obs_layout'])}, "
                              f"actions {list(ck['act_layout'])})")
    return ck


def checkpoint_input_model(ck: dict) -> str:
    """The input model a checkpoint was trained on (a checkpoint without the key: torque)."""
    return str(ck.get("input_model", LEGACY_INPUT_MODEL))


def check_compatible(ck: dict, path, cfg, penalize: str) -> None:
    """Raise CheckpointMismatch unless ``ck`` was trained for ``cfg`` and this input penalty.

    The input model first: another one is an :class:`InputModelMismatch` (also for a
    checkpoint stamped with this config's hash but trained before the input model was
    recorded, i.e. on the torque model). Same ``model_hash``: compatible. A different hash is
    compatible only when every differing key is a solver setting (``mpc.backend``,
    ``mpc.osqp.*``, ``mpc.daqp.*``: they change how the QP is solved, not its solution, which
    is what the policy learnt)."""
    trained_im, running_im = checkpoint_input_model(ck), input_model(cfg)
    if trained_im != running_im:
        raise InputModelMismatch(path, trained_im, running_im, getattr(cfg, "source", ""),
                                 legacy="input_model" not in ck)
    diffs = []
    running = cfg.model_hash()
    if ck["model_hash"] != running:
        if "config" not in ck:
            diffs = ["(hash differs; the checkpoint carries no config to compare)"]
        else:
            diffs = _diff(policy_blob(ck["config"]), policy_blob(config_blob(cfg)))
    if ck["penalize"] != penalize:
        diffs.append(f"controller penalize: checkpoint {ck['penalize']!r} vs running {penalize!r}")
    if diffs:
        raise CheckpointMismatch(path, diffs, ck["model_hash"], running)


def shipped_checkpoint(cfg) -> Path:
    """The shipped default for this config: the checkpoint of the preset whose vehicle and QP
    the config has (so a config derived from a preset that changes no vehicle/MPC key, or only
    solver settings, uses it)."""
    from ..config import load_config

    want = policy_blob(config_blob(cfg))
    for name, fname in SHIPPED.items():
        try:
            pc = load_config(name)
        except ConfigError:
            continue
        if pc.model_hash() == cfg.model_hash() or policy_blob(config_blob(pc)) == want:
            return DATA_DIR / fname
    raise NoShippedCheckpoint(cfg)


def to_numpy(t) -> np.ndarray:
    return np.asarray(t.detach().cpu().numpy() if hasattr(t, "detach") else t, dtype=np.float64)
