"""The harness: what runs the product to show and measure it, apart from what flies it
(issue 11, deliverable 7). Nothing in ``roam_mav.service`` (the companion service), ``sitl``
(the simulated autopilot) or the controller imports from here.

* :mod:`.demo` (``roam-mav demo``): roam-sitl and the service over loopback UDP, the paper's
  path, a ground-station client (``Gcs``) that engages and watches; :mod:`.streamdemo` and
  :mod:`.planner` (``--reference stream``: a planner process streaming targets or trajectories);
* the benchmarks, all behind ``roam-mav bench --suite controller|faults|service|sitl|analyze|
  warmstart|all`` (:mod:`.bench`): :mod:`.faultbench`, :mod:`.servicebench`, :mod:`.sitlbench`,
  :mod:`.analyzebench`, :mod:`.warmstartbench`;
* :mod:`.synth`: synthetic tlogs for the analyzer's tests and benchmark;
* :mod:`.sitlproc`: roam-sitl as a real process and a pymavlink client of it (tests, benches);
* :mod:`.closedloop`: the controller flying the SITL's vehicle in process, without sockets;
* :mod:`.sitlcheck`: the identification manoeuvre checked against altered SITL airframes.
"""

from __future__ import annotations

import time
from pathlib import Path


def run_dir(kind: str, given: str | Path | None = None) -> Path:
    """Where a harness command writes its run: ``given``, else ``out/<kind>/<UTC time>`` under
    the current directory (as ``roam-mav reproduce`` writes ``out/reproduce-<preset>``), never
    inside the installed package: from a wheel that is site-packages, often not writable.
    Absolute: the processes a run starts work in another directory."""
    if given:
        return Path(given).resolve()
    return (Path("out") / kind / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())).resolve()
