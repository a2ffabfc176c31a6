"""Flight analysis from tlogs (``roam-mav analyze``); see :mod:`roam_mav.analyze.core` for the
definitions of the figures.

Library API::

    from roam_mav.analyze import analyze_tlog, npe_from_samples, main
    fa = analyze_tlog("flight.tlog")        # -> FlightAnalysis (dataclass)
    fa.npe_avg_m, fa.to_dict(), fa.to_json()
    npe_from_samples(positions_ned, ref_points_ned)   # -> NpeResult(errors, avg_m, terminal_m)
    main(["flight.tlog", "--out", "dir"])   # the CLI, returns the exit code
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from .core import FlightAnalysis, FlightSeries, NpeResult, analyze_tlog, npe_from_samples  # noqa: E402
from .reader import ScanReport, Skip, TlogError  # noqa: E402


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
    "analyze_tlog",
    "main",
    "npe_from_samples",
]
