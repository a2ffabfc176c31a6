"""roam-sitl: a simulated PX4 quadrotor that speaks MAVLink (see sitl/README.md).

One module per block: ``config`` (schema), ``plant`` (rigid body + rotors, NED/FRD),
``control`` (PX4-like inner loop, position loop), ``vehicle`` (modes, arming, offboard,
failsafe; transport-free), ``telemetry`` (messages and stream rates), ``params`` (PX4
parameters), ``link`` (a MAVLink link with fault injection), ``server`` (real-time and lockstep
loops), ``main`` (the ``roam-sitl`` CLI), ``env`` (Gymnasium-style in-process interface),
``bench`` (speed benchmark), ``testing`` (process and client helpers for tests).
"""

# roam_mav's package entry sets MAVLINK20 (pymavlink's MAVLink 2) before any sitl module
# imports pymavlink
import roam_mav  # noqa: F401
