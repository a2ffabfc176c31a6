"""The ``warmstart`` section of ``roam-mav bench``: what each warm-start source does to the QP.

``run_warmstart_bench(quick=False) -> dict`` (quick: shorter runs, for CI). Layout:

``<preset>.<backend>.<stage>.<source>``  preset ``paper``/``tuned``, backend ``osqp``/``daqp``,
    stage ``early`` (the first 1 s: the transient from rest onto the path) or ``whole`` (the
    run), source ``cold`` (no warm start), ``shift`` (previous plan and duals shifted) or
    ``policy`` (the shipped policy every step): ``qp_iterations_median``/``_p99``,
    ``solve_us_median``/``_p99``; for ``policy`` also ``inference_us_median``/``_p99`` and
    ``total_us_median`` (inference + solve, per step). Extra sources, for attribution:
    ``policy_primal_only`` (the policy's plan, zero duals: what the policy alone gives OSQP),
    ``unconstrained_eq13`` (no policy: the closed form Eq. 13 -H^-1 f as primal, zero duals),
    and at stage ``whole`` ``policy_then_shift`` (what ROAM runs). Every run is ROAM's
    controller (observer + disturbance-aware MPC) on the nonlinear plant, same seed.
``anytime.<budget>.<source>.npe_avg_m``  the QP cut at a fixed iteration budget (OSQP on the
    tuned preset, inexact iterates projected onto the constraints): the one setting in which
    a warm start changes tracking and not only speed (only when the solver is cut short);
    sources as above plus the two attribution ablations; ``anytime_info`` says which preset,
    backend and duration.
``budget.<backend>.<budget>.<cold|shift>`` (``--budgets PRESET``, a preset without a policy,
    e.g. ``attitude``): :func:`budget_bench`.
``checks``  the issue's must-hold figures computed from the above, with ``ok`` flags.
``host``  load average and CPU count when measured (timings are wall clock on a shared host).

``python -m roam_mav.harness.warmstartbench --preset PRESET_OR_FILE [--checkpoint PATH] [--duration S]``
measures one config alone (its ``preset_bench`` and ``anytime_bench``, OSQP for the latter)
with a checkpoint that is not shipped, e.g. a freshly trained one, before deciding to ship it.
"""

from __future__ import annotations

import os
import time

import numpy as np

SOURCES = {"cold": ("none", {}), "shift": ("shift", {}), "policy": ("policy", {})}
ABLATIONS = {"policy_primal_only": ("policy", {"duals": "none"})}
BUDGETS_OSQP = (5, 10, 25, 50)


def _stats(iters, solve_s, inf_s=None) -> dict:
    it = np.asarray(iters, float)
    sv = np.asarray(solve_s, float) * 1e6
    out = {"qp_iterations_median": float(np.median(it)),
           "qp_iterations_p99": float(np.percentile(it, 99)),
           "solve_us_median": float(np.median(sv)), "solve_us_p99": float(np.percentile(sv, 99)),
           "steps": int(len(it))}
    if inf_s is not None:
        inf = np.asarray(inf_s, float) * 1e6
        out["inference_us_median"] = float(np.median(inf))
        out["inference_us_p99"] = float(np.percentile(inf, 99))
        out["total_us_median"] = float(np.median(inf + sv))
    return out


class _Eq13:
    """Not a policy: the unconstrained closed form (Eq. 13) as primal warm start (ablation)."""

    def warm_start(self, x, x0, prob, W, d_hat, u_prev):
        from roam_mav.mpc import project_feasible, unconstrained_solution

        U = unconstrained_solution(prob, x, np.asarray(W).reshape(-1), d_hat, u_prev)
        return project_feasible(U, u_prev, prob.lb, prob.ub, prob.du, prob.M), None


def _run(cfg, backend, mode, policy, duration, max_iter=None):
    from roam_mav.controller import Controller
    from roam_mav.paths import make_path
    from roam_mav.sim import simulate

    ctrl = Controller(cfg, "roam", make_path(cfg.reference), backend=backend, warm_start=mode,
                      policy=policy, accept_inexact=max_iter is not None)
    if max_iter is not None:
        ctrl.mpc.set_max_iter(max_iter)
    return simulate(cfg, "roam", controller=ctrl, duration_s=duration)


def preset_bench(preset: str, backends=("osqp", "daqp"), duration: float | None = None,
                 checkpoint: str | None = None) -> dict:
    """``checkpoint``: the policy to measure (None: the preset's shipped one)."""
    from roam_mav.config import load_config
    from roam_mav.warmstart import load_policy

    # DAQP takes warm starts as an initial active set only when asked to (off in the presets)
    cfg = load_config(preset, {"mpc": {"daqp": {"active_set_warm_start": True}}})
    duration = cfg.sim.duration_s if duration is None else duration
    n_early = int(round(1.0 / cfg.mpc.ts_s))
    base = load_policy(cfg, checkpoint)
    base.calibrate(cfg)
    out = {}
    for be in backends:
        res = {"early": {}, "whole": {}}
        runs = {}
        for src, (mode, kw) in {**SOURCES, **ABLATIONS}.items():
            pol = None
            if mode == "policy":
                pol = base if not kw else load_policy(cfg, checkpoint, **kw)
                pol.calibrate(cfg)
            runs[src] = _run(cfg, be, mode, pol, duration)
        runs["unconstrained_eq13"] = _run(cfg, be, "policy", _Eq13(), duration)
        for src, r in runs.items():
            inf = r.inference_s if src in ("policy", "policy_primal_only", "unconstrained_eq13") else None
            res["early"][src] = _stats(r.iters[:n_early], r.solve_s[:n_early],
                                       None if inf is None else inf[:n_early])
            res["whole"][src] = _stats(r.iters, r.solve_s, inf)
            res["whole"][src]["npe_avg_m"] = r.metrics(cfg)["npe_avg_m"]
        r = _run(cfg, be, "policy_then_shift", base, duration)
        res["whole"]["policy_then_shift"] = _stats(r.iters, r.solve_s, r.inference_s)
        res["whole"]["policy_then_shift"]["npe_avg_m"] = r.metrics(cfg)["npe_avg_m"]
        res["policy_engine"] = {"engine": base.engine, "rollout_us": dict(base.engine_timing_us)}
        out[be] = res
    out["checkpoint"] = str(base.path)
    out["model_hash"] = cfg.model_hash()
    out["duration_s"] = duration
    return out


def anytime_bench(preset="tuned", backend="osqp", budgets=BUDGETS_OSQP, duration=None,
                  checkpoint: str | None = None) -> tuple:
    from roam_mav.config import load_config
    from roam_mav.warmstart import load_policy

    cfg = load_config(preset)
    duration = cfg.sim.duration_s if duration is None else duration
    pol = load_policy(cfg, checkpoint)
    pol.calibrate(cfg)
    out = {}
    for b in budgets:
        row = {}
        extra = {"policy_primal_only": ("policy", load_policy(cfg, checkpoint, duals="none")),
                 "unconstrained_eq13": ("policy", _Eq13())}
        for src, (mode, p) in {**{k: (m, pol if m == "policy" else None)
                                  for k, (m, _) in SOURCES.items()}, **extra}.items():
            r = _run(cfg, backend, mode, p, duration, max_iter=b)
            m = r.metrics(cfg)
            row[src] = {"npe_avg_m": m["npe_avg_m"], "npe_terminal_m": m["npe_terminal_m"],
                        "solution_sources": m["solution_sources"]}
        out[str(b)] = row
    return out, {"preset": preset, "backend": backend, "duration_s": duration,
                 "budgets": list(budgets)}


BUDGETS = {"daqp": (1, 2, 4, 8), "osqp": BUDGETS_OSQP}


def budget_bench(preset: str = "attitude", backends=("daqp", "osqp"), duration: float = 10.0,
                 budgets: dict | None = None) -> dict:
    """A preset that has no policy (the attitude preset's inputs are no torques): its QP cut at
    an iteration budget, per backend, cold against the shifted previous plan (DAQP's as an
    initial active set), the inexact iterate projected onto the constraints; and with no
    budget. ``<backend>.<budget or "none">.<cold|shift>``: ``npe_avg_m``, the QP iterations'
    median and the solution sources (the steps not solved to tolerance)."""
    from roam_mav.config import load_config

    cfg = load_config(preset, {"mpc": {"daqp": {"active_set_warm_start": True}}})
    out = {}
    for be in backends:
        rows = {}
        for b in (*(budgets or BUDGETS)[be], None):
            row = {}
            for src, mode in (("cold", "none"), ("shift", "shift")):
                m = _run(cfg, be, mode, None, duration, max_iter=b).metrics(cfg)
                row[src] = {"npe_avg_m": m["npe_avg_m"],
                            "qp_iterations_median": m["qp_iterations_median"],
                            "solution_sources": m["solution_sources"]}
            rows["none" if b is None else str(b)] = row
        out[be] = rows
    out["info"] = {"preset": preset, "duration_s": duration,
                   "note": "npe_avg_m over the whole run, the move onto the path included"}
    return out


def checks(ws: dict) -> dict:
    out = {}
    t = ws.get("tuned", {}).get("osqp", {}).get("early")
    if t:
        cold, pol = t["cold"], t["policy"]
        cut = 100.0 * (1 - pol["qp_iterations_median"] / cold["qp_iterations_median"])
        out["tuned_osqp_early_iteration_cut_pct"] = cut
        out["tuned_osqp_early_iteration_cut_ok"] = bool(cut >= 50.0)
        out["tuned_osqp_early_policy_total_us_median"] = pol["total_us_median"]
        out["tuned_osqp_early_cold_solve_us_median"] = cold["solve_us_median"]
        out["tuned_osqp_early_total_cost_ok"] = bool(pol["total_us_median"] < cold["solve_us_median"])
    a = ws.get("anytime")
    if a:
        tight = str(min(int(k) for k in a))
        out["anytime_tight_budget"] = int(tight)
        out["anytime_tight_npe_policy_m"] = a[tight]["policy"]["npe_avg_m"]
        out["anytime_tight_npe_cold_m"] = a[tight]["cold"]["npe_avg_m"]
        out["anytime_tight_policy_better_ok"] = bool(a[tight]["policy"]["npe_avg_m"]
                                                     < a[tight]["cold"]["npe_avg_m"])
        out["anytime_policy_better_than_cold"] = {
            b: bool(a[b]["policy"]["npe_avg_m"] < a[b]["cold"]["npe_avg_m"]) for b in a}
    return out


def run_warmstart_bench(quick: bool = False) -> dict:
    """The ``warmstart`` JSON section (see the module docs). quick: 5 s runs (10 s anytime)."""
    t0 = time.perf_counter()
    ws = {}
    for preset in ("paper", "tuned"):
        ws[preset] = preset_bench(preset, duration=5.0 if quick else None)
    ws["anytime"], ws["anytime_info"] = anytime_bench(duration=10.0 if quick else None)
    ws["checks"] = checks(ws)
    ws["host"] = {"loadavg": list(os.getloadavg()), "cpus": os.cpu_count(),
                  "wall_s": time.perf_counter() - t0}
    return ws


def main(argv=None) -> int:
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m roam_mav.harness.warmstartbench")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--preset", help="measure this preset alone (preset_bench and anytime_bench)")
    ap.add_argument("--checkpoint", help="with --preset: the policy to measure (default: the "
                    "preset's shipped one)")
    ap.add_argument("--duration", type=float, help="with --preset: seconds per run")
    ap.add_argument("--budgets", metavar="PRESET", help="only the iteration-budget table of a "
                    "preset without a policy (budget_bench), both backends")
    a = ap.parse_args(argv)
    if a.budgets:
        ws = {"budget": budget_bench(a.budgets, duration=a.duration or 10.0),
              "host": {"loadavg": list(os.getloadavg()), "cpus": os.cpu_count()}}
    elif a.preset:
        ws = {a.preset: preset_bench(a.preset, duration=a.duration, checkpoint=a.checkpoint)}
        ws["anytime"], ws["anytime_info"] = anytime_bench(a.preset, duration=a.duration,
                                                          checkpoint=a.checkpoint)
        ws["anytime_info"]["checkpoint"] = a.checkpoint or "shipped"
        ws["host"] = {"loadavg": list(os.getloadavg()), "cpus": os.cpu_count()}
    else:
        ws = run_warmstart_bench(a.quick)
    txt = json.dumps({"warmstart": ws}, indent=2)
    print(txt)
    if a.out:
        with open(a.out, "w") as f:
            f.write(txt + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
