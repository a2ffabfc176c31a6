"""Service benchmarks: ``python -m roam_mav.harness.servicebench [--json PATH]``.

1. lockstep: SITL + service over loopback UDP, the paper's path for ``--duration`` s of sim
   time: sim time / wall time of the engaged flight (target >= 20x) and the service's
   state-received to setpoint-sent latency, wall clock (RM_STEPUS from the tlog) and in the
   service thread's CPU time (target p99 <= 1 ms);
2. real time: the SITL in real time at 50 Hz, the same flight: the service's CPU use over the
   engaged flight (user + system, /proc) as a fraction of one core (target < 10 %).

3. paced: the controller step alone, in this process, on the states of an in-process flight,
   back to back and then once every control period (sleeping in between, as the service does
   in real time): what the same work costs when the CPU's caches have gone cold in between.
   On this machine the paced step costs many times the back-to-back one, which is what puts
   the real-time latency above the lockstep one.

4. restart (``--restart``): in real time, the engaged service is killed (SIGKILL) and started
   again 1 s later, as ``Restart=on-failure`` would: the seconds from the new process's start
   to its first setpoint sent and to OFFBOARD again (targets 1 s and 2.5 s), and how much of
   the killed flight its tlog lost (the vehicle time between its last logged state and the
   kill; target 0.1 s) and whether its summary was there.

5. soak (``--soak HOURS``): one lockstep flight of that much sim time on the paper's path
   (repeating), the RSS of the service and of the SITL every 5 min of sim time, and their
   growth per hour after the first 5 min (target < 2 MB/h each).

The figures depend on the machine's load: on a shared machine the wall-clock latency p99 and
the lockstep speed-up include time the processes spent waiting for a CPU; the CPU-time
latency does not.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from roam_mav.harness import run_dir
from roam_mav.harness.demo import fly


def paced_step(cfg, controller: str, steps: int = 500) -> dict:
    """The controller step (wall clock, us) on the same states, back to back and paced."""
    import numpy as np

    from roam_mav.controller import Controller
    from roam_mav.metrics import percentile_summary
    from roam_mav.paths import make_path
    from roam_mav.sim import simulate

    ts = cfg.mpc.ts_s
    X = simulate(cfg, controller, duration_s=steps * ts).x[:-1]
    out = {}
    ctrl = Controller(cfg, controller, make_path(cfg.reference))
    for mode in ("warm_up", "back_to_back", "paced"):  # the warm-up builds every yaw bin's QP
        ctrl.reset(X[0])
        dt = []
        for k, x in enumerate(X):
            if mode == "paced":
                time.sleep(ts)
            t0 = time.perf_counter()
            ctrl.step(k * ts, x)
            dt.append(time.perf_counter() - t0)
        if mode != "warm_up":
            sm = percentile_summary(np.array(dt), 1e6)
            out[mode] = {"median": sm["median"], "p99": sm["p99"]}
    out["ratio_median"] = out["paced"]["median"] / out["back_to_back"]["median"]
    out["period_ms"] = ts * 1e3
    return out


def restart_figures(out: Path, controller: str = "roam") -> dict:
    """Section 4: kill -9 an engaged service, start it 1 s later, time its comeback."""
    import signal

    from roam_mav.harness.demo import Flight

    def tlog_times(path: Path) -> tuple[float | None, float | None, float | None]:
        """Epoch s of the first SET_ATTITUDE_TARGET sent, of the first RM_FS saying engaged
        (sent as the phase changes) and of the last record."""
        from pymavlink import mavutil

        from roam_mav import telemetry as tm

        m = mavutil.mavlink_connection(str(path))
        first_sp = engaged = last = None
        while (msg := m.recv_msg()) is not None:
            last = msg._timestamp
            t = msg.get_type()
            if first_sp is None and t == "SET_ATTITUDE_TARGET":
                first_sp = last
            if (engaged is None and t == "NAMED_VALUE_FLOAT" and msg.name == tm.FAILSAFE
                    and int(msg.value) == tm.FAILSAFE_CODES["engaged"]):
                engaged = last
        return first_sp, engaged, last

    with Flight(controller, out, lockstep=False) as f:
        f.start()
        f.takeoff()
        f.wait_engaged()
        f.fly(3.0)
        killed_tlog = f.tlog()
        t_kill = time.time()
        f.stop_service(signal.SIGKILL)
        time.sleep(1.0)
        t_spawn = time.time()
        f.start_service()
        f.gcs.wait(lambda: not f.gcs.offboard(), 10, "the failsafe mode")  # PX4: 1 s, then hold
        f.gcs.wait(f.gcs.offboard, 30, "OFFBOARD again")
        t_engaged = time.time()
        time.sleep(0.5)
        f.stop_service()
        new_tlog = f.tlog()
    first_sp, engaged, _ = tlog_times(new_tlog)
    _, _, last_rec = tlog_times(killed_tlog)
    summary = killed_tlog.with_name(f"{killed_tlog.stem}.summary.json")
    return {"first_setpoint_s": None if first_sp is None else first_sp - t_spawn,
            "reengaged_s": None if engaged is None else engaged - t_spawn,
            "ground_station_saw_offboard_s": t_engaged - t_spawn,  # its 1 Hz heartbeats
            "killed_tlog_lost_s": None if last_rec is None else t_kill - last_rec,
            "killed_summary_exists": summary.exists(), "tlogs": [str(killed_tlog), str(new_tlog)]}


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS"):
                return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


def soak_figures(out: Path, hours: float, controller: str = "roam") -> dict:
    """Section 5: RSS of service and SITL over a long lockstep flight."""
    from roam_mav.harness.demo import Flight

    duration = hours * 3600.0
    rows = []
    with Flight(controller, out) as f:
        f.start()
        f.takeoff()
        t0 = f.wait_engaged()
        pids = (f.svc.p.pid, f.sitl.p.pid)
        w0 = time.monotonic()
        next_t = t0
        while f.gcs.sim_t < t0 + duration:
            f.gcs.pump(0.2)
            if f.gcs.sim_t >= next_t:
                rows.append((f.gcs.sim_t - t0, *(rss_kb(p) for p in pids)))
                next_t += 300.0
            if not f.gcs.offboard():
                raise RuntimeError(f"left OFFBOARD in the soak: {f.gcs.texts[-3:]}")
        wall = time.monotonic() - w0
        rows.append((f.gcs.sim_t - t0, *(rss_kb(p) for p in pids)))
        assert f.stop_service() == 0
    a, b = rows[1], rows[-1]
    h = (b[0] - a[0]) / 3600.0
    return {"sim_h": (b[0] - rows[0][0]) / 3600.0, "wall_s": wall,
            "service_mb_per_h": (b[1] - a[1]) / 1024.0 / h, "sitl_mb_per_h": (b[2] - a[2]) / 1024.0 / h,
            "service_rss_mb": [b[1] / 1024.0, a[1] / 1024.0], "sitl_rss_mb": [b[2] / 1024.0, a[2] / 1024.0],
            "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roam_mav.harness.servicebench")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--realtime-duration", type=float, default=20.0)
    ap.add_argument("--controller", default="roam", choices=("roam", "baseline"))
    ap.add_argument("--nice", type=int, default=0, help="run SITL and service at this nice "
                    "value (the unit uses Nice=-10; negative values need privilege)")
    ap.add_argument("--restart", action="store_true", help="only section 4: kill -9 and restart")
    ap.add_argument("--soak", type=float, default=None, metavar="HOURS",
                    help="only section 5: RSS over a lockstep flight of HOURS sim hours")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    out = run_dir("bench")
    if args.soak is not None:
        r = soak_figures(out / "soak", args.soak, args.controller)
        print(f"soak: {r['sim_h']:.2f} h of sim time in {r['wall_s']:.0f} s wall; RSS growth after "
              f"the first 5 min: service {r['service_mb_per_h']:.3f} MB/h (now "
              f"{r['service_rss_mb'][0]:.1f} MB), SITL {r['sitl_mb_per_h']:.3f} MB/h (now "
              f"{r['sitl_rss_mb'][0]:.1f} MB)")
        if args.json:
            Path(args.json).write_text(json.dumps({"soak": r}, indent=2))
        return 0
    if args.restart:
        r = restart_figures(out / "restart", args.controller)
        print(f"restart after kill -9 (1 s later, real time): first setpoint "
              f"{r['first_setpoint_s']:.2f} s after the process started, engaged (OFFBOARD) again "
              f"after {r['reengaged_s']:.2f} s (the ground station saw it at its next heartbeat, "
              f"{r['ground_station_saw_offboard_s']:.2f} s); the killed tlog lost "
              f"{r['killed_tlog_lost_s']:.3f} s, "
              f"summary {'written' if r['killed_summary_exists'] else 'missing'}")
        if args.json:
            Path(args.json).write_text(json.dumps({"restart": r}, indent=2))
        return 0
    load0 = os.getloadavg()
    ls = fly(args.controller, args.duration, out / "lockstep", quiet=True, nice=args.nice)
    rt = fly(args.controller, args.realtime_duration, out / "realtime", quiet=True, lockstep=False,
             nice=args.nice)
    from roam_mav.service.config import load_service_config

    scfg = load_service_config("service_demo")
    preset = scfg.controller_preset
    paced = paced_step(scfg.controller_config(), args.controller)
    doc = {
        "machine": {"cpus": os.cpu_count(), "nice": args.nice, "loadavg_before": load0,
                    "loadavg_after": os.getloadavg()},
        "lockstep": {"speedup": ls["lockstep_speedup"], "sim_s": ls["sim_flown_s"],
                     "wall_s": ls["flight_wall_s"], "latency_wall_us": ls["loop_latency_us"],
                     "latency_cpu_us": ls["loop_latency_cpu_us"], "npe_avg_m": ls["npe_avg_m"],
                     "tlog": ls["tlog"]},
        "realtime": {"service_cpu_fraction": rt["service_cpu_fraction"],
                     "setpoint_rate_hz": rt["setpoint_rate_wall_hz"],
                     "latency_wall_us": rt["loop_latency_us"], "latency_cpu_us": rt["loop_latency_cpu_us"],
                     "npe_avg_m": rt["npe_avg_m"], "tlog": rt["tlog"]},
        "controller_step_us": {"preset": preset, **paced},
    }
    lsd, rtd = doc["lockstep"], doc["realtime"]
    print(f"lockstep: x{lsd['speedup']:.1f} real time ({lsd['sim_s']:.1f} s sim in {lsd['wall_s']:.2f} s); "
          f"latency wall median {lsd['latency_wall_us']['median']:.0f} us p99 "
          f"{lsd['latency_wall_us']['p99']:.0f} us; CPU median {lsd['latency_cpu_us']['median']:.0f} us "
          f"p99 {lsd['latency_cpu_us']['p99']:.0f} us")
    print(f"real time 50 Hz: service CPU {100 * rtd['service_cpu_fraction']:.1f} % of one core; "
          f"setpoints {rtd['setpoint_rate_hz']:.1f} Hz; latency wall median "
          f"{rtd['latency_wall_us']['median']:.0f} us p99 {rtd['latency_wall_us']['p99']:.0f} us")
    pb, pp = paced["back_to_back"], paced["paced"]
    print(f"controller step alone ({preset}), in-process: back to back median {pb['median']:.0f} us "
          f"p99 {pb['p99']:.0f} us; once every {paced['period_ms']:.0f} ms median {pp['median']:.0f} us "
          f"p99 {pp['p99']:.0f} us (x{paced['ratio_median']:.1f}: caches cold between steps)")
    print(f"load average before/after: {load0[0]:.2f} / {doc['machine']['loadavg_after'][0]:.2f} "
          f"on {os.cpu_count()} CPUs")
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
