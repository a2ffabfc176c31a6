"""``roam-sitl``: the simulated PX4 (or ArduPilot Copter) quadrotor on MAVLink links (see sitl/README.md)."""

from __future__ import annotations

import argparse
import signal
import sys
import tomllib

from roam_mav.configio import ConfigError

from .config import load_sitl_config


def _parse_set(items: list[str]) -> dict:
    """``--set a.b.c=VALUE`` (VALUE in TOML syntax) -> nested dict."""
    out: dict = {}
    for it in items:
        if "=" not in it:
            raise ConfigError(it, "--set needs KEY=VALUE, e.g. faults.link.loss=0.1")
        key, val = it.split("=", 1)
        try:
            parsed = tomllib.loads(f"v = {val}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = val  # a bare string
        d = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = parsed
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="roam-sitl", description="Simulated PX4 or ArduPilot "
                                 "Copter quadrotor speaking MAVLink (software in the loop).")
    ap.add_argument("--config", help="SITL config: a TOML file or a preset name (default: the sitl preset)")
    ap.add_argument("--link", action="extend", nargs="+", metavar="URL", help="pymavlink connection "
                    "string(s); repeatable; replaces the config's links (default udpout:127.0.0.1:14540 and "
                    "udpout:127.0.0.1:14550)")
    ap.add_argument("--autopilot", choices=("px4", "ardupilot"), help="the face it speaks: PX4 "
                    "(default) or ArduPilot Copter (sets autopilot.kind; sitl/arducopter.py)")
    ap.add_argument("--lockstep", action="store_true", help="advance one control period per setpoint")
    ap.add_argument("--speed", type=float, default=1.0, help="real-time mode: sim time per wall time")
    ap.add_argument("--seed", type=int, help="random seed (overrides the config's seed)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config key, e.g. --set faults.link.loss=0.2 "
                    "--set faults.motor_failure_index=1")
    ap.add_argument("--loss", type=float, help="packet-loss probability on every link")
    ap.add_argument("--delay", type=float, help="extra link latency in seconds")
    ap.add_argument("--bench", action="store_true",
                    help="run the speed benchmark (python -m roam_mav.harness.sitlbench)")
    ap.add_argument("--print-airframe", nargs="?", const="toml", choices=("toml", "json"),
                    help="print the airframe's true values (mass, thrust range and curve, motor "
                    "lag, attitude and rate loop gains, and the derived hover throttle, thrust "
                    "scale and rate time constants) of the config with --config/--set, and exit")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.bench:
        from roam_mav.harness.sitlbench import main as bench_main
        return bench_main([])
    try:
        overrides = _parse_set(args.set)
        link_o = overrides.setdefault("faults", {}).setdefault("link", {})
        if args.loss is not None:
            link_o["loss"] = args.loss
        if args.delay is not None:
            link_o["delay_s"] = args.delay
        if args.seed is not None:
            overrides["seed"] = args.seed
        if args.autopilot is not None:
            overrides.setdefault("autopilot", {})["kind"] = args.autopilot
        if args.link:
            overrides["links"] = args.link  # --link replaces them (checked with faults.link.links)
        cfg = load_sitl_config(args.config, overrides)
    except ConfigError as e:
        print(f"roam-sitl: config error: {e}", file=sys.stderr)
        return 2
    if args.print_airframe:
        from .airframe import toml_text, truth
        if args.print_airframe == "json":
            import json
            print(json.dumps(truth(cfg), indent=2))
        else:
            print(toml_text(cfg), end="")
        return 0
    if not (args.speed > 0 and args.speed < 1e6):
        print(f"roam-sitl: --speed must be > 0, got {args.speed}", file=sys.stderr)
        return 2
    from .server import SitlServer
    try:
        server = SitlServer(cfg, links=args.link, lockstep=args.lockstep, speed=args.speed,
                            log=lambda s: print(s, flush=True))
    except Exception as e:  # noqa: BLE001 - e.g. an unusable connection string
        print(f"roam-sitl: cannot open links: {e}", file=sys.stderr)
        return 2

    def _stop(signum, _frame):
        server.log(f"roam-sitl: {signal.Signals(signum).name}, stopping")
        server.stop = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    return server.run()


if __name__ == "__main__":
    sys.exit(main())
