"""Flight analysis from tlogs, PX4 ULogs and ArduPilot DataFlash logs (``roam-mav analyze``). The
definitions of the figures are in :mod:`roam_mav.analyze.core`; the damage-tolerant tlog reader
in :mod:`roam_mav.analyze.reader`; ULog and DataFlash through :mod:`roam_mav.logs`
(:mod:`roam_mav.analyze.fromlog`).

Library API::

    from roam_mav.analyze import analyze_tlog, npe_from_samples, main
    fa = analyze_tlog("flight.tlog")        # -> FlightAnalysis (dataclass); TlogError if not a tlog
    fa = analyze_file("flight.ulg")         # tlog, PX4 ULog or DataFlash .BIN (roam_mav.logs reads
                                            # the last two; LogError if it cannot)
    fa.npe_avg_m, fa.npe_terminal_m, fa.setpoint_rate_hz, fa.events, fa.unavailable
    fa.to_dict(), fa.to_json()              # JSON: null for what the log cannot tell
    fa.series                               # numpy arrays behind the plots (FlightSeries)
    npe_from_samples(positions_ned, ref_points_ned)   # -> NpeResult(errors, avg_m, terminal_m)
    main(["flight.tlog", "--out", "dir", "--json", "f.json", "--compare", "other.tlog"])  # CLI

The nearest-point distance is one definition, ``roam_mav.metrics.PathDistance``: ``npe_from_samples``,
``reproduce`` and the service's live RM_NPE (against the reference it flew around the sample) all
compute it; they differ only in which reference points the polyline runs through.
Benchmark: ``python -m roam_mav.harness.analyzebench`` (one hour at 50 Hz; ``--tlog PATH`` for a real one).
"""

from __future__ import annotations

from .core import FlightAnalysis, FlightSeries, NpeResult, analyze_tlog, npe_from_samples
from .fromlog import analyze_file, analyze_log
from .reader import ScanReport, Skip, TlogError


def main(argv=None) -> int:
    from .cli import main as _main

    return _main(argv)


__all__ = [
    "FlightAnalysis",
    "FlightSeries",
    "NpeResult",
    "ScanReport",
    "Skip",
    "TlogError",
    "analyze_file",
    "analyze_log",
    "analyze_tlog",
    "main",
    "npe_from_samples",
]
