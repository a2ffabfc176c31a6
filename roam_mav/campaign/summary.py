"""A campaign's statistics: per controller, overall and per factor level, the NPE's median and
spread and the divergence rate; the table that prints them; the plots (matplotlib, when
present); the worst episodes with the command that replays each.

The NPE statistics are over the episodes that finished (status ``ok``); the divergence rate
is the share of the episodes that ran (``ok`` or ``diverged``) where the simulation diverged;
``failed`` episodes (an exception: the row holds it) are counted apart and in neither.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

STATS = ("median", "p10", "p90", "p99")
QUANTILES = {"median": 50, "p10": 10, "p90": 90, "p99": 99}


def spread(values) -> dict:
    v = np.asarray([x for x in values if x is not None], float)
    if v.size == 0:
        return dict.fromkeys(STATS)
    return {k: float(np.percentile(v, q)) for k, q in QUANTILES.items()}


def group_stats(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["status"] == "ok"]
    ran = [r for r in rows if r["status"] in ("ok", "diverged")]
    div = sum(r["status"] == "diverged" for r in rows)
    return {"episodes": len(rows), "failed": sum(r["status"] == "failed" for r in rows),
            "diverged": div, "divergence_rate": (div / len(ran)) if ran else None,
            "npe_avg_m": spread(r["npe_avg_m"] for r in ok),
            "npe_terminal_m": spread(r["npe_terminal_m"] for r in ok),
            "npe_max_m": spread(r["npe_max_m"] for r in ok),
            "saturation_s": spread(r["saturation_s"] for r in ok)}


def summarize(rows: list[dict], factors: list[str], replay: str = "", worst: int = 5) -> dict:
    """The summary (what ``DIR/summary.json`` holds) of the table's ``rows``."""
    labels = list(dict.fromkeys(r["label"] for r in rows))
    out = {"episodes": len(rows), "failed": sum(r["status"] == "failed" for r in rows),
           "diverged": sum(r["status"] == "diverged" for r in rows), "factors": factors,
           "controllers": {}}
    for lab in labels:
        mine = [r for r in rows if r["label"] == lab]
        c = group_stats(mine)
        c["by_factor"] = {}
        for f in factors:
            col = f"factor.{f}"
            levels = list(dict.fromkeys(r[col] for r in mine))
            c["by_factor"][f] = {lv: group_stats([r for r in mine if r[col] == lv]) for lv in levels}
        out["controllers"][lab] = c
    bad = [r for r in rows if r["status"] != "ok"]
    good = sorted((r for r in rows if r["status"] == "ok"), key=lambda r: -r["npe_avg_m"])
    out["worst"] = [{"episode_id": r["episode_id"], "label": r["label"], "seed": r["seed"],
                     "status": r["status"], "npe_avg_m": r["npe_avg_m"],
                     "factors": {f: r[f"factor.{f}"] for f in factors},
                     "error": (r["error"] or "").splitlines()[0] if r["error"] else "",
                     "replay": f"{replay} --replay {r['episode_id']}" if replay else ""}
                    for r in (bad + good)[:worst]]
    return out


def _f(v, unit=" m"):
    return "-" if v is None else f"{v:.4f}{unit}"


def format_summary(s: dict) -> str:
    head = ("controller", "factor", "level", "n", "NPE avg median", "p10", "p90", "p99",
            "terminal median", "diverged", "failed")
    rows = []

    def add(lab, f, lv, g):
        n = g["npe_avg_m"]
        rate = g["divergence_rate"]
        rows.append((lab, f, lv, str(g["episodes"]), _f(n["median"]), _f(n["p10"]), _f(n["p90"]),
                     _f(n["p99"]), _f(g["npe_terminal_m"]["median"]),
                     "-" if rate is None else f"{100 * rate:.1f} %", str(g["failed"])))

    for lab, c in s["controllers"].items():
        add(lab, "(all)", "", c)
        for f, levels in c["by_factor"].items():
            for lv, g in levels.items():
                add(lab, f, lv, g)
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    line = "  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True))
    out = [line, "-" * len(line)]
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    out.append(f"episodes {s['episodes']}, diverged {s['diverged']}, failed {s['failed']}")
    if s.get("worst"):
        out.append("worst episodes (not ok first, then the largest average NPE):")
        for w in s["worst"]:
            fac = ", ".join(f"{k}={v}" for k, v in w["factors"].items())
            what = w["status"] if w["status"] != "ok" else _f(w["npe_avg_m"])
            out.append(f"  {w['label']} seed {w['seed']} {fac}: {what}  {w['error'][:80]}")
            if w["replay"]:
                out.append(f"    {w['replay']}")
    return "\n".join(out)


def write_summary(s: dict, out: Path) -> Path:
    p = Path(out) / "summary.json"
    p.write_text(json.dumps(s, indent=2))
    return p


def plot(rows: list[dict], s: dict, out: Path) -> list[Path]:
    """NPE CDF per controller, a heat map over the first two factors (median NPE, one panel per
    controller), the worst episodes as bars. Needs matplotlib (the caller checks)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    made = []
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for lab in s["controllers"]:
        v = np.sort([r["npe_avg_m"] for r in rows if r["label"] == lab and r["status"] == "ok"])
        if v.size:
            ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=lab)
    ax.set_xlabel("average nearest-point error (m)")
    ax.set_ylabel("fraction of episodes")
    ax.set_xscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "npe_cdf.png", dpi=110)
    plt.close(fig)
    made.append(out / "npe_cdf.png")
    factors = s["factors"]
    if len(factors) >= 2:
        fa, fb = factors[0], factors[1]
        labs = list(s["controllers"])
        fig, axes = plt.subplots(1, len(labs), figsize=(5 * len(labs), 4), squeeze=False)
        for ax, lab in zip(axes[0], labs, strict=True):
            mine = [r for r in rows if r["label"] == lab]
            la = list(dict.fromkeys(r[f"factor.{fa}"] for r in mine))
            lb = list(dict.fromkeys(r[f"factor.{fb}"] for r in mine))
            m = np.full((len(lb), len(la)), np.nan)
            for i, b in enumerate(lb):
                for j, a in enumerate(la):
                    v = [r["npe_avg_m"] for r in mine if r["status"] == "ok"
                         and r[f"factor.{fa}"] == a and r[f"factor.{fb}"] == b]
                    if v:
                        m[i, j] = np.median(v)
            im = ax.imshow(m, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(la)), la, rotation=45, fontsize=7)
            ax.set_yticks(range(len(lb)), lb, fontsize=7)
            ax.set_xlabel(fa)
            ax.set_ylabel(fb)
            ax.set_title(f"{lab}: median NPE avg (m)")
            fig.colorbar(im, ax=ax)
        fig.tight_layout()
        fig.savefig(out / "heatmap.png", dpi=110)
        plt.close(fig)
        made.append(out / "heatmap.png")
    worst = [w for w in s["worst"] if w["status"] == "ok"]
    if worst:
        fig, ax = plt.subplots(figsize=(7, 0.5 + 0.4 * len(worst)))
        names = [f"{w['label']} s{w['seed']} " + ",".join(f"{v}" for v in w["factors"].values())
                 for w in worst]
        ax.barh(range(len(worst)), [w["npe_avg_m"] for w in worst])
        ax.set_yticks(range(len(worst)), names, fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel("average nearest-point error (m)")
        ax.set_title("worst episodes")
        fig.tight_layout()
        fig.savefig(out / "worst.png", dpi=110)
        plt.close(fig)
        made.append(out / "worst.png")
    return made
