"""Episodes as Ray tasks, their rows streamed into a Parquet table.

Ray does the scheduling: ``ray.init()`` with no address starts a local instance (``workers``
CPUs), ``address="auto"`` (or ``$RAY_ADDRESS``) joins a running cluster; the code path is the
same. Each episode is one task of one CPU; at most twice the cluster's CPUs (or ``workers``)
are in flight, so a campaign of a million episodes does not queue a million tasks.

The table is a directory of Parquet files, ``DIR/episodes/part-NNNNN.parquet``, each written
whole (to a temporary name, then renamed) every ``flush_every`` episodes or ``flush_s``
seconds: a campaign killed at any moment leaves only whole parts, and ``resume`` runs the
episodes none of them holds. ``DIR/episodes.parquet`` is the whole table once it is done.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from ..configio import ConfigError
from .episode import METRICS, TIMING, run_episode
from .spec import Campaign, Episode, level_str

PARTS = "episodes"
TABLE = "episodes.parquet"
MANIFEST = "campaign.json"


def episode_row(ep: Episode, factors: list[str], result: dict) -> dict:
    """One row of the table: the episode, its factors' levels, its spec and its metrics."""
    row = {"episode_id": ep.id, "index": ep.index, "label": ep.spec.name,
           "controller": ep.spec.controller, "seed": ep.seed}
    for f in factors:
        row[f"factor.{f}"] = level_str(ep.factors.get(f))
    row["spec"] = json.dumps(ep.spec.as_dict(), sort_keys=True)
    row |= {k: result.get(k) for k in (*METRICS, *TIMING, "status", "error", "worker_s")}
    return row


def _schema(factors: list[str]):
    import pyarrow as pa

    cols = [("episode_id", pa.string()), ("index", pa.int64()), ("label", pa.string()),
            ("controller", pa.string()), ("seed", pa.int64())]
    cols += [(f"factor.{f}", pa.string()) for f in factors]
    cols += [("spec", pa.string())]
    cols += [(k, pa.int64() if k.startswith("mpc_") else pa.float64()) for k in METRICS]
    cols += [(k, pa.float64()) for k in TIMING]
    cols += [("status", pa.string()), ("error", pa.string()), ("worker_s", pa.float64())]
    return pa.schema(cols)


class Table:
    """The campaign's Parquet parts in ``out``."""

    def __init__(self, out: Path, factors: list[str]):
        self.out = Path(out)
        self.dir = self.out / PARTS
        self.factors = factors
        self.schema = _schema(factors)

    def parts(self) -> list[Path]:
        return sorted(self.dir.glob("part-*.parquet")) if self.dir.is_dir() else []

    def read(self):
        import pyarrow as pa
        import pyarrow.parquet as pq

        parts = self.parts()
        if not parts:
            return self.schema.empty_table()
        return pa.concat_tables([pq.read_table(p, schema=self.schema) for p in parts])

    def done_ids(self) -> set[str]:
        return set(self.read().column("episode_id").to_pylist())

    def write_part(self, rows: list[dict]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not rows:
            return
        self.dir.mkdir(parents=True, exist_ok=True)
        n = len(self.parts())
        while (self.dir / f"part-{n:05d}.parquet").exists():
            n += 1
        final = self.dir / f"part-{n:05d}.parquet"
        tmp = self.dir / f".part-{n:05d}.parquet.tmp"
        pq.write_table(pa.Table.from_pylist(rows, schema=self.schema), tmp)
        os.replace(tmp, final)  # a part is there whole or not at all

    def consolidate(self):
        import pyarrow.parquet as pq

        t = self.read()
        t = t.take(sorted(range(t.num_rows), key=lambda i: t.column("index")[i].as_py()))
        pq.write_table(t, self.out / TABLE)
        return t


def prepare(out: Path, campaign: Campaign, resume: bool) -> Table:
    """The table in ``out``, checked against the campaign: ``resume`` continues the same
    campaign's parts; without it, ``out`` must hold none."""
    out = Path(out)
    table = Table(out, campaign.factors)
    manifest = out / MANIFEST
    digest = campaign.digest()
    if table.parts() or manifest.exists():
        if not resume:
            raise ConfigError("--out", f"{out} already holds a campaign's results: --resume to "
                              "continue it, or another --out")
        old = json.loads(manifest.read_text()).get("digest") if manifest.exists() else None
        if old != digest:
            raise ConfigError("--resume", f"{out} holds another campaign (its episodes differ from "
                              f"{campaign.source or campaign.name}'s): another --out")
    out.mkdir(parents=True, exist_ok=True)
    manifest.write_text(json.dumps({"name": campaign.name, "source": campaign.source,
                                    "digest": digest, "factors": campaign.factors,
                                    "campaign": campaign.raw}, indent=2, default=str))
    return table


def _task(spec, seed):
    return run_episode(spec, seed)


def init_ray(address: str | None, workers: int | None, quiet: bool = True):
    """``ray.init`` local (``workers`` CPUs; all when None) or on the cluster at ``address``
    ("auto": the one this machine is part of; $RAY_ADDRESS when None and set)."""
    import ray

    if ray.is_initialized():
        return ray
    address = address or os.environ.get("RAY_ADDRESS") or None
    kw = {"include_dashboard": False, "log_to_driver": not quiet, "configure_logging": True,
          "logging_level": "ERROR" if quiet else "INFO"}
    if address is None:  # local: the workers inherit this environment (PYTHONPATH, the venv)
        kw["num_cpus"] = workers
    ray.init(address=address, **kw)
    return ray


def run_ray(pending: Iterable[Episode], on_result: Callable[[Episode, dict], None],
            address: str | None = None, workers: int | None = None) -> None:
    """Run ``pending`` as Ray tasks; ``on_result`` gets each episode's row as it finishes."""
    ray = init_ray(address, workers)
    remote = ray.remote(num_cpus=1, max_retries=1)(_task)
    limit = 2 * (workers or max(1, int(ray.cluster_resources().get("CPU", 1))))
    inflight: dict = {}
    it = iter(pending)
    exhausted = False
    while inflight or not exhausted:
        while not exhausted and len(inflight) < limit:
            ep = next(it, None)
            if ep is None:
                exhausted = True
                break
            inflight[remote.remote(ep.spec, ep.seed)] = ep
        if not inflight:
            break
        ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
        for ref in ready:
            ep = inflight.pop(ref)
            try:
                res = ray.get(ref)
            except Exception as e:  # noqa: BLE001  (a worker lost: recorded, the campaign goes on)
                res = dict.fromkeys((*METRICS, *TIMING))
                res |= {"status": "failed", "error": f"ray: {type(e).__name__}: {e}", "worker_s": None}
            on_result(ep, res)


def run_serial(pending: Iterable[Episode], on_result: Callable[[Episode, dict], None]) -> None:
    """The same episodes one after another in this process (no Ray): the reference a Ray run
    is checked against, and a campaign where Ray is not installed."""
    for ep in pending:
        on_result(ep, run_episode(ep.spec, ep.seed))


def run_campaign(campaign: Campaign, out: Path, *, address: str | None = None,
                 workers: int | None = None, resume: bool = False, serial: bool = False,
                 flush_every: int | None = None, flush_s: float = 10.0, progress: bool = True):
    """Run the campaign's episodes not yet in ``out``'s table; return the whole table."""
    table = prepare(out, campaign, resume)
    episodes = campaign.episodes()
    done = table.done_ids() if resume else set()
    # seed by seed (every controller and level of one seed, then the next): episodes of unlike
    # cost mixed from the start, so the progress bar's ETA holds; the table is in index order
    pending = sorted((e for e in episodes if e.id not in done), key=lambda e: (e.seed, e.index))
    flush_every = flush_every or (1 if serial else max(4, 2 * (workers or 2)))
    buf: list[dict] = []
    last = [time.monotonic()]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(episodes), initial=len(episodes) - len(pending), unit="ep",
                   desc=campaign.name or "campaign", smoothing=0.1, dynamic_ncols=True)

    def on_result(ep: Episode, res: dict) -> None:
        buf.append(episode_row(ep, campaign.factors, res))
        if bar is not None:
            bar.update(1)
            if res["status"] != "ok":
                bar.set_postfix_str(f"last {res['status']}: {ep.id}", refresh=False)
        if len(buf) >= flush_every or time.monotonic() - last[0] > flush_s:
            table.write_part(buf)
            buf.clear()
            last[0] = time.monotonic()

    try:
        if serial:
            run_serial(pending, on_result)
        else:
            run_ray(pending, on_result, address, workers)
    finally:
        table.write_part(buf)  # what finished before an interruption is kept
        buf.clear()
        if bar is not None:
            bar.close()
    return table.consolidate()
