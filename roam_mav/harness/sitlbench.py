"""Speed benchmark of the SITL: ``python -m roam_mav.harness.sitlbench`` (or ``roam-sitl --bench``).

1. plant alone: the in-process vehicle (physics + inner loop + mixer + rotors + disturbance)
   hovering in OFFBOARD, one control period (0.02 s) per step;
2. lockstep over UDP: a real ``python -m sitl.main --lockstep`` process and a trivial pymavlink
   hover client in this process, one SET_ATTITUDE_TARGET per received state.

Prints the per-period wall time (median, p99) and the speed-up over real time it implies
(period / wall time per period), plus the overall sim-time / wall-time ratio.
Targets (issue 3): plant alone >= 50x, lockstep over UDP >= 20x.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import subprocess
import sys
import time

import numpy as np

from sitl.config import load_sitl_config


def _fmt(name: str, per_step_s: np.ndarray, period: float, wall: float, sim: float) -> str:
    med = float(np.median(per_step_s))
    p99 = float(np.percentile(per_step_s, 99))
    return (f"{name}: per period median {med * 1e3:.3f} ms (x{period / med:.1f} real time), "
            f"p99 {p99 * 1e3:.3f} ms (x{period / p99:.1f}); overall {sim:.1f} s sim in {wall:.2f} s "
            f"wall = x{sim / wall:.1f}")


def bench_plant(config: str | None, sim_s: float) -> tuple[float, str]:
    from sitl.env import QuadrotorEnv
    cfg = load_sitl_config(config)
    env = QuadrotorEnv(cfg)
    env.reset(seed=0)
    n = int(round(sim_s / env.period))
    a = np.array([0.0, 0.0, 0.0, env.hover_thrust])
    times = np.empty(n)
    t0 = time.perf_counter()
    for k in range(n):
        s = time.perf_counter()
        env.step(a)
        times[k] = time.perf_counter() - s
    wall = time.perf_counter() - t0
    return env.period / float(np.median(times)), _fmt("plant alone", times, env.period, wall, n * env.period)


def bench_lockstep(config: str | None, sim_s: float) -> tuple[float, str]:
    from pymavlink import mavutil
    cfg = load_sitl_config(config)
    period = cfg.timing.lockstep_period_s
    hover = cfg.vehicle.hover_thrust_norm
    c = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=cfg.autopilot.system_id,
                                   source_component=191)
    port = c.port.getsockname()[1]
    args = [sys.executable, "-m", "sitl.main", "--lockstep", "--link", f"udpout:127.0.0.1:{port}"]
    if config:
        args += ["--config", config]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        n = int(round(sim_s / period))
        stamps: list[float] = []
        sent_setup = False
        last_att_ms = -1
        deadline = time.monotonic() + 30 + 3 * sim_s
        while len(stamps) < n + 1:
            if time.monotonic() > deadline:
                raise RuntimeError("lockstep benchmark timed out")
            m = c.recv_msg()
            if m is None:
                select.select([c.port], [], [], 0.1)
                continue
            t = m.get_type()
            if t == "HEARTBEAT" and not sent_setup:
                for mid in (30, 32):
                    c.mav.command_long_send(1, 1, 511, 0, mid, 20000, 0, 0, 0, 0, 0)
                c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                sent_setup = True
            elif t == "ATTITUDE":
                last_att_ms = m.time_boot_ms
            elif t == "LOCAL_POSITION_NED" and sent_setup and m.time_boot_ms == last_att_ms:
                stamps.append(time.perf_counter())
                c.mav.set_attitude_target_send(m.time_boot_ms, 1, 1, 7, [1.0, 0.0, 0.0, 0.0],
                                               0.0, 0.0, 0.0, hover)
        times = np.diff(np.array(stamps))
        wall = stamps[-1] - stamps[0]
        return period / float(np.median(times)), _fmt("lockstep over UDP", times, period, wall, n * period)
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        c.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roam_mav.harness.sitlbench",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--config", default=None, help="SITL config: a TOML file or a preset name "
                    "(default: the sitl preset)")
    ap.add_argument("--sim-s", type=float, default=30.0, help="simulated seconds per benchmark")
    args = ap.parse_args(argv)
    print(f"roam-sitl benchmark on {socket.gethostname()}, {os.cpu_count()} cpus, "
          f"python {sys.version.split()[0]}")
    sp_plant, line = bench_plant(args.config, args.sim_s)
    print(line, flush=True)
    sp_ls, line = bench_lockstep(args.config, args.sim_s)
    print(line, flush=True)
    ok = sp_plant >= 50 and sp_ls >= 20
    print(f"targets: plant alone >= 50x: {'met' if sp_plant >= 50 else 'MISSED'} (x{sp_plant:.1f}); "
          f"lockstep over UDP >= 20x: {'met' if sp_ls >= 20 else 'MISSED'} (x{sp_ls:.1f})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
