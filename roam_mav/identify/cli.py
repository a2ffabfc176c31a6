"""``roam-mav identify LOG... [--mass-kg M] [--out vehicle.toml] [--json PATH] [--plots DIR]``.

Reads each log (tlog, PX4 ULog, ArduPilot DataFlash: :mod:`roam_mav.logs`), fits the vehicle
(:mod:`roam_mav.identify.fit`), prints a report, and writes a preset (``base = "attitude"``)
with each value's source and fit in a comment, the figures as JSON (``{value, std, fit}`` per
config key, plus ``segments_used`` and ``excluded``) and plots of the fits. A file that is not
a log, a log of a vehicle that is not a multirotor, or a log from which nothing can be
identified is one line on stderr naming the file, exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from roam_mav.logs import LogError, read_log

from .core import AXES, Identification, identify

BASE = "attitude"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="roam-mav identify", description=__doc__.split("\n\n")[1])
    p.add_argument("logs", nargs="+", metavar="LOG", help="tlog, PX4 .ulg or ArduPilot .BIN")
    p.add_argument("--mass-kg", type=float, help="vehicle mass (the log tells thrust per mass only)")
    p.add_argument("--out", metavar="vehicle.toml", help="write the identified preset here")
    p.add_argument("--json", metavar="PATH", help="write the figures as JSON ('-' for stdout)")
    p.add_argument("--plots", metavar="DIR", help="write PNG plots of the fits here")
    return p


def _err(msg: str) -> int:
    print(f"roam-mav identify: error: {msg}", file=sys.stderr)
    return 2


def _fmt(v, std=None, f="{:.4g}"):
    if v is None:
        return "n/a"
    return f.format(v) + ("" if std is None or not math.isfinite(std) else f" +- {f.format(std)}")


def _why(fit) -> str:
    if isinstance(fit, dict) and "reason" in fit:
        return f"not identified: {fit['reason']}"
    if isinstance(fit, dict):
        q = ", ".join(f"{k} {fit[k]}" for k in ("r2", "nrmse", "n") if k in fit)
        if "quality" in fit:
            q += f"; {fit['quality'].split(':')[0]}"
        return q
    return ""


def report_text(r: Identification) -> str:
    P = r.params
    L = [f"identify: {len(r.logs)} log(s): {', '.join(r.logs)}"]
    L.append(f"  segments used: {len(r.segments_used)} "
             f"({sum(s['t1'] - s['t0'] for s in r.segments_used):.1f} s in the air)")
    for key, label in (("identified.hover_thrust", "hover thrust (normalized)"),
                       ("identified.thrust_accel_m_s2", "thrust scale s (m/s^2 per unit)"),
                       ("vehicle.thrust_max_n", f"thrust_max_n at {r.mass_kg:g} kg"),
                       ("identified.thrust_curve_factor", "thrust curve factor F (THR_MDL_FAC form)"),
                       ("mpc.attitude_loop.rotor_lag_s", "rotor lag (s)")):
        p = P[key]
        L.append(f"  {label}: {_fmt(p['value'], p['std'])}  [{_why(p['fit'])}]")
    if "identified.autopilot_own" in P:
        L.append("  the autopilot's own figures in the log: " + ", ".join(
            f"{k} {v:.4g}" for k, v in P["identified.autopilot_own"]["value"].items()))
    for key, label in (("mpc.attitude_loop.attitude_p", "attitude P"),
                       ("mpc.attitude_loop.rate_tau_s", "rate tau (s)")):
        p = P[key]
        for i, ax in enumerate(AXES):
            L.append(f"  {label} {ax}: {_fmt(p['value'][i], p['std'][i])}  [{_why(p['fit'][i])}]")
    p = P["vehicle.drag_n_s_m"]
    for i, ax in enumerate("xyz"):
        L.append(f"  drag {ax} (N s/m at {r.mass_kg:g} kg): {_fmt(p['value'][i], p['std'][i])}  "
                 f"[{_why(p['fit'][i])}]")
    if r.excluded:
        L.append(f"  excluded ({len(r.excluded)}):")
        for e in r.excluded[:20]:
            L.append(f"    {e['t0']:9.2f} - {e['t1']:9.2f} s  [{e['for']}] {e['reason']}")
        if len(r.excluded) > 20:
            L.append(f"    ... {len(r.excluded) - 20} more in the JSON")
    for n in r.notes:
        L.append(f"  note: {n}")
    return "\n".join(L)


def _comment(fit) -> str:
    if isinstance(fit, dict) and "reason" in fit:
        return f"not identified ({fit['reason']})"
    return _why(fit)


def preset_text(r: Identification) -> str:
    """The preset TOML: ``base = "attitude"`` and the identified values, each commented."""
    from roam_mav.config import load_config

    base = load_config(BASE)
    P = r.params
    L = ["# Identified by roam-mav identify from:"]
    L += [f"#   {p}" for p in r.logs]
    L += ["# Each value's comment gives its source and fit (R^2, NRMSE, samples); a value that could",
          "# not be identified is left to the base preset and says why.", f'base = "{BASE}"', "",
          "[vehicle]"]
    m = P["vehicle.mass_kg"]
    L.append(f"mass_kg = {r.mass_kg:.6g}  # {m['fit']['source']}")
    tm = P["vehicle.thrust_max_n"]
    hov = P["identified.hover_thrust"]
    thrust_max = None
    if tm["value"] is not None and tm["value"] > r.mass_kg * base.vehicle.gravity_m_s2:
        thrust_max = tm["value"]
        L.append("# normalized thrust 1.0 (linear thrust model); hover thrust "
                 f"{_fmt(hov['value'], hov['std'])}")
        L.append(f"thrust_max_n = {thrust_max:.5g}  # +- {tm['std']:.2g}; {_comment(tm['fit'])}")
    else:
        L.append(f"# thrust_max_n: {_comment(tm['fit'])}; the base preset's kept")
    d = P["vehicle.drag_n_s_m"]
    if any(v is not None for v in d["value"]):
        vals = [v if v is not None and v >= 0 else base.vehicle.drag_n_s_m[i]
                for i, v in enumerate(d["value"])]
        L.append("# drag per axis (x, y, z): " + "; ".join(
            f"{ax}: {'identified' if d['value'][i] is not None and d['value'][i] >= 0 else 'base preset'}"
            f" ({_comment(d['fit'][i])})" for i, ax in enumerate("xyz")))
        L.append(f"drag_n_s_m = [{', '.join(f'{v:.4g}' for v in vals)}]")
    else:
        L.append(f"# drag_n_s_m: not identified ({_comment(d['fit'][0])}); the base preset's kept")
    if thrust_max is not None:
        # keep the MPC's thrust bounds the same fraction of the (new) thrust range
        lo, hi = list(base.mpc.u_min), list(base.mpc.u_max)
        f_lo, f_hi = lo[0] / base.vehicle.thrust_max_n, hi[0] / base.vehicle.thrust_max_n
        lo[0], hi[0] = round(f_lo * thrust_max, 4), round(f_hi * thrust_max, 4)
        L += ["", "[mpc]",
              f"# the base preset's thrust bounds ({f_lo:.3f}..{f_hi:.3f} of thrust_max_n) on the "
              "identified range",
              f"u_min = [{', '.join(f'{v:g}' for v in lo)}]", f"u_max = [{', '.join(f'{v:g}' for v in hi)}]"]
    L += ["", "[mpc.attitude_loop]"]
    al = base.mpc.attitude_loop
    for key, basev in (("attitude_p", al.attitude_p), ("rate_tau_s", al.rate_tau_s)):
        p = P[f"mpc.attitude_loop.{key}"]
        vals = [p["value"][i] if p["value"][i] is not None else basev[i] for i in range(3)]
        for i, ax in enumerate(AXES):
            src = (f"{_fmt(p['value'][i], p['std'][i])}, {_comment(p['fit'][i])}"
                   if p["value"][i] is not None else f"base preset's {basev[i]:g}: {_comment(p['fit'][i])}")
            L.append(f"# {key} {ax}: {src}")
        L.append(f"{key} = [{', '.join(f'{v:.4g}' for v in vals)}]")
    lag = P["mpc.attitude_loop.rotor_lag_s"]
    if lag["value"] is not None:
        L.append(f"rotor_lag_s = {lag['value']:.4g}  # +- {lag['std']:.2g}; {_comment(lag['fit'])}")
    else:
        L.append(f"# rotor_lag_s: {_comment(lag['fit'])}; the base preset's kept")
    L += ["", "# Not config keys of this project (see the JSON, under identified.):",
          f"#   hover thrust {_fmt(hov['value'], hov['std'])} (service.toml setpoint.hover_throttle "
          "with thrust_model = \"hover\")",
          "#   thrust curve factor F "
          f"{_fmt(P['identified.thrust_curve_factor']['value'], P['identified.thrust_curve_factor']['std'])}"
          " (f(u) = F u^2 + (1 - F) u of the command; 0: the command is linear in thrust)"]
    return "\n".join(L) + "\n"


def _clean(o):
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if hasattr(o, "item"):
        return _clean(o.item())
    return o


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.mass_kg is not None and not (args.mass_kg > 0 and math.isfinite(args.mass_kg)):
        return _err(f"--mass-kg {args.mass_kg}: must be a positive mass in kg")
    if args.plots:
        from roam_mav.extras import install_hint, installed

        if not installed("matplotlib"):
            return _err(f"--plots needs matplotlib, which is not installed: {install_hint('matplotlib')}")
    logs = []
    for p in args.logs:
        try:
            lg = read_log(p)
        except LogError as e:
            return _err(str(e))
        except OSError as e:
            return _err(f"{p}: cannot read it: {e.strerror or e}")
        if lg.vehicle not in ("multirotor", "unknown"):
            return _err(f"{p}: a {lg.vehicle} log ({lg.autopilot}): identify fits a multirotor's "
                        "thrust and attitude loop")
        logs.append(lg)
    try:
        r = identify(logs, mass_kg=args.mass_kg)
    except ValueError as e:
        return _err(f"{', '.join(args.logs)}: {e}")
    if not r.segments_used:
        why = "; ".join(sorted({e["reason"] for e in r.excluded})) or "no usable samples"
        return _err(f"{', '.join(args.logs)}: no airborne stretch to identify from ({why})")
    out = sys.stderr if args.json == "-" else sys.stdout
    print(report_text(r), file=out)
    try:
        if args.out:
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            Path(args.out).write_text(preset_text(r))
            print(f"preset: {args.out}", file=out)
        if args.plots:
            from .plots import make_plots

            made = make_plots(r, Path(args.plots))
            print(f"plots: {', '.join(p.name for p in made) or 'none'} in {args.plots}", file=out)
        if args.json:
            text = json.dumps(_clean(r.to_dict()), indent=2, allow_nan=False)
            if args.json == "-":
                print(text)
            else:
                Path(args.json).parent.mkdir(parents=True, exist_ok=True)
                Path(args.json).write_text(text + "\n")
    except OSError as e:
        return _err(f"cannot write {e.filename}: {e.strerror or e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
