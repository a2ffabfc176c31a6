"""``roam-mav tune TUNE.toml``: an Optuna search over a preset's keys (MPC weights, horizon,
observer gains, bounds), each trial scored by a campaign statistic, trials in parallel on Ray.

    roam-mav tune tune-attitude                        # the shipped study, local Ray
    roam-mav tune my.toml --trials 200 --address auto  # on a cluster

Optuna's ask-and-tell interface with plain Ray tasks: this process holds the study (TPE,
seeded; SQLite storage in ``--out``, so a stopped study goes on where it stopped) and keeps
``parallel`` trials in flight; each trial's episodes are Ray tasks like a sweep's, so a trial of
24 episodes spreads over 24 CPUs, and the scheduling stays Ray's. A trial's objective is the
statistic ``objective`` (``npe_avg_m.p90``: the p90 over its seeds and factor levels) of its
campaign; any diverged or failed episode makes it ``divergence_penalty`` plus the share that
did (a hard penalty, still ordered). At the end the best trial and the base preset fly the
``[holdout]`` seeds, and the best is written as a preset (``base = "..."`` and the keys found)
with both campaigns' figures.

A study file::

    name = "tune-attitude"
    base = "attitude"         # the preset tuned
    controller = "roam"
    trials = 50
    parallel = 4              # trials in flight
    objective = "npe_avg_m.p90"
    [campaign]                # each trial's episodes (a campaign's keys, without controllers)
    seeds = 3
    episode.duration_s = 6.0
    grid.wind_m_s2 = [0.0, 2.0]
    [holdout]                 # the seeds the best and the base are compared on at the end
    seeds = 10
    seed_start = 1000
    [space]                   # config keys (an index list picks vector entries) and ranges
    "mpc.q_diag[0,1]" = { loguniform = [20.0, 2000.0] }
    "mpc.prediction_horizon" = { int = [25, 60] }
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..configio import ConfigError, field, from_dict, read_toml
from ..extras import installed, require
from .episode import METRICS, TIMING
from .spec import DISTRIBUTIONS, campaign_from_dict, factor_key_ok, spec_from_table, with_factor
from .summary import group_stats

OBJECTIVE_STATS = ("median", "p10", "p90", "p99")
OBJECTIVE_METRICS = ("npe_avg_m", "npe_terminal_m", "npe_max_m", "saturation_s")


@dataclass(frozen=True, kw_only=True)
class TuneConfig:
    name: str = field("", doc="study name")
    base: str = field(doc="the preset tuned (the best is written over it)")
    controller: str = field("roam", doc="the controller tuned", choices=("baseline", "roam"))
    trials: int = field(50, doc="trials", min=1)
    parallel: int = field(4, doc="trials in flight at once", min=1)
    seed: int = field(0, doc="the sampler's seed", min=0)
    objective: str = field("npe_avg_m.p90", doc="METRIC.STAT of the trial's campaign, minimized")
    divergence_penalty: float = field(10.0, doc="the objective of a trial where any episode "
                                      "diverged or failed, plus the share that did", positive=True)

    def __post_init__(self):
        m, _, s = self.objective.partition(".")
        if m not in OBJECTIVE_METRICS or s not in OBJECTIVE_STATS:
            raise ConfigError("objective", f"expected METRIC.STAT, METRIC one of "
                              f"{', '.join(OBJECTIVE_METRICS)}, STAT one of {', '.join(OBJECTIVE_STATS)}; "
                              f"got {self.objective!r}")


TUNE_KEYS = ("campaign", "holdout", "space")


@dataclass
class Study:
    cfg: TuneConfig
    campaign: dict        # the [campaign] table, with the controller and base preset set
    holdout: dict         # the [holdout] table: seeds, seed_start
    space: dict           # key -> {kind: args}
    source: str

    def trial_campaign(self, params: dict, label: str = "", preset: str | None = None):
        """The campaign a trial with ``params`` (config keys) is scored on."""
        raw = copy.deepcopy(self.campaign)
        ep = dict(raw.get("episode", {}))
        ep["preset"] = preset or self.cfg.base
        for k, v in params.items():
            ep = with_factor(ep, k, v)
        raw["episode"] = ep
        raw["controllers"] = [f"{label}:{self.cfg.controller}" if label else self.cfg.controller]
        return campaign_from_dict(raw, self.source)

    def holdout_campaign(self, params: dict, label: str, preset: str | None = None):
        c = self.trial_campaign(params, label, preset)
        start = self.holdout.get("seed_start", 1000)
        c.seeds = list(range(start, start + self.holdout.get("seeds", 10)))
        return c


def load_study(path: Path) -> Study:
    raw = read_toml(path)
    file = str(path)
    top = {k: v for k, v in raw.items() if k not in TUNE_KEYS}
    cfg = from_dict(TuneConfig, top, file=file)
    camp = dict(raw.get("campaign", {}))
    if not isinstance(camp, dict):
        raise ConfigError("campaign", "expected a table", file)
    for k in ("controllers", "name"):
        if k in camp:
            raise ConfigError(f"campaign.{k}", "is the study's (controller, name)", file)
    ep = camp.get("episode", {})
    if isinstance(ep, dict) and "preset" in ep:
        raise ConfigError("campaign.episode.preset", "the preset is the study's `base`", file)
    hold = raw.get("holdout", {"seeds": 10, "seed_start": 1000})
    if not isinstance(hold, dict):
        raise ConfigError("holdout", "expected a table", file)
    for k, v in hold.items():
        if k not in ("seeds", "seed_start"):
            raise ConfigError(f"holdout.{k}", "unknown key (known: seed_start, seeds)", file)
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if k == "seeds" else 0):
            raise ConfigError(f"holdout.{k}", f"expected an integer >= {1 if k == 'seeds' else 0}", file)
    space = raw.get("space", {})
    if not isinstance(space, dict) or not space:
        raise ConfigError("space", "expected a table of config key = {uniform | loguniform | int | "
                          "choice = [...]}", file)
    study = Study(cfg, camp, hold, space, file)
    for k, dist in space.items():
        key = f"space.{k}"
        if "." not in k or not factor_key_ok(k):
            raise ConfigError(key, "expected a dotted config key (mpc.prediction_horizon, "
                              "\"mpc.q_diag[0,1]\")", file)
        if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
            raise ConfigError(key, f"expected one of {{{' | '.join(DISTRIBUTIONS)} = [...]}}", file)
        (kind, arg), = dist.items()
        if kind != "choice" and (not isinstance(arg, list) or len(arg) != 2 or not arg[0] < arg[1]):
            raise ConfigError(f"{key}.{kind}", f"expected [low, high] with low < high, got {arg!r}", file)
        if kind == "loguniform" and arg[0] <= 0:
            raise ConfigError(f"{key}.{kind}", "loguniform needs low > 0", file)
        for i, v in enumerate(arg):
            try:
                spec_from_table(with_factor({"preset": cfg.base, "controller": cfg.controller}, k, v))
            except ConfigError as e:
                raise ConfigError(f"{key}.{kind}[{i}]", f"{e.key}: {e.message}", file) from None
    study.trial_campaign({})  # the campaign itself is valid
    return study


def distributions(space: dict) -> dict:
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    out = {}
    for k, dist in space.items():
        (kind, arg), = dist.items()
        if kind == "uniform":
            out[k] = FloatDistribution(float(arg[0]), float(arg[1]))
        elif kind == "loguniform":
            out[k] = FloatDistribution(float(arg[0]), float(arg[1]), log=True)
        elif kind == "int":
            out[k] = IntDistribution(int(arg[0]), int(arg[1]))
        else:
            out[k] = CategoricalDistribution(arg)
    return out


def objective_of(rows: list[dict], cfg: TuneConfig) -> tuple[float, dict]:
    g = group_stats(rows)
    metric, _, stat = cfg.objective.partition(".")
    bad = g["diverged"] + g["failed"]
    if bad:
        return cfg.divergence_penalty + bad / max(1, g["episodes"]), g
    return g[metric][stat], g


def run_episodes_ray(batches: dict, on_batch_done, ray) -> None:
    """Ray tasks for every episode of each batch (trial key -> episodes); ``on_batch_done(key,
    rows)`` as each batch finishes (and may add batches)."""
    from .runner import _task, episode_row

    remote = ray.remote(num_cpus=1, max_retries=1)(_task)
    refs: dict = {}
    rows: dict = {}
    left: dict = {}

    def submit(key, eps):
        rows[key] = []
        left[key] = len(eps)
        for ep in eps:
            refs[remote.remote(ep.spec, ep.seed)] = (key, ep)

    for key, eps in batches.items():
        submit(key, eps)
    while refs:
        ready, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
        for ref in ready:
            key, ep = refs.pop(ref)
            try:
                res = ray.get(ref)
            except Exception as e:  # noqa: BLE001
                res = dict.fromkeys((*METRICS, *TIMING)) | {"status": "failed", "error": str(e),
                                                             "worker_s": None}
            rows[key].append(episode_row(ep, [], res))
            left[key] -= 1
            if left[key] == 0:
                for nk, neps in (on_batch_done(key, rows.pop(key)) or {}).items():
                    submit(nk, neps)


def best_preset_toml(study: Study, params: dict, figures: dict) -> str:
    from .episode import resolve_vectors
    from .spec import set_key
    from .tomlout import dumps

    ov: dict = {}
    for k, v in params.items():
        ov = set_key(ov, k, v)
    ov = resolve_vectors(study.cfg.base, ov)
    head = [f"# Tuned by `roam-mav tune {study.source}` ({study.cfg.controller}, objective "
            f"{study.cfg.objective}; {figures['trials']} trials).",
            f"# On the study's campaign: {figures['objective']:.5f}.",
            "# On the held-out seeds (npe_avg_m median / p90, divergence rate):"]
    for lab, g in figures["holdout"].items():
        n = g["npe_avg_m"]
        head.append(f"#   {lab}: {n['median']:.5f} / {n['p90']:.5f} m, {g['divergence_rate']}")
    return "\n".join(head) + "\n" + dumps({"base": study.cfg.base, **ov})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="roam-mav tune", description=__doc__.splitlines()[0])
    ap.add_argument("study", help="a tune file, or a shipped one's name (tune-attitude)")
    ap.add_argument("--address", help="Ray cluster address (auto; default $RAY_ADDRESS, else local)")
    ap.add_argument("--workers", type=int, help="local Ray CPUs (default: all)")
    ap.add_argument("--trials", type=int, help="trials (default: the file's)")
    ap.add_argument("--parallel", type=int, help="trials in flight (default: the file's)")
    ap.add_argument("--out", help="output directory (default out/tune-NAME)")
    ap.add_argument("--no-plots", action="store_true")
    a = ap.parse_args(argv)
    from .sweep import campaign_path

    path = campaign_path(a.study)
    study = load_study(path)
    require("optuna", "tune", "the search")
    require("ray", "tune", "running the trials' episodes")
    require("threadpoolctl", "tune", "an episode's one BLAS thread")
    import optuna

    from .runner import init_ray

    cfg = study.cfg
    name = cfg.name or path.stem
    out = Path(a.out or f"out/tune-{name}")
    out.mkdir(parents=True, exist_ok=True)
    trials = a.trials or cfg.trials
    parallel = a.parallel or cfg.parallel
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = f"sqlite:///{(out / 'study.db').resolve()}"
    opt = optuna.create_study(study_name=name, storage=storage, load_if_exists=True,
                              direction="minimize",
                              sampler=optuna.samplers.TPESampler(seed=cfg.seed, multivariate=True))
    dists = distributions(study.space)
    done = len([t for t in opt.trials if t.state.is_finished()])
    n_eps = len(study.trial_campaign({}).episodes())
    print(f"roam-mav tune: {name} ({path}), {trials} trials ({done} done) of {n_eps} episodes, "
          f"{parallel} in flight; objective {cfg.objective}; out {out}")
    ray = init_ray(a.address, a.workers)
    from tqdm import tqdm

    bar = tqdm(total=trials, initial=min(done, trials), unit="trial", dynamic_ncols=True)
    asked = [done]
    live: dict = {}
    t0 = time.perf_counter()

    def ask() -> dict:
        batches = {}
        while asked[0] < trials and len(live) < parallel:
            tr = opt.ask(dists)
            asked[0] += 1
            try:
                eps = study.trial_campaign(tr.params).episodes()
            except ConfigError as e:  # a combination the schema refuses (M > P, ...)
                tr.set_user_attr("error", str(e))
                opt.tell(tr, state=optuna.trial.TrialState.FAIL)
                bar.update(1)
                continue
            live[tr.number] = tr
            batches[tr.number] = eps
        return batches

    def done_trial(number, rows):
        tr = live.pop(number)
        value, g = objective_of(rows, cfg)
        tr.set_user_attr("stats", {k: g[k] for k in ("npe_avg_m", "npe_terminal_m", "divergence_rate",
                                                     "diverged", "failed")})
        opt.tell(tr, value)
        bar.update(1)
        bar.set_postfix_str(f"best {opt.best_value:.5f}", refresh=False)
        return ask()

    run_episodes_ray(ask(), done_trial, ray)
    bar.close()
    wall = time.perf_counter() - t0
    complete = [t for t in opt.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not complete:
        print("roam-mav tune: no trial completed", file=sys.stderr)
        return 1
    best = opt.best_trial
    print(f"best trial {best.number}: {cfg.objective} = {best.value:.5f} ({len(complete)} "
          f"complete, wall {wall:.0f} s)")
    for k, v in best.params.items():
        print(f"  {k} = {v:.6g}" if isinstance(v, float) else f"  {k} = {v}")
    # the best and the base preset on the held-out seeds
    hold = {}
    hcamps = {"tuned": study.holdout_campaign(best.params, "tuned"),
              cfg.base: study.holdout_campaign({}, cfg.base)}
    got: dict = {}

    def hold_done(key, rows):
        got[key] = rows

    run_episodes_ray({k: c.episodes() for k, c in hcamps.items()}, hold_done, ray)
    for k, rows in got.items():
        hold[k] = group_stats(rows)
        print(f"held-out seeds ({len(hcamps[k].seeds)} x {len(rows) // len(hcamps[k].seeds)} "
              f"levels), {k}: npe_avg_m median {hold[k]['npe_avg_m']['median']:.5f}, p90 "
              f"{hold[k]['npe_avg_m']['p90']:.5f}, divergence rate {hold[k]['divergence_rate']}")
    figures = {"trials": len(complete), "objective": best.value, "holdout": hold}
    (out / "best.toml").write_text(best_preset_toml(study, best.params, figures))
    history = [{"number": t.number, "state": t.state.name, "value": t.value, "params": t.params,
                "user_attrs": t.user_attrs} for t in opt.trials]
    (out / "history.json").write_text(json.dumps(history, indent=2, default=str))
    (out / "result.json").write_text(json.dumps({"best": {"number": best.number, "value": best.value,
                                                          "params": best.params},
                                                 "holdout": hold, "wall_s": wall}, indent=2))
    print(f"best preset: {out / 'best.toml'}; history: {out / 'history.json'}; study: {storage}")
    if not a.no_plots and installed("matplotlib"):
        print(f"plot: {plot_history(history, out, cfg.objective)}")
    return 0


def plot_history(history: list[dict], out: Path, objective: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    done = [h for h in history if h["state"] == "COMPLETE"]
    x = [h["number"] for h in done]
    y = [h["value"] for h in done]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.scatter(x, y, s=12, label="trial")
    ax.step(x, np.minimum.accumulate(y), where="post", color="tab:red", label="best so far")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel(objective)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    p = Path(out) / "history.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


if __name__ == "__main__":
    sys.exit(main())
