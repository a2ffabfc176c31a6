"""``python -m roam_mav.harness.sitlcheck``: the identification manoeuvre checked against the
SITL's truth on the altered airframes of issue 12.

For each airframe (``sitl.airframe.VARIANTS``: mass +30 %, maximum thrust -20 %, attitude and
rate loops twice as slow): ``roam-sitl --lockstep`` (calm air, the airframe through ``--set``)
and ``roam-mav run`` (service_demo with ``mission.kind = "identify"``) as two processes over
loopback UDP (``roam_mav.harness.demo.Flight``): take off, engage, fly the manoeuvre, stop;
then ``roam-mav identify`` on the service's tlog, and the figures beside the truth
(``roam-sitl --print-airframe``'s). With ``--npe``: the paper's path flown in process
(``roam_mav.harness.closedloop``, the paper's disturbance) on the same airframe with the identified preset,
with a preset of the true values, and with the shipped ``attitude`` preset.

    python -m roam_mav.harness.sitlcheck [--airframes mass+30 thrust-20 slow-loops] [--npe]
        [--out DIR] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

BOUNDS = {"hover_thrust": 0.05, "thrust_accel": 0.10, "attitude_p": 0.15, "rate_tau_s": 0.15}
AIRFRAMES = ("mass+30", "thrust-20", "slow-loops")


def service_config(run_dir: Path) -> Path:
    p = run_dir / "service_identify.toml"
    # the identification flight's controller: the attitude preset without its inner-loop
    # states (roam_mav/presets/identify.toml says why)
    p.write_text('base = "service_demo"\ncontroller_preset = "identify"\n\n'
                 '[mission]\nkind = "identify"\n')
    return p


def fly_identification(name: str, out_dir: Path, quiet: bool = True) -> dict:
    """One manoeuvre flight on the airframe ``name`` through the real service; the tlog and the
    identification's JSON."""
    from roam_mav.harness.demo import Flight
    from roam_mav.identify.cli import main as identify_main
    from roam_mav.service.config import load_service_config
    from roam_mav.service.manoeuvre import Manoeuvre
    from sitl import airframe
    from sitl.config import load_sitl_config

    run = Path(out_dir) / name
    run.mkdir(parents=True, exist_ok=True)
    scfg_path = service_config(run)
    icfg = load_service_config(scfg_path).mission.identify
    flight_s = icfg.settle_s + Manoeuvre(icfg, 1.0).duration_s + 1.0
    base = load_sitl_config("sitl_calm")
    cfg = airframe.config(name, "sitl_calm")
    t0 = time.monotonic()
    with Flight("roam", run, sitl_config="sitl_calm", service_config=str(scfg_path),
                extra_sitl=airframe.set_args(name, base)) as f:
        f.start()
        f.takeoff()
        f.wait_engaged()
        f.fly(flight_s)
        rc = f.stop_service()
        if rc != 0:
            raise RuntimeError(f"service exited with {rc}:\n{f.svc.output()[-2000:]}")
        tlog = f.tlog()
        # the service's STATUSTEXTs go to the autopilot's link; its log has them too
        texts = [ln.split("roam-mav: ", 1)[1] for ln in f.svc.output().splitlines()
                 if "roam-mav: identify" in ln]
    js, preset = run / "identify.json", run / "vehicle.toml"
    args = [str(tlog), "--mass-kg", repr(cfg.vehicle.mass_kg), "--json", str(js), "--out", str(preset)]
    if quiet:
        import contextlib
        import io
        with contextlib.redirect_stdout(io.StringIO()):
            rc = identify_main(args)
    else:
        rc = identify_main(args)
    if rc != 0:
        raise RuntimeError(f"roam-mav identify {' '.join(args)} exited with {rc}")
    return {"airframe": name, "tlog": str(tlog), "json": str(js), "preset": str(preset),
            "statustexts": [t for t in texts if "identify" in t], "flight_s": flight_s,
            "wall_s": time.monotonic() - t0, "truth": airframe.truth(cfg),
            "identified": json.loads(js.read_text())["params"]}


def rows(r: dict) -> list[tuple]:
    """(figure, truth, identified, error fraction, bound or None) for one airframe."""
    tr, P = r["truth"], r["identified"]
    d, il = tr["derived"], tr["inner_loop"]
    out = [("hover thrust", d["hover_thrust"], P["identified.hover_thrust"]["value"],
            BOUNDS["hover_thrust"]),
           ("thrust scale (m/s^2)", d["thrust_accel_m_s2"], P["identified.thrust_accel_m_s2"]["value"],
            BOUNDS["thrust_accel"]),
           ("rotor lag (s)", tr["vehicle"]["motor_tau_s"], P["mpc.attitude_loop.rotor_lag_s"]["value"],
            None),
           ("thrust curve factor", tr["vehicle"]["thrust_curve_factor"],
            P["identified.thrust_curve_factor"]["value"], None)]
    for i, ax in enumerate(("roll", "pitch", "yaw")):
        out.append((f"attitude P {ax}", il["attitude_p"][i],
                    P["mpc.attitude_loop.attitude_p"]["value"][i], BOUNDS["attitude_p"]))
    for i, ax in enumerate(("roll", "pitch", "yaw")):
        out.append((f"rate tau {ax} (s)", d["rate_tau_s"][i],
                    P["mpc.attitude_loop.rate_tau_s"]["value"][i], BOUNDS["rate_tau_s"]))
    return [(n, t, v, None if v is None or t == 0 else (v - t) / t, b) for n, t, v, b in out]


def within(r: dict) -> bool:
    return all(e is not None and abs(e) <= b for _, _, _, e, b in rows(r) if b is not None)


def true_preset_text(truth: dict) -> str:
    """A preset of the airframe's true values, written the way ``identify`` writes its preset
    (``preset_text``), so that the two differ only in the figures."""
    from roam_mav.identify.cli import preset_text
    from roam_mav.identify.core import Identification

    v, d, il = truth["vehicle"], truth["derived"], truth["inner_loop"]

    def p(x):
        return {"value": x, "std": 0.0, "fit": {"source": "the SITL's truth"}}

    r = Identification(logs=["roam-sitl --print-airframe (the truth)"])
    r.mass_kg, r.mass_given = v["mass_kg"], True
    r.params.update({
        "vehicle.mass_kg": {"value": v["mass_kg"], "std": None, "fit": {"source": "the truth"}},
        "vehicle.thrust_max_n": p(v["thrust_max_n"]),
        "identified.hover_thrust": p(d["hover_thrust"]),
        "identified.thrust_curve_factor": p(v["thrust_curve_factor"]),
        "vehicle.drag_n_s_m": {"value": list(v["drag_n_s_m"]), "std": [0.0] * 3,
                               "fit": [{"source": "the truth"}] * 3},
        "mpc.attitude_loop.attitude_p": {"value": list(il["attitude_p"]), "std": [0.0] * 3,
                                         "fit": [{"source": "the truth"}] * 3},
        "mpc.attitude_loop.rate_tau_s": {"value": list(d["rate_tau_s"]), "std": [0.0] * 3,
                                         "fit": [{"source": "the truth"}] * 3},
        "mpc.attitude_loop.rotor_lag_s": p(v["motor_tau_s"]),
    })
    return preset_text(r)


def npe_figures(r: dict, out_dir: Path, duration_s: float = 30.0) -> dict:
    """The paper's path (the paper's disturbance) in process on the airframe: identified, true
    and shipped presets."""
    from roam_mav.config import load_config
    from roam_mav.harness.closedloop import fly
    from sitl import airframe

    scfg = airframe.config(r["airframe"])  # the sitl preset: the paper's disturbance
    true_p = Path(out_dir) / r["airframe"] / "true.toml"
    true_p.write_text(true_preset_text(r["truth"]))
    return {name: fly(load_config(p), "roam", sitl_cfg=scfg, duration_s=duration_s).npe_avg_m
            for name, p in (("identified", r["preset"]), ("true", str(true_p)),
                            ("default", "attitude"))}


def table(results: list[dict]) -> str:
    L = [f"{'airframe':11s} {'figure':22s} {'truth':>9s} {'identified':>10s} {'error':>8s} "
         f"{'bound':>6s}"]
    for r in results:
        for n, t, v, e, b in rows(r):
            L.append(f"{r['airframe']:11s} {n:22s} {t:9.4g} "
                     f"{'n/a' if v is None else f'{v:.4g}':>10s} "
                     f"{('n/a' if v is None or t else '') if e is None else f'{100 * e:+.1f}%':>8s} "
                     f"{'' if b is None else f'{100 * b:.0f}%':>6s}")
        if "npe" in r:
            n = r["npe"]
            L.append(f"{r['airframe']:11s} {'NPE paper path (m)':22s} true {n['true']:.4f}  "
                     f"identified {n['identified']:.4f} ({n['identified'] / n['true']:.2f}x, bound "
                     f"1.3x)  default preset {n['default']:.4f} ({n['default'] / n['true']:.2f}x)")
        L.append("")
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roam_mav.harness.sitlcheck",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--airframes", nargs="+", default=list(AIRFRAMES),
                    help=f"airframes of sitl.airframe.VARIANTS (default: {' '.join(AIRFRAMES)})")
    ap.add_argument("--npe", action="store_true", help="also fly the paper's path in process with "
                    "the identified, true and default presets")
    ap.add_argument("--out", help="run directory (default out/sitlcheck/<UTC time>)")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args(argv)
    from roam_mav.harness import run_dir
    from sitl.airframe import VARIANTS

    bad = [a for a in args.airframes if a not in VARIANTS]
    if bad:
        print(f"sitlcheck: unknown airframe {bad[0]!r} (known: {', '.join(VARIANTS)})", file=sys.stderr)
        return 2
    out = run_dir("sitlcheck", args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for name in args.airframes:
        r = fly_identification(name, out)
        if args.npe:
            r["npe"] = npe_figures(r, out)
        results.append(r)
        print(f"  {name}: flown {r['flight_s']:.0f} s sim in {r['wall_s']:.0f} s wall; "
              f"{'; '.join(r['statustexts'])}; tlog {r['tlog']}", flush=True)
    print()
    print(table(results))
    ok = all(within(r) for r in results)
    print("all figures within their bounds" if ok else "SOME FIGURES OUTSIDE THEIR BOUNDS")
    if args.json:
        clean = [{k: v for k, v in r.items() if k != "identified"} | {
            "rows": [dict(zip(("figure", "truth", "identified", "error", "bound"), x, strict=True))
                     for x in rows(r)]} for r in results]
        Path(args.json).write_text(json.dumps(clean, indent=2, default=lambda o: None
                                              if isinstance(o, float) and not math.isfinite(o) else o))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
