"""PNG plots of the fits of ``roam-mav identify`` (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

from .core import AXES, Identification


def make_plots(r: Identification, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    made = []
    for k, s in enumerate(r.series):
        tag = f"_{k}" if len(r.series) > 1 else ""
        th = s.get("thrust")
        if th is not None:
            fig, ax = plt.subplots(2, 1, figsize=(9, 6))
            ax[0].plot(th["t"], th["y"], ".", ms=2, label="g - a_z measured")
            ax[0].plot(th["t"], th["pred"], "-", lw=1, label="model")
            ax[0].set_xlabel("t (s)")
            ax[0].set_ylabel("m/s^2")
            ax[0].legend()
            ax[0].set_title(f"thrust fit: {s['log']}")
            ax[1].plot(th["pred"], th["y"], ".", ms=2)
            ax[1].set_xlabel("model (m/s^2)")
            ax[1].set_ylabel("measured (m/s^2)")
            fig.tight_layout()
            p = out_dir / f"thrust{tag}.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            made.append(p)
        axes = [a for a in AXES if s.get(a) is not None]
        if axes:
            fig, ax = plt.subplots(len(axes), 1, figsize=(9, 2.6 * len(axes)), squeeze=False)
            for i, a in enumerate(axes):
                d = s[a]
                ax[i, 0].plot(d["t"], d["sp"], lw=0.8, label="setpoint")
                ax[i, 0].plot(d["t"], d["meas"], lw=1.2, label="measured")
                ax[i, 0].plot(d["t"], d["pred"], "--", lw=1, label="model")
                ax[i, 0].set_ylabel(f"{a} (rad)")
                ax[i, 0].legend(loc="upper right", fontsize=7)
            ax[-1, 0].set_xlabel("t (s)")
            ax[0, 0].set_title(f"attitude loop fit: {s['log']}")
            fig.tight_layout()
            p = out_dir / f"attitude{tag}.png"
            fig.savefig(p, dpi=90)
            plt.close(fig)
            made.append(p)
    return made
