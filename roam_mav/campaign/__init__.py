"""Campaigns: many closed-loop episodes over controllers, factors and seeds, on Ray.

* :mod:`.spec`: an episode's specification and a campaign's, validated (ConfigError naming
  the key), and a campaign's expansion into episodes;
* :mod:`.episode`: ``run_episode(spec, seed) -> metrics``, the one episode function;
* :mod:`.runner`: episodes as Ray tasks (local with no address, a cluster with one),
  streamed into a Parquet table that a killed campaign resumes from;
* :mod:`.summary`: the statistics per controller and factor level, the table, the plots;
* :mod:`.sweep` and :mod:`.tune`: ``roam-mav sweep`` and ``roam-mav tune``.

ray, optuna and pyarrow are the ``campaign`` extra (:mod:`roam_mav.extras`).
"""
