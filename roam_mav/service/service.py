"""The companion service's edge: the MAVLink link, the tlog, systemd and the daemon loop around
the transport-free flight core (:mod:`roam_mav.service.core`).

The loop only reads, dispatches and sends: every datagram waiting is read and each message
handed to :meth:`FlightCore.on_message` (the control step runs there, as soon as the message
that completes a fresh state has been parsed), and every 5 ms the periodic work runs
(:meth:`FlightCore.tick`: heartbeat, command retries, coasting, engagement decisions; here: the
systemd watchdog, the tlog's flush, the summary and status lines). Both run in one thread, so
the heartbeat and the systemd watchdog report the health of the loop that controls.
"""

from __future__ import annotations

import gc
import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from ..config import RoamConfig
from ..tlog import TlogWriter
from .config import ServiceConfig
from .core import FlightCore
from .link import Link, load_signing_key
from .sdnotify import Notifier

log = logging.getLogger("roam_mav.service")


class Service:
    """``roam-mav run``: a :class:`FlightCore` on a :class:`Link` (``connect`` overrides
    ``link.connect``), its tlogs and ``<tlog>.summary.json`` in ``log_dir``."""

    DRAIN_MAX = 256  # datagrams read in one go before the periodic work gets its turn

    def __init__(self, scfg: ServiceConfig, cfg: RoamConfig, *, connect: str | None = None,
                 log_dir: str | os.PathLike | None = None, controller: str | None = None,
                 env=None):
        self.scfg = scfg
        self.log_dir = Path(log_dir or scfg.logging.log_dir or default_log_dir(env))
        base = Path(scfg.source).parent if scfg.source else None
        key = load_signing_key(scfg.signing, scfg.source or None, base)
        self.link = Link(scfg.link, scfg.signing, key, connect, env=env, log_dir=self.log_dir,
                         base=base)
        try:
            self.core = FlightCore(scfg, cfg, self.link, controller=controller)
        except BaseException:
            self.link.close()  # a config error: the socket goes with it
            raise
        self.which = self.core.which
        self.notifier = Notifier(env)
        self.core.on_status = self.notifier.status
        self.core.on_new_flight = self._open_tlog
        self.stop_requested = False
        self.stopped = False
        self.t_start = self.core.t_start
        self.next_tick = 0.0
        self.next_status = self.t_start + (scfg.logging.status_every_s or 1e12)
        self.next_summary = self.t_start + scfg.logging.summary_every_s
        self.tlog: TlogWriter | None = None
        self.tlog_paths: list[str] = []
        self._open_tlog()

    @property
    def phase(self) -> str:
        return self.core.phase

    def _open_tlog(self) -> None:
        """A tlog for this flight (at start, and when the vehicle is armed after a flight)."""
        if self.tlog is not None:
            self.tlog.close()
        self.tlog = TlogWriter(self.log_dir, prefix=f"roam_{self.which}",
                               max_bytes=self.scfg.logging.tlog_max_bytes,
                               flush_interval_s=self.scfg.logging.tlog_flush_s)
        self.tlog_paths.append(str(self.tlog.path))
        self.link.set_tlog(self.tlog)
        log.info("tlog: %s", self.tlog.path)

    # -- the loop ----------------------------------------------------------------------------
    def run(self, max_wall_s: float | None = None) -> int:
        core, link = self.core, self.link
        self.notifier.ready(f"link {link.url}, waiting for autopilot")
        log.info("roam-mav %s on %s as %d/%d, autopilot %d/%d (%s), log dir %s", self.which,
                 link.url, self.scfg.link.system_id, self.scfg.link.component_id, *core.target,
                 core.ap.kind, self.log_dir)
        gc.collect()
        gc.freeze()  # startup objects out of the collector's way: shorter pauses in flight
        t_end = None if max_wall_s is None else time.perf_counter() + max_wall_s
        self.t_cpu0 = time.process_time()
        self.t_wall0 = time.perf_counter()
        try:
            while not self.stop_requested:
                # every datagram waiting is read before the periodic work, whose QP warm-up
                # takes ~17 ms a yaw bin: one datagram per tick fell behind a 50 Hz stream
                got = link.read()
                now = time.perf_counter()
                drained = 0
                while got is not None:
                    msgs, t_rx = got
                    for m in msgs:
                        core.on_message(m, t_rx)
                    drained += 1
                    if drained >= self.DRAIN_MAX or self.stop_requested:
                        break
                    got = link.read()
                    now = time.perf_counter()
                if now >= self.next_tick:
                    self.next_tick = now + 0.005
                    self.tick(now)
                if t_end is not None and now > t_end:
                    break
                if got is None:
                    link.wait(max(0.0, min(self.next_tick - now, 0.005)))
        finally:
            self.shutdown()
        return 0

    def tick(self, now: float) -> None:
        self.notifier.watchdog()
        try:
            self.core.tick(now)
        except Exception:
            self.core.counters["tick_errors"] += 1
            log.exception("periodic work failed")
        if self.tlog is not None:
            self.tlog.flush_if_due()
        if now >= self.next_summary:
            self.next_summary = now + self.scfg.logging.summary_every_s
            self.write_summary()
        if now >= self.next_status:
            self.next_status = now + self.scfg.logging.status_every_s
            log.info(self.status_line())

    def shutdown(self) -> None:
        if self.stopped:
            return
        self.stopped = True
        self.core.stop(time.perf_counter())
        self.notifier.stopping()
        log.info(self.status_line())
        if self.tlog is not None:
            self.tlog.close()
        self.write_summary()
        log.info("stopped; tlogs: %s", ", ".join(self.tlog_paths))
        self.link.close()

    # -- reports -----------------------------------------------------------------------------
    def status_line(self) -> str:
        core = self.core
        n = core.counters
        lat = list(core.latency.recent)
        lat_s = (f"latency med {np.median(lat):.0f} us p99 {np.percentile(lat, 99):.0f} us"
                 if lat else "latency -")
        c = self.link.counters
        loop = core.delay.loop_s
        sc = core.state.counters
        return (f"status {core.phase} mode {core.ap_mode} {'armed' if core.ap_armed else 'disarmed'} "
                f"setpoints {n['setpoints']} {lat_s} npe {core.internals.last_npe:.3f} m "
                f"delay {'-' if loop is None else f'{loop * 1000:.0f} ms'} "
                f"{'' if core.hover is None else f'hover {core.hover.used:.3f} '}"
                f"coasted {n['coasted']} foreign {c['foreign']} "
                f"bad {c['bad_data']} unsigned {c['unsigned_dropped']} "
                f"rejected {sc['implausible'] + sc['gated']} "
                f"fallbacks {n['fallback_shift'] + n['fallback_unconstrained']} "
                f"deadline {n['deadline_miss']} errors {n['step_errors']}")

    def write_summary(self) -> None:
        """``<tlog>.summary.json`` beside the current tlog, replaced atomically: written as
        the flight goes (every ``logging.summary_every_s``) and at exit, so a killed service
        leaves one."""
        try:
            p = self.log_dir / f"{Path(self.tlog_paths[-1]).stem}.summary.json"
            tmp = p.with_suffix(".json.tmp")
            tmp.write_text(json.dumps(self.summary(), indent=1))
            os.replace(tmp, p)
        except OSError as e:
            self.core.counters["summary_errors"] += 1
            log.warning("summary: %s", e)

    def summary(self) -> dict:
        """The core's ledger, with this process's CPU and wall time, the link's counters and
        the tlogs."""
        wall = time.perf_counter() - getattr(self, "t_wall0", self.t_start)
        cpu = time.process_time() - getattr(self, "t_cpu0", 0.0)
        s = self.core.summary()
        s.update({"tlogs": self.tlog_paths, "cpu_s": cpu, "wall_s": wall,
                  "cpu_fraction": cpu / wall if wall > 0 else None,
                  "link": dict(self.link.counters)})
        return s


def default_log_dir(env=None) -> str:
    env = os.environ if env is None else env
    for var in ("LOGS_DIRECTORY", "STATE_DIRECTORY"):
        if env.get(var):
            return env[var].split(":")[0]
    return "logs"
