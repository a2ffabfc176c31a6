"""The SITL's airframe in one place: the true figures of the simulated vehicle, and the altered
airframes the identification is checked on.

The airframe is two sections of the SITL config (``sitl/config.py``), nowhere else: ``[vehicle]``
(mass, inertia, drag, the thrust range and curve ``thrust_curve_factor``, the rotor lag
``motor_tau_s``) and ``[inner_loop]`` (the attitude P and the rate PID). Everything that
simulates or reports it reads them: the plant and mixer (``sitl/plant.py``), the inner and
position loops (``sitl/control.py``), the read-only parameters MC_*_P, MPC_THR_HOVER and
THR_MDL_FAC (``sitl/params.py``), ``roam-sitl --print-airframe`` and the start-up line.

:func:`truth` gives the figures in the form ``roam-mav identify`` reports them (its config keys'
meaning): the derived hover throttle, the thrust scale thrust_max / mass, and the rate loop's
first-order time constant. The rate PID of ``sitl/control.py`` is alpha = kp e + I - kd omega'
(e = rate_sp - omega), so (1 + kd) omega' = kp e + I: time constant (1 + kd) / kp, integral ratio
ki / kp.

:data:`VARIANTS` are the altered airframes of issue 12 as config overrides (``--set`` style,
nested dicts), so that the same airframe is flown in process (:func:`config`) and by a real
``roam-sitl`` process (:func:`set_args`).
"""

from __future__ import annotations

import json

from roam_mav.configio import ConfigError

from .config import SitlConfig, load_sitl_config

SECTIONS = ("vehicle", "inner_loop")


def _mass30(c: SitlConfig) -> dict:
    return {"vehicle": {"mass_kg": round(c.vehicle.mass_kg * 1.3, 6)}}


def _thrust20(c: SitlConfig) -> dict:
    return {"vehicle": {"thrust_max_n": round(c.vehicle.thrust_max_n * 0.8, 6)}}


def _slow(c: SitlConfig) -> dict:
    il = c.inner_loop
    return {"inner_loop": {"attitude_p": [x / 2 for x in il.attitude_p],
                           "rate_p": [x / 2 for x in il.rate_p]}}


# name -> (what it is, overrides of the base config)
VARIANTS = {
    "default": ("the sitl preset's airframe", lambda c: {}),
    "mass+30": ("mass +30 %", _mass30),
    "thrust-20": ("maximum thrust -20 %", _thrust20),
    "slow-loops": ("attitude and rate loops twice as slow (attitude P and rate P halved)", _slow),
}


def overrides(name: str, base: SitlConfig | None = None) -> dict:
    """The config overrides of the altered airframe ``name`` on ``base`` (the sitl preset)."""
    if name not in VARIANTS:
        raise ConfigError("airframe", f"unknown airframe {name!r} (known: {', '.join(VARIANTS)})")
    return VARIANTS[name][1](base or load_sitl_config())


def config(name: str = "default", path=None) -> SitlConfig:
    """The SITL config ``path`` (a file or preset; default: the sitl preset) with the airframe
    ``name``."""
    return load_sitl_config(path, overrides(name, load_sitl_config(path)))


def set_args(name: str, base: SitlConfig | None = None) -> list[str]:
    """``roam-sitl --set`` arguments that fly the airframe ``name``."""
    out = []
    for sec, vals in overrides(name, base).items():
        for k, v in vals.items():
            out += ["--set", f"{sec}.{k}={json.dumps(v)}"]
    return out


def truth(cfg: SitlConfig) -> dict:
    """The airframe's true figures (JSON-able), raw and in the identification's form."""
    v, il = cfg.vehicle, cfg.inner_loop
    return {
        "vehicle": {
            "mass_kg": v.mass_kg, "gravity_m_s2": v.gravity_m_s2,
            "inertia_kg_m2": list(v.inertia_kg_m2), "drag_n_s_m": list(v.drag_n_s_m),
            "thrust_min_n": v.thrust_min_n, "thrust_max_n": v.thrust_max_n,
            "thrust_curve_factor": v.thrust_curve_factor, "motor_tau_s": v.motor_tau_s,
            "arm_length_m": v.arm_length_m, "yaw_moment_n_m_per_n": v.yaw_moment_n_m_per_n,
            "rotor_drag_n_s_m": v.rotor_drag_n_s_m,
        },
        "inner_loop": {
            "attitude_p": list(il.attitude_p), "rate_max_rad_s": list(il.rate_max_rad_s),
            "rate_p": list(il.rate_p), "rate_i": list(il.rate_i), "rate_d": list(il.rate_d),
            "rate_i_limit": list(il.rate_i_limit),
        },
        "derived": {
            "hover_thrust": v.hover_thrust_norm,
            "hover_thrust_n": v.hover_thrust_n,
            "thrust_accel_m_s2": v.thrust_max_n / v.mass_kg,
            "rate_tau_s": [(1.0 + il.rate_d[i]) / il.rate_p[i] if il.rate_p[i] > 0 else None
                           for i in range(3)],
            "rate_i_ratio_per_s": [il.rate_i[i] / il.rate_p[i] if il.rate_p[i] > 0 else None
                                   for i in range(3)],
            "drag_per_mass": [k / v.mass_kg for k in v.drag_n_s_m],
        },
    }


def _toml_value(x) -> str:
    if isinstance(x, list):
        return "[" + ", ".join(_toml_value(e) for e in x) + "]"
    if x is None:
        return '"n/a"'
    return repr(float(x)) if isinstance(x, float) else str(x)


def toml_text(cfg: SitlConfig) -> str:
    """:func:`truth` as TOML: [vehicle] and [inner_loop] load back as a SITL config; [derived]
    is for reading (not a config section)."""
    tr = truth(cfg)
    lines = [f"# roam-sitl airframe (true values) of {cfg.source or 'the sitl preset'}"]
    for sec in ("vehicle", "inner_loop", "derived"):
        if sec == "derived":
            lines += ["", "# derived, not config keys: hover throttle (normalized thrust that hovers),",
                      "# thrust scale thrust_max / mass, rate loop time constant (1 + rate_d) / rate_p",
                      "# and integral ratio rate_i / rate_p (roll, pitch, yaw)"]
        lines += ["", f"[{sec}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in tr[sec].items()]
    return "\n".join(lines) + "\n"
