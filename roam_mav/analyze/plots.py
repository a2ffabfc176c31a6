"""PNG figures of one or several analysed flights (matplotlib, Agg backend).

Flights after the first are overlaid (``--compare``). Each function returns the file written,
or None when no flight has the data (the reason is then in ``FlightAnalysis.unavailable``).
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

MAX_POINTS = 20000
COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _thin(n: int, max_points: int = MAX_POINTS) -> slice:
    return slice(None, None, max(1, n // max_points + (n % max_points > 0)))


def _label(fa) -> str:
    return os.path.basename(fa.path)


def _tlabel(flights) -> str:
    bases = {f.time_base for f in flights}
    clock = bases.pop() if len(bases) == 1 else "mixed"
    return f"time since log start (s, {clock} clock)"


def _enu(p: np.ndarray) -> np.ndarray:
    """local NED -> ENU columns (x East, y North, z Up), as in the paper's figures."""
    return np.column_stack([p[:, 1], p[:, 0], -p[:, 2]]) if len(p) else np.zeros((0, 3))


def trajectory_3d(flights, out: Path):
    if not any(len(f.series.pos) for f in flights):
        return None
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    for i, fa in enumerate(flights):
        s = fa.series
        c = COLORS[i % len(COLORS)]
        if len(s.ref) and (i == 0 or len(flights) > 1):
            r = _enu(s.ref)[_thin(len(s.ref))]
            ax.plot(
                r[:, 0],
                r[:, 1],
                r[:, 2],
                ls="--" if i == 0 else ":",
                color="k" if i == 0 else c,
                lw=1.2,
                label="reference" if len(flights) == 1 else f"reference ({_label(fa)})",
            )
        if len(s.pos):
            p = _enu(s.pos)
            eng = s.engaged
            if eng.any():
                pe = p[eng][_thin(int(eng.sum()))]
                ax.plot(
                    pe[:, 0],
                    pe[:, 1],
                    pe[:, 2],
                    color=c,
                    lw=1.4,
                    label="flown (engaged)" if len(flights) == 1 else _label(fa),
                )
            if (~eng).any():
                po = p[~eng][_thin(int((~eng).sum()))]
                ax.plot(
                    po[:, 0],
                    po[:, 1],
                    po[:, 2],
                    ".",
                    color=c,
                    ms=1,
                    alpha=0.3,
                    label="not engaged" if i == 0 else None,
                )
    ax.set_xlabel("x East (m)")
    ax.set_ylabel("y North (m)")
    ax.set_zlabel("z Up (m)")
    ax.set_title("3-D trajectory against the reference")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def error_over_time(flights, out: Path):
    if not any(len(f.series.npe) for f in flights):
        return None
    primary = flights[0].series
    two = len(primary.axis_err) > 0
    fig, axes = plt.subplots(2 if two else 1, 1, figsize=(9, 6 if two else 3.5), sharex=True, squeeze=False)
    ax = axes[0, 0]
    for i, fa in enumerate(flights):
        s = fa.series
        if len(s.npe):
            k = _thin(len(s.npe))
            ax.plot(
                s.t_npe[k],
                s.npe[k],
                color=COLORS[i % len(COLORS)],
                lw=1,
                label=f"{_label(fa)}: avg {fa.npe_avg_m:.3f} m",
            )
    ax.set_ylabel("nearest-point error (m)")
    ax.set_title("Tracking error over time (engaged samples)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    if two:
        ax2 = axes[1, 0]
        k = _thin(len(primary.axis_err))
        for j, name in enumerate("NED"):
            ax2.plot(primary.t_axis_err[k], primary.axis_err[k, j], lw=0.8, label=f"{name} error")
        ax2.set_ylabel("position - reference (m)")
        ax2.legend(fontsize=8)
        ax2.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(_tlabel(flights))
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def disturbance(flights, out: Path):
    if not any(f.series.dhat for f in flights):
        return None
    fig, axes = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    labels = {
        "lin": ["d_u (m/s^2)", "d_v (m/s^2)", "d_w (m/s^2)"],
        "ang": ["d_p (rad/s^2)", "d_q (rad/s^2)", "d_r (rad/s^2)"],
    }
    for row, ch in enumerate(("lin", "ang")):
        for j in range(3):
            ax = axes[row, j]
            for i, fa in enumerate(flights):
                s = fa.series
                c = COLORS[i % len(COLORS)]
                tag = "" if len(flights) == 1 else f" {_label(fa)}"
                if ch in s.dtru:
                    t, v = s.dtru[ch]
                    k = _thin(len(t))
                    ax.plot(
                        t[k],
                        v[k, j],
                        ls="-" if i == 0 else "--",
                        color="k" if i == 0 else c,
                        lw=1.6,
                        alpha=0.7,
                        label="truth" + tag,
                    )
                if ch in s.dhat:
                    t, v = s.dhat[ch]
                    k = _thin(len(t))
                    ax.plot(t[k], v[k, j], color=c, lw=0.9, label="estimate" + tag)
            ax.set_ylabel(labels[ch][j])
            ax.grid(alpha=0.3)
            if row == 0 and j == 0:
                ax.legend(fontsize=7)
    for j in range(3):
        axes[1, j].set_xlabel(_tlabel(flights))
    fig.suptitle("Disturbance estimate against truth")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def solve_histogram(flights, out: Path):
    if not any(len(f.series.solve_us) for f in flights):
        return None
    fig, ax = plt.subplots(figsize=(7, 4))
    allv = np.concatenate([f.series.solve_us for f in flights if len(f.series.solve_us)])
    hi = float(np.percentile(allv, 99.9)) if len(allv) else 1.0
    bins = np.linspace(0, max(hi, 1.0) * 1.05, 60)
    for i, fa in enumerate(flights):
        v = fa.series.solve_us
        if len(v):
            ax.hist(
                np.clip(v, 0, bins[-1]),
                bins=bins,
                alpha=0.6 if len(flights) > 1 else 0.9,
                color=COLORS[i % len(COLORS)],
                label=f"{_label(fa)}: median {np.median(v):.0f} us, max {np.max(v):.0f} us",
            )
    ax.set_xlabel("QP solve time (us)  [last bin: >= p99.9]")
    ax.set_ylabel("steps (log scale)")
    ax.set_yscale("log")
    ax.set_title("Solve-time histogram")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def setpoint_rate(flights, out: Path):
    def usable(f):
        t = f.series.t_setpoints
        return len(t) > 1 and t[-1] > t[0] and f.setpoint_rate_hz is not None

    if not any(usable(f) for f in flights):
        return None
    fig, ax = plt.subplots(figsize=(9, 3.5))
    for i, fa in enumerate(flights):
        t = fa.series.t_setpoints
        if usable(fa):
            # 1 s bins from the first setpoint; the last, partial bin is scaled to its width
            edges = t[0] + np.arange(0.0, np.floor(t[-1] - t[0]) + 1.0)
            if edges[-1] < t[-1]:
                edges = np.append(edges, t[-1])
            edges[-1] = np.nextafter(edges[-1], np.inf)
            cnt, _ = np.histogram(t, bins=edges)
            ax.step(
                edges[:-1],
                cnt / np.diff(edges),
                where="post",
                color=COLORS[i % len(COLORS)],
                lw=1,
                label=f"{_label(fa)}: {fa.setpoint_rate_hz:.1f} Hz, max gap {fa.setpoint_max_gap_ms:.0f} ms",
            )
    ax.set_xlabel(_tlabel(flights))
    ax.set_ylabel("setpoints per second")
    ax.set_title("Setpoint-rate timeline (1 s bins)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


FIGURES = [
    ("trajectory_3d", trajectory_3d, "3-D trajectory against the reference"),
    ("error", error_over_time, "Tracking error over time"),
    ("disturbance", disturbance, "Disturbance estimate against truth"),
    ("solve_time", solve_histogram, "Solve-time histogram"),
    ("setpoint_rate", setpoint_rate, "Setpoint-rate timeline"),
]


def make_all(flights, out_dir) -> dict[str, Path | None]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return {name: fn(flights, out_dir / f"{name}.png") for name, fn, _ in FIGURES}
