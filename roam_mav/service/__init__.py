"""The companion service (``roam-mav run``).

Modules, one per block: :mod:`.config` (settings schema), :mod:`.link` (MAVLink connection,
signing, filtering, tlog), :mod:`.state` (state input and freshness), :mod:`.setpoint`
(thrust model, clamps, SET_ATTITUDE_TARGET content), :mod:`.bridge` (the controller's output
to the setpoint), :mod:`.autopilot` (PX4 / ArduPilot mode semantics), :mod:`.mission` (the
reference, anchored at engagement), :mod:`.engagement` (phases and failsafes), :mod:`.core`
(the flight core: what each message and each tick does, and the ledger of what was flown),
all without sockets; :mod:`.service` (the core's edge: the link, the tlog, systemd, the daemon
loop), :mod:`.sdnotify` (systemd), :mod:`.run` (the command line).
"""
