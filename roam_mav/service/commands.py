"""COMMAND_LONG with retries and answers, without sockets: the service's commands to the
autopilot (stream rates, arm, the engage mode, the failsafe's hold), one in flight at a time.
``out``: the sending half of a link (:mod:`roam_mav.service.core`)."""

from __future__ import annotations

import logging
from collections import deque

from pymavlink import mavutil

mavlink = mavutil.mavlink
log = logging.getLogger("roam_mav.service")


class CommandQueue:
    """COMMAND_LONGs sent one at a time (COMMAND_ACK names only the command), each resent
    after ``timeout_s`` up to ``retries`` times; results are logged."""

    def __init__(self, out, target: tuple[int, int], timeout_s: float, retries: int):
        self.out = out
        self.target = target
        self.timeout = timeout_s
        self.retries = retries
        self.queue: deque = deque()
        self.inflight = None       # [cmd, params, label, attempts, t_sent, on_result]
        self.results: dict[str, int | None] = {}

    def push(self, cmd: int, params, label: str, on_result=None, urgent: bool = False) -> None:
        """Queue a command (once: one already queued or in flight under ``label`` is kept).
        ``urgent`` (the failsafe's hold): sent at the next tick, ahead of every other, the one
        in flight put back to resume after it; else it could wait behind commands the autopilot
        never answers (a SET_MESSAGE_INTERVAL it does not know: 6 attempts a second each)."""
        if self.inflight and self.inflight[2] == label or not urgent and self.pending(label):
            return
        self.cancel(label)  # urgent: a queued copy moves to the front
        item = [cmd, tuple(float(p) for p in params) + (0.0,) * (7 - len(params)), label, 0, 0.0,
                on_result]
        if not urgent:
            self.queue.append(item)
            return
        if self.inflight is not None:
            self.queue.appendleft(self.inflight)  # its attempts so far kept
            self.inflight = None
        self.queue.appendleft(item)

    def cancel(self, label: str) -> None:
        """Drop a queued or in-flight command (its answer, if it comes, is ignored)."""
        for q in [q for q in self.queue if q[2] == label]:
            self.queue.remove(q)
        if self.inflight is not None and self.inflight[2] == label:
            self.inflight = None

    def pending(self, label: str) -> bool:
        return bool(self.inflight and self.inflight[2] == label) or any(q[2] == label for q in self.queue)

    def _send(self, now: float) -> None:
        c = self.inflight
        c[3] += 1
        c[4] = now
        self.out.mav.command_long_send(self.target[0], self.target[1], c[0], c[3] - 1, *c[1])

    def tick(self, now: float) -> None:
        if self.inflight is None:
            if not self.queue:
                return
            self.inflight = self.queue.popleft()
            self._send(now)
        elif now - self.inflight[4] >= self.timeout:
            if self.inflight[3] >= self.retries:
                label = self.inflight[2]
                log.warning("command %s: no COMMAND_ACK after %d attempts", label, self.inflight[3])
                self.results[label] = None
                cb = self.inflight[5]
                self.inflight = None
                if cb:
                    cb(None)
                self.tick(now)
            else:
                self._send(now)

    def on_ack(self, m, now: float) -> None:
        c = self.inflight
        if c is None or m.command != c[0]:
            return
        if m.result == mavlink.MAV_RESULT_IN_PROGRESS:
            c[4] = now
            return
        label = c[2]
        self.results[label] = m.result
        if m.result == mavlink.MAV_RESULT_ACCEPTED:
            log.info("command %s: accepted", label)
        else:
            log.warning("command %s: rejected (MAV_RESULT %d)", label, m.result)
        self.inflight = None
        if c[5]:
            c[5](m.result)
        self.tick(now)
