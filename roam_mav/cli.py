"""``roam-mav``: one console script, one sub-command per job.

Each sub-command lives in its own module with a ``main(argv) -> int``; they are imported only
when called, so ``roam-mav analyze`` does not pay for torch and ``roam-mav run`` imports neither
torch nor matplotlib unless its configuration needs them (see :mod:`roam_mav.extras`: each is an
extra of the package; a missing one is a one-line error naming what needed it).
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "reproduce": ("roam_mav.reproduce", "the paper's experiment: Table I, Fig. 3, Fig. 4"),
    "bench": ("roam_mav.harness.bench", "benchmarks: observer, QP backends, controller step, warm starts"),
    "train": ("roam_mav.warmstart.train", "train the RL warm-start policy"),
    "run": ("roam_mav.service.run", "the companion service: fly a vehicle over MAVLink"),
    "demo": ("roam_mav.harness.demo", "SITL + service over loopback UDP, the paper's path"),
    "analyze": ("roam_mav.analyze", "flight analysis from a tlog, PX4 ULog or DataFlash log"),
    "config": ("roam_mav.configcmd", "config show [PRESET|FILE]: a configuration, each value's file"),
    "identify": ("roam_mav.identify.cli", "fit the vehicle model to flight logs (tlog, ULog, .BIN)"),
    "sweep": ("roam_mav.campaign.sweep", "a campaign of episodes (factors x seeds) on Ray: table, summary"),
    "tune": ("roam_mav.campaign.tune", "Optuna search of a preset's gains, trials on Ray"),
}


def usage() -> str:
    lines = ["usage: roam-mav COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<10} {doc}" for name, (_, doc) in COMMANDS.items()]
    lines += ["", "roam-mav COMMAND --help for the options of one command."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        from . import __version__

        print(__version__)
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"roam-mav: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    from .configio import ConfigError
    from .extras import EXTRAS, install_hint

    try:
        module = importlib.import_module(COMMANDS[name][0])
        return int(module.main(rest) or 0)
    except ConfigError as e:
        print(f"roam-mav {name}: config error: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:  # an optional dependency (an extra) that is not installed
        if (e.name or "").split(".")[0] not in EXTRAS:
            raise
        print(f"roam-mav {name}: needs {e.name}, which is not installed: {install_hint(e.name)}",
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. piped into head: not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
