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

from pymavlink.dialects.v20 import common as mavlink

from .. import modes


class Autopilot:
    """Mode decoding and the engage and hold requests for one autopilot kind (the modes:
    :mod:`roam_mav.modes`)."""

    def __init__(self, kind: str):
        if kind not in modes.KINDS:
            raise ValueError(f"autopilot kind must be px4 or ardupilot, got {kind!r}")
        self.kind = kind
        self.engage = modes.ENGAGE[kind]
        self.hold = modes.HOLD[kind]
        self.engage_mode = self.engage.main
        self.engage_mode_name = self.engage.name

    def is_engaged_mode(self, custom_mode: int) -> bool:
        return modes.is_engaged(self.kind, custom_mode)

    def mode_name(self, custom_mode: int) -> str:
        return modes.mode_name(self.kind, custom_mode)

    def set_mode_params(self) -> tuple[float, float]:
        """(param1, param2) of MAV_CMD_DO_SET_MODE for the engage mode."""
        return self.engage.set_mode_params()[:2]

    def hold_mode_params(self) -> tuple[float, float, float]:
        """(param1, param2, param3) of MAV_CMD_DO_SET_MODE for the autopilot's own position
        hold, asked for when our state goes stale while engaged: the autopilot brakes at once
        on its own estimate instead of flying our last setpoint until its stream-loss timeout."""
        return self.hold.set_mode_params()

    @staticmethod
    def armed(base_mode: int) -> bool:
        return bool(base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
