"""A few autopilot parameters over the MAVLink parameter protocol, mapped onto the SITL config:
PX4's names, or ArduPilot Copter's with ``autopilot.kind = "ardupilot"`` (one table each,
:data:`TABLES`; which face: ``autopilot.kind``, :data:`roam_mav.modes.FACES`).

PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name or index) and PARAM_SET are answered with
PARAM_VALUE. Integers use PX4's byte-wise encoding (the int32's bytes in the float field;
AUTOPILOT_VERSION advertises MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), or ArduPilot's C
cast (the float of the value; PARAM_ENCODE_C_CAST). A PARAM_SET with an unknown name is ignored
(as both do); an invalid value is refused, the PARAM_VALUE then carries the unchanged value and
a STATUSTEXT says why.
"""

from __future__ import annotations

import dataclasses
import math
import struct

from roam_mav.configio import ConfigError

INT8, INT16, INT32, REAL32 = 2, 4, 6, 9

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


def _cm(v):
    return int(round(v * 100))


def _m(x):
    return float(x) / 100.0


# ArduPilot Copter's names (units as ArduPilot's: cm/s for the speeds). GUID_OPTIONS and
# GUID_TIMEOUT change how GUIDED_NOGPS reads SET_ATTITUDE_TARGET (sitl/arducopter.py)
APM_PARAMS = {
    "GUID_OPTIONS": ("autopilot", "guid_options", INT32, None, None),
    "GUID_TIMEOUT": ("autopilot", "guided_timeout_s", REAL32, None, None),
    "PILOT_SPEED_UP": ("position_loop", "vel_max_up_m_s", INT16, _cm, _m),
    "PILOT_SPEED_DN": ("position_loop", "vel_max_down_m_s", INT16, _cm, _m),
    "LAND_SPEED": ("position_loop", "land_speed_m_s", INT16, _cm, _m),
    "SYSID_THISMAV": ("autopilot", "system_id", INT16, None, None),
    # the true inner loop and thrust map, read-only as PX4's above
    "ATC_ANG_RLL_P": ("inner_loop", "attitude_p[0]", REAL32, None, None),
    "ATC_ANG_PIT_P": ("inner_loop", "attitude_p[1]", REAL32, None, None),
    "ATC_ANG_YAW_P": ("inner_loop", "attitude_p[2]", REAL32, None, None),
    "MOT_THST_HOVER": ("vehicle", "hover_thrust_norm", REAL32, None, None),
    "MOT_THST_EXPO": ("vehicle", "thrust_curve_factor", REAL32, None, None),
    **{f"ATC_RAT_{ax}_{g}": ("inner_loop", f"rate_{g.lower()}[{i}]", REAL32, None, None)
       for i, ax in enumerate(("RLL", "PIT", "YAW")) for g in ("P", "I", "D")},
}
APM_READ_ONLY = {"SYSID_THISMAV", "ATC_ANG_RLL_P", "ATC_ANG_PIT_P", "ATC_ANG_YAW_P",
                 "MOT_THST_HOVER", "MOT_THST_EXPO",
                 *(f"ATC_RAT_{ax}_{g}" for ax in ("RLL", "PIT", "YAW") for g in ("P", "I", "D"))}
# kind -> (table, read-only names)
TABLES = {"px4": (PARAMS, READ_ONLY), "ardupilot": (APM_PARAMS, APM_READ_ONLY)}


def table(cfg) -> dict:
    """The parameter table of the face ``cfg.autopilot.kind``."""
    return TABLES[cfg.autopilot.kind][0]


def names(cfg) -> list[str]:
    return list(table(cfg))


def _bytewise(cfg) -> bool:
    from roam_mav.modes import FACES
    return FACES[cfg.autopilot.kind].param_bytewise


def encode(value, ptype: int, bytewise: bool = True) -> float:
    if ptype != REAL32 and bytewise:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode(raw: float, ptype: int, bytewise: bool = True):
    if ptype != REAL32:
        if bytewise:
            return struct.unpack("<i", struct.pack("<f", raw))[0]
        if not math.isfinite(raw) or raw != int(raw):
            raise ValueError(f"{raw} is not an integer")
        return int(raw)
    return float(raw)


def wire(cfg, name: str) -> tuple[float, int]:
    """(param_value, param_type) of a PARAM_VALUE for ``name``, encoded as the face does."""
    val, ptype = get(cfg, name)
    return encode(val, ptype, _bytewise(cfg)), ptype


def get(cfg, name: str):
    sec, fld, ptype, to_p, _ = table(cfg)[name]
    fld, _, idx = fld.partition("[")
    v = getattr(getattr(cfg, sec), fld)
    if idx:
        v = v[int(idx.rstrip("]"))]
    return to_p(v) if to_p else v, ptype


def set_value(cfg, name: str, raw: float, ptype_sent: int):
    """Return (new cfg, error message or '')."""
    tab, read_only = TABLES[cfg.autopilot.kind]
    sec, fld, ptype, _, from_p = tab[name]
    if name in read_only:
        return cfg, f"{name} is read-only in SITL"
    if ptype == REAL32 and not math.isfinite(raw):
        return cfg, f"{name}: {raw} is not finite"
    try:
        val = decode(raw, ptype, _bytewise(cfg)) if (ptype_sent == ptype or not _bytewise(cfg)) else raw
    except (ValueError, OverflowError) as e:
        return cfg, f"{name}: invalid value ({e})"[:50]
    try:
        if from_p:
            val = from_p(val)
        section = dataclasses.replace(getattr(cfg, sec), **{fld: val})
        from roam_mav.configio import from_dict, to_dict
        section = from_dict(type(section), to_dict(section))  # runs the range checks
    except (KeyError, ValueError, TypeError, ConfigError) as e:
        return cfg, f"{name}: invalid value {val!r} ({e})"[:50]
    return dataclasses.replace(cfg, **{sec: section}), ""
