"""The RL warm-start policy of the paper (Section III-A, Algorithm 1, Section IV-A).

* :mod:`.inputs`     the config's input model (torque or attitude) as training sees it
* :mod:`.features`   observation / action layout (what the policy is conditioned on)
* :mod:`.train`      ``roam-mav train``: Algorithm 1 on the nominal model with the MPC expert
* :mod:`.checkpoint` the checkpoint format, validation against the running config
* :mod:`.policy`     runtime warm start: Eq. (16)/(17), clipping, duals for OSQP
* :mod:`.bench`      ``run_warmstart_bench`` (the ``warmstart`` section of ``roam-mav bench``)

Warm-start sources (``controllers.<name>.warm_start``): ``none`` (cold), ``shift`` (previous
plan and duals shifted one step), ``policy`` (every step), ``policy_then_shift``. Switch rule of
``policy_then_shift`` (the controller's): the policy warm-starts the first ``policy_steps``
control steps after engaging (default 1 s, the early stage: the transient from rest onto the
path, where the previous plan is a poor guess) and whenever there is no previous plan; the
shifted previous solution afterwards (near steady tracking the previous plan is almost the
answer, and the policy no longer adds anything: the paper's "the MPC progressively dominates").

Which checkpoint: ``controllers.<name>.policy_checkpoint``, or '' for the shipped default of
the preset whose ``model_hash()`` the running config has (``roam_mav/data/policy_<preset>.pt``).
A checkpoint trained for another vehicle/MPC config, or another ``mpc.input_model``
(:class:`~.checkpoint.InputModelMismatch`), is refused with
:class:`~.checkpoint.CheckpointMismatch`; with ``ROAM_MAV_POLICY_ON_MISMATCH=shift`` (or a
``policy_on_mismatch = "shift"`` in the controller's config) it is a warning
and the controller falls back to the shift warm start. A config for which no checkpoint is
shipped and none is named falls back to shift with a warning (``=error``: an error); see
:func:`policy_for_controller`.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from .checkpoint import CheckpointError, CheckpointMismatch, shipped_checkpoint

__all__ = ["CheckpointError", "CheckpointMismatch", "load_policy", "policy_for_controller"]

_CACHE: dict = {}


def load_policy(cfg, path: str | Path | None = None, penalize: str | None = None, **kw):
    """The warm-start policy for ``cfg`` (checked against it); ``path`` None: the shipped one."""
    from .policy import WarmStartPolicy

    p = Path(path) if path else shipped_checkpoint(cfg)
    pen = penalize or cfg.controllers.roam.penalize
    key = (str(p.resolve()), p.stat().st_mtime if p.exists() else 0, cfg.model_hash(), pen,
           tuple(sorted(kw.items())))
    pol = _CACHE.get(key)
    if pol is None:
        pol = WarmStartPolicy.load(p, cfg, pen, **kw)
        _CACHE[key] = pol
    return pol


def _require_torch(cfg, which: str, explicit: bool) -> None:
    """The policy runs on numpy but its checkpoint is read with torch: without torch, a
    ConfigError naming the key that asked for the policy (not a CheckpointError: no fallback)."""
    from ..extras import require

    ccfg = cfg.controller(which)
    if explicit:
        key, what = f"controllers.{which}.policy_checkpoint", f"{ccfg.policy_checkpoint!r}"
    else:
        key = f"controllers.{which}.warm_start"
        what = f"{ccfg.warm_start!r} with the {cfg.mpc.backend} backend (the policy warm start)"
    require("torch", key, what, cfg.source or None, 'warm_start = "shift"')


def policy_for_controller(cfg, which: str, warm_mode: str):
    """(policy, warm_mode) for a controller whose mode needs a policy and got none.

    * ``policy_checkpoint`` names a checkpoint: loaded and checked; a mismatch (or a missing
      file) is an error, or, with ``ROAM_MAV_POLICY_ON_MISMATCH=shift``, a warning and
      (None, "shift").
    * ``policy_checkpoint = ''``: the shipped checkpoint of the preset with this vehicle and
      QP. A config no shipped checkpoint was trained for (a sweep, a test's variant of a
      preset) gets a warning and the shift warm start - no checkpoint is loaded, so none can
      be wrong; ``ROAM_MAV_POLICY_ON_MISMATCH=error`` makes that an error too. (That a preset
      and its shipped checkpoint still agree is a test, tests/test_warmstart.py.)
    """
    ccfg = cfg.controller(which)
    on_mismatch = ccfg.policy_on_mismatch
    if on_mismatch == "auto":
        on_mismatch = os.environ.get("ROAM_MAV_POLICY_ON_MISMATCH", "")
    if on_mismatch not in ("", "error", "shift"):
        raise CheckpointError("ROAM_MAV_POLICY_ON_MISMATCH",
                              f"must be 'error' or 'shift', got {on_mismatch!r}")
    explicit = bool(ccfg.policy_checkpoint)
    fallback = on_mismatch == "shift" or (not explicit and on_mismatch != "error")
    try:
        path = ccfg.policy_checkpoint if explicit else shipped_checkpoint(cfg)  # mismatch: none fits
        _require_torch(cfg, which, explicit)
        pol = load_policy(cfg, path, ccfg.penalize)
    except CheckpointError as e:
        if fallback:
            warnings.warn(f"controllers.{which}: {e}; falling back to the shift warm start",
                          RuntimeWarning, stacklevel=3)
            return None, "shift"
        raise
    pol.calibrate(cfg, ccfg.penalize)
    return pol, warm_mode
