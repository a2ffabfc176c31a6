"""The loop delay, measured in the autopilot's time: from the sample time of the state a
setpoint was computed from to the moment the autopilot flies that setpoint.

PX4 and the SITL report the setpoint they fly in ATTITUDE_TARGET (10 Hz by default), stamped
with their own ``time_boot_ms``. The estimator remembers the thrust of each control setpoint
sent (a float32 on the wire, so the echo is exact) with its state's time; an echo whose thrust
matches exactly one of them is a sample ``t_echo - t_state``. The smallest sample in the last
``window_s`` of autopilot time is the loop delay (an echo can only see a setpoint after it took
effect; a lost or held setpoint only makes samples longer). No clock synchronisation is needed,
and it works the same in lockstep and in real time.

The delay compensated is that minimum in whole control periods, rounded up (the autopilot
flies the setpoint no later than it is seen flying it): measured in the SITL, this beat one
period less by 3x at 50 ms of one-way delay (real time: 0.038 against 0.111 m; lockstep 0.057
against 0.083 m), and on a clean link it is one period, the echo of a setpoint that acts at once
(0.0081 against 0.0089 m in real time, 0.0065 against 0.0054 m in lockstep).
"""

from __future__ import annotations

import math
import struct
from collections import deque

_F32 = struct.Struct("<f")


def as_float32(v: float) -> float:
    return _F32.unpack(_F32.pack(v))[0]


class DelayEstimator:
    SENT = 64

    def __init__(self, ts: float, window_s: float = 2.0):
        self.ts = ts
        self.window_s = window_s
        self.sent: deque = deque(maxlen=self.SENT)   # (thrust as float32, state time s)
        self.samples: deque = deque(maxlen=256)      # (echo time s, delay s)
        self.matched = 0
        self.ambiguous = 0

    def reset(self) -> None:
        self.sent.clear()
        self.samples.clear()

    def on_sent(self, t_state_s: float, thrust: float) -> None:
        """A control setpoint went out, computed from the state sampled at ``t_state_s``."""
        self.sent.append((as_float32(thrust), t_state_s))

    def on_echo(self, t_echo_s: float, thrust: float) -> None:
        """An ATTITUDE_TARGET: the autopilot flies ``thrust`` at ``t_echo_s``."""
        hits = [t for th, t in self.sent if th == thrust and t <= t_echo_s]
        if len(hits) != 1:
            if len(hits) > 1:
                self.ambiguous += 1
            return
        self.matched += 1
        self.samples.append((t_echo_s, t_echo_s - hits[0]))
        while self.samples and self.samples[0][0] < t_echo_s - self.window_s:
            self.samples.popleft()

    @property
    def loop_s(self) -> float | None:
        """The loop delay in seconds (the smallest sample in the window), or None."""
        return min(d for _, d in self.samples) if self.samples else None

    @property
    def delay_s(self) -> float:
        """The delay to compensate, in seconds (whole periods; 0 without a measurement)."""
        return self.periods * self.ts

    @property
    def periods(self) -> int:
        m = self.loop_s
        if m is None:
            return 0
        return max(0, math.ceil(m / self.ts - 0.1))
