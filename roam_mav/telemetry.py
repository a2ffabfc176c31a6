"""Names of the MAVLink messages that carry roam-mav internals and SITL ground truth.

Shared by the service (writer), the SITL (ground truth), and the tlog analysis (reader).
All vectors are in the controller's frames (world ENU, body FLU) unless the name says NED.

DEBUG_VECT (name <= 10 chars, time_usec = vehicle/sim time in us, x, y, z):
  REF_NED    reference position, local NED (m) - same frame as LOCAL_POSITION_NED
  DHAT_LIN   disturbance estimate, linear channels u, v, w (m/s^2, world ENU)
  DHAT_ANG   disturbance estimate, angular channels p, q, r (rad/s^2, body FLU)
  DTRU_LIN   SIMULATION ONLY (roam-sitl): true disturbance, linear channels (ENU)
  DTRU_ANG   SIMULATION ONLY (roam-sitl): true disturbance, angular channels (FLU)
  RM_HOVER   online hover-thrust estimate (roam_mav.service.hover): x = the estimate, y = the
             value the thrust map uses (the configured one while the estimate is out of its
             bounds), z = the estimate's standard deviation; all normalized thrust
NAMED_VALUE_FLOAT (time_boot_ms = vehicle/sim time in ms, value):
  RM_SOLVEUS  QP solve time of the step (us)
  RM_ITERS    QP iterations of the step
  RM_STEPUS   state-received to setpoint-sent latency (us)
  RM_WS       warm-start source code (WarmStart)
  RM_FS       the service's phase (PhaseCode: roam_mav.service.engagement.Phase as a number)
  RM_QPSTAT   QP outcome code (QpStatus)
  RM_NPE      live nearest-point error (m)
  RM_DELAYMS  measured loop delay (ms; -1: not measured), state sample to setpoint in effect

The codes are IntEnums, defined here only; a member's ``label`` (its name in lower case) is the
name the rest of the code uses (the phase's value, the controller's warm-start source), and
``FAILSAFE_CODES``, ``WARM_START_CODES``, ``QP_STATUS_CODES`` map labels to members.
"""

from __future__ import annotations

from enum import IntEnum

REF_NED = "REF_NED"
DHAT_LIN = "DHAT_LIN"
DHAT_ANG = "DHAT_ANG"
DTRU_LIN = "DTRU_LIN"
DTRU_ANG = "DTRU_ANG"
HOVER = "RM_HOVER"

SOLVE_US = "RM_SOLVEUS"
ITERS = "RM_ITERS"
STEP_US = "RM_STEPUS"
WARM_START = "RM_WS"
FAILSAFE = "RM_FS"
QP_STATUS = "RM_QPSTAT"
NPE = "RM_NPE"
DELAY = "RM_DELAYMS"



class _Code(IntEnum):
    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def of(cls, label: str):
        """The member whose label is ``label`` (ValueError naming the known ones if none)."""
        try:
            return cls[label.upper()]
        except (KeyError, AttributeError):
            raise ValueError(f"{label!r} is not a {cls.__name__}: one of "
                             f"{', '.join(m.label for m in cls)}") from None

    @classmethod
    def labels(cls) -> dict:
        return {m.label: m for m in cls}


class PhaseCode(_Code):
    """RM_FS: the service's phase (labels: the values of ``engagement.Phase``)."""

    IDLE = 0
    PRIMING = 1
    ENGAGED = 2
    STALE_STATE = 3
    PILOT_OVERRIDE = 4
    STOPPED = 5


class WarmStart(_Code):
    """RM_WS: where the step's QP warm start came from (``ControlOutput.warm_source``)."""

    NONE = 0
    SHIFT = 1
    POLICY = 2


class QpStatus(_Code):
    """RM_QPSTAT: what the step flew, the QP's answer or a fallback."""

    SOLVED = 0
    FALLBACK_SHIFT = 1
    FALLBACK_UNCONSTRAINED = 2


FAILSAFE_CODES = PhaseCode.labels()
WARM_START_CODES = WarmStart.labels()
QP_STATUS_CODES = QpStatus.labels()
# the MPC solution's source (mpc.MPCSolution.source) -> the QP outcome code
QP_STATUS_OF_SOURCE = {"qp": QpStatus.SOLVED, "qp_inexact": QpStatus.SOLVED,
                       "fallback_shift": QpStatus.FALLBACK_SHIFT,
                       "fallback_unconstrained": QpStatus.FALLBACK_UNCONSTRAINED}
