"""Benchmark: analyse a synthetic one-hour 50 Hz flight tlog, report wall time and peak RSS.

    python -m roam_mav.harness.analyzebench [--minutes 60] [--rate 50] [--dir /tmp/roam-bench] [--plots]

The tlog (cached in ``--dir``) carries the service's full message mix at the control rate,
packed by pymavlink and written by our TlogWriter: per step LOCAL_POSITION_NED, ATTITUDE,
SET_ATTITUDE_TARGET, DEBUG_VECT REF_NED / DHAT_LIN / DHAT_ANG / DTRU_LIN / DTRU_ANG and seven
NAMED_VALUE_FLOAT internals, plus heartbeats - 15 messages per step, 2.7 M for one hour.
The analysis runs in a fresh subprocess so that its ``ru_maxrss`` is its own.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _generate(path: Path, minutes: float, rate: float) -> None:
    from roam_mav.harness.synth import circle_flight

    tmp = path.parent / "gen"
    tmp.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    p = circle_flight(tmp, duration_s=minutes * 60.0, rate_hz=rate, offset_e=0.12, prefix="bench")
    os.replace(p, path)
    print(
        f"generated {path} ({path.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t:.1f} s",
        flush=True,
    )


def _run(path: Path, plots_dir: str | None) -> dict:
    """Inside the measuring subprocess."""
    import numpy as np

    from roam_mav.analyze.core import analyze_streams
    from roam_mav.analyze.extract import extract

    base = _rss_mb()
    t0 = time.perf_counter()
    streams, rep = extract(path)
    t1 = time.perf_counter()
    fa = analyze_streams(streams, rep)
    t2 = time.perf_counter()
    kept = sum(
        a.nbytes for a in (streams.lpn, streams.att, streams.gpi, streams.setpoints, streams.heartbeats)
    )
    kept += sum(a.nbytes for a in streams.dv.values()) + sum(a.nbytes for a in streams.nvf.values())
    out = {
        "file_mb": path.stat().st_size / 1e6,
        "records": rep.records,
        "read_s": t1 - t0,
        "metrics_s": t2 - t1,
        "analysis_s": t2 - t0,
        "baseline_rss_mb": base,
        "peak_rss_mb": _rss_mb(),
        "arrays_mb": kept / 1e6,
        "npe_avg_m": fa.npe_avg_m,
        "setpoint_rate_hz": fa.setpoint_rate_hz,
        "duration_s": fa.duration_s,
    }
    if plots_dir:
        from roam_mav.analyze.cli import write_report
        from roam_mav.analyze.plots import make_all

        figs = make_all([fa], plots_dir)
        write_report([fa], figs, Path(plots_dir))
        out["plots_s"] = time.perf_counter() - t2
        out["peak_rss_with_plots_mb"] = _rss_mb()
    del np
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roam_mav.harness.analyzebench",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--dir", default="/tmp/roam-bench")
    ap.add_argument("--plots", action="store_true", help="also time the PNGs and the report")
    ap.add_argument("--tlog", help="measure this tlog instead (e.g. one from the SITL in lockstep)")
    ap.add_argument("--run", help=argparse.SUPPRESS)
    ap.add_argument("--plots-dir", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.run:
        print(json.dumps(_run(Path(a.run), a.plots_dir)))
        return 0
    d = Path(a.dir)
    d.mkdir(parents=True, exist_ok=True)
    if a.tlog:
        path = Path(a.tlog)
    else:
        path = d / f"bench_{a.minutes:g}min_{a.rate:g}hz.tlog"
        if not path.exists():
            _generate(path, a.minutes, a.rate)
    cmd = [sys.executable, "-m", "roam_mav.harness.analyzebench", "--run", str(path)]
    if a.plots:
        cmd += ["--plots-dir", str(d / "report")]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if r.returncode != 0:
        print(r.stderr, file=sys.stderr)
        return r.returncode
    res = json.loads(r.stdout.strip().splitlines()[-1])
    print(
        f"tlog: {path} ({res['file_mb']:.0f} MB, {res['records']} records, "
        f"{res['duration_s'] / 60:.1f} min{'' if a.tlog else f' at {a.rate:g} Hz'})"
    )
    print(
        f"analysis wall time: {res['analysis_s']:.1f} s (read+decode {res['read_s']:.1f} s, "
        f"metrics {res['metrics_s']:.1f} s) on {os.cpu_count()} CPU(s)"
    )
    print(
        f"peak RSS: {res['peak_rss_mb']:.0f} MB (after imports {res['baseline_rss_mb']:.0f} MB; "
        f"arrays kept {res['arrays_mb']:.0f} MB)"
    )
    if a.plots:
        print(
            f"plots + report: {res['plots_s']:.1f} s, peak RSS {res['peak_rss_with_plots_mb']:.0f} MB "
            f"({d / 'report'})"
        )
    npe = "n/a" if res["npe_avg_m"] is None else f"{res['npe_avg_m']:.4f}"
    rate = "n/a" if res["setpoint_rate_hz"] is None else f"{res['setpoint_rate_hz']:.2f}"
    print(f"npe_avg_m {npe}{'' if a.tlog else ' (built with 0.12)'}, setpoint_rate_hz {rate}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
