"""What differs between PX4 and ArduPilot for an attitude-setpoint offboard controller: the
modes (:mod:`roam_mav.modes`) and the faces' table beside them (:data:`roam_mav.modes.FACES`:
engage and hold modes, stream loss, how thrust is read, the parameters), which the SITL's two
faces read too. The README's table ("Engagement") says the same in words:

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
                                                                the service reads it at start and does
                                                                not engage without it
hover thrust       MPC_THR_HOVER: compared only                 MOT_THST_HOVER: the thrust map's start
q / rates          rates used when attitude is ignored          q must be unit within 1e-3; all three rates
                                                                or none, added as feed-forward: we send
                                                                none beside an attitude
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
        self.face = modes.FACES[kind]
        self.engage = self.face.engage
        self.hold = self.face.hold
        self.engage_mode = self.engage.main
        self.engage_mode_name = self.engage.name

    def engage_config(self, ec):
        """The engage config as flown on this autopilot: one that grants the engage mode
        without a setpoint stream before (ArduPilot) is asked for it without priming
        (``prime_s`` 0; the altitude and speed conditions still hold)."""
        if not self.face.stream_before_switch and ec.prime_s > 0:
            import dataclasses
            return dataclasses.replace(ec, prime_s=0.0)
        return ec

    def setpoint_config(self, spc):
        """The setpoint config as flown on this autopilot: to one that adds body rates beside
        an attitude to its attitude P's rate setpoint (ArduPilot), the attitude goes without
        them (type_mask 7): the controller's model of the loop (rate = attitude P x error, and
        the yaw setpoint's offset r_sp / P) has no feed-forward, and with it the yaw rate was
        doubled and the paper's path flown 7.2 m off (roam-mav demo --autopilot ardupilot,
        2026-12-16) against 0.005 m without."""
        if self.face.rates_feed_forward and spc.send_rates:
            import dataclasses
            return dataclasses.replace(spc, send_rates=False)
        return spc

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
