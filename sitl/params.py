"""A few PX4 parameters over the MAVLink parameter protocol, mapped onto the SITL config.

PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name or index) and PARAM_SET are answered with
PARAM_VALUE. Integers use PX4's byte-wise encoding (the int32's bytes in the float field;
AUTOPILOT_VERSION advertises MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE). A PARAM_SET with an
unknown name is ignored (as PX4); an invalid value is refused, the PARAM_VALUE then carries
the unchanged value and a STATUSTEXT says why.
"""

from __future__ import annotations

import dataclasses
import math
import struct

from roam_mav.configio import ConfigError

REAL32, INT32 = 9, 6

# name -> (config section, field, type, to-param, from-param)
PARAMS = {
    "COM_OF_LOSS_T": ("autopilot", "offboard_loss_timeout_s", REAL32, None, None),
    "COM_OBL_RC_ACT": ("autopilot", "offboard_loss_action", INT32,
                       lambda v: 5 if v == "hold" else 4, lambda x: {5: "hold", 4: "land"}[int(x)]),
    "MIS_TAKEOFF_ALT": ("autopilot", "takeoff_alt_m", REAL32, None, None),
    "COM_DISARM_LAND": ("autopilot", "auto_disarm_s", REAL32, None, None),
    "COM_DISARM_PRFLT": ("autopilot", "disarm_preflight_s", REAL32, None, None),
    "MPC_LAND_SPEED": ("position_loop", "land_speed_m_s", REAL32, None, None),
    "MAV_SYS_ID": ("autopilot", "system_id", INT32, None, None),
    # the true inner loop and thrust map, read-only (set them in the SITL config: the inner loop
    # takes its gains at start): what the service and `identify` compare their models with
    "MC_ROLL_P": ("inner_loop", "attitude_p[0]", REAL32, None, None),
    "MC_PITCH_P": ("inner_loop", "attitude_p[1]", REAL32, None, None),
    "MC_YAW_P": ("inner_loop", "attitude_p[2]", REAL32, None, None),
    "MPC_THR_HOVER": ("vehicle", "hover_thrust_norm", REAL32, None, None),
    "THR_MDL_FAC": ("vehicle", "thrust_curve_factor", REAL32, None, None),
    # the rate PID, in the SITL's own units (angular acceleration per rad/s; PX4's are
    # normalized torque per rad/s, scaled by its airframe's torque authority)
    **{f"MC_{ax}RATE_{g}": ("inner_loop", f"rate_{g.lower()}[{i}]", REAL32, None, None)
       for i, ax in enumerate(("ROLL", "PITCH", "YAW")) for g in ("P", "I", "D")},
}
# the airframe (sitl/airframe.py) is read-only here: the plant and inner loop take it at start
READ_ONLY = {"MAV_SYS_ID", "MC_ROLL_P", "MC_PITCH_P", "MC_YAW_P", "MPC_THR_HOVER", "THR_MDL_FAC",
             *(f"MC_{ax}RATE_{g}" for ax in ("ROLL", "PITCH", "YAW") for g in ("P", "I", "D"))}
NAMES = list(PARAMS)


def encode(value, ptype: int) -> float:
    if ptype == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode(raw: float, ptype: int):
    if ptype == INT32:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return float(raw)


def get(cfg, name: str):
    sec, fld, ptype, to_p, _ = PARAMS[name]
    fld, _, idx = fld.partition("[")
    v = getattr(getattr(cfg, sec), fld)
    if idx:
        v = v[int(idx.rstrip("]"))]
    return to_p(v) if to_p else v, ptype


def set_value(cfg, name: str, raw: float, ptype_sent: int):
    """Return (new cfg, error message or '')."""
    sec, fld, ptype, _, from_p = PARAMS[name]
    if name in READ_ONLY:
        return cfg, f"{name} is read-only in SITL"
    val = decode(raw, ptype) if ptype_sent == ptype else raw
    if ptype == REAL32 and not math.isfinite(val):
        return cfg, f"{name}: {val} is not finite"
    try:
        if from_p:
            val = from_p(val)
        section = dataclasses.replace(getattr(cfg, sec), **{fld: val})
        from roam_mav.configio import from_dict, to_dict
        section = from_dict(type(section), to_dict(section))  # runs the range checks
    except (KeyError, ValueError, TypeError, ConfigError) as e:
        return cfg, f"{name}: invalid value {val!r} ({e})"[:50]
    return dataclasses.replace(cfg, **{sec: section}), ""
