"""An episode's specification and a campaign's: the schema, validated as the presets are
(:mod:`roam_mav.configio`: unknown keys, wrong types and values out of range are a ConfigError
naming the file and the dotted key), and the expansion of a campaign into its episodes.

A campaign file::

    name = "robustness"
    controllers = ["baseline", "roam"]
    seeds = 20              # seeds seed_start .. seed_start + seeds - 1
    [episode]               # what every episode shares (EpisodeSpec's keys)
    preset = "attitude"
    duration_s = 12.0
    [episode.overrides.mpc] # config keys of the preset, for every episode
    prediction_horizon = 25
    [grid]                  # factors, every combination: an EpisodeSpec key or a config key
    wind_m_s2 = [0.0, 1.0, 2.0]
    "mpc.prediction_horizon" = [20, 30]
    [random]                # factors drawn afresh for each of `samples` episodes
    samples = 10
    seed = 0
    factors.mass_scale = { uniform = [0.8, 1.2] }

Episodes: controllers x grid combinations x random samples x seeds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..configio import ConfigError, field, from_dict, to_dict

CONTROLLERS = ("baseline", "roam")


@dataclass(frozen=True, kw_only=True)
class EpisodeSpec:
    """One closed-loop flight of :func:`roam_mav.campaign.episode.run_episode`: the controller's
    configuration (a preset and overrides) and the world it flies in (the plant, the
    disturbance, the sensors and the link)."""
    controller: str = field("roam", doc="which controller of the preset flies", choices=CONTROLLERS)
    label: str = field("", doc="the name the summaries give this controller ('': controller)")
    preset: str = field("attitude", doc="the controller's preset (a name or a .toml path)")
    overrides: dict = field({}, doc="config keys over the preset (a table, as in a preset file)")
    engine: str = field("sim", doc="the plant: sim, the in-process simulation (roam_mav.sim); "
                        "sitl, the SITL's vehicle in process (roam_mav.harness.closedloop.fly: attitude "
                        "presets, whole-period delays, no mismatch or noise keys); service, "
                        "end to end: roam-sitl and roam-mav run as processes over loopback UDP "
                        "(roam_mav.harness.demo.fly; the SITL's world, no delay keys: its figures "
                        "are NPE average and terminal after engagement, from the tlog)",
                        choices=("sim", "sitl", "service"))
    duration_s: float = field(12.0, doc="simulated time", positive=True)
    start: str = field("preset", doc="the initial state: the preset's (sim.initial_state: at rest "
                       "at the origin, off the paper's path); on_path, the reference's own at "
                       "t = 0 (the NPE then measures tracking, not the approach)",
                       choices=("preset", "on_path"))
    path: str = field("preset", doc="reference path: the preset's, or paper, hover, figure8",
                      choices=("preset", "paper", "hover", "figure8"))
    disturbance: str = field("preset", doc="disturbance: the preset's [disturbance]; none; "
                             "sinusoid or noise, that part of the preset's alone",
                             choices=("preset", "none", "sinusoid", "noise"))
    disturbance_scale: float = field(1.0, doc="scales the disturbance's amplitudes and noise",
                                     min=0.0)
    wind_m_s2: float = field(0.0, doc="steady wind, as the horizontal acceleration it gives",
                             min=0.0)
    wind_dir_deg: float = field(0.0, doc="where the wind pushes to (ENU, from East, CCW)")
    gust_m_s2: float = field(0.0, doc="a horizontal step gust (acceleration) along wind_dir_deg",
                             min=0.0)
    gust_start_s: float = field(4.0, doc="gust start", min=0.0)
    gust_duration_s: float = field(1.0, doc="gust duration", min=0.0)
    mass_scale: float = field(1.0, doc="plant's mass / the controller's model's", positive=True)
    thrust_scale: float = field(1.0, doc="thrust the plant's rotors give per newton asked",
                                positive=True)
    attitude_tau_scale: float = field(1.0, doc="plant's attitude (rate) loop response time / the "
                                      "model's (attitude-input presets)", positive=True)
    noise_pos_m: float = field(0.0, doc="sensor noise std on the measured position", min=0.0)
    noise_vel_m_s: float = field(0.0, doc="sensor noise std on the measured velocity", min=0.0)
    noise_att_rad: float = field(0.0, doc="sensor noise std on the measured attitude", min=0.0)
    noise_rate_rad_s: float = field(0.0, doc="sensor noise std on the measured body rates", min=0.0)
    delay_steps: float = field(0.0, doc="link delay, control periods (fractions switch mid-period)",
                               min=0.0, max=50.0)
    state_loss: float = field(0.0, doc="probability a state is lost on the link", min=0.0, max=0.95)
    input_loss: float = field(0.0, doc="probability an input is lost on the link", min=0.0,
                              max=0.95)
    compensate: bool = field(True, doc="the controller is told the link delay")

    @property
    def name(self) -> str:
        return self.label or self.controller

    def as_dict(self) -> dict:
        return to_dict(self)


SPEC_KEYS = tuple(f.name for f in dataclasses.fields(EpisodeSpec))


def spec_from_dict(data: dict, key: str = "episode", file: str | None = None) -> EpisodeSpec:
    """An EpisodeSpec from a table; errors name ``key``'s sub-key (and ``file``)."""
    if not isinstance(data, dict):
        raise ConfigError(key, f"expected a table, got {type(data).__name__}", file)
    data = dict(data)
    ov = data.pop("overrides", {})
    if not isinstance(ov, dict):
        raise ConfigError(f"{key}.overrides", f"expected a table, got {type(ov).__name__}", file)
    spec = dataclasses.replace(from_dict(EpisodeSpec, data, prefix=key, file=file), overrides=ov)
    check_spec(spec, key, file)
    return spec


def check_spec(spec: EpisodeSpec, key: str = "episode", file: str | None = None) -> None:
    """What the schema alone cannot say: the preset and its overrides load, and the keys that
    need an attitude-input preset or the simulation have one."""
    from .episode import controller_config

    try:
        cfg = controller_config(spec)
    except ConfigError as e:
        sub = "preset" if e.key in ("preset", "<file>", "<syntax>") else f"overrides.{e.key}"
        raise ConfigError(f"{key}.{sub}", f"{e.message}" + (f" ({e.file})" if e.file else ""),
                          file) from None
    if spec.attitude_tau_scale != 1.0 and cfg.mpc.input_model != "attitude":
        raise ConfigError(f"{key}.attitude_tau_scale", "needs an attitude-input preset "
                          f"(mpc.input_model = \"attitude\"); {spec.preset!r} has "
                          f"{cfg.mpc.input_model!r}", file)
    if spec.engine in ("sitl", "service"):
        if cfg.mpc.input_model != "attitude":
            raise ConfigError(f"{key}.engine", f"{spec.engine} flies attitude setpoints: "
                              f"{spec.preset!r} has mpc.input_model = {cfg.mpc.input_model!r}", file)
        for k in ("mass_scale", "thrust_scale", "attitude_tau_scale"):
            if getattr(spec, k) != 1.0:
                raise ConfigError(f"{key}.{k}", f"engine {spec.engine} takes its vehicle from the "
                                  "SITL's config; mismatch keys are for engine sim", file)
        default = EpisodeSpec()
        world = ("noise_pos_m", "noise_vel_m_s", "noise_att_rad", "noise_rate_rad_s", "state_loss",
                 "input_loss", "disturbance", "disturbance_scale", "wind_m_s2", "gust_m_s2", "start")
        for k in world + (("delay_steps", "compensate") if spec.engine == "service" else ()):
            if getattr(spec, k) != getattr(default, k):
                raise ConfigError(f"{key}.{k}", f"is for engine sim (engine {spec.engine} flies "
                                  "the SITL's own wind, sensors, link and start)", file)
        if spec.delay_steps != int(spec.delay_steps):
            raise ConfigError(f"{key}.delay_steps", "engine sitl takes whole periods", file)


def with_factor(spec_table: dict, name: str, value: Any) -> dict:
    """``spec_table`` with factor ``name`` set: an EpisodeSpec key, or a dotted config key
    (``mpc.prediction_horizon``), which goes into the overrides."""
    out = dict(spec_table)
    if "." in name or "[" in name:
        out["overrides"] = set_key(out.get("overrides", {}), name, value)
    else:
        out[name] = value
    return out


def set_key(table: dict, dotted: str, value: Any) -> dict:
    """A copy of ``table`` with ``dotted`` (``a.b.c``, or ``a.b.c[i]`` for one entry of a
    vector, whose other entries come from ``table`` or are filled in later) set to ``value``."""
    head, _, rest = dotted.partition(".")
    out = dict(table)
    if rest:
        sub = out.get(head, {})
        out[head] = set_key(sub if isinstance(sub, dict) else {}, rest, value)
        return out
    if "[" in head:
        name, idx = head[:-1].split("[")
        vec = dict(out.get(name + "[]", {}))
        for i in idx.split(","):
            vec[int(i)] = value
        out[name + "[]"] = vec  # resolved against the preset by resolve_vectors
        return out
    out[head] = value
    return out


def factor_key_ok(name: str) -> bool:
    return name in SPEC_KEYS and name != "overrides" or "." in name


def level_str(v: Any) -> str:
    """A factor level as the tables and the Parquet columns show it."""
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list | tuple | dict):
        return json.dumps(v, sort_keys=True)
    return str(v)


@dataclass(frozen=True, kw_only=True)
class RandomConfig:
    samples: int = field(1, doc="episodes drawn (each with every factor drawn)", min=1)
    seed: int = field(0, doc="seed of the draws", min=0)


@dataclass(frozen=True)
class Episode:
    index: int
    spec: EpisodeSpec
    seed: int
    factors: dict  # factor name -> level, the grid's and the random draws'

    @property
    def id(self) -> str:
        return episode_id(self.spec, self.seed)


def episode_id(spec: EpisodeSpec, seed: int) -> str:
    blob = json.dumps({"spec": spec.as_dict(), "seed": int(seed)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class Campaign:
    name: str
    controllers: list[str]
    seeds: list[int]
    base: dict                 # the [episode] table
    grid: dict[str, list]      # factor -> levels
    random: dict[str, dict]    # factor -> distribution
    random_cfg: RandomConfig
    source: str = ""
    raw: dict = dataclasses.field(default_factory=dict)

    @property
    def factors(self) -> list[str]:
        return [*self.grid, *self.random]

    def episodes(self) -> list[Episode]:
        draws = self._draws()
        out = []
        combos = list(itertools.product(*self.grid.values())) if self.grid else [()]
        for ctrl in self.controllers:
            label, _, which = ctrl.rpartition(":") if ":" in ctrl else ("", "", ctrl)
            for combo in combos:
                for draw in draws:
                    table = dict(self.base)
                    table["controller"] = which
                    if label:
                        table["label"] = label
                    levels = dict(zip(self.grid, combo, strict=True)) | draw
                    for k, v in levels.items():
                        table = with_factor(table, k, v)
                    spec = spec_from_table(table, self.source)
                    for seed in self.seeds:
                        out.append(Episode(len(out), spec, seed, levels))
        return out

    def _draws(self) -> list[dict]:
        if not self.random:
            return [{}]
        rng = np.random.default_rng(self.random_cfg.seed)
        draws = []
        for _ in range(self.random_cfg.samples):
            d = {}
            for name, dist in self.random.items():
                d[name] = draw(rng, dist)
            draws.append(d)
        return draws

    def digest(self) -> str:
        """What makes two runs the same campaign (for --resume)."""
        return hashlib.sha256(json.dumps([e.id for e in self.episodes()]).encode()).hexdigest()[:16]


def draw(rng: np.random.Generator, dist: dict):
    (kind, arg), = dist.items()
    if kind == "uniform":
        return float(rng.uniform(arg[0], arg[1]))
    if kind == "loguniform":
        return float(math.exp(rng.uniform(math.log(arg[0]), math.log(arg[1]))))
    if kind == "int":
        return int(rng.integers(arg[0], arg[1] + 1))
    return arg[int(rng.integers(len(arg)))]  # choice


def spec_from_table(table: dict, file: str | None = None, key: str = "episode") -> EpisodeSpec:
    from .episode import resolve_vectors

    t = dict(table)
    t["overrides"] = resolve_vectors(t.get("preset", "attitude"), t.get("overrides", {}))
    return spec_from_dict(t, key, file)


CAMPAIGN_KEYS = ("name", "controllers", "seeds", "seed_start", "episode", "grid", "random")
DISTRIBUTIONS = ("uniform", "loguniform", "int", "choice")


def campaign_from_dict(raw: dict, file: str | None = None) -> Campaign:
    """A Campaign from its TOML table; every error names the key."""
    for k in raw:
        if k not in CAMPAIGN_KEYS:
            raise ConfigError(k, f"unknown key (known: {', '.join(sorted(CAMPAIGN_KEYS))})", file)
    name = raw.get("name", "")
    if not isinstance(name, str):
        raise ConfigError("name", f"expected a string, got {name!r}", file)
    ctrls = raw.get("controllers", list(CONTROLLERS))
    if not isinstance(ctrls, list) or not ctrls:
        raise ConfigError("controllers", "expected a non-empty list of controllers", file)
    for i, c in enumerate(ctrls):
        which = c.rpartition(":")[2] if isinstance(c, str) else None
        if which not in CONTROLLERS:
            raise ConfigError(f"controllers[{i}]", f"expected baseline or roam (or LABEL:baseline, "
                              f"LABEL:roam), got {c!r}", file)
    seeds = raw.get("seeds", 10)
    start = raw.get("seed_start", 0)
    for k, v in (("seeds", seeds), ("seed_start", start)):
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if k == "seeds" else 0):
            raise ConfigError(k, f"expected an integer >= {1 if k == 'seeds' else 0}, got {v!r}", file)
    base = raw.get("episode", {})
    if not isinstance(base, dict):
        raise ConfigError("episode", "expected a table", file)
    if "controller" in base or "label" in base:
        raise ConfigError("episode.controller" if "controller" in base else "episode.label",
                          "the controllers are the campaign's `controllers` list", file)
    spec_from_table({**base, "controller": "roam"}, file)  # the shared part alone is valid
    grid = raw.get("grid", {})
    if not isinstance(grid, dict):
        raise ConfigError("grid", "expected a table of factor = [levels]", file)
    for k, levels in grid.items():
        _check_factor_name(f"grid.{k}", k, file)
        if not isinstance(levels, list) or not levels:
            raise ConfigError(f"grid.{k}", "expected a non-empty list of levels", file)
        for i, v in enumerate(levels):
            _check_level(base, k, v, f"grid.{k}[{i}]", file)
    rnd = dict(raw.get("random", {}))
    if not isinstance(rnd, dict):
        raise ConfigError("random", "expected a table", file)
    factors = rnd.pop("factors", {})
    if not isinstance(factors, dict):
        raise ConfigError("random.factors", "expected a table of factor = {uniform = [lo, hi]}", file)
    rcfg = from_dict(RandomConfig, rnd, prefix="random", file=file)
    for k, dist in factors.items():
        key = f"random.factors.{k}"
        _check_factor_name(key, k, file)
        if k in grid:
            raise ConfigError(key, "is a grid factor too", file)
        if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
            raise ConfigError(key, f"expected one of {{{' | '.join(DISTRIBUTIONS)} = [...]}}", file)
        (kind, arg), = dist.items()
        if not isinstance(arg, list) or not arg:
            raise ConfigError(f"{key}.{kind}", "expected a list", file)
        if kind != "choice":
            if len(arg) != 2 or not all(isinstance(a, int | float) and not isinstance(a, bool)
                                        for a in arg) or not arg[0] <= arg[1]:
                raise ConfigError(f"{key}.{kind}", f"expected [low, high] with low <= high, got {arg!r}",
                                  file)
            if kind == "loguniform" and arg[0] <= 0:
                raise ConfigError(f"{key}.{kind}", "loguniform needs low > 0", file)
        for i, v in enumerate(arg if kind == "choice" else arg[:2]):
            _check_level(base, k, int(v) if kind == "int" else v, f"{key}.{kind}[{i}]", file)
    return Campaign(name, list(ctrls), list(range(start, start + seeds)), base, dict(grid), factors,
                    rcfg, file or "", raw)


def _check_factor_name(key: str, name: str, file: str | None) -> None:
    if not factor_key_ok(name):
        known = ", ".join(k for k in SPEC_KEYS if k not in ("overrides", "controller", "label"))
        raise ConfigError(key, f"unknown factor (an episode key: {known}; or a dotted config key "
                          "such as \"mpc.prediction_horizon\")", file)
    if name in ("controller", "label"):
        raise ConfigError(key, "the controllers are the campaign's `controllers` list", file)


def _check_level(base: dict, name: str, value: Any, key: str, file: str | None) -> None:
    try:
        spec_from_table(with_factor({**base, "controller": "roam"}, name, value))
    except ConfigError as e:  # the level's own key, or what it made invalid
        raise ConfigError(key, e.message if e.key == f"episode.{name}" else f"{e.key}: {e.message}",
                          file) from None


def load_campaign(path) -> Campaign:
    from pathlib import Path

    from ..configio import read_toml

    p = Path(path)
    return campaign_from_dict(read_toml(p), str(p))
