"""Recipe ``eval_navigation``: success, interaction and habits of the shipped π_nav policies.

    probe run eval_navigation --config eval_navigation_cpu

For each policy and difficulty, ``episodes`` fresh scenes (seeds disjoint from training) run to the
goal or T_max. ``metrics.json`` maps each policy id to ``{easy, medium, hard}``, each with
``success_rate`` (goal within T_max), ``interaction_rate`` (episodes touching at least one box),
``mean_time_to_goal`` (s, successful episodes), ``fall_rate``, and ``left_pass_share``: the share
of episodes that pass the first static box (the movable one when there is none) on its +y side,
a measure of how the policies' habits differ (paper §IV-C, navigation-policy bias), ``push_share``:
the share of episodes with a movable box that moved it more than 0.1 m (pushing through against going
around), ``mean_passage_gain``: how much wider (m) the free passage beside the movable box became at
best, by turning it or pushing it aside, and
``success_by_movable_length``: success per bin of the movable box's length across the corridor,
where the long boxes that jam against the static row show up.

With ``oracle`` set, the sighted oracle π_nav (``policy.privileged_actor``: its actor reads the
boxes' ground truth; config ``train_navigation_cpu_oracle``) runs after the blind policies on the
same scenes and is its own row, ``oracle``, of ``metrics.json``. With Hard among the difficulties,
each blind policy's row then gains ``hard_success_vs_oracle`` (its Hard success over the oracle's;
None when the oracle solves no Hard scene) and ``meets_oracle_target`` (Hard success ≥ 0.85 × the
oracle's: the Hard target). The oracle is a reference only: ``policies`` refuses an oracle
checkpoint, so it is never shipped nor counted in ``coverage.json``.

``coverage.json`` maps each difficulty to what the blind policies solve together on its (shared)
scenes: ``any_policy_success_rate`` (solved by at least one: a floor on how many scenes can be
solved at all, and what the policy mix can show the dataset), ``all_policies_success_rate``, and
the first per length bin.
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torchrl.envs import ExplorationType

from probe.checkpoint import atomic_write_json, save_checkpoint
from probe.config import ConfigError, constrained
from probe.envs.arena import CorridorConfig
from probe.envs.factory import EnvConfig
from probe.envs.rewards import free_passage
from probe.envs.scenes import SCENE_KINDS
from probe.eval.rollout import Episode, Scene, run_rollouts
from probe.policies.hierarchy import build_hierarchy
from probe.policies.locomotion import load_locomotion_policy
from probe.policies.navigation import load_navigation_policy
from probe.seeding import seed_everything


@dataclass
class Config:
    output_dir: str = "outputs/eval_navigation"
    seed: int = constrained(2000, ge=0)  # disjoint from the training seeds
    loc_checkpoint: str = "probe/checkpoints/locomotion/pi_loc.pt"
    policies: dict[str, str] = field(default_factory=lambda: {
        "nav1": "probe/checkpoints/navigation/nav1.pt", "nav2": "probe/checkpoints/navigation/nav2.pt",
        "nav3": "probe/checkpoints/navigation/nav3.pt"})
    difficulties: list[str] = constrained(default_factory=lambda: ["easy", "medium", "hard"], choices=SCENE_KINDS)
    episodes: int = constrained(200, ge=1)
    time_limit: float = constrained(60.0, gt=0.0)
    nthread: int = constrained(2, ge=1)
    # Mean actions (as deployed, the default) or samples from π_nav's TanhNormal.
    deterministic: bool = True
    # Write each evaluated policy as <ship_dir>/<id>.pt with <id>.manifest.json (training meta + these
    # figures): how the package's shipped navigation checkpoints are made.
    ship_dir: str = ""
    # A sighted oracle π_nav checkpoint (train_navigation_cpu_oracle's): evaluated on the same scenes
    # as the row "oracle", the reference of the blind policies' Hard target. Empty: no oracle row.
    oracle: str = ""


# A movable box counts as pushed when it went further than this (m) from where it started.
PUSHED = 0.1
# Bin edges (m) of the movable box's length l for success_by_movable_length: the sampler's range
# 0.4-1.7 m; past 1.1 m, less than 0.9 m is left on both sides together in the 2 m corridor.
MOVABLE_LENGTH_BINS = (0.4, 0.8, 1.1, 1.4, 1.7)
# The oracle's row in metrics.json, and the Hard target: each blind policy's Hard success at least
# this share of the oracle's on the same scenes.
ORACLE_ROW = "oracle"
ORACLE_TARGET = 0.85


def success_by_length(success: torch.Tensor, length: torch.Tensor, edges=MOVABLE_LENGTH_BINS) -> dict:
    """``{"lo-hi": {"success_rate", "episodes"}}`` per bin [lo, hi) of ``length`` (B,) (the last bin
    is closed); ``success`` (B,) bool. Empty bins have a ``None`` rate."""
    out = {}
    for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        upper = length <= hi if k == len(edges) - 2 else length < hi
        inside = (length >= lo) & upper
        n = int(inside.sum())
        out[f"{lo:g}-{hi:g}"] = {"success_rate": float(success[inside].float().mean()) if n else None, "episodes": n}
    return out


def episode_stats(ep: Episode, dt: float, half_width: float = CorridorConfig().half_width) -> dict[str, float]:
    """One finished episode's figures: ``success``, ``fell``, ``touched`` (bool), ``t_goal`` (s, NaN
    unless reached), ``side`` (1 passed the reference box on its +y side, 0 on its -y side, NaN not
    passed; the reference is the first static box present, else the movable one),
    ``movable_length`` (m), ``movable_shift`` (m, the movable box's largest planar distance from its
    start) and ``passage_gain`` (m, the widest free passage beside the movable box reached, less the
    one at the start: :func:`probe.envs.rewards.free_passage`, what unjamming a Hard scene opens);
    the last three are NaN without a movable box. ``scene`` (S, 5): each box's start pose and size
    (x, y, yaw, w, l), which identifies the scene. Frames are the 25 Hz observations the episode
    was steered from (:mod:`probe.eval.rollout`)."""
    present, static = ep.present, ep.static
    boxes = ep.true_boxes.astype(np.float64)  # (T, S, 5)
    start = boxes[0]
    statics = present & static
    ref = int(np.argmax(statics)) if statics.any() else int(np.argmax(present))
    pose = ep.frames["pose"]
    side = float("nan")
    if present.any():
        past = np.flatnonzero(pose[:, 0] > start[ref, 0])
        if past.size:
            side = float(pose[past[0], 1] > start[ref, 1])
    has_movable = bool(present[0] and not static[0])  # slot 0 holds the movable box (absent in static Easy scenes)
    nan = float("nan")
    movable = np.broadcast_to(present & ~static, boxes.shape[:2])
    passage = free_passage(boxes[..., :3], boxes[..., 3:], movable, half_width)  # (T,)
    shift = np.linalg.norm(boxes[:, 0, :2] - start[0, :2], axis=-1).max()
    return {"success": ep.success, "fell": ep.fell, "touched": bool(ep.touched.any()),
            "t_goal": ep.n_frames * dt if ep.success else nan, "side": side,
            "movable_length": float(start[0, 4]) if has_movable else nan,
            "movable_shift": float(shift) if has_movable else nan,
            "passage_gain": float(passage.max() - passage[0]) if has_movable else nan, "scene": start}


def run_episodes(hierarchy, time_limit: float, deterministic: bool = True,
                 half_width: float = CorridorConfig().half_width) -> dict[str, torch.Tensor]:
    """Runs each of the B envs' first episode (the env's own scene b) to its end through the rollout
    runner; :func:`episode_stats` of each, stacked: tensors (B,) and ``scene`` (B, S, 5)."""
    B = int(hierarchy.probe_env.batch_size[0])
    queue = [Scene(spec=None, tag=b) for b in reversed(range(B))]
    stats: dict[int, dict] = {}
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    run_rollouts(hierarchy, lambda: queue.pop() if queue else None, time_limit=time_limit,
                 on_episode=lambda ep: stats.__setitem__(ep.scene.tag, episode_stats(ep, hierarchy.dt, half_width)),
                 frame_keys=("pose",), record_qpos=False, exploration=exploration)
    rows = [stats[b] for b in range(B)]
    out = {k: torch.tensor([r[k] for r in rows]) for k in rows[0] if k != "scene"}
    out["scene"] = torch.from_numpy(np.stack([r["scene"] for r in rows])).float()
    return out


def summarize(episodes: dict[str, torch.Tensor]) -> dict:
    """The statistics of ``metrics.json`` from :func:`run_episodes`' per-episode tensors."""
    success, t_goal, side = episodes["success"], episodes["t_goal"], episodes["side"]
    passed = ~torch.isnan(side)
    shift = episodes["movable_shift"]
    with_movable = ~torch.isnan(shift)
    return {"success_rate": float(success.float().mean()), "interaction_rate": float(episodes["touched"].float().mean()),
            "mean_time_to_goal": float(t_goal[success].mean()) if success.any() else None,
            "fall_rate": float(episodes["fell"].float().mean()),
            "left_pass_share": float(side[passed].mean()) if passed.any() else None,
            "push_share": float((shift[with_movable] > PUSHED).float().mean()) if with_movable.any() else None,
            "mean_passage_gain": float(episodes["passage_gain"][with_movable].mean()) if with_movable.any() else None,
            "success_by_movable_length": success_by_length(success, episodes["movable_length"]),
            "episodes": success.shape[0]}


def evaluate(hierarchy, time_limit: float, deterministic: bool = True) -> dict:
    """:func:`summarize` of :func:`run_episodes`: one policy's statistics on one batch of scenes."""
    return summarize(run_episodes(hierarchy, time_limit, deterministic))


def coverage(success: dict[str, torch.Tensor], movable_length: torch.Tensor) -> dict:
    """How many scenes the policies solve together: ``success`` maps each policy id to its (B,) bool
    successes on the same B scenes. The share solved by at least one policy bounds what the policy mix
    shows the dataset, and is a floor on the share that can be solved at all."""
    stacked = torch.stack(list(success.values()))
    any_policy = stacked.any(0)
    return {"policies": list(success), "any_policy_success_rate": float(any_policy.float().mean()),
            "all_policies_success_rate": float(stacked.all(0).float().mean()),
            "any_policy_success_by_movable_length": success_by_length(any_policy, movable_length),
            "episodes": int(stacked.shape[1])}


def oracle_comparison(blind_success: float, oracle_success: float, target: float = ORACLE_TARGET) -> dict:
    """A blind policy's Hard success against the oracle's on the same scenes:
    ``hard_success_vs_oracle`` (the ratio; None when the oracle solved none) and
    ``meets_oracle_target`` (``blind_success >= target * oracle_success``, to rounding: both rates
    count the same episodes)."""
    return {"hard_success_vs_oracle": blind_success / oracle_success if oracle_success > 0 else None,
            "meets_oracle_target": bool(blind_success >= target * oracle_success - 1e-9)}


def scene_seed(seed: int, difficulty: str) -> int:
    """The scene seed of one difficulty: fixed by the difficulty itself, not by its place in the
    ``difficulties`` list, so that ``difficulties=[hard]`` runs the default run's Hard scenes."""
    if difficulty not in SCENE_KINDS:
        raise ConfigError(f"difficulties: unknown difficulty '{difficulty}'; expected one of {SCENE_KINDS}")
    return seed + 10 * SCENE_KINDS.index(difficulty)


def _check_policies(cfg: Config):
    """Loads every π_nav before any runs: the blind ones must be blind, the oracle sighted. Returns
    the oracle (None without one). The loads leave torch's RNG as they found it, so the blind
    policies' evaluation (sampled with ``deterministic=false``) draws what it drew without an oracle."""
    if cfg.oracle and ORACLE_ROW in cfg.policies:
        raise ConfigError(f"policies: '{ORACLE_ROW}' names the oracle's row in metrics.json; rename that policy")
    with torch.random.fork_rng(devices=[]):
        for pid, path in cfg.policies.items():
            if load_navigation_policy(path)[0].config.privileged_actor:
                raise ConfigError(f"policies.{pid}: {path} is a sighted oracle π_nav (policy.privileged_actor), "
                                  f"never evaluated, covered or shipped as a blind policy: pass it as oracle={path}")
        if not cfg.oracle:
            return None
        oracle, _ = load_navigation_policy(cfg.oracle)
    if not oracle.config.privileged_actor:
        raise ConfigError(f"oracle: {cfg.oracle} is a blind π_nav; the oracle row takes a sighted one "
                          "(policy.privileged_actor: train_navigation_cpu_oracle)")
    return oracle


def main(cfg: Config) -> None:
    for diff in cfg.difficulties:
        scene_seed(cfg.seed, diff)  # a bad name fails before any policy runs
    seed_everything(cfg.seed)
    torch.set_num_threads(1)
    load_locomotion_policy(cfg.loc_checkpoint)  # fail on a missing π_loc before any π_nav is loaded
    oracle = _check_policies(cfg)
    results, solved, lengths, scenes = {}, {}, {}, {}

    def run(pid: str, policy, blind: bool = True) -> None:
        results[pid] = {}
        for diff in cfg.difficulties:
            env_cfg = EnvConfig(task="navigation", num_envs=cfg.episodes, nthread=cfg.nthread, difficulty=[diff],
                                time_limit=cfg.time_limit)
            h = build_hierarchy(env_cfg, scene_seed(cfg.seed, diff), loc_checkpoint=cfg.loc_checkpoint, nav_policy=policy)
            episodes = run_episodes(h, cfg.time_limit, cfg.deterministic)
            results[pid][diff] = summarize(episodes)
            # Every policy meets the same scenes of a difficulty (one scene seed): coverage lines them up.
            if not torch.equal(scenes.setdefault(diff, episodes["scene"]), episodes["scene"]):
                raise RuntimeError(f"eval_navigation: {pid} met other {diff} scenes than the policies before it")
            if blind:  # coverage.json: what the blind policies, which make the dataset, solve together
                solved.setdefault(diff, {})[pid] = episodes["success"]
                lengths[diff] = episodes["movable_length"]
            print(f"{pid} {diff}: {json.dumps(results[pid][diff])}")

    for pid, path in cfg.policies.items():
        policy, meta = load_navigation_policy(path)
        run(pid, policy)
        if cfg.ship_dir:
            os.makedirs(cfg.ship_dir, exist_ok=True)
            manifest = {k: meta.get(k) for k in ("recipe", "git_commit", "seed", "frames", "wall_s", "iteration",
                                                 "policy_id")}
            manifest.update({"training_config": meta.get("config"), "evaluation": results[pid],
                             "evaluation_config": asdict(cfg), "source_checkpoint": path})
            save_checkpoint(os.path.join(cfg.ship_dir, f"{pid}.pt"), "navigation", {"policy": policy.config_dict()},
                            {"policy": policy.state_dict()}, manifest)
            atomic_write_json(os.path.join(cfg.ship_dir, f"{pid}.manifest.json"), manifest, default=str)
            print(f"shipped {cfg.ship_dir}/{pid}.pt")
    if oracle is not None:
        run(ORACLE_ROW, oracle, blind=False)  # after the blind policies: their evaluation is what it is without it
        if "hard" in cfg.difficulties:
            for pid in cfg.policies:
                results[pid].update(oracle_comparison(results[pid]["hard"]["success_rate"],
                                                      results[ORACLE_ROW]["hard"]["success_rate"]))
                print(f"{pid} hard vs oracle: {json.dumps(results[pid]['hard_success_vs_oracle'])} "
                      f"(target >= {ORACLE_TARGET}: {'met' if results[pid]['meets_oracle_target'] else 'not met'})")
    os.makedirs(cfg.output_dir, exist_ok=True)
    atomic_write_json(os.path.join(cfg.output_dir, "metrics.json"), results)
    together = {diff: coverage(solved[diff], lengths[diff]) for diff in solved}
    for diff, c in together.items():
        print(f"any policy {diff}: {c['any_policy_success_rate']:.3f} (all: {c['all_policies_success_rate']:.3f})")
    atomic_write_json(os.path.join(cfg.output_dir, "coverage.json"), together)
