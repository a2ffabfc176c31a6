"""Typed, validated configuration from TOML.

Every section is a frozen dataclass. Fields carry their unit and meaning in
``metadata["doc"]``. Loading rejects unknown keys, wrong types, wrong vector lengths and
out-of-range values with a :class:`ConfigError` that names the file and the dotted key.
This module is generic; the schema itself lives in :mod:`roam_mav.config`.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import os
import stat
import tomllib
import types
import typing
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""

    def __init__(self, key: str, message: str, file: str | None = None):
        self.key = key
        self.file = file
        self.message = message
        where = f"{file}: " if file else ""
        super().__init__(f"{where}{key}: {message}")


def field(default: Any = dataclasses.MISSING, doc: str = "", *, length: int | None = None,
          min: float | None = None, max: float | None = None, positive: bool = False,
          choices: tuple[str, ...] | None = None) -> Any:
    """A dataclass field with documentation and validation metadata."""
    meta = {"doc": doc, "length": length, "min": min, "max": max, "positive": positive,
            "choices": choices}
    if isinstance(default, list | dict):
        d = default
        return dataclasses.field(default_factory=lambda: type(d)(d), metadata=meta)
    if dataclasses.is_dataclass(default) and isinstance(default, type):
        return dataclasses.field(default_factory=default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _check_number(value: Any, key: str, meta: dict, file: str | None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, f"expected a number, got {type(value).__name__} {value!r}", file)
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(key, f"must be finite, got {value!r}", file)
    if meta.get("positive") and not v > 0:
        raise ConfigError(key, f"must be > 0, got {value!r}", file)
    if meta.get("min") is not None and v < meta["min"]:
        raise ConfigError(key, f"must be >= {meta['min']}, got {value!r}", file)
    if meta.get("max") is not None and v > meta["max"]:
        raise ConfigError(key, f"must be <= {meta['max']}, got {value!r}", file)
    return v


def _convert(tp: Any, value: Any, key: str, meta: dict, file: str | None) -> Any:
    origin = typing.get_origin(tp)
    if _is_dataclass_type(tp):
        if not isinstance(value, dict):
            raise ConfigError(key, f"expected a table, got {type(value).__name__}", file)
        return from_dict(tp, value, prefix=key, file=file)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, key, meta, file)
    if tp is float:
        return _check_number(value, key, meta, file)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an integer, got {type(value).__name__} {value!r}", file)
        _check_number(value, key, meta, file)
        return int(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected true or false, got {value!r}", file)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {type(value).__name__} {value!r}", file)
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(key, f"must be one of {', '.join(meta['choices'])}; got {value!r}", file)
        return value
    if origin is tuple:
        (inner, *_rest) = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(key, f"expected a list, got {type(value).__name__} {value!r}", file)
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise ConfigError(key, f"expected {n} values, got {len(value)}", file)
        return tuple(_convert(inner, v, f"{key}[{i}]", meta, file) for i, v in enumerate(value))
    raise TypeError(f"unsupported config type {tp!r} at {key}")


def from_dict(cls: type, data: dict, prefix: str = "", file: str | None = None) -> Any:
    """Build dataclass ``cls`` from ``data``; unknown keys and bad values raise ConfigError."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    removed = getattr(cls, "REMOVED", {})
    for k in data:
        if k in removed:
            raise ConfigError(f"{prefix}.{k}" if prefix else k, f"removed: {removed[k]}", file)
        if k not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{prefix}.{k}" if prefix else k, f"unknown key (known: {known})", file)
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], key, dict(f.metadata), file)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(key, "required key is missing", file)
    try:
        obj = cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{prefix}.{e.key}" if prefix else e.key, e.message, file) from None
    return obj


def to_dict(obj: Any) -> Any:
    """Plain-data view of a config object (for hashing, JSON and checkpoints)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


def merge(base: dict, override: dict) -> dict:
    """Deep-merge two TOML tables (override wins)."""
    out = dict(base)
    for k, v in override.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def current_user() -> str:
    """The name of the effective user (for "cannot read" messages)."""
    try:
        import pwd

        return pwd.getpwuid(os.geteuid()).pw_name
    except (ImportError, KeyError):
        return f"uid {os.geteuid()}"


def read_toml(path: str | Path) -> dict:
    """The TOML table in ``path``; a missing, unreadable or non-regular file (a directory, a
    FIFO: never opened) and bad TOML are a ConfigError naming the file."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ConfigError("<file>", "config file not found", str(p)) from None
    except OSError as e:
        raise ConfigError("<file>", f"cannot read the config file: {e.strerror}", str(p)) from None
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError("<file>", "is a directory, not a config file", str(p))
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError("<file>", "is not a regular file (a FIFO, device or socket): not a "
                          "config file", str(p))
    try:
        with p.open("rb") as fh:
            data = fh.read()
    except PermissionError as e:
        raise ConfigError("<file>", f"cannot read the config file: {e.strerror} (running as user "
                          f"{current_user()})", str(p)) from None
    except OSError as e:
        raise ConfigError("<file>", f"cannot read the config file: {e.strerror}", str(p)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError("<syntax>", f"not valid TOML: not UTF-8 text (byte 0x{data[e.start]:02x} "
                          f"at offset {e.start})", str(p)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("<syntax>", f"not valid TOML: {e}", str(p)) from None


PRESETS_PACKAGE = "roam_mav"
PRESETS_DIR = "presets"


def presets_dir() -> Path:
    """The package's presets (``roam_mav/presets/*.toml``, package data): the same directory
    from a checkout (where ``configs/`` links to it) and from an installed wheel."""
    d = importlib.resources.files(PRESETS_PACKAGE) / PRESETS_DIR
    if not isinstance(d, Path):  # a zipped install: read_toml and relative paths need files
        raise ConfigError("preset", f"the package's presets ({d}) are not files on disk (a zipped "
                          "install?); install roam-mav unpacked, with pip")
    return d


def config_dirs() -> list[Path]:
    """Where presets are looked up, in order: $ROAM_MAV_CONFIG_DIR, the package's presets,
    then /etc/roam-mav."""
    dirs = []
    if os.environ.get("ROAM_MAV_CONFIG_DIR"):
        dirs.append(Path(os.environ["ROAM_MAV_CONFIG_DIR"]))
    dirs.append(presets_dir())
    dirs.append(Path("/etc/roam-mav"))
    return dirs


def preset_names() -> list[str]:
    """The names of the presets found in :func:`config_dirs` (first occurrence wins)."""
    names: list[str] = []
    for d in config_dirs():
        if d.is_dir():
            names += [p.stem for p in sorted(d.glob("*.toml")) if p.stem not in names]
    return names


def preset_path(name: str, key: str = "preset", file: str | None = None) -> Path:
    """The file of preset ``name``; ``key`` (and ``file``, the file that names it) go into the
    error when there is none."""
    for d in config_dirs():
        p = d / f"{name}.toml"
        if p.is_file():
            return p
    known = ", ".join(preset_names()) or "none"
    raise ConfigError(key, f"no preset {name!r} (presets: {known}; looked in "
                      f"{', '.join(str(d) for d in config_dirs())})", file)


def config_path(path_or_preset: str | os.PathLike) -> Path:
    """A path for anything that looks like one (ends in .toml or has a separator), else a preset."""
    s = str(path_or_preset)
    return Path(s) if (s.endswith(".toml") or os.sep in s) else preset_path(s)


def load_chain(path: Path, depth: int = 0) -> tuple[dict, dict[str, str], list[Path]]:
    """Read a TOML file, following ``base = "preset"`` or ``base = "other.toml"`` (relative to
    the file) and overriding the base's keys with the file's own. Returns the merged table,
    the file that set each value (dotted key -> path; a table's key maps each of its values)
    and the chain of files read, the named file first."""
    raw = read_toml(path)
    base = raw.pop("base", None)
    own = _sources(raw, str(path))
    if base is None:
        return raw, own, [path]
    if depth > 4:
        raise ConfigError("base", "base chain too deep (more than 5 files, or a loop)", str(path))
    if not isinstance(base, str) or not base:
        raise ConfigError("base", f"expected a preset name or a .toml path, got {base!r}", str(path))
    bp = (path.parent / base) if base.endswith(".toml") else preset_path(base, "base", str(path))
    braw, bsrc, chain = load_chain(bp, depth + 1)
    merged = merge(braw, raw)
    # where the file replaces a table by a value, or a value by a table, the base's entries
    # below (or above) it are gone
    bsrc = {k: f for k, f in bsrc.items()
            if not any(k.startswith(o + ".") or o.startswith(k + ".") for o in own)}
    return merged, {**bsrc, **own}, [path, *chain]


def _sources(table: dict, file: str, prefix: str = "") -> dict[str, str]:
    out = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(_sources(v, file, key))
        else:
            out[key] = file
    return out


def load_raw(path: Path, depth: int = 0) -> dict:
    """The merged table of ``path`` and its base chain (see :func:`load_chain`)."""
    return load_chain(path, depth)[0]


def load_typed(cls: type, path: Path, overrides: dict | None = None, defaults: dict | None = None) -> Any:
    """Build ``cls`` from the file at ``path`` (with its base chain) and ``overrides``;
    ``defaults`` fill keys neither gives. ``source`` is set to the file."""
    raw = load_raw(path)
    if overrides:
        raw = merge(raw, overrides)
    for k, v in (defaults or {}).items():
        raw.setdefault(k, v)
    raw["source"] = str(path)
    return from_dict(cls, raw, file=str(path))
