"""Names of the MAVLink messages that carry roam-mav internals and SITL ground truth.

Shared by the service (writer), the SITL (ground truth), and the tlog analysis (reader).
All vectors are in the controller's frames (world ENU, body FLU) unless the name says NED.

DEBUG_VECT (name <= 10 chars, time_usec = vehicle/sim time in us, x, y, z):
  REF_NED    reference position, local NED (m) - same frame as LOCAL_POSITION_NED
  DHAT_LIN   disturbance estimate, linear channels u, v, w (m/s^2, world ENU)
  DHAT_ANG   disturbance estimate, angular channels p, q, r (rad/s^2, body FLU)
  DTRU_LIN   SIMULATION ONLY (roam-sitl): true disturbance, linear channels (ENU)
  DTRU_ANG   SIMULATION ONLY (roam-sitl): true disturbance, angular channels (FLU)
NAMED_VALUE_FLOAT (time_boot_ms = vehicle/sim time in ms, value):
  RM_SOLVEUS  QP solve time of the step (us)
  RM_ITERS    QP iterations of the step
  RM_STEPUS   state-received to setpoint-sent latency (us)
  RM_WS       warm-start source code (WARM_START_CODES)
  RM_FS       failsafe/engagement state code (FAILSAFE_CODES)
  RM_QPSTAT   QP outcome code (QP_STATUS_CODES)
  RM_NPE      live nearest-point error (m)
  RM_DELAYMS  measured loop delay (ms; -1: not measured), state sample to setpoint in effect
"""

REF_NED = "REF_NED"
DHAT_LIN = "DHAT_LIN"
DHAT_ANG = "DHAT_ANG"
DTRU_LIN = "DTRU_LIN"
DTRU_ANG = "DTRU_ANG"

SOLVE_US = "RM_SOLVEUS"
ITERS = "RM_ITERS"
STEP_US = "RM_STEPUS"
WARM_START = "RM_WS"
FAILSAFE = "RM_FS"
QP_STATUS = "RM_QPSTAT"
NPE = "RM_NPE"
DELAY = "RM_DELAYMS"

WARM_START_CODES = {"none": 0, "shift": 1, "policy": 2}
FAILSAFE_CODES = {"idle": 0, "priming": 1, "engaged": 2, "stale_state": 3, "pilot_override": 4,
                  "stopped": 5}
QP_STATUS_CODES = {"solved": 0, "fallback_shift": 1, "fallback_unconstrained": 2}
