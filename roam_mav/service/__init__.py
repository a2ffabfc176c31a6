"""The companion service (``roam-mav run``) and the demo (``roam-mav demo``).

Modules, one per block: :mod:`.config` (settings schema), :mod:`.link` (MAVLink connection,
signing, filtering, tlog), :mod:`.state` (state input and freshness), :mod:`.setpoint`
(thrust model, clamps, SET_ATTITUDE_TARGET content), :mod:`.autopilot` (PX4 / ArduPilot mode
semantics), :mod:`.mission` (the reference, anchored at engagement), :mod:`.service` (the
loop, engagement and failsafes), :mod:`.sdnotify` (systemd), :mod:`.run` and :mod:`.demo`
(command lines).
"""
