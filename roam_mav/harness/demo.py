"""``roam-mav demo``: the SITL plant and the companion service as two processes over loopback
UDP (lockstep), flying the paper's path under the paper's disturbances.

    roam-mav demo [--duration S] [--controller roam|baseline|both] [--json PATH]
                  [--autopilot px4|ardupilot]

For each controller: start ``roam-sitl --lockstep`` (the sitl preset: the tuned preset's
vehicle, the paper's disturbance) and ``roam-mav run`` (the service_demo preset: auto-engage)
on free loopback ports; this process is the ground station on the SITL's second link: it arms,
takes off, waits until the service has engaged OFFBOARD, lets it fly ``--duration`` seconds of
sim time, then stops the service with SIGTERM (the SITL's offboard-loss failsafe then holds)
and the SITL. ``--autopilot ardupilot``: the SITL speaks ArduPilot Copter (GUID_OPTIONS = 8),
the service flies it with ``autopilot.kind = "ardupilot"``; the ground station switches to
GUIDED, arms, takes off (NAV_TAKEOFF to 2.5 m) and switches to LOITER, from which the service
engages GUIDED_NOGPS. The figures come from the service's tlog alone (``roam_mav.analyze``):
nearest-point error over the engaged LOCAL_POSITION_NED samples against the REF_NED polyline,
the service's own state-to-setpoint latency (RM_STEPUS), the setpoint rate in vehicle time.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil

from roam_mav import modes
from roam_mav.configio import config_path  # noqa: E402
from roam_mav.harness import run_dir
from roam_mav.harness.sitlproc import ROOT, Client

mavlink = mavutil.mavlink


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Proc:
    """A child process whose output goes to a file; always stopped by ``stop``."""

    def __init__(self, cmd: list[str], log_path: Path, nice: int = 0):
        self.log_path = log_path
        self.fh = open(log_path, "w")  # noqa: SIM115
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        pre = (lambda: os.nice(nice)) if nice else None  # like the unit's Nice= (needs privilege < 0)
        self.p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=self.fh, stderr=subprocess.STDOUT,
                                  preexec_fn=pre)

    def alive(self) -> bool:
        return self.p.poll() is None

    def stop(self, sig=signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.fh.close()
        return self.p.returncode

    def cpu_s(self) -> float | None:
        """User + system CPU seconds of the child so far (Linux /proc)."""
        try:
            fields = Path(f"/proc/{self.p.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            return None

    def output(self) -> str:
        try:
            return self.log_path.read_text()
        except OSError:
            return ""


class Gcs(Client):
    """The ground station end of the SITL's second link (a :class:`roam_mav.harness.sitlproc.Client` as
    system 255, component 190): the vehicle's heartbeat, sim time and position."""

    def __init__(self, signing_key: bytes | None = None):
        super().__init__(255, 190, signing_key=signing_key)
        self.hb = None
        self.sim_t = 0.0
        self.pos = None
        self.handlers["HEARTBEAT"] = self._on_heartbeat
        self.handlers["LOCAL_POSITION_NED"] = self._on_position

    @staticmethod
    def _vehicle(m) -> bool:
        return m.get_srcSystem() == 1 and m.get_srcComponent() == 1

    def _on_heartbeat(self, m) -> None:
        if self._vehicle(m):
            self.hb = m

    def _on_position(self, m) -> None:
        if self._vehicle(m):
            self.sim_t = m.time_boot_ms / 1000.0
            self.pos = (m.x, m.y, m.z)

    def mode(self) -> modes.FlightMode | None:
        if self.hb is None:
            return None
        return modes.lookup(modes.kind_of(self.hb.autopilot), self.hb.custom_mode)

    def offboard(self) -> bool:
        """The vehicle is in the mode the service engages (PX4 OFFBOARD, ArduPilot
        GUIDED_NOGPS; not GUIDED, which a takeoff is flown in)."""
        m = self.mode()
        return m is not None and m is modes.ENGAGE[m.kind]


class Flight:
    """SITL + service + this ground station, as separate processes over loopback UDP.
    ``with Flight(...) as f: f.start(); f.takeoff(); f.wait_engaged(); f.fly(10)``; leaving
    the block stops everything (SIGTERM, then kill).

    ``signing_key`` (32 bytes): all three sign everything and require signed frames: the key
    goes into ``run_dir/signing.key`` (mode 0600), the SITL gets ``[signing]`` through
    ``--set``, the service a config file on top of ``service_config``, the ground station
    pymavlink's signing."""

    def __init__(self, controller: str, run_dir: Path, seed: int = 0, sitl_config: str | None = None,
                 service_config: str | None = None, extra_service=(), extra_sitl=(),
                 lockstep: bool = True, nice: int = 0, signing_key: bytes | None = None,
                 autopilot: str = modes.PX4):
        self.controller = controller
        self.autopilot = autopilot
        self.lockstep = lockstep
        self.nice = nice
        self.run_dir = Path(run_dir)
        self.log_dir = self.run_dir / "tlogs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.port = free_udp_port()
        self.gcs = Gcs(signing_key)
        self.seed = seed
        self.sitl_config = sitl_config
        self.service_config = service_config or "service_demo"  # a preset (package data)
        self.extra_service = list(extra_service)
        self.extra_sitl = list(extra_sitl)
        if autopilot == modes.ARDUPILOT:
            self._ardupilot()
        if signing_key is not None:
            self._signed(signing_key)
        self.svc: Proc | None = None
        self.sitl: Proc | None = None
        self.n_services = 0
        self.t_engage_sim = None

    def _signed(self, key: bytes) -> None:
        key_path = self.run_dir / "signing.key"
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(key.hex())
        svc_cfg = self.run_dir / "service_signed.toml"
        base = config_path(self.service_config).resolve()  # the file, or the preset's
        svc_cfg.write_text(f"base = {json.dumps(str(base))}\n\n"
                           f"[signing]\nkey_file = {json.dumps(str(key_path))}\nrequire_signed = true\n")
        self.service_config = str(svc_cfg)
        self.extra_sitl += ["--set", f"signing.key_file={json.dumps(str(key_path))}",
                            "--set", "signing.require_signed=true"]

    def _ardupilot(self) -> None:
        """The SITL's ArduPilot face with thrust as thrust (GUID_OPTIONS bit 3), the service's
        autopilot.kind on top of its config."""
        cfg = self.run_dir / "service_ardupilot.toml"
        base = config_path(self.service_config).resolve()
        cfg.write_text(f"base = {json.dumps(str(base))}\n\n[autopilot]\nkind = \"ardupilot\"\n")
        self.service_config = str(cfg)
        # first: the caller's own --set (e.g. GUID_OPTIONS 0) comes after and wins
        self.extra_sitl = ["--autopilot", "ardupilot", "--set", "autopilot.guid_options=8",
                           *self.extra_sitl]

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def start_service(self) -> Proc:
        cmd = [sys.executable, "-m", "roam_mav.cli", "run", "--config", self.service_config,
               "--connect", f"udpin:127.0.0.1:{self.port}", "--log-dir", str(self.log_dir),
               "--controller", self.controller, *self.extra_service]
        self.n_services += 1
        svc = Proc(cmd, self.run_dir / f"service{'' if self.n_services == 1 else self.n_services}.log",
                   self.nice)
        # the service imports torch and builds its QPs (~2 s) before it listens
        deadline = time.monotonic() + 60
        while "roam-mav " not in svc.output() and svc.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        if not svc.alive():
            raise RuntimeError(f"service exited:\n{svc.output()}")
        self.svc = svc
        return svc

    def start(self) -> None:
        self.start_service()
        cmd = [sys.executable, "-m", "sitl.main", *(["--lockstep"] if self.lockstep else []),
               "--seed", str(self.seed),
               "--link", f"udpout:127.0.0.1:{self.port}", "--link", f"udpout:127.0.0.1:{self.gcs.port}",
               *(["--config", self.sitl_config] if self.sitl_config else []), *self.extra_sitl]
        self.sitl = Proc(cmd, self.run_dir / "sitl.log", self.nice)
        gcs = self.gcs
        gcs.wait(lambda: gcs.hb is not None, 20, "the SITL's heartbeat")
        # keep the ground-station link light: position at 10 Hz, no attitude, no ground truth
        light = ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10), (mavlink.MAVLINK_MSG_ID_ATTITUDE, 0),
                 (mavlink.MAVLINK_MSG_ID_DEBUG_VECT, 0), (mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 0))
        for mid, hz in light:
            gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, (1e6 / hz) if hz else -1)

    def set_mode(self, name: str) -> None:
        gcs = self.gcs
        a = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, *modes.by_name(self.autopilot, name).set_mode_params())
        if a.result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"mode {name} rejected ({a.result}): {gcs.texts[-3:]}")

    def takeoff(self, height_m: float = 2.5) -> None:
        gcs = self.gcs
        apm = self.autopilot == modes.ARDUPILOT
        if apm:
            self.set_mode("GUIDED")  # ArduPilot takes off in GUIDED only
        a = gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if a.result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"arming rejected ({a.result}): {gcs.texts[-3:]}")
        nan = float("nan")
        # PX4: NaN altitude, its MIS_TAKEOFF_ALT; ArduPilot: param7 the height above home
        a = gcs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, height_m if apm else nan)
        if a.result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError(f"takeoff rejected ({a.result}): {gcs.texts[-3:]}")
        if apm:
            # GUIDED counts as engaged (it takes attitude targets): the service waits until the
            # takeoff is over and the pilot's hold, LOITER, is on
            gcs.wait(lambda: gcs.pos is not None and gcs.pos[2] <= -(height_m - 0.1), 60,
                     "the takeoff")
            self.set_mode("LOITER")

    def wait_engaged(self, timeout: float = 60.0) -> float:
        self.gcs.wait(self.gcs.offboard, timeout,
                      f"the service to engage {modes.ENGAGE[self.autopilot].name}")
        self.t_engage_sim = self.gcs.sim_t
        return self.t_engage_sim

    def fly(self, duration_s: float) -> tuple[float, float]:
        """Until ``duration_s`` of sim time after the engagement; (sim flown, wall) seconds."""
        gcs = self.gcs
        t0 = time.monotonic()
        cpu0 = self.svc.cpu_s()
        gcs.wait(lambda: gcs.sim_t >= self.t_engage_sim + duration_s or not gcs.offboard(),
                 max(60.0, duration_s * 5), "the flight")
        wall = time.monotonic() - t0
        cpu1 = self.svc.cpu_s()
        self.flight_cpu_fraction = (cpu1 - cpu0) / wall if cpu0 is not None and cpu1 is not None else None
        if not gcs.offboard():
            raise RuntimeError(f"left {modes.ENGAGE[self.autopilot].name} during the flight: "
                               f"{gcs.texts[-5:]}")
        return gcs.sim_t - self.t_engage_sim, wall

    def stop_service(self, sig=signal.SIGTERM) -> int:
        rc = self.svc.stop(sig) if self.svc is not None else None
        return rc

    def tlog(self) -> Path:
        tlogs = sorted(self.log_dir.glob("*.tlog"), key=lambda p: p.stat().st_mtime)
        if not tlogs:
            raise RuntimeError(f"no tlog in {self.log_dir}")
        return tlogs[-1]

    def close(self) -> None:
        for p in (self.svc, self.sitl):
            if p is not None:
                p.stop()
        self.gcs.close()


def fly(controller: str, duration_s: float, out_dir: Path, seed: int = 0, sitl_config: str | None = None,
        service_config: str | None = None, extra_service=(), extra_sitl=(), quiet: bool = False,
        lockstep: bool = True, nice: int = 0, signing_key: bytes | None = None,
        autopilot: str = modes.PX4) -> dict:
    """One flight: take off, engage, fly, stop. Returns the figures and paths."""
    say = (lambda *a: None) if quiet else (lambda *a: print(*a, flush=True))
    t_wall0 = time.monotonic()
    with Flight(controller, Path(out_dir) / controller, seed, sitl_config, service_config,
                extra_service, extra_sitl, lockstep, nice, signing_key, autopilot) as f:
        f.start()
        f.takeoff()
        t_takeoff = time.monotonic()
        f.wait_engaged()
        say(f"  {controller}: engaged {modes.ENGAGE[autopilot].name} at sim t = {f.t_engage_sim:.2f} s "
            f"({time.monotonic() - t_takeoff:.1f} s after takeoff); flying {duration_s:g} s")
        sim_flown, fly_wall = f.fly(duration_s)
        rc = f.stop_service()
        if rc != 0:
            raise RuntimeError(f"service exited with {rc}:\n{f.svc.output()[-2000:]}")
        tlog = f.tlog()
        run_dir = f.run_dir
        cpu_flight = f.flight_cpu_fraction
    summ = json.loads((tlog.parent / f"{tlog.stem}.summary.json").read_text())
    fig = figures_from_tlog(tlog)
    fig.update({
        "tlog": str(tlog),
        "service_log": str(run_dir / "service.log"),
        "sitl_log": str(run_dir / "sitl.log"),
        "sim_flown_s": sim_flown,
        "flight_wall_s": fly_wall,
        "lockstep_speedup": sim_flown / fly_wall if fly_wall > 0 else None,
        "wall_s": time.monotonic() - t_wall0,
        "service_cpu_fraction": cpu_flight,
        "loop_latency_cpu_us": summ.get("loop_latency_cpu_us"),
        "service_counters": summ.get("counters", {}),
        "link_counters": summ.get("link", {}),
    })
    return fig


def figures_from_tlog(tlog: Path) -> dict:
    """The demo's figures from the tlog alone (the analyzer's definitions)."""
    from roam_mav.analyze.core import analyze_tlog

    fa = analyze_tlog(tlog, keep_series=True)
    s = fa.series
    lat = fa.step_latency_us or {}
    # setpoints per second of vehicle time while engaged: engaged samples span (sim time)
    rate = None
    if fa.engaged_samples and s is not None:
        n_sp = fa.setpoints
        eng_s = fa.engaged_samples * 0.02
        rate = None if eng_s <= 0 else min(n_sp, fa.engaged_samples) / eng_s
    return {
        "npe_avg_m": fa.npe_avg_m,
        "npe_terminal_m": fa.npe_terminal_m,
        "setpoint_rate_hz": rate,
        "setpoint_rate_wall_hz": fa.setpoint_rate_hz,
        "loop_latency_us": {"median": lat.get("median"), "p99": lat.get("p99"), "max": lat.get("max")},
        "solve_us": fa.solve_us,
        "engaged_samples": fa.engaged_samples,
        "observer_rmse": fa.observer_rmse,
    }


def in_process(controller: str, duration_s: float, service_config: str | None = None) -> dict:
    """The same controller preset as the demo's service flies, in the in-process simulation
    (``roam-mav reproduce --preset <it>``)."""
    from roam_mav.service.config import load_service_config
    from roam_mav.sim import simulate

    scfg = load_service_config(service_config or "service_demo")
    cfg = scfg.controller_config()
    m = simulate(cfg, controller, duration_s=duration_s).metrics(cfg)
    return {"npe_avg_m": m["npe_avg_m"], "npe_terminal_m": m["npe_terminal_m"],
            "preset": scfg.controller_preset}


def table(results: dict) -> str:
    rows = [("controller", "NPE avg (m)", "NPE end (m)", "in-process avg", "setpoints (Hz)",
             "latency med (us)", "p99 (us)", "lockstep x")]
    for name, r in results.items():
        ip = r.get("in_process", {}).get("npe_avg_m")
        lat = r["loop_latency_us"]
        rows.append((name, f"{r['npe_avg_m']:.4f}", f"{r['npe_terminal_m']:.4f}",
                     "-" if ip is None else f"{ip:.4f}",
                     "-" if r["setpoint_rate_hz"] is None else f"{r['setpoint_rate_hz']:.1f}",
                     f"{lat['median']:.0f}", f"{lat['p99']:.0f}", f"{r['lockstep_speedup']:.1f}"))
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w[i]) if i else c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="roam-mav demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="sim seconds flown engaged (30: the paper)")
    ap.add_argument("--controller", choices=("roam", "baseline", "both"), default="both")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--out", default=None, help="run directory (default out/demo/<UTC time>)")
    ap.add_argument("--seed", type=int, default=0, help="SITL seed (disturbance noise)")
    ap.add_argument("--no-in-process", action="store_true", help="skip the in-process comparison")
    ap.add_argument("--reference", choices=("config", "stream"), default="config",
                    help="stream: a planner process streams the figure-eight as position targets, "
                    "flown by roam and baseline beside the same figure from config and a 2 Hz "
                    "position-only stream (roam_mav/harness/streamdemo.py; --controller, --signed "
                    "and --no-in-process do not apply); exit 1 when one of its checks fails")
    ap.add_argument("--autopilot", choices=modes.KINDS, default=modes.PX4, help="the SITL's face "
                    "and the service's autopilot.kind (ardupilot: GUIDED_NOGPS, GUID_OPTIONS 8)")
    ap.add_argument("--signed", action="store_true", help="MAVLink 2 signing on every link (a fresh "
                    "random key): SITL, service and ground station sign and require signed frames")
    args = ap.parse_args(argv)
    if not args.duration > 0:
        print("roam-mav demo: --duration must be > 0", file=sys.stderr)
        return 2
    out = run_dir("demo", args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.reference == "stream":
        from roam_mav.harness.streamdemo import run

        if args.signed or args.controller != "both" or args.autopilot != modes.PX4:
            print("roam-mav demo --reference stream: --signed, --controller and --autopilot do "
                  "not apply", file=sys.stderr)
            return 2

        return run(args.duration, out, args.seed, args.json)
    names = ["roam", "baseline"] if args.controller == "both" else [args.controller]
    print(f"roam-mav demo: SITL (lockstep, {args.autopilot}) + service over loopback UDP, paper's path and "
          f"disturbance, {args.duration:g} s each{', signed' if args.signed else ''}; run dir {out}",
          flush=True)
    results = {}
    for name in names:
        r = fly(name, args.duration, out, seed=args.seed,
                signing_key=os.urandom(32) if args.signed else None, autopilot=args.autopilot)
        if not args.no_in_process:
            r["in_process"] = in_process(name, args.duration)
        results[name] = r
    print()
    print(table(results))
    print()
    for name, r in results.items():
        print(f"  {name} tlog: {r['tlog']}")
    doc = {"duration_s": args.duration, "seed": args.seed, "signed": args.signed,
           "autopilot": args.autopilot, "run_dir": str(out),
           "controllers": results}
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2))
        print(f"  JSON: {args.json}")
    return 0
