"""What differs between PX4 and ArduPilot for an attitude-setpoint offboard controller.

=================  ==========================================  ===========================================
                   PX4                                         ArduPilot Copter
=================  ==========================================  ===========================================
mode we fly in     OFFBOARD: main mode 6 in bits 16-23 of       GUIDED_NOGPS: custom_mode == 20 (GUIDED, 4,
                   HEARTBEAT.custom_mode                        also takes attitude targets)
mode request       DO_SET_MODE(176) p1 = 1, p2 = 6              DO_SET_MODE(176) p1 = 1, p2 = 20
entry condition    > 1 s of setpoints at > 2 Hz before the      none; the target must be fresh
                   switch (we prime ``engage.prime_s``)
stream loss        COM_OF_LOSS_T (1 s), then COM_OBL_RC_ACT     GUID_TIMEOUT (3 s): levels and holds
hold (our stale    DO_SET_MODE p1 = 1, p2 = 4, p3 = 3           DO_SET_MODE p1 = 1, p2 = 17 (BRAKE)
failsafe)          (AUTO.LOITER: brakes and holds position)
thrust             normalized 0..1 thrust                       climb rate unless GUID_OPTIONS bit 3 (8):
                                                                set it, then 0..1 is thrust
q / rates          rates used when attitude is ignored          q must be unit within 1e-3; all three rates
                                                                or none
=================  ==========================================  ===========================================
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink

PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                  7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                8: "FOLLOW", 9: "PRECLAND"}
PX4_OFFBOARD = 6
ARDUCOPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
                    6: "RTL", 9: "LAND", 16: "POSHOLD", 17: "BRAKE", 20: "GUIDED_NOGPS"}
ARDU_GUIDED = 4
ARDU_GUIDED_NOGPS = 20
ARDU_BRAKE = 17


class Autopilot:
    """Mode decoding and the engage request for one autopilot kind."""

    def __init__(self, kind: str):
        if kind not in ("px4", "ardupilot"):
            raise ValueError(f"autopilot kind must be px4 or ardupilot, got {kind!r}")
        self.kind = kind
        self.engage_mode = PX4_OFFBOARD if kind == "px4" else ARDU_GUIDED_NOGPS
        self.engage_mode_name = "OFFBOARD" if kind == "px4" else "GUIDED_NOGPS"

    def is_engaged_mode(self, custom_mode: int) -> bool:
        if self.kind == "px4":
            return ((custom_mode >> 16) & 0xFF) == PX4_OFFBOARD
        return custom_mode in (ARDU_GUIDED_NOGPS, ARDU_GUIDED)

    def mode_name(self, custom_mode: int) -> str:
        if self.kind == "px4":
            main = (custom_mode >> 16) & 0xFF
            sub = (custom_mode >> 24) & 0xFF
            name = PX4_MAIN_MODES.get(main, f"MAIN{main}")
            if main == 4:
                name += "_" + PX4_AUTO_SUB.get(sub, f"SUB{sub}")
            return name
        return ARDUCOPTER_MODES.get(custom_mode, f"MODE{custom_mode}")

    def set_mode_params(self) -> tuple[float, float]:
        """(param1, param2) of MAV_CMD_DO_SET_MODE for the engage mode."""
        return float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(self.engage_mode)

    def hold_mode_params(self) -> tuple[float, float, float]:
        """(param1, param2, param3) of MAV_CMD_DO_SET_MODE for the autopilot's own position
        hold, asked for when our state goes stale while engaged: the autopilot brakes at once
        on its own estimate instead of flying our last setpoint until its stream-loss timeout."""
        if self.kind == "px4":
            return float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 4.0, 3.0  # AUTO.LOITER
        return float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(ARDU_BRAKE), 0.0

    @staticmethod
    def armed(base_mode: int) -> bool:
        return bool(base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
