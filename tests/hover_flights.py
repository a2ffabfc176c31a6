"""SITL flights over real UDP (roam_mav.harness.demo.fly: roam-sitl and roam-mav as processes)
on an airframe whose hover throttle is off the controller's config, with and without the
online hover-thrust estimate (roam_mav.service.hover): the figures of docs/benchmarks.md's
"Hover thrust 30 % off the config" and the helpers of tests/test_service_e2e.py.

    PYTHONPATH=. python tests/hover_flights.py [--out DIR]

The SITL's rotors give ``1 / factor`` of the thrust commanded (``thrust_scale.initial``), so
its hover throttle is ``factor`` times the configured 0.500; the service config is the demo's
with the mission and ``hover_thrust.enabled`` set.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from roam_mav.harness.demo import ROOT, fly
from sitl.config import load_sitl_config


def altitude_and_hover_from_tlog(tlog):
    """(t after the engagement, altitude error NED z - REF_NED z in m) of the engaged
    LOCAL_POSITION_NED samples, and (t after the engagement, RM_HOVER x, y, z) rows."""
    m = mavutil.mavlink_connection(str(tlog))
    pos, ref, hov = [], [], []
    while (msg := m.recv_match(type=["LOCAL_POSITION_NED", "DEBUG_VECT"])) is not None:
        if msg.get_type() == "LOCAL_POSITION_NED":
            pos.append((msg.time_boot_ms / 1000.0, msg.z))
        elif msg.name == "REF_NED":
            ref.append((msg.time_usec / 1e6, msg.z))
        elif msg.name == "RM_HOVER":
            hov.append((msg.time_usec / 1e6, msg.x, msg.y, msg.z))
    pos, ref, hov = np.array(pos), np.array(ref), np.array(hov).reshape(-1, 4)
    t0 = ref[0, 0]
    eng = (pos[:, 0] >= t0) & (pos[:, 0] <= ref[-1, 0])
    err = pos[eng, 1] - np.interp(pos[eng, 0], ref[:, 0], ref[:, 1])
    hov[:, 0] -= t0
    return np.column_stack([pos[eng, 0] - t0, err]), hov


def converged_at(hov: np.ndarray, h_true: float, tol: float = 0.03) -> float:
    """From when on the thrust map's hover thrust (RM_HOVER y) stays within ``tol`` of the
    truth (s after the engagement; inf: never)."""
    off = np.flatnonzero(np.abs(hov[:, 2] / h_true - 1.0) > tol)
    if not len(off):
        return 0.0
    return float(hov[off[-1] + 1, 0]) if off[-1] + 1 < len(hov) else float("inf")


def true_hover(sitl_config: Path, factor: float) -> float:
    return load_sitl_config(sitl_config).vehicle.hover_thrust_norm * factor


def flight(out: Path, controller: str, mission: str, estimate: bool, factor: float,
           sitl: str, duration_s: float) -> dict:
    run = out / f"{controller}_{mission}_{'on' if estimate else 'off'}_{factor:g}_{sitl}"
    run.mkdir(parents=True, exist_ok=True)
    cfg = run / "service.toml"
    cfg.write_text(f'base = "service_demo"\n\n[mission]\nkind = "{mission}"\n\n'
                   f'[hover_thrust]\nenabled = {"true" if estimate else "false"}\n')
    sitl_path = ROOT / "configs" / f"{sitl}.toml"
    r = fly(controller, duration_s, run, service_config=str(cfg), sitl_config=str(sitl_path),
            extra_sitl=["--set", f"thrust_scale.initial={1.0 / factor}"], quiet=True)
    alt, hov = altitude_and_hover_from_tlog(r["tlog"])
    late = alt[alt[:, 0] > duration_s - 4.0, 1]
    h = true_hover(sitl_path, factor)
    return {"npe_avg_m": r["npe_avg_m"], "alt_err_mean_m": float(late.mean()),
            "alt_err_max_m": float(np.abs(late).max()),
            "converged_s": converged_at(hov, h) if len(hov) else None,
            "hover_final": float(hov[-1, 2]) if len(hov) else None, "hover_true": h}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="run directory (default: a temporary one)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="hover_flights_"))
    print("controller mission  sitl       factor estimate  NPE (m)  alt err last 4 s mean/max (cm)"
          "  within 3 % from (s)  hover est/true")
    for controller, mission, sitl, dur in (("roam", "hover", "sitl_calm", 15.0),
                                           ("baseline", "hover", "sitl_calm", 15.0),
                                           ("roam", "paper", "sitl", 30.0)):
        for factor in (1.3, 0.7):
            for est in (False, True):
                f = flight(out, controller, mission, est, factor, sitl, dur)
                conv = "-" if f["converged_s"] is None else f"{f['converged_s']:.2f}"
                hv = "-" if f["hover_final"] is None else f"{f['hover_final']:.4f}"
                print(f"{controller:10} {mission:7} {sitl:10} {factor:6g} {'on' if est else 'off':8} "
                      f"{f['npe_avg_m']:8.4f}  {f['alt_err_mean_m'] * 100:+6.2f} / "
                      f"{f['alt_err_max_m'] * 100:5.2f}            {conv:>6}          "
                      f"{hv}/{f['hover_true']:.4f}", flush=True)
    print(f"run directory: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
