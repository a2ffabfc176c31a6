"""``roam-mav run``: the companion service.

    roam-mav run [--config PATH] [--connect URL] [--log-dir DIR] [--controller roam|baseline]

Settings: the ``service`` preset (or ``--config``); the command-line options override it.
SIGTERM and SIGINT stop the setpoint stream and exit cleanly with the tlog closed. Log lines
go to stdout (journald under systemd).
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import signal
import sys
from pathlib import Path


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="roam-mav run", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", help="service config: a TOML file or a preset name (default: the "
                    "service preset)")
    ap.add_argument("--connect", help="connection string: udpin:HOST:PORT (listen), udpout:HOST:PORT, "
                    "tcp:HOST:PORT, tcpin:HOST:PORT, or a serial DEVICE[,BAUD], e.g. "
                    "udpin:127.0.0.1:14540, /dev/ttyAMA0,921600")
    ap.add_argument("--log-dir", help="tlog directory")
    ap.add_argument("--controller", choices=("roam", "baseline"), help="controller of the preset")
    ap.add_argument("--max-wall-s", type=float, default=None, help=argparse.SUPPRESS)
    return ap.parse_args(argv)


def preflight(scfg, args) -> Path:
    """What can be wrong before the link opens, each a ConfigError (one line, exit 2) naming
    the flag or key: the connection string, the signing key, the log directory. Returns the
    log directory (created, and written to once)."""
    from ..configio import ConfigError
    from .endpoint import EndpointError, check_connect
    from .keys import load_signing_key

    source = scfg.source or None
    try:
        check_connect(args.connect or scfg.link.connect)
    except EndpointError as e:
        raise (ConfigError("--connect", str(e)) if args.connect else
               ConfigError("link.connect", str(e), source)) from None
    load_signing_key(scfg.signing, source, Path(scfg.source).parent if scfg.source else None)
    if args.log_dir:
        where, file, d = "--log-dir", None, args.log_dir
    elif scfg.logging.log_dir:
        where, file, d = "logging.log_dir", source, scfg.logging.log_dir
    else:
        from .service import default_log_dir

        d = default_log_dir()
        var = next((v for v in ("LOGS_DIRECTORY", "STATE_DIRECTORY") if os.environ.get(v)), None)
        where, file = (f"${var}" if var else "log directory (default ./logs)"), None
    try:
        return check_log_dir(d)
    except OSError as e:
        raise ConfigError(where, f"{d}: {e.strerror or e}: no tlog can be written there", file) from None


def check_log_dir(d) -> Path:
    """Create ``d`` if needed and create, then remove, a file in it (the real test of being
    able to write a tlog: permissions, read-only mounts, a full disk's inodes). Raises OSError."""
    p = Path(d)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:  # a file, or a link to one
        raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(p)) from None
    probe = p / f".roam-mav-write-test-{os.getpid()}"
    fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    os.close(fd)
    os.unlink(probe)
    return p


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    from .config import load_service_config

    scfg = load_service_config(args.config)
    log_dir = preflight(scfg, args)
    logging.basicConfig(stream=sys.stdout, level=getattr(logging, scfg.logging.level.upper()),
                        format="%(levelname)s %(name)s: %(message)s")
    cfg = scfg.controller_config()
    from .service import Service

    svc = Service(scfg, cfg, connect=args.connect, log_dir=log_dir, controller=args.controller)

    def stop(signum, frame):
        svc.stop_requested = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    rc = svc.run(max_wall_s=args.max_wall_s)
    sys.stdout.flush()
    return rc
