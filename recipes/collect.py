"""Recipe ``collect``: the ORM's trajectory dataset, collected, stored and curated.

    probe run collect --config collect_cpu

Runs ``workers`` worker processes (``backend: processes``) or Ray tasks (``backend: ray``; a
local cluster unless ``ray_address``), each stepping ``env.num_envs`` corridor scenes with the
configured navigation controllers, and writes the trajectories to ``output_dir`` as memmap shards
with a ``manifest.json`` (:mod:`probe.data.storage`). Killed at any point, the same command
resumes where it stopped. Then it balances contact modes (``curation.targets``), writes
``curation.json`` and prints the histograms before and after. Read the result with
``probe.data.TrajectoryDataset(output_dir, selection="curated")``.

Config keys (see :class:`probe.data.collect.CollectionSpec`):
    env                 probe.envs.factory.EnvConfig; env.difficulty lists the difficulties sampled,
                        env.time_limit is T_max, env.num_envs the scenes per worker
    difficulty_weights  {difficulty: weight} over env.difficulty ({} = equal)
    policies            [{id, controller, checkpoint, weight, params}]: controller is a registered
                        name ("scripted") or "package.module:factory" (probe.data.controllers)
    n_trajectories      trajectories stored before curation (blow-ups are dropped and re-drawn)
    record_every        control steps per recorded frame (2: 25 Hz)
    shard_size          trajectories per shard (what a killed worker can lose)
    workers, backend, ray_address
    curation            {enabled, targets: {mode: weight}}, modes in probe.data.curation
    progress            tqdm progress bar
    max_blowup_fraction a worker fails when more than this share of its quota blows up
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

from probe.data.collect import CollectionSpec, collect


@dataclass
class Config(CollectionSpec):
    """The ``collect`` recipe's config: exactly :class:`~probe.data.collect.CollectionSpec`."""


def main(cfg: Config) -> None:
    summary = collect(cfg)
    totals = summary["manifest"]["totals"]
    print(summary["report_text"])
    elapsed = summary["elapsed_s"]
    rate = summary["collected"] / elapsed * 3600 if elapsed > 0 else 0.0
    print(f"dataset {cfg.output_dir}: {totals['trajectories']} trajectories in {totals['shards']} shards, "
          f"{totals['frames']} frames, {totals['bytes'] / 2**20:.1f} MiB; "
          f"{totals['dropped_blowups']} blow-ups dropped; "
          f"collected {summary['collected']} this run (resumed from {summary['resumed_from']}) "
          f"in {elapsed:.1f} s ({rate:.0f} trajectories/h); curated: {summary['report']['n_after']}")
    with open(os.path.join(cfg.output_dir, "collect_summary.json"), "w") as f:
        json.dump({k: summary[k] for k in ("elapsed_s", "resumed_from", "collected", "workers")} |
                  {"totals": totals, "curated": summary["report"]["n_after"]}, f, indent=1)
