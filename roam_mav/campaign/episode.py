"""One episode: ``run_episode(spec, seed) -> metrics``, a pure function of its arguments.

The controller's configuration is the spec's preset with its overrides, path and disturbance
(:func:`controller_config`); the plant's is the same with the airframe mismatch applied
(:func:`plant_config`: mass, attitude-loop response time; the thrust scale and the sensor noise
go to :func:`roam_mav.sim.simulate` itself, which flies the controller's model unless given the
plant apart). The metrics are :meth:`roam_mav.sim.SimResult.metrics`, flattened into one row;
the timing figures (solve and step times, wall time) are measured, so they are kept apart
(``TIMING``): everything else is bit-identical for the same spec and seed, in this process or
a Ray worker (the episode runs on one BLAS thread wherever it runs).
"""

from __future__ import annotations

import dataclasses
import math
import time
import traceback

import numpy as np

from ..config import RoamConfig, load_config
from ..configio import ConfigError, config_path, load_raw, merge
from .spec import EpisodeSpec

# the row's deterministic metrics (None where an episode diverged or failed)
METRICS = ("npe_avg_m", "npe_terminal_m", "npe_max_m", "rmse_x_m", "rmse_y_m", "rmse_z_m",
           "time_to_converge_s", "saturation_s", "qp_iterations_median", "qp_iterations_p99",
           "mpc_inexact", "mpc_fallbacks")
TIMING = ("solve_us_median", "solve_us_p99", "step_us_p99", "wall_s")


def resolve_vectors(preset: str, overrides: dict, _prefix: str = "", _raw: dict | None = None) -> dict:
    """``overrides`` with each ``name[]`` entry (from a factor ``mpc.q_diag[0,1,2]``: index ->
    value) turned into the whole vector: the preset's (or the overrides') with those entries
    set."""
    if _raw is None:
        try:
            _raw = load_raw(config_path(preset))
        except ConfigError:
            return overrides  # the spec's check names the missing preset
    out = {}
    for k, v in overrides.items():
        if isinstance(v, dict) and not k.endswith("[]"):
            sub = _raw.get(k, {}) if isinstance(_raw, dict) else {}
            out[k] = resolve_vectors(preset, v, f"{_prefix}{k}.", sub if isinstance(sub, dict) else {})
    for k, v in overrides.items():
        if k.endswith("[]"):
            name = k[:-2]
            vec = out.get(name, overrides.get(name, _raw.get(name) if isinstance(_raw, dict) else None))
            if vec is None:  # a key the preset leaves to the schema's default
                vec = _default_vector(preset, _prefix + name)
            if not isinstance(vec, list | tuple):
                raise ConfigError(_prefix + name, f"is not a vector ({vec!r}): no [i] factors", None)
            vec = list(vec)
            for i, x in v.items():
                if not 0 <= int(i) < len(vec):
                    raise ConfigError(f"{_prefix}{name}[{i}]", f"index out of range (length {len(vec)})")
                vec[int(i)] = x
            out[name] = vec
        elif not isinstance(v, dict):
            out.setdefault(k, v)
    return out


def _default_vector(preset: str, dotted: str):
    obj = load_config(preset)
    for part in dotted.split("."):
        obj = getattr(obj, part, None)
    return list(obj) if isinstance(obj, tuple) else None


def world_overrides(spec: EpisodeSpec, cfg_raw: dict) -> dict:
    """The path and disturbance of the spec as config overrides (over the preset's table)."""
    ov: dict = {}
    if spec.path != "preset":
        ov["reference"] = {"kind": spec.path}
    d = dict(cfg_raw.get("disturbance", {}))
    zero = [0.0] * 6
    amp = list(d.get("amplitude", zero))
    noise = list(d.get("noise_std", zero))
    const = list(d.get("constant", zero))
    gust = list(d.get("gust", zero))
    if spec.disturbance in ("none", "noise"):
        amp = zero
    if spec.disturbance in ("none", "sinusoid"):
        noise = zero
    if spec.disturbance == "none":
        const, gust = zero, zero
    s = spec.disturbance_scale
    amp = [a * s for a in amp]
    noise = [a * s for a in noise]
    c, sn = math.cos(math.radians(spec.wind_dir_deg)), math.sin(math.radians(spec.wind_dir_deg))
    const = [const[0] + spec.wind_m_s2 * c, const[1] + spec.wind_m_s2 * sn, *const[2:]]
    dist = {"amplitude": amp, "noise_std": noise, "constant": const}
    if spec.gust_m_s2 > 0:
        gust = [gust[0] + spec.gust_m_s2 * c, gust[1] + spec.gust_m_s2 * sn, *gust[2:]]
        dist |= {"gust": gust, "gust_start_s": spec.gust_start_s,
                 "gust_duration_s": spec.gust_duration_s}
    ov["disturbance"] = dist
    return ov


def controller_config(spec: EpisodeSpec) -> RoamConfig:
    """The controller's configuration: the preset, its overrides, the path, the disturbance
    and the start."""
    path = config_path(spec.preset)
    raw = merge(load_raw(path), spec.overrides)
    cfg = load_config(path, merge(spec.overrides, world_overrides(spec, raw)))
    if spec.start == "on_path":
        from ..paths import full_state_reference, make_path

        x0 = full_state_reference(make_path(cfg.reference), np.zeros(1), cfg.vehicle.gravity_m_s2)[0]
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, initial_state=tuple(
            float(v) for v in x0)))
    return cfg


def plant_config(spec: EpisodeSpec, cfg: RoamConfig) -> RoamConfig:
    """The plant's configuration: the controller's with the airframe mismatch (mass, the
    attitude loop's response time); ``cfg`` itself when there is none."""
    if spec.mass_scale == 1.0 and spec.attitude_tau_scale == 1.0:
        return cfg
    try:
        vehicle = dataclasses.replace(cfg.vehicle, mass_kg=cfg.vehicle.mass_kg * spec.mass_scale)
    except ConfigError as e:
        raise ConfigError("mass_scale", f"{spec.mass_scale:g}: the plant's {e.key}: {e.message}") from None
    loop = cfg.mpc.attitude_loop
    loop = dataclasses.replace(loop, rate_tau_s=tuple(t * spec.attitude_tau_scale for t in loop.rate_tau_s))
    mpc = dataclasses.replace(cfg.mpc, attitude_loop=loop)
    return dataclasses.replace(cfg, vehicle=vehicle, mpc=mpc)


def sensor_noise(spec: EpisodeSpec):
    """The 12 standard deviations of the measured state (None: exact)."""
    s = (spec.noise_pos_m,) * 3 + (spec.noise_vel_m_s,) * 3 + (spec.noise_rate_rad_s,) * 3 + \
        (spec.noise_att_rad,) * 3
    return None if not any(s) else list(s)


def _flatten(m: dict) -> dict:
    st = m.get("mpc", {})
    return {
        "npe_avg_m": m["npe_avg_m"], "npe_terminal_m": m["npe_terminal_m"], "npe_max_m": m["npe_max_m"],
        "rmse_x_m": m["rmse_m"]["x"], "rmse_y_m": m["rmse_m"]["y"], "rmse_z_m": m["rmse_m"]["z"],
        "time_to_converge_s": m["time_to_converge_s"], "saturation_s": m["saturation_s"],
        "qp_iterations_median": m["qp_iterations_median"], "qp_iterations_p99": m["qp_iterations_p99"],
        "mpc_inexact": int(st.get("inexact", 0)),
        "mpc_fallbacks": int(st.get("fallback_shift", 0) + st.get("fallback_unconstrained", 0)),
        "solve_us_median": m["solve_us"]["median"], "solve_us_p99": m["solve_us"]["p99"],
        "step_us_p99": m["step_us"]["p99"], "wall_s": m["wall_s"],
    }


def _run_sim(spec: EpisodeSpec, seed: int) -> dict:
    from ..sim import SimLink, simulate

    cfg = controller_config(spec)
    plant = plant_config(spec, cfg)
    link = None
    if spec.delay_steps or spec.state_loss or spec.input_loss:
        link = SimLink(delay_steps=spec.delay_steps, state_loss=spec.state_loss,
                       input_loss=spec.input_loss, seed=seed, compensate=spec.compensate)
    r = simulate(cfg, spec.controller, duration_s=spec.duration_s, seed=seed, link=link,
                 plant=plant, thrust_scale=spec.thrust_scale, sensor_noise=sensor_noise(spec))
    return _flatten(r.metrics(cfg))


def _run_sitl(spec: EpisodeSpec, seed: int) -> dict:
    from roam_mav.harness.closedloop import fly

    from ..metrics import PathDistance
    from ..paths import make_path

    cfg = controller_config(spec)
    t0 = time.perf_counter()
    f = fly(cfg, spec.controller, None, spec.duration_s, 0, int(spec.delay_steps),
            None if spec.compensate else 0, seed)
    verts = make_path(cfg.reference).sample(spec.duration_s + 5.0, cfg.metrics.path_resolution_s)
    npe = PathDistance(verts)(f.x[:, :3])
    out = dict.fromkeys(METRICS + TIMING)
    out |= {"npe_avg_m": f.npe_avg_m, "npe_terminal_m": float(npe[-1]), "npe_max_m": float(np.max(npe)),
            "wall_s": time.perf_counter() - t0}
    return out


def _run_service(spec: EpisodeSpec, seed: int) -> dict:
    """End to end: ``roam-sitl --lockstep`` and ``roam-mav run`` as two processes over loopback
    UDP (``roam_mav.harness.demo.fly``: take off, auto-engage, fly ``duration_s``, stop); the
    service flies the spec's controller preset (written with its overrides as a preset file
    under a temporary directory, beside the service config that names it); the figures are the
    analyzer's, from the service's tlog."""
    import tempfile
    from pathlib import Path

    from ..harness.demo import fly
    from .tomlout import dumps

    with tempfile.TemporaryDirectory(prefix="roam-episode-") as tmp:
        d = Path(tmp)
        ov = dict(spec.overrides)
        if spec.path != "preset":
            ov = merge(ov, {"reference": {"kind": spec.path}})
        (d / "controller.toml").write_text(dumps({"base": str(config_path(spec.preset).resolve()), **ov}))
        (d / "service.toml").write_text(dumps({"base": "service_demo",
                                               "controller_preset": str(d / "controller.toml")}))
        f = fly(spec.controller, spec.duration_s, d / "run", seed, service_config=str(d / "service.toml"),
                quiet=True)
    out = dict.fromkeys(METRICS + TIMING)
    out |= {"npe_avg_m": f["npe_avg_m"], "npe_terminal_m": f["npe_terminal_m"], "wall_s": f["wall_s"]}
    return out


ENGINES = {"sim": _run_sim, "sitl": _run_sitl, "service": _run_service}


def run_episode(spec: EpisodeSpec, seed: int) -> dict:
    """The metrics of one episode (``METRICS`` + ``TIMING``, ``status``, ``error``): ``ok``;
    ``diverged`` (the simulation raised SimulationDiverged: the metrics are None); ``failed``
    (any other exception, its traceback in ``error``). Never raises for the episode's own
    failures: a campaign records them and goes on."""
    from threadpoolctl import threadpool_limits

    from ..sim import SimulationDiverged

    t0 = time.perf_counter()
    row = dict.fromkeys(METRICS + TIMING)
    try:
        # one BLAS / OpenMP thread, as in a Ray worker (OMP_NUM_THREADS=1): a multi-threaded
        # BLAS sums in another order (the paper preset's ROAM differed in the 15th digit) and
        # is slower on these small matrices (3.8 against 4.6 episodes/s)
        with threadpool_limits(limits=1):
            row |= ENGINES[spec.engine](spec, seed)
        row["status"], row["error"] = "ok", ""
    except SimulationDiverged as e:
        row["status"], row["error"] = "diverged", str(e)
    except Exception as e:  # noqa: BLE001  (recorded: one failure does not stop a campaign)
        row["status"] = "failed"
        row["error"] = f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"
    row["worker_s"] = time.perf_counter() - t0
    return row
