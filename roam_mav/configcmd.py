"""``roam-mav config``: the presets, and a configuration as it resolves.

    roam-mav config show                    the presets: name, kind, base, file
    roam-mav config show PRESET|FILE        every value of the resolved configuration, each with
                                            the file of the base chain that set it ("default":
                                            the schema's default, set by no file)
        [--kind controller|sitl|service]    the schema (default: told by the file's keys)
        [--json]                            the same as JSON

A configuration is one of three kinds: a controller (``roam_mav.config``: vehicle, MPC,
observer; what ``reproduce`` and the service's ``controller_preset`` name), the SITL plant's
(``sitl.config``) or the companion service's (``roam_mav.service.config``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import typing
from pathlib import Path

from .configio import (
    ConfigError,
    config_dirs,
    config_path,
    load_chain,
    preset_names,
    preset_path,
    to_dict,
)

KINDS = ("controller", "sitl", "service")


def schema(kind: str) -> type:
    if kind == "controller":
        from .config import RoamConfig

        return RoamConfig
    if kind == "sitl":
        from sitl.config import SitlConfig

        return SitlConfig
    from .service.config import ServiceConfig

    return ServiceConfig


def load_kind(kind: str, path: Path):
    if kind == "controller":
        from .config import load_config

        return load_config(path)
    if kind == "sitl":
        from sitl.config import load_sitl_config

        return load_sitl_config(path)
    from .service.config import load_service_config

    return load_service_config(path)


def detect_kind(raw: dict, path: Path) -> str:
    """The kind whose schema has every top-level key of ``raw``; where several have, the one
    the file loads as; where none has, the closest (whose load then names the unknown key)."""
    keys = set(raw)
    fields = {k: {f.name for f in dataclasses.fields(schema(k))} for k in KINDS}
    fits = [k for k in KINDS if keys <= fields[k]]
    if len(fits) == 1:
        return fits[0]
    if not fits:
        return max(KINDS, key=lambda k: len(keys & fields[k]))
    loads = []
    for k in fits:
        try:
            load_kind(k, path)
            loads.append(k)
        except ConfigError:
            pass
    if len(loads) == 1:
        return loads[0]
    raise ConfigError("--kind", f"the keys ({', '.join(sorted(keys)) or 'none'}) fit a "
                      f"{' and a '.join(loads or fits)} config: say which with --kind", str(path))


def flatten(data: dict, prefix: str = "") -> list[tuple[str, typing.Any]]:
    out = []
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out += flatten(v, key)
        else:
            out.append((key, v))
    return out


DEFAULT = "default"


def resolve(target: str, kind: str | None = None) -> dict:
    """The resolved configuration of a preset name or a file: its kind, the chain of files
    (the named one first) and every value as (dotted key, value, source file or "default")."""
    path = config_path(target)
    raw, sources, chain = load_chain(path)
    kind = kind or detect_kind(raw, path)
    cfg = load_kind(kind, path)
    rows = []
    for key, value in flatten(to_dict(cfg)):
        if key == "source":
            src = "(the file loaded)"
        elif kind == "controller" and key == "name" and key not in sources:
            src = "(the file's name)"
        else:
            src = sources.get(key, DEFAULT)
        rows.append((key, value, src))
    return {"target": target, "file": str(path), "kind": kind, "chain": [str(p) for p in chain],
            "values": rows}


def _toml(v) -> str:
    if v is None:
        return "(none)"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + "}"
    return repr(v)


def format_text(res: dict) -> str:
    chain = res["chain"]
    names = [Path(p).name for p in chain]
    unique = len(set(names)) == len(names)
    short = {p: (Path(p).name if unique else p) for p in chain}
    lines = [f"# {res['target']}: a {res['kind']} config, {chain[0]}"]
    lines += [f"#   base: {p}" for p in chain[1:]]
    lines.append("# each value with the file that set it (default: the schema's, set by no file)")
    tables: dict[str, list] = {"": []}  # the top level's values first, as TOML has them
    for key, value, src in res["values"]:
        head, _, name = key.rpartition(".")
        tables.setdefault(head, []).append((f"{name} = {_toml(value)}", short.get(src, src)))
    rows = []
    for head, values in tables.items():
        if head:
            rows.append((f"[{head}]", None))
        rows += values
    width = min(64, max(len(t) for t, s in rows if t and s is not None))
    for text, src in rows:
        if src is None:
            lines += ["", text]
        else:
            lines.append(f"{text.ljust(width)}  # {src}")
    return "\n".join(lines)


def list_presets() -> str:
    lines = ["presets (roam-mav config show NAME prints one, each value with its file):"]
    seen = set()
    rows = []
    for d in config_dirs():
        if not d.is_dir():
            continue
        for p in sorted(d.glob("*.toml")):
            if p.stem in seen:
                continue
            seen.add(p.stem)
            try:
                raw, _, chain = load_chain(p)
                kind = detect_kind(raw, p)
                base = Path(chain[1]).stem if len(chain) > 1 else "-"
            except ConfigError as e:
                kind, base = "error", str(e)
            rows.append((p.stem, kind, base, str(preset_path(p.stem))))
    w = [max([len(r[i]) for r in rows] + [4]) for i in range(3)]
    lines.append(f"  {'name'.ljust(w[0])}  {'kind'.ljust(w[1])}  {'base'.ljust(w[2])}  file")
    lines += [f"  {n.ljust(w[0])}  {k.ljust(w[1])}  {b.ljust(w[2])}  {f}" for n, k, b, f in rows]
    lines.append("looked up in: " + ", ".join(str(d) for d in config_dirs()))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="roam-mav config", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="action", required=True)
    show = sub.add_parser("show", help="the presets, or one configuration with each value's file")
    show.add_argument("target", nargs="?", metavar="PRESET|FILE",
                      help="a preset name or a TOML file (none: list the presets)")
    show.add_argument("--kind", choices=KINDS, help="the schema (default: told by the file's keys)")
    show.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if args.target is None:
        if args.json:
            print(json.dumps({"presets": {n: str(preset_path(n)) for n in preset_names()}}, indent=2))
        else:
            print(list_presets())
        return 0
    res = resolve(args.target, args.kind)
    if args.json:
        doc = dict(res, values={k: {"value": v, "source": s} for k, v, s in res["values"]})
        print(json.dumps(doc, indent=2))
    else:
        print(format_text(res))
    return 0
