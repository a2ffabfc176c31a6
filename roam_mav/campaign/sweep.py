"""``roam-mav sweep CAMPAIGN.toml``: a campaign's episodes on Ray, a Parquet table, a summary.

    roam-mav sweep robustness                      # a shipped campaign, local Ray, every CPU
    roam-mav sweep my.toml --workers 2 --out out/c # two local workers
    roam-mav sweep my.toml --address auto          # on the Ray cluster this machine is part of
    roam-mav sweep my.toml --out out/c --resume    # a killed campaign, from where it stopped
    roam-mav sweep my.toml --replay EPISODE_ID     # one episode again, here, with its metrics
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from ..configio import ConfigError, presets_dir
from ..extras import installed, require
from .spec import Campaign, load_campaign

CAMPAIGNS_DIR = "campaigns"


def campaign_path(name: str) -> Path:
    """A path for anything that looks like one, else a shipped campaign
    (``roam_mav/presets/campaigns/NAME.toml``)."""
    if name.endswith(".toml") or "/" in name:
        return Path(name)
    p = presets_dir() / CAMPAIGNS_DIR / f"{name}.toml"
    if not p.is_file():
        known = ", ".join(sorted(q.stem for q in (presets_dir() / CAMPAIGNS_DIR).glob("*.toml")))
        raise ConfigError("CAMPAIGN", f"no campaign {name!r} (shipped: {known}; or a .toml path)")
    return p


def with_seeds(c: Campaign, seeds: int | None) -> Campaign:
    if seeds is None:
        return c
    start = c.seeds[0] if c.seeds else 0
    c.seeds = list(range(start, start + seeds))
    c.raw = {**c.raw, "seeds": seeds}
    return c


def replay(c: Campaign, episode_id: str) -> int:
    from .episode import run_episode

    for ep in c.episodes():
        if ep.id == episode_id:
            print(f"episode {ep.id}: {ep.spec.name} seed {ep.seed} {ep.factors}")
            print(json.dumps(ep.spec.as_dict(), sort_keys=True))
            print(json.dumps(run_episode(ep.spec, ep.seed), indent=2))
            return 0
    raise ConfigError("--replay", f"no episode {episode_id!r} in {c.source or c.name}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="roam-mav sweep", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:]))
    ap.add_argument("campaign", help="a campaign file, or a shipped campaign's name "
                    "(paper, robustness)")
    ap.add_argument("--address", help="Ray cluster address (auto: the cluster this machine is "
                    "part of; default $RAY_ADDRESS, else a local Ray instance)")
    ap.add_argument("--workers", type=int, help="local Ray CPUs (default: all); on a cluster, "
                    "the most episodes in flight / 2")
    ap.add_argument("--out", help="output directory (default out/campaign-NAME)")
    ap.add_argument("--resume", action="store_true", help="continue the campaign in --out")
    ap.add_argument("--seeds", type=int, help="this many seeds instead of the campaign's")
    ap.add_argument("--serial", action="store_true", help="one episode after another in this "
                    "process, without Ray")
    ap.add_argument("--no-plots", action="store_true", help="skip the plots")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--replay", metavar="EPISODE_ID", help="run one episode of the campaign here "
                    "and print its spec and metrics")
    a = ap.parse_args(argv)
    if a.workers is not None and a.workers < 1:
        ap.error("--workers must be >= 1")
    if a.seeds is not None and a.seeds < 1:
        ap.error("--seeds must be >= 1")
    path = campaign_path(a.campaign)
    c = with_seeds(load_campaign(path), a.seeds)
    if a.replay:
        return replay(c, a.replay)
    require("pyarrow", "sweep", "the campaign's Parquet table")
    require("threadpoolctl", "sweep", "an episode's one BLAS thread")
    if not a.serial:
        require("ray", "sweep", "running episodes on Ray", instead="--serial")
    name = c.name or path.stem
    out = Path(a.out or f"out/campaign-{name}")
    from . import runner, summary

    n = len(c.episodes())
    where = ("serial" if a.serial else f"Ray at {a.address}" if a.address
             else f"local Ray, {a.workers or 'all'} CPUs")
    print(f"roam-mav sweep: {name} ({path}), {n} episodes: {len(c.controllers)} controllers x "
          f"{n // max(1, len(c.controllers) * len(c.seeds))} factor combinations x "
          f"{len(c.seeds)} seeds; {where}; out {out}")
    t0 = time.perf_counter()
    table = runner.run_campaign(c, out, address=a.address, workers=a.workers, resume=a.resume,
                                serial=a.serial, progress=not a.no_progress)
    wall = time.perf_counter() - t0
    rows = table.to_pylist()
    cmd = ["roam-mav", "sweep", str(path)] + (["--seeds", str(a.seeds)] if a.seeds else [])
    s = summary.summarize(rows, c.factors, replay=shlex.join(cmd))
    s["campaign"] = {"name": name, "source": str(path), "seeds": len(c.seeds), "wall_s": wall}
    print(summary.format_summary(s))
    print(f"table: {out / runner.TABLE}; summary: {summary.write_summary(s, out)}; "
          f"wall {wall:.1f} s")
    if not a.no_plots:
        if installed("matplotlib"):
            print("plots: " + ", ".join(map(str, summary.plot(rows, s, out))))
        else:
            print("plots: skipped (matplotlib is not installed: pip install 'roam-mav[plots]')")
    return 0


if __name__ == "__main__":
    sys.exit(main())
