"""The loop delay, measured in the autopilot's time: from the sample time of the state a
setpoint was computed from to the moment the autopilot flies that setpoint.

PX4 and the SITL report the setpoint they fly in ATTITUDE_TARGET, stamped with their own
``time_boot_ms``: PX4 stamps it with the time the setpoint was set (the
vehicle_attitude_setpoint's timestamp, which in offboard is the SET_ATTITUDE_TARGET's arrival),
not with the time of the report, and the SITL does the same. The estimator remembers the
thrust of each control setpoint sent (a float32 on the wire, so the echo is exact) with its
state's time; an echo whose thrust matches exactly one of them is a sample
``t_echo - t_state``. The smallest sample in the last ``window_s`` of autopilot time is the
loop delay: a lost or held setpoint only makes samples longer, and an autopilot that stamps
the report time instead (ArduPilot) gives samples up to one report interval longer, whose
smallest comes close as the phase between reports and setpoints drifts. No clock
synchronisation is needed, and it works the same in lockstep and in real time.

Before the first echo of an engagement (an echo needs the autopilot to fly our setpoints),
the link's round trip stands in: TIMESYNC requests (tc1 = 0, ts1 = our clock), which PX4 and
ArduPilot answer at once with ts1 echoed (``RoundTrip``), sent from the service's start. The
echoes take over once there are any (at 100 ms each way, 0.3 s after the engagement); until
this existed the first 0.3 s of such a flight were compensated as no delay at all, the observer
read the loop delay as a disturbance (20 rad/s^2 in 0.16 s) and the vehicle went 1.4 m off
its path before it recovered (``roam-mav bench --suite faults --realtime``, delay100ms). The
round trip is wall time, the loop delay vehicle time: the two agree on a real vehicle and a
real-time SITL. Against a lockstep SITL (whose clock runs many times faster, and waits for the
setpoints) a delay put on the link in wall time is not the loop delay, and the first 0.3 s
would be compensated for the wall figure; use real time for delay faults, as for loss.

The delay compensated is that figure itself, not rounded to whole periods (the controller
splits a fraction of a period between two inputs): at 50 ms of one-way delay each way the SITL
measured 104 ms, 5.2 periods; compensated as 6 periods (the ceiling, what this did before) the
same flight tracked several times worse (``roam_mav.controller``'s timing notes give the in-
process figures).
"""

from __future__ import annotations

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
        self.last_loop_s: float | None = None  # the last figure measured, kept across resets

    def reset(self) -> None:
        if self.samples:
            self.last_loop_s = self.loop_s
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
        """The delay to compensate, in seconds (0 without a measurement)."""
        m = self.loop_s
        return 0.0 if m is None else max(0.0, m)

    @property
    def periods(self) -> float:
        """The delay to compensate in control periods (a fraction of one included)."""
        return self.delay_s / self.ts


class RoundTrip:
    """The link's round trip from TIMESYNC: ``request(now)`` gives the ts1 to send (our clock,
    ns; tc1 = 0 asks for an answer), ``on_timesync(tc1, ts1, now)`` takes an answer (tc1 != 0:
    the peer's clock; ts1: ours echoed). Only answers to requests still outstanding count (the
    last ``PENDING``), each once, so a stray, replayed or forged answer cannot shorten the
    figure; ``rtt_s`` is the smallest of the last ``KEEP`` round trips (queueing only lengthens
    one), None before any."""

    PENDING = 8
    KEEP = 8

    def __init__(self):
        self.pending: deque = deque(maxlen=self.PENDING)  # ts1 of the requests outstanding (ns)
        self.samples: deque = deque(maxlen=self.KEEP)     # round trips (s)
        self.answers = 0
        self.unmatched = 0

    def request(self, now_s: float) -> int:
        ts1 = int(now_s * 1e9)
        if self.pending and ts1 <= self.pending[-1]:
            ts1 = self.pending[-1] + 1  # unique, increasing
        self.pending.append(ts1)
        return ts1

    def on_timesync(self, tc1: int, ts1: int, now_s: float) -> bool:
        """True when it was the answer to one of our requests (and a sample)."""
        if tc1 == 0:
            return False  # a request from the peer: not ours to measure with
        if ts1 not in self.pending:
            self.unmatched += 1
            return False
        self.pending.remove(ts1)
        rtt = now_s - ts1 * 1e-9
        if not 0.0 <= rtt < 10.0:
            self.unmatched += 1
            return False
        self.answers += 1
        self.samples.append(rtt)
        return True

    @property
    def rtt_s(self) -> float | None:
        return min(self.samples) if self.samples else None
