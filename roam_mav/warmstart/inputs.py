"""The MPC's input model as training, calibration and the checkpoint see it.

``mpc.input_model`` says what the MPC's four inputs are (roam_mav/config.py, MPCConfig):

* ``torque``: [T, tau_phi, tau_theta, tau_psi] [N, N m, N m, N m], Eq. (3) itself;
* ``attitude``: [T, phi_sp, theta_sp, r_sp] [N, rad, rad, rad/s] through the autopilot's
  attitude loop (``mpc.attitude_loop``), what an attitude + thrust setpoint commands.

The MPC builds its problems from the config (roam_mav/mpc.py, ``MPC.problem_for_yaw``); the
trainer's expert, the calibration rollout and the checkpoint's action layout come from here,
with the same linearization, so that a policy learns the QP the controller will solve. (Issue
11 asks for input-model objects in the flight core; until they exist, this is the one place the
warm-start package asks which input model a config has.)
"""

from __future__ import annotations

from ..configio import ConfigError

INPUT_NAMES = {"torque": ("T", "tau_phi", "tau_theta", "tau_psi"),
               "attitude": ("T", "phi_sp", "theta_sp", "r_sp")}
INPUT_UNITS = {"torque": ("N", "N m", "N m", "N m"),
               "attitude": ("N", "rad", "rad", "rad/s")}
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
    from ..model import Params, linearize

    loop = cfg.mpc.attitude_loop if input_model(cfg) == "attitude" else None
    return linearize(Params.from_config(cfg.vehicle), yaw, cfg.mpc.ts_s, loop)


def nominal_problem(cfg, penalize: str, backend: str | None = None, yaw: float = 0.0):
    """The controller's QP at ``yaw`` (roam_mav.mpc.build_problem on :func:`nominal_model`)."""
    from ..mpc import build_problem

    return build_problem(nominal_model(cfg, yaw), cfg.mpc, penalize, backend)
