"""``roam-mav reproduce``: the paper's experiment (Table I, Fig. 3, Fig. 4) in one command.

Runs the baseline MPC and ROAM on the same scenario (same model, weights, bounds, solver and
disturbance seed; they differ in the observer, the input penalty of Eq. 12 vs Eq. 25 and the
warm start), prints a table beside the paper's Table I, writes Fig. 3 and Fig. 4 as PNG and
the figures as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .config import load_config
from .sim import SimResult, SimulationDiverged, simulate

PAPER_TABLE_I = {
    "baseline": {"npe_terminal_m": 0.0950, "npe_avg_m": 0.0751},
    "roam": {"npe_terminal_m": 0.0295, "npe_avg_m": 0.0532},
    "improvement": {"npe_terminal_pct": 69.0, "npe_avg_pct": 29.1},
}
CHANNELS = ["d_u (m/s^2)", "d_v (m/s^2)", "d_w (m/s^2)", "d_p (rad/s^2)", "d_q (rad/s^2)",
            "d_r (rad/s^2)"]


def improvement_pct(base: float, new: float) -> float | None:
    return None if base == 0 else 100.0 * (base - new) / base


def run(cfg, duration_s=None, seed=None, backend=None) -> dict[str, SimResult]:
    return {w: simulate(cfg, w, duration_s=duration_s, seed=seed, backend=backend)
            for w in ("baseline", "roam")}


def report(cfg, results: dict[str, SimResult]) -> dict:
    ctrl = {name: r.metrics(cfg) for name, r in results.items()}
    b, r = ctrl["baseline"], ctrl["roam"]
    return {
        "preset": cfg.name,
        "config": cfg.source,
        "duration_s": float(results["roam"].t[-1]),
        "seed": cfg.sim.seed,
        "backend": cfg.mpc.backend,
        "controllers": ctrl,
        "improvement": {"npe_avg_pct": improvement_pct(b["npe_avg_m"], r["npe_avg_m"]),
                        "npe_terminal_pct": improvement_pct(b["npe_terminal_m"], r["npe_terminal_m"])},
        "paper_table_i": PAPER_TABLE_I,
    }


def _fmt(v, unit=""):
    if v is None:
        return "-"
    return f"{v:.4f}{unit}" if isinstance(v, float) else str(v)


def format_table(rep: dict) -> str:
    b, r = rep["controllers"]["baseline"], rep["controllers"]["roam"]
    imp = rep["improvement"]
    p = PAPER_TABLE_I
    rows = [
        ("Nearest point error (terminal)", _fmt(b["npe_terminal_m"], " m"), _fmt(r["npe_terminal_m"], " m"),
         _pct(imp["npe_terminal_pct"]), f"{p['baseline']['npe_terminal_m']:.4f} m",
         f"{p['roam']['npe_terminal_m']:.4f} m", f"{p['improvement']['npe_terminal_pct']:.1f} %"),
        ("Nearest point error (avg.)", _fmt(b["npe_avg_m"], " m"), _fmt(r["npe_avg_m"], " m"),
         _pct(imp["npe_avg_pct"]), f"{p['baseline']['npe_avg_m']:.4f} m",
         f"{p['roam']['npe_avg_m']:.4f} m", f"{p['improvement']['npe_avg_pct']:.1f} %"),
        ("Time to converge (0.1 m)", _fmt(b["time_to_converge_s"], " s"), _fmt(r["time_to_converge_s"], " s"),
         "", "", "", ""),
        ("QP solve median / p99 (us)", f"{b['solve_us']['median']:.0f} / {b['solve_us']['p99']:.0f}",
         f"{r['solve_us']['median']:.0f} / {r['solve_us']['p99']:.0f}", "", "O(n^2~n^3)", "O(n)", ""),
        ("QP iterations median / p99", f"{b['qp_iterations_median']:.0f} / {b['qp_iterations_p99']:.0f}",
         f"{r['qp_iterations_median']:.0f} / {r['qp_iterations_p99']:.0f}", "", "", "", ""),
    ]
    head = ("Metric", "Baseline", "ROAM", "Improv.", "Paper base", "Paper ROAM", "Paper impr.")
    widths = [max(len(str(row[i])) for row in [head, *rows]) for i in range(len(head))]
    line = "  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    if "observer_rmse" in r:
        ratios = ", ".join(f"{v:.2f}" for v in r["observer_rmse_ratio"])
        out.append(f"ROAM observer RMSE / disturbance RMS per channel (after the first "
                   f"{rep.get('observer_skip_s', 2.0):g} s): {ratios}")
    return "\n".join(out)


def _pct(v):
    return "-" if v is None else f"{v:.1f} %"


def plot_fig3(result: SimResult, path: Path, skip_s: float = 0.0, observer: str = "AST-SMO") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for i in range(6):
        ax = axes[i % 3, i // 3]
        ax.plot(result.t, result.d_true[:, i], color="k", lw=1.0, label="true")
        ax.plot(result.t, result.d_hat[:, i], color="tab:red", lw=1.2, ls="--", label=f"{observer} estimate")
        ax.set_ylabel(CHANNELS[i])
        ax.grid(alpha=0.3)
        if skip_s > 0:
            ax.axvspan(0, skip_s, color="0.9", zorder=0)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[2, 0].set_xlabel("t (s)")
    axes[2, 1].set_xlabel("t (s)")
    fig.suptitle(f"Fig. 3: {observer} estimate vs true disturbance")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fig4(results: dict[str, SimResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    r = results["roam"]
    ax.plot(*r.ref[:, :3].T, color="k", lw=2.0, ls="--", label="reference", zorder=5)
    colors = {"baseline": "tab:blue", "roam": "tab:red"}
    for name, res in results.items():
        label = "ROAM" if name == "roam" else "baseline MPC"
        ax.plot(*res.x[:, :3].T, color=colors.get(name), lw=1.2, label=label)
    ax.scatter(*r.x[0, :3], color="k", s=20, label="start")
    ax.set_box_aspect((1.0, 1.0, 1.3))
    ax.view_init(elev=22, azim=-55)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend()
    ax.set_title("Fig. 4: 3-D trajectory tracking under disturbances")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.generic):
        return o.item()
    return o


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="roam-mav reproduce", description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="tuned", help="paper or tuned (default tuned)")
    ap.add_argument("--config", help="a config file instead of a preset")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: the config's)")
    ap.add_argument("--seed", type=int, help="disturbance seed (default: the config's)")
    ap.add_argument("--backend", choices=("osqp", "daqp"), help="QP backend (default: the config's)")
    ap.add_argument("--observer", choices=("ast_smo", "kf"),
                    help="ROAM's disturbance observer (default: the config's, the AST-SMO)")
    ap.add_argument("--out", default=None, help="directory for fig3.png and fig4.png "
                    "(default out/reproduce-PRESET)")
    ap.add_argument("--json", help="write the figures as JSON here")
    ap.add_argument("--no-plots", action="store_true", help="skip the figures")
    a = ap.parse_args(argv)
    if a.duration is not None and not a.duration > 0:
        ap.error("--duration must be > 0")
    overrides = {"controllers": {"roam": {"observer": a.observer}}} if a.observer else None
    cfg = load_config(a.config or a.preset, overrides)
    if not a.no_plots:  # before the runs, not after them
        from .extras import require

        require("matplotlib", "figures", "writing Fig. 3 and Fig. 4", instead="--no-plots")
    t0 = time.perf_counter()
    try:
        results = run(cfg, a.duration, a.seed, a.backend)
    except SimulationDiverged as e:
        print(f"roam-mav reproduce: {e}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    rep = report(cfg, results)
    rep["seed"] = cfg.sim.seed if a.seed is None else a.seed
    rep["backend"] = a.backend or cfg.mpc.backend
    rep["observer_skip_s"] = cfg.metrics.observer_skip_s
    rep["wall_s"] = wall
    rep["observer"] = cfg.controllers.roam.observer
    print(f"roam-mav reproduce: preset {cfg.name} ({cfg.source}), {rep['duration_s']:.0f} s, "
          f"seed {rep['seed']}, backend {rep['backend']}, ROAM observer {rep['observer']}")
    print(format_table(rep))
    print(f"wall time for both controllers: {wall:.2f} s")
    if not a.no_plots:
        out = Path(a.out or f"out/reproduce-{cfg.name}")
        out.mkdir(parents=True, exist_ok=True)
        obs_name = {"ast_smo": "AST-SMO", "kf": "Kalman filter"}.get(rep["observer"], rep["observer"])
        plot_fig3(results["roam"], out / "fig3.png", cfg.metrics.observer_skip_s, obs_name)
        plot_fig4(results, out / "fig4.png")
        rep["figures"] = {"fig3": str(out / "fig3.png"), "fig4": str(out / "fig4.png")}
        print(f"figures: {out / 'fig3.png'}, {out / 'fig4.png'}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(_jsonable(rep), indent=2))
        print(f"json: {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
