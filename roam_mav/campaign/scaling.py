"""How campaigns scale on this machine: Ray's start-up time, its per-task overhead, and
episodes per second serial, on 1 and on N local workers.

    python -m roam_mav.campaign.scaling [--episodes 24] [--duration 6] [--workers 2]

Each Ray run starts its own local instance (``num_cpus`` = the workers) and warms every
worker with one episode first (imports, numba's cache, the first model), so the rate is the
steady one a long campaign sees. The load average is printed before and after: other
processes on the machine take CPUs from the workers.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def _noop(x):
    return x


def _timed(spec, seed):
    """An episode and the CPU time its process spent on it."""
    from .episode import run_episode

    c0 = time.process_time()
    run_episode(spec, seed)
    return time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roam_mav.campaign.scaling",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=24, help="episodes timed per run")
    ap.add_argument("--duration", type=float, default=6.0, help="simulated seconds per episode")
    ap.add_argument("--workers", type=int, default=2, help="the most local workers tried")
    ap.add_argument("--preset", default="attitude")
    a = ap.parse_args(argv)
    import ray

    from .episode import run_episode
    from .spec import spec_from_table

    spec = spec_from_table({"controller": "roam", "preset": a.preset, "duration_s": a.duration,
                            "start": "on_path", "wind_m_s2": 1.0})
    print(f"load average before: {' '.join(f'{v:.2f}' for v in os.getloadavg())} "
          f"({os.cpu_count()} CPUs)")
    run_episode(spec, 0)  # warm this process
    t0 = time.perf_counter()
    for s in range(a.episodes):
        run_episode(spec, s)
    serial = a.episodes / (time.perf_counter() - t0)
    print(f"serial, in process: {serial:.2f} episodes/s ({a.duration:g} s episodes)")
    rates = {}
    for n in sorted({1, a.workers}):
        t0 = time.perf_counter()
        ray.init(num_cpus=n, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        startup = time.perf_counter() - t0
        noop = ray.remote(num_cpus=1)(_noop)
        ray.get([noop.remote(i) for i in range(4 * n)])  # the workers up
        t0 = time.perf_counter()
        ray.get([noop.remote(i) for i in range(500)])
        per_task = (time.perf_counter() - t0) / 500
        t0 = time.perf_counter()
        for i in range(100):
            ray.get(noop.remote(i))
        roundtrip = (time.perf_counter() - t0) / 100
        ep = ray.remote(num_cpus=1)(_timed)
        ray.get([ep.remote(spec, 0) for _ in range(n)])  # warm each worker
        t0 = time.perf_counter()
        cpu = ray.get([ep.remote(spec, s) for s in range(a.episodes)])
        wall = time.perf_counter() - t0
        rates[n] = a.episodes / wall
        ray.shutdown()
        # the CPU the workers got, of the n CPUs asked for: below 1, other processes took some
        share = sum(cpu) / (wall * n)
        print(f"Ray, {n} worker(s): start-up {startup:.2f} s; an empty task {1e3 * per_task:.2f} ms "
              f"in a batch of 500, {1e3 * roundtrip:.2f} ms one at a time; "
              f"{rates[n]:.2f} episodes/s; the workers had {100 * share:.0f} % of {n} CPU(s), "
              f"{sum(cpu) / len(cpu):.3f} CPU s per episode")
    if a.workers > 1:
        print(f"speed-up {a.workers} workers / 1: {rates[a.workers] / rates[1]:.2f}x; "
              f"1 worker / serial: {rates[1] / serial:.2f}x")
    print(f"load average after: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
