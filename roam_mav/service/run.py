"""``roam-mav run``: the companion service.

    roam-mav run [--config PATH] [--connect URL] [--log-dir DIR] [--controller roam|baseline]

Settings: ``configs/service.toml`` (or ``--config``); the command-line options override it.
SIGTERM and SIGINT stop the setpoint stream and exit cleanly with the tlog closed. Log lines
go to stdout (journald under systemd).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="roam-mav run", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="service config (TOML; default configs/service.toml)")
    ap.add_argument("--connect", help="pymavlink connection string, e.g. udpin:127.0.0.1:14540, "
                    "udpout:10.0.0.2:14540, tcp:127.0.0.1:5760, /dev/ttyAMA0,921600")
    ap.add_argument("--log-dir", help="tlog directory")
    ap.add_argument("--controller", choices=("roam", "baseline"), help="controller of the preset")
    ap.add_argument("--max-wall-s", type=float, default=None, help=argparse.SUPPRESS)
    return ap.parse_args(argv)


def main(argv=None) -> int:
    os.environ["MAVLINK20"] = "1"  # before anything imports pymavlink.mavutil
    args = parse_args(sys.argv[1:] if argv is None else argv)
    from .config import load_service_config

    scfg = load_service_config(args.config)
    logging.basicConfig(stream=sys.stdout, level=getattr(logging, scfg.logging.level.upper()),
                        format="%(levelname)s %(name)s: %(message)s")
    cfg = scfg.controller_config()
    from .service import Service

    svc = Service(scfg, cfg, connect=args.connect, log_dir=args.log_dir, controller=args.controller)

    def stop(signum, frame):
        svc.stop_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    rc = svc.run(max_wall_s=args.max_wall_s)
    sys.stdout.flush()
    return rc
