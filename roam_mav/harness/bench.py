"""``roam-mav bench``: speed figures measured side by side in one run (medians and p99).

* observer update (AST-SMO and the Kalman comparison) on the states of a closed-loop flight;
* QP solve per backend and the whole controller step (state in, command out: reference,
  observer, warm start, gradient, solve, checks, fallback) in closed loop on the paper's
  scenario, the backends interleaved run by run so that machine load hits them alike;
* the unconstrained closed form -H^-1 f (Eq. 13) as the lower bound of any QP solve;
* the warm-start measurements (JSON key ``warmstart``) when the warm-start package is there.

This is a benchmark, not a test: it prints figures and never fails on them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from roam_mav.config import load_config
from roam_mav.controller import Controller
from roam_mav.harness import faultbench
from roam_mav.metrics import percentile_summary
from roam_mav.observers import AstSmo, KalmanDisturbanceObserver
from roam_mav.paths import make_path
from roam_mav.sim import simulate


def _summary_us(samples_s) -> dict:
    s = percentile_summary(samples_s, 1e6)
    return {"median": s["median"], "p99": s["p99"], "n": s["n"]}


def bench_preset(preset: str, repeats: int, duration_s: float) -> dict:
    cfg = load_config(preset)
    backends = ("daqp", "osqp")
    solve = {b: [] for b in backends}
    step = {b: [] for b in backends}
    iters = {b: [] for b in backends}
    states = None
    for _ in range(repeats):
        for b in backends:  # interleaved
            r = simulate(cfg, "roam", backend=b, duration_s=duration_s)
            solve[b].append(r.solve_s)
            step[b].append(r.step_s)
            iters[b].append(r.iters)
            if states is None:
                states = r.x[:-1]
    out: dict = {"preset": preset, "backends": {}}
    for b in backends:
        sv, st = np.concatenate(solve[b]), np.concatenate(step[b])
        out["backends"][b] = {
            "solve_us": _summary_us(sv),
            "step_us": _summary_us(st),
            "qp_iterations_median": float(np.median(np.concatenate(iters[b]))),
            "step_over_solve_median": float(np.median(st) / np.median(sv)),
        }

    # observers on the recorded states (same inputs for both)
    ctrl = Controller(cfg, "roam", make_path(cfg.reference))
    prob = ctrl.mpc.problem_for_yaw(float(states[0, 11]))
    u = np.zeros(4)
    obs_times = {}
    for name, obs in (("ast_smo", AstSmo(cfg.observer.ast_smo, cfg.mpc.ts_s)),
                      ("kf", KalmanDisturbanceObserver(cfg.observer.kf, cfg.mpc.ts_s))):
        ts = []
        for _ in range(repeats):
            obs.reset()
            for x in states:
                t0 = time.perf_counter()
                obs.update(x, u, prob.model)
                ts.append(time.perf_counter() - t0)
        obs_times[name] = _summary_us(ts[1:])
    out["observer_us"] = obs_times

    # the closed form of the unconstrained problem: gradient + one matrix-vector product
    ts = []
    W = ctrl.reference(0.0, 0.0).reshape(-1)
    for _ in range(repeats):
        for x in states:
            t0 = time.perf_counter()
            f = prob.gradient(x, W, None, u)
            -(prob.H_inv @ f)
            ts.append(time.perf_counter() - t0)
    out["unconstrained_us"] = _summary_us(ts)
    return out


def format_report(rep: dict) -> str:
    lines = []
    for preset, r in rep["presets"].items():
        lines.append(f"preset {preset}: controller step and QP solve in closed loop "
                     f"({r['backends']['daqp']['step_us']['n']} steps per backend)")
        lines.append(f"  {'':<28}{'median us':>10}{'p99 us':>10}")
        for b, v in r["backends"].items():
            sv = v["solve_us"]
            lines.append(f"  {b + ' QP solve':<28}{sv['median']:>10.1f}{sv['p99']:>10.1f}")
            lines.append(f"  {b + ' controller step':<28}{v['step_us']['median']:>10.1f}"
                         f"{v['step_us']['p99']:>10.1f}   step/solve {v['step_over_solve_median']:.2f}, "
                         f"iterations median {v['qp_iterations_median']:.0f}")
        for name, v in r["observer_us"].items():
            lines.append(f"  {'observer ' + name:<28}{v['median']:>10.1f}{v['p99']:>10.1f}")
        u = r["unconstrained_us"]
        lines.append(f"  {'unconstrained closed form':<28}{u['median']:>10.1f}{u['p99']:>10.1f}"
                     "   (lower bound)")
        d, o = r["backends"]["daqp"], r["backends"]["osqp"]
        lines.append(f"  ratios: osqp/daqp solve {o['solve_us']['median'] / d['solve_us']['median']:.2f}, "
                     f"osqp step adds {100 * (o['step_over_solve_median'] - 1):.0f} % to the bare solve")
    return "\n".join(lines)


# the other benchmarks, each its module's own command line: ``roam-mav bench --suite NAME
# [ITS OPTIONS]`` runs ``python -m MODULE [ITS OPTIONS]`` in this process
SUITES = {
    "service": ("roam_mav.harness.servicebench", "the service over loopback UDP: lockstep and real-time "
                "latency, CPU, restart (--restart), soak (--soak HOURS)"),
    "sitl": ("roam_mav.harness.sitlbench", "the SITL's plant and lockstep rates"),
    "analyze": ("roam_mav.harness.analyzebench", "analyze on a synthetic one-hour tlog (or --tlog PATH)"),
    "warmstart": ("roam_mav.harness.warmstartbench", "warm-start sources against cold starts"),
}
ALL_QUICK = {"controller": ["--quick", "--skip-warmstart"], "service": ["--duration", "5",
             "--realtime-duration", "5"], "sitl": ["--sim-s", "5"], "analyze": ["--minutes", "2"],
             "warmstart": ["--quick"]}


def run_suite(name: str, argv: list[str]) -> int:
    import importlib

    mod = importlib.import_module(SUITES[name][0])
    return int(mod.main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    suite = "controller"
    for i, arg in enumerate(argv):
        if arg == "--suite" and i + 1 < len(argv):
            suite = argv[i + 1]
        elif arg.startswith("--suite="):
            suite = arg.split("=", 1)[1]
    if suite in SUITES:  # the suite's own options follow, whatever they are
        rest = [a for i, a in enumerate(argv) if a != "--suite" and not a.startswith("--suite=")
                and not (i > 0 and argv[i - 1] == "--suite")]
        return run_suite(suite, rest)
    if suite == "all":
        rc = 0
        for name, quick in ALL_QUICK.items():
            print(f"== roam-mav bench --suite {name} {' '.join(quick)}", flush=True)
            rc |= main(quick) if name == "controller" else run_suite(name, quick)
        return rc
    ap = argparse.ArgumentParser(prog="roam-mav bench", description=__doc__.splitlines()[0],
                                 epilog="other suites, each with its own options: " + "; ".join(
                                     f"--suite {k}: {v[1]}" for k, v in SUITES.items())
                                 + "; --suite all: each of them in a short run (not faults)")
    ap.add_argument("--suite", choices=("controller", "faults", *SUITES, "all"),
                    default="controller", help="controller: the speed benchmark (default); "
                    "faults: the fault suite; the others below")
    ap.add_argument("--presets", default="tuned,paper", help="comma-separated presets")
    ap.add_argument("--repeats", type=int, default=3, help="closed-loop runs per backend")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds per run")
    ap.add_argument("--skip-warmstart", action="store_true", help="skip the warm-start section")
    ap.add_argument("--quick", action="store_true", help="fewer samples (for a smoke run)")
    ap.add_argument("--json", help="write the figures as JSON here")
    faultbench.add_arguments(ap)
    a = ap.parse_args(argv)
    rc = faultbench.dispatch(a, ap)  # --suite faults: roam_mav/harness/faultbench.py
    if rc is not None:
        return rc
    if a.quick:
        a.repeats, a.duration = 1, min(a.duration, 4.0)
    t0 = time.perf_counter()
    rep: dict = {"presets": {}}
    for p in [s for s in a.presets.split(",") if s]:
        rep["presets"][p] = bench_preset(p, a.repeats, a.duration)
    first = next(iter(rep["presets"].values()))
    rep["backends"] = first["backends"]  # the first preset's figures at the top level
    print(format_report(rep))
    if not a.skip_warmstart:
        try:
            from roam_mav.harness.warmstartbench import run_warmstart_bench
        except ImportError as e:
            print(f"warm-start section skipped: {e}")
        else:
            rep["warmstart"] = run_warmstart_bench(quick=a.quick)
    rep["wall_s"] = time.perf_counter() - t0
    print(f"bench wall time {rep['wall_s']:.1f} s")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rep, indent=2))
        print(f"json: {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
