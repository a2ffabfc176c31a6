"""The flight modes of PX4 and ArduPilot Copter: one table, one naming, for the service, the
SITL and ``analyze``.

HEARTBEAT.custom_mode means different things on the two autopilots:

* PX4 (``px4_custom_mode.h``): the main mode in bits 16-23, the sub-mode in bits 24-31
  (``main << 16 | sub << 24``); sub-modes are named only under AUTO (and POSCTL's). A mode is
  named ``MAIN`` or ``MAIN.SUB`` (``AUTO.LOITER``), as PX4, QGroundControl and pymavlink name
  them. MAV_CMD_DO_SET_MODE takes param1 = 1 (custom mode enabled), param2 = main,
  param3 = sub.
* ArduPilot Copter: custom_mode is the mode number itself (STABILIZE 0 ... GUIDED 4, LOITER 5,
  RTL 6, LAND 9, BRAKE 17, GUIDED_NOGPS 20), named as ArduPilot (and pymavlink) name them.
  DO_SET_MODE takes param1 = 1, param2 = the number. Other ArduPilot vehicles (Plane, Rover)
  number their modes differently and are not in this table.

Each mode says whether it is one a companion's attitude setpoints are flown in (``engaged``:
PX4 OFFBOARD, any sub-mode; ArduPilot GUIDED and GUIDED_NOGPS, the only ones that accept
SET_ATTITUDE_TARGET) and whether the autopilot holds position in it on its own (``hold``).
:data:`ENGAGE` is the mode the service asks for and :data:`HOLD` the hold it asks for when
its state goes stale (PX4 AUTO.LOITER, ArduPilot BRAKE).
"""

from __future__ import annotations

from dataclasses import dataclass

PX4 = "px4"
ARDUPILOT = "ardupilot"
KINDS = (PX4, ARDUPILOT)

# MAV_AUTOPILOT of a HEARTBEAT (common.xml)
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
# MAV_TYPE of the vehicles ArduPilot flies as Copter: quad, coaxial, helicopter, hexa, octo,
# tri, dodeca, deca rotors
ARDUCOPTER_TYPES = frozenset((2, 3, 4, 13, 14, 15, 29, 35))
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1  # DO_SET_MODE param1: param2 (and 3) are custom modes


@dataclass(frozen=True)
class FlightMode:
    """One mode of one autopilot. ``main``/``sub``: PX4's main and sub-mode (ArduPilot: the
    mode number and 0)."""

    kind: str
    name: str
    main: int
    sub: int = 0
    engaged: bool = False
    hold: bool = False

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of the mode."""
        if self.kind == PX4:
            return (self.main << 16) | (self.sub << 24)
        return self.main

    def set_mode_params(self) -> tuple[float, float, float]:
        """(param1, param2, param3) of MAV_CMD_DO_SET_MODE that asks for this mode."""
        sub = self.sub if self.kind == PX4 else 0
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(self.main), float(sub)

    def __str__(self) -> str:
        return self.name


def _px4(name: str, main: int, sub: int = 0, **kw) -> FlightMode:
    return FlightMode(PX4, name, main, sub, **kw)


def _apm(name: str, number: int, **kw) -> FlightMode:
    return FlightMode(ARDUPILOT, name, number, **kw)


PX4_MODES: tuple[FlightMode, ...] = (
    _px4("MANUAL", 1),
    _px4("ALTCTL", 2),
    _px4("POSCTL", 3),
    _px4("POSCTL.ORBIT", 3, 1),    # POSCTL's sub-modes: PX4 1.15 and later
    _px4("POSCTL.SLOW", 3, 2),
    _px4("AUTO", 4),
    _px4("AUTO.READY", 4, 1),
    _px4("AUTO.TAKEOFF", 4, 2),
    _px4("AUTO.LOITER", 4, 3, hold=True),
    _px4("AUTO.MISSION", 4, 4),
    _px4("AUTO.RTL", 4, 5),
    _px4("AUTO.LAND", 4, 6),
    _px4("AUTO.FOLLOW_TARGET", 4, 8),
    _px4("AUTO.PRECLAND", 4, 9),
    _px4("AUTO.VTOL_TAKEOFF", 4, 10),
    _px4("ACRO", 5),
    _px4("OFFBOARD", 6, engaged=True),
    _px4("STABILIZED", 7),
    _px4("RATTITUDE", 8),
    _px4("SIMPLE", 9),
    _px4("TERMINATION", 10),
)

ARDUCOPTER_MODES: tuple[FlightMode, ...] = (
    _apm("STABILIZE", 0),
    _apm("ACRO", 1),
    _apm("ALT_HOLD", 2),
    _apm("AUTO", 3),
    _apm("GUIDED", 4, engaged=True),
    _apm("LOITER", 5, hold=True),
    _apm("RTL", 6),
    _apm("CIRCLE", 7),
    _apm("LAND", 9),
    _apm("DRIFT", 11),
    _apm("SPORT", 13),
    _apm("FLIP", 14),
    _apm("AUTOTUNE", 15),
    _apm("POSHOLD", 16, hold=True),
    _apm("BRAKE", 17, hold=True),
    _apm("THROW", 18),
    _apm("AVOID_ADSB", 19),
    _apm("GUIDED_NOGPS", 20, engaged=True),
    _apm("SMART_RTL", 21),
    _apm("FLOWHOLD", 22, hold=True),
    _apm("FOLLOW", 23),
    _apm("ZIGZAG", 24),
    _apm("SYSTEMID", 25),
    _apm("AUTOROTATE", 26),
    _apm("AUTO_RTL", 27),
    _apm("TURTLE", 28),
)

MODES: dict[str, tuple[FlightMode, ...]] = {PX4: PX4_MODES, ARDUPILOT: ARDUCOPTER_MODES}
_BY_ID = {kind: {m.custom_mode: m for m in table} for kind, table in MODES.items()}
_BY_NAME = {kind: {m.name: m for m in table} for kind, table in MODES.items()}


def _check_kind(kind: str) -> None:
    if kind not in MODES:
        raise ValueError(f"autopilot kind must be one of {', '.join(KINDS)}, got {kind!r}")


def by_name(kind: str, name: str) -> FlightMode:
    """The mode called ``name`` (ValueError naming the known ones if there is none)."""
    _check_kind(kind)
    try:
        return _BY_NAME[kind][name]
    except KeyError:
        raise ValueError(f"no {kind} mode {name!r}; known: {', '.join(_BY_NAME[kind])}") from None


def lookup(kind: str, custom_mode: int) -> FlightMode | None:
    """The mode a HEARTBEAT's ``custom_mode`` reports, None when it is not in the table."""
    _check_kind(kind)
    cm = int(custom_mode)
    if kind == PX4:
        cm &= 0xFFFF0000
        m = _BY_ID[PX4].get(cm)
        if m is None and (cm >> 16) & 0xFF == 6:  # OFFBOARD has no sub-modes: any counts
            m = _BY_ID[PX4][6 << 16]
        return m
    return _BY_ID[ARDUPILOT].get(cm)


def mode_name(kind: str, custom_mode: int) -> str:
    """The mode's name; one not in the table as ``MAIN<n>[.SUB<k>]`` (PX4) or ``MODE<n>``."""
    m = lookup(kind, custom_mode)
    if m is not None:
        return m.name
    cm = int(custom_mode)
    if kind == PX4:
        main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
        base = next((p.name for p in PX4_MODES if p.main == main and p.sub == 0), f"MAIN{main}")
        return base + (f".SUB{sub}" if sub else "")
    return f"MODE{cm}"


def is_engaged(kind: str, custom_mode: int) -> bool:
    """The autopilot flies a companion's attitude setpoints in this mode."""
    m = lookup(kind, custom_mode)
    return m is not None and m.engaged


def is_hold(kind: str, custom_mode: int) -> bool:
    """The autopilot holds position on its own in this mode."""
    m = lookup(kind, custom_mode)
    return m is not None and m.hold


def kind_of(mav_autopilot: int) -> str:
    """The table a HEARTBEAT's ``autopilot`` field selects: ArduPilot's for
    MAV_AUTOPILOT_ARDUPILOTMEGA, PX4's for any other (PX4 itself, and vehicles such as our SITL
    that speak PX4's modes)."""
    return ARDUPILOT if int(mav_autopilot) == MAV_AUTOPILOT_ARDUPILOTMEGA else PX4


# the mode the service asks for to fly in, and the hold it asks for when its state goes stale
ENGAGE = {PX4: by_name(PX4, "OFFBOARD"), ARDUPILOT: by_name(ARDUPILOT, "GUIDED_NOGPS")}
HOLD = {PX4: by_name(PX4, "AUTO.LOITER"), ARDUPILOT: by_name(ARDUPILOT, "BRAKE")}

# PX4's vehicle_status.nav_state (what a ULog records) -> the mode a HEARTBEAT reports for it
# (PX4 commander's get_px4_custom_mode: DESCEND is reported as AUTO.LAND, a nav_state it does
# not name as MANUAL's main mode 0 is left out)
PX4_NAV_STATES: dict[int, FlightMode] = {
    nav: by_name(PX4, name)
    for nav, name in (
        (0, "MANUAL"), (1, "ALTCTL"), (2, "POSCTL"), (3, "AUTO.MISSION"), (4, "AUTO.LOITER"),
        (5, "AUTO.RTL"), (10, "ACRO"), (12, "AUTO.LAND"), (13, "TERMINATION"), (14, "OFFBOARD"),
        (15, "STABILIZED"), (17, "AUTO.TAKEOFF"), (18, "AUTO.LAND"), (19, "AUTO.FOLLOW_TARGET"),
        (20, "AUTO.PRECLAND"), (21, "POSCTL.ORBIT"), (22, "AUTO.VTOL_TAKEOFF"),
    )
}


def px4_custom_mode_of_nav_state(nav_state: int) -> int | None:
    """HEARTBEAT.custom_mode PX4 reports for a vehicle_status.nav_state; None if unknown."""
    m = PX4_NAV_STATES.get(int(nav_state))
    return None if m is None else m.custom_mode


# ------------------------------------------------------------------------------------------
# The two faces: everything else that differs between PX4 and ArduPilot Copter for an
# attitude-setpoint companion, beside the modes. The service (roam_mav.service.autopilot,
# gains), the SITL (sitl.vehicle, sitl.arducopter, sitl.params, sitl.telemetry) and the demo
# read it from here.

@dataclass(frozen=True)
class Face:
    """One autopilot's face. ``flown``: the modes the SITL flies (a request for any other is
    refused); ``boot``: the mode it starts in. ``stream_before_switch``: the engage mode is
    granted only after a setpoint stream (PX4: > 1 s at > 2 Hz). ``stream_loss_param``: the
    parameter that times the stream out. ``thrust_param``/``thrust_bit``: SET_ATTITUDE_TARGET's
    thrust is thrust only with this bit of this parameter set (else a climb rate), None: always
    thrust. ``hover_param``: the autopilot's hover thrust (normalized), which the service's
    thrust map starts from when ``hover_from_param`` and its config fixes none (ArduPilot's
    MOT_THST_HOVER is the thrust GUIDED_NOGPS hovers with; PX4's MPC_THR_HOVER is only
    compared). ``param_bytewise``:
    integer parameters travel as their int32's bytes in the float (PX4), else as the float of
    their value (ArduPilot's C cast). ``rates_feed_forward``: body rates sent beside an
    attitude are added to the attitude P's rate setpoint (ArduPilot); PX4 ignores them.
    ``refused``: the COMMAND_ACK result of a refused mode
    change, arm or takeoff. ``heartbeat_on_mode_change``: a HEARTBEAT goes to every link as
    soon as the mode changes, whatever changed it (ArduCopter's ``Copter::set_mode``); else
    the mode is seen at the next periodic one, up to a second later (PX4's 1 Hz stream)."""

    kind: str
    mav_autopilot: int
    engage: FlightMode
    hold: FlightMode
    boot: FlightMode
    flown: tuple[FlightMode, ...]
    stream_before_switch: bool
    stream_loss_param: str
    thrust_param: str | None
    thrust_bit: int
    hover_param: str
    hover_from_param: bool   # the service starts its thrust map from hover_param
    param_bytewise: bool
    rates_feed_forward: bool  # body rates beside an attitude are added to its attitude P's
    refused: int
    flight_sw_version: int   # AUTOPILOT_VERSION: major << 24 | minor << 16 | patch << 8 | type
    heartbeat_on_mode_change: bool = False

    def thrust_is_thrust(self, options: float | None) -> bool | None:
        """Whether SET_ATTITUDE_TARGET.thrust is read as thrust given the value of
        ``thrust_param`` (None: not known)."""
        if self.thrust_param is None:
            return True
        if options is None:
            return None
        return bool(int(options) & self.thrust_bit)


_MAV_RESULT_DENIED, _MAV_RESULT_FAILED = 2, 4
FACES: dict[str, Face] = {
    PX4: Face(PX4, MAV_AUTOPILOT_PX4, ENGAGE[PX4], HOLD[PX4], by_name(PX4, "POSCTL"),
              tuple(by_name(PX4, n) for n in ("POSCTL", "ALTCTL", "OFFBOARD", "AUTO.TAKEOFF",
                                               "AUTO.LOITER", "AUTO.LAND")),
              stream_before_switch=True, stream_loss_param="COM_OF_LOSS_T", thrust_param=None,
              thrust_bit=0, hover_param="MPC_THR_HOVER", hover_from_param=False, param_bytewise=True,
              rates_feed_forward=False,
              refused=_MAV_RESULT_DENIED, flight_sw_version=(1 << 24) | (16 << 16) | 255),
    # ArduPilot Copter 4.5: boots in STABILIZE, which is not flown (no RC here: armed in it,
    # it stays on the ground; a switch to it is refused); BRAKE is flown because it is the
    # hold the service asks for
    ARDUPILOT: Face(ARDUPILOT, MAV_AUTOPILOT_ARDUPILOTMEGA, ENGAGE[ARDUPILOT], HOLD[ARDUPILOT],
                    by_name(ARDUPILOT, "STABILIZE"),
                    tuple(by_name(ARDUPILOT, n) for n in ("GUIDED", "GUIDED_NOGPS", "LOITER",
                                                          "BRAKE", "LAND")),
                    stream_before_switch=False, stream_loss_param="GUID_TIMEOUT",
                    thrust_param="GUID_OPTIONS", thrust_bit=8, hover_param="MOT_THST_HOVER",
                    hover_from_param=True, param_bytewise=False, rates_feed_forward=True,
                    refused=_MAV_RESULT_FAILED,
                    flight_sw_version=(4 << 24) | (5 << 16) | (7 << 8) | 255,
                    heartbeat_on_mode_change=True),
}
