"""The MPC's input model as training, calibration and the checkpoint see it.

``mpc.input_model`` says what the MPC's four inputs are (roam_mav/config.py, MPCConfig):

* ``torque``: [T, tau_phi, tau_theta, tau_psi] [N, N m, N m, N m], Eq. (3) itself;
* ``attitude``: [T, phi_sp, theta_sp, r_sp] [N, rad, rad, rad/s] through the autopilot's
  attitude loop (``mpc.attitude_loop``), what an attitude + thrust setpoint commands.

The MPC builds its problems from the config's input model (``roam_mav.inputs``, the one place
that says what the inputs are); the trainer's expert, the calibration rollout and the
checkpoint's action layout ask it here, with the same linearization, so that a policy learns the
QP the controller will solve.
"""

from __future__ import annotations

from ..configio import ConfigError
from ..inputs import AttitudeInput, TorqueInput
from ..inputs import input_model as _input_model

INPUT_NAMES = {c.kind: c.names for c in (TorqueInput, AttitudeInput)}
INPUT_UNITS = {c.kind: c.units for c in (TorqueInput, AttitudeInput)}
# what a checkpoint without an ``input_model`` key was trained on: every trainer before the key
# existed linearized without the attitude loop, whatever its config said
LEGACY_INPUT_MODEL = "torque"


def input_model(cfg) -> str:
    """``mpc.input_model`` of a RoamConfig (checked against the models known here)."""
    im = cfg.mpc.input_model
    if im not in INPUT_NAMES:
        raise ConfigError("mpc.input_model", f"unknown input model {im!r} (known: "
                          f"{', '.join(INPUT_NAMES)})", getattr(cfg, "source", "") or None)
    return im


def action_names(im: str) -> list[str]:
    return list(INPUT_NAMES[im])


def action_units(im: str) -> list[str]:
    return list(INPUT_UNITS[im])


def describe(im: str) -> str:
    """E.g. ``attitude [T N, phi_sp rad, theta_sp rad, r_sp rad/s]``."""
    if im not in INPUT_NAMES:
        return repr(im)
    return f"{im} [" + ", ".join(f"{n} {u}" for n, u in zip(INPUT_NAMES[im], INPUT_UNITS[im],
                                                            strict=True)) + "]"


def nominal_model(cfg, yaw: float = 0.0):
    """The hover linearization at ``yaw`` with the config's input model, as the MPC builds it."""
    from ..model import Params

    input_model(cfg)
    return _input_model(cfg.mpc).linearize(Params.from_config(cfg.vehicle), yaw)


def nominal_problem(cfg, penalize: str, backend: str | None = None, yaw: float = 0.0):
    """The controller's QP at ``yaw`` (roam_mav.mpc.build_problem on :func:`nominal_model`)."""
    from ..mpc import build_problem

    return build_problem(nominal_model(cfg, yaw), cfg.mpc, penalize, backend)
