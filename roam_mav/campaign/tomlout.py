"""TOML out (tomllib only reads): nested tables of the values a config holds, each value as
``roam-mav config show`` writes it (:func:`roam_mav.configcmd._toml`)."""

from __future__ import annotations

import re

from ..configcmd import _toml

BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if BARE.match(k) else f'"{k}"'


def dumps(table: dict, prefix: str = "", comments: dict | None = None) -> str:
    """``table`` as TOML: its plain values first, then each sub-table as ``[a.b]``."""
    lines = []
    plain = {k: v for k, v in table.items() if not isinstance(v, dict) or _inline(v)}
    subs = {k: v for k, v in table.items() if k not in plain}
    for k, v in plain.items():
        lines.append(f"{_key(k)} = {_toml(v)}")
    for k, v in subs.items():
        name = f"{prefix}.{_key(k)}" if prefix else _key(k)
        lines += ["", f"[{name}]", dumps(v, name)]
    return "\n".join(lines).strip("\n") + "\n"


def _inline(v: dict) -> bool:
    """A table of one distribution (``{uniform = [0, 1]}``) stays inline."""
    return len(v) == 1 and not isinstance(next(iter(v.values())), dict) and \
        next(iter(v)) in ("uniform", "loguniform", "int", "choice")
