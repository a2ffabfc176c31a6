"""The RL warm-start policy of the paper (Section III-A, Algorithm 1, Section IV-A).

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
A checkpoint trained for another vehicle/MPC config is refused with
:class:`~.checkpoint.CheckpointMismatch`; with ``ROAM_MAV_POLICY_ON_MISMATCH=shift`` (or a
``policy_on_mismatch = "shift"`` controller config key, if the schema has one) it is a warning
and the controller falls back to the shift warm start.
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


def policy_for_controller(cfg, which: str, warm_mode: str):
    """(policy, warm_mode) for a controller whose mode needs a policy and got none.

    Mismatch or missing checkpoint: the error, or, where configured, a warning and
    (None, "shift")."""
    ccfg = cfg.controller(which)
    on_mismatch = getattr(ccfg, "policy_on_mismatch", None) or os.environ.get(
        "ROAM_MAV_POLICY_ON_MISMATCH", "error")
    if on_mismatch not in ("error", "shift"):
        raise CheckpointError("ROAM_MAV_POLICY_ON_MISMATCH",
                              f"must be 'error' or 'shift', got {on_mismatch!r}")
    try:
        pol = load_policy(cfg, ccfg.policy_checkpoint or None, ccfg.penalize)
    except CheckpointError as e:
        if on_mismatch == "shift":
            warnings.warn(f"controllers.{which}: {e}; falling back to the shift warm start",
                          RuntimeWarning, stacklevel=3)
            return None, "shift"
        raise
    pol.calibrate(cfg, ccfg.penalize)
    return pol, warm_mode
