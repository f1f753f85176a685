"""The simulation benchmark of PROBE (paper §V, Table I): fresh scenes, the deployed ORM, per-obstacle
metrics at the end of each contact window.

What is the benchmark's own lives here: its scenes (:func:`scene_key`), running a difficulty
through the one rollout runner (:func:`probe.eval.rollout.run_rollouts`) with the deployed
reconstructors (:class:`probe.orm.Reconstructor`, each with its checkpoint's deploy settings) and
the non-learned baseline observing, resuming a killed run (:func:`run_fingerprint`), rescoring
saved rollouts (:func:`rescore`) and the report (:func:`write_result`). Scoring is
:func:`probe.eval.scoring.score_episode`. An obstacle touched after all of an estimator's slots
are taken has no prediction: it is left out of that estimator's rows and counted as
``unassigned``. Scenes that end in a physics blow-up are dropped (counted).

Seed streams. Scene ``i`` of difficulty ``d`` (index in :data:`~probe.envs.scenes.DIFFICULTIES`)
is sampled from ``numpy.random.RandomState([EVAL_SCENE_TAG, seed, d, i])`` (:func:`scene_key`):
MT19937 seeded by ``init_by_array`` with a 4-word key. Everything PROBE trains on seeds its
scene generators with a single 32-bit integer — π_loc/π_nav training (``ProbeEnv``: one
``RandomState(uint32)`` per env, continued across episodes) and the ORM dataset
(``RandomState(scene_seed)`` per episode, :mod:`probe.data.recording`) — which MT19937 expands by
``init_genrand``; the two seeding paths give unrelated generator states, so no benchmark scene
replays a training scene, whatever seeds those runs used. A scene and its randomness (the base
pushes of domain randomisation: ``ProbeEnv.seed_next_episode(b, mix(*scene_key(seed, d, i)))``)
depend only on ``(seed, d, i)``, not on the batch size or on which env or worker runs it; the
benchmark env's own seed, ``derive_seeds(seed, 1, STREAM_EVAL_ENV + d)``, drives only the idle
envs' throwaway episodes. A rollout still depends on its batch through the networks' float
rounding (``num_envs``, ``workers``). π_nav policy of scene ``i``: ``nav_checkpoints[i % M]``
(round robin).
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Literal, Mapping, Sequence

import mujoco
import numpy as np

from probe.checkpoint import atomic_write_json, file_sha256
from probe.config import constrained
from probe.envs.factory import EnvConfig
from probe.envs.scenes import DIFFICULTIES
from probe.eval.baseline import BaselineConfig, StallBaseline
from probe.eval.detection import detection_markdown, summarise_detection
from probe.eval.figures import EpisodeRecord
from probe.eval.metrics import BOX_FIELDS
from probe.eval.rollout import Episode, Scene, run_rollouts
from probe.eval.scoring import CATEGORY, score_episode
from probe.eval.tables import TABLE_ROWS, metrics_table, paired_deltas, paired_markdown, summarise, table_markdown, write_tables
from probe.orm.reconstructor import DeployOverrides, Reconstructor
from probe.seeding import derive_seeds, mix

__all__ = [
    "EVAL_SCENE_TAG",
    "STREAM_EVAL_ENV",
    "BenchmarkConfig",
    "BenchmarkResult",
    "scene_key",
    "benchmark_hierarchy",
    "load_reconstructors",
    "score_saved_episodes",
    "orm_estimator",
    "true_part_estimator",
    "evaluate",
    "rescore",
    "ROLLOUT_FIELDS",
    "run_fingerprint",
    "summarise_result",
    "write_result",
    "json_ready",
]

#: First word of every benchmark scene key ("PRBE" in ASCII): marks the benchmark's seed family.
EVAL_SCENE_TAG = 0x50524245
#: ``derive_seeds`` stream (+ difficulty index) of the benchmark envs' own generators.
STREAM_EVAL_ENV = 40


@dataclass
class BenchmarkConfig:
    """What the benchmark runs (the ``eval_benchmark`` recipe's config, less ``output_dir``).

    ``controller``: ``"policy"`` (π_nav checkpoints over π_loc) or ``"scripted"`` (a stand-in: the
    open-loop trot driven straight ahead at ``scripted_speed`` with a heading hold; no checkpoint
    needed). ``orm_checkpoint``: "" evaluates the baseline only. ``n``: scenes per difficulty.
    ``keep_episodes``: the first k scenes of each difficulty are saved whole (for figures).
    """

    seed: int = constrained(3000, ge=0)
    controller: Literal["policy", "scripted"] = "policy"
    loc_checkpoint: str = "probe/checkpoints/locomotion/pi_loc.pt"
    nav_checkpoints: list[str] = field(default_factory=lambda: [
        "probe/checkpoints/navigation/nav1.pt", "probe/checkpoints/navigation/nav2.pt",
        "probe/checkpoints/navigation/nav3.pt"])
    orm_checkpoint: str = "probe/checkpoints/orm/orm.pt"
    baseline: bool = True
    difficulties: list[str] = constrained(default_factory=lambda: ["easy", "medium", "hard"], choices=DIFFICULTIES)
    n: int = constrained(1000, ge=1)
    num_envs: int = constrained(64, ge=1)
    nthread: int = constrained(2, ge=1)
    time_limit: float = constrained(60.0, gt=0.0)
    domain_randomization: bool = True
    scripted_speed: float = constrained(0.3, gt=0.0, le=0.4)
    # False: run each ORM once over each finished episode (Reconstructor.episode, one causal forward
    # in fp32, as rescoring does) instead of streaming it step by step (Reconstructor.stream). The ORM
    # only observes, so the answers are the online ones (to float32 rounding) at a fraction of the cost.
    orm_online: bool = True
    # Overrides of every ORM's deploy settings (mirror averaging, filter half-life, precision,
    # contact threshold), which otherwise come from each checkpoint's manifest.
    orm_deploy: DeployOverrides = field(default_factory=DeployOverrides)
    keep_episodes: int = constrained(2, ge=0)
    torch_threads: int = constrained(1, ge=1)
    # Worker processes per difficulty: worker w runs scenes w, w + W, ... on num_envs / W envs with
    # one physics thread. Processes, since MuJoCo's threads share one process badly (a control step
    # of 64 scenes on 2 threads took about as long as on 1) and torch's Python runs on one core.
    # Part of the rollouts: the batch each scene steps in sets the networks' rounding.
    workers: int = constrained(1, ge=1)


def scene_key(seed: int, difficulty: str, index: int) -> list[int]:
    """The ``RandomState`` key of benchmark scene ``index`` of ``difficulty`` (see module doc)."""
    if difficulty not in DIFFICULTIES:
        raise ValueError(f"difficulty must be one of {DIFFICULTIES}, got {difficulty!r}")
    for name, v in (("seed", seed), ("index", index)):
        if not (isinstance(v, (int, np.integer)) and 0 <= v < 2 ** 32):
            raise ValueError(f"{name} must be an integer in [0, 2**32), got {v!r}")
    return [EVAL_SCENE_TAG, int(seed), DIFFICULTIES.index(difficulty), int(index)]


def benchmark_hierarchy(cfg: BenchmarkConfig, difficulty: str, num_envs: int):
    """The :class:`~probe.policies.hierarchy.Hierarchy` of one difficulty: π_nav round robin over π_loc
    (``controller: policy``) or the scripted trot (``scripted``), its env seeded per difficulty."""
    from probe.policies.hierarchy import build_hierarchy

    if cfg.controller not in ("policy", "scripted"):
        raise ValueError(f"controller must be 'policy' or 'scripted', got {cfg.controller!r}")
    if cfg.controller == "policy" and not cfg.nav_checkpoints:
        raise ValueError("nav_checkpoints: controller=policy needs at least one π_nav checkpoint")
    d = DIFFICULTIES.index(difficulty)
    env_seed = int(derive_seeds(cfg.seed, 1, stream=STREAM_EVAL_ENV + d)[0])
    env_cfg = EnvConfig(task="navigation", num_envs=num_envs, nthread=cfg.nthread, difficulty=[difficulty],
                        time_limit=cfg.time_limit, domain_randomization=cfg.domain_randomization)
    if cfg.controller == "scripted":
        return build_hierarchy(env_cfg, env_seed, loc_checkpoint=None, scripted_speed=cfg.scripted_speed)
    return build_hierarchy(env_cfg, env_seed, loc_checkpoint=cfg.loc_checkpoint, nav_checkpoints=cfg.nav_checkpoints)


def load_reconstructors(cfg: BenchmarkConfig, orms: Mapping[str, str]) -> dict[str, Reconstructor]:
    """name → the :class:`~probe.orm.Reconstructor` of each checkpoint, with its own deploy settings
    and ``cfg.orm_deploy``'s overrides."""
    return {name: Reconstructor.from_checkpoint(path, **cfg.orm_deploy.as_overrides()) for name, path in orms.items()}


# ----------------------------------------------------------------------------- scoring
#: An offline estimator: a saved episode → (boxes (T, K, 5), static_logit (T, K)[, contact_logit (T, K)]),
#: slot k = k-th touched.
OfflineEstimator = Callable[[EpisodeRecord], tuple]


def score_saved_episodes(paths: Sequence[str | Path], extra: Mapping[str, OfflineEstimator] | None = None, *,
                         saved: Sequence[str] | None = None) -> dict[str, list[dict]]:
    """Table I records of saved benchmark episodes, without running the simulator again.

    Scores, with :func:`score_episode`, the estimators whose predictions the episodes hold, and
    each ``extra`` one, computed from the episode. An extra estimator may be a different model run
    on ``record.inputs``, or a post-processing of ``record.predictions``. It must be causal: its
    answer at frame t may use only frames up to t.

    Args:
        paths: ``.npz`` files written by ``eval_benchmark`` with ``keep_episodes``
            (:class:`~probe.eval.figures.EpisodeRecord`).
        extra: name → ``fn(record) → (boxes (T, K, 5), static_logit (T, K))``.
        saved: which saved estimators to score (None: all of them); an extra one may take the
            name of a saved one left out.
    Returns:
        estimator name → records of :func:`~probe.eval.tables.records_from_final`, each with
        ``scene`` (the benchmark index), ``difficulty``, ``policy`` where the episode records it,
        and ``static_pred`` / ``static_correct``, ready for :func:`~probe.eval.tables.summarise`.
    """
    return _score_saved(paths, extra, saved).records


def _score_saved(paths, extra, saved, thresholds=None) -> BenchmarkResult:
    """:func:`score_saved_episodes` as a :class:`BenchmarkResult` (records, unassigned counts, detection)."""
    extra = dict(extra or {})
    result = None
    for path in paths:
        rec = EpisodeRecord.load(path)
        names = list(rec.predictions) if saved is None else list(saved)
        missing = [k for k in names if k not in rec.predictions]
        if missing:
            raise ValueError(f"{path}: holds no predictions of {missing} (saved: {sorted(rec.predictions)})")
        clash = sorted(set(extra) & set(names))
        if clash:
            raise ValueError(f"{path}: extra estimators {clash} have the names of estimators saved in the episode")
        preds = {k: (rec.predictions[k]["boxes"], rec.predictions[k]["static_logit"],
                     rec.predictions[k]["contact_logit"]) for k in names}
        preds.update({name: fn(rec) for name, fn in extra.items()})
        if result is None:
            result = BenchmarkResult.empty(list(preds))
        # The saved contact windows stand in for the touch flags: a window runs from the box's first
        # touch to the last touch of any box, so the windows of the windows are the windows.
        records, info = score_episode(CATEGORY[rec.difficulty], rec.window, rec.true_boxes, rec.present, rec.static,
                                      preds, thresholds=thresholds, dt=rec.dt)
        tags = {"scene": int(rec.scene[-1]), "difficulty": rec.difficulty}  # scene_key(...)[-1]: the index
        if "policy" in rec.info:
            tags["policy"] = int(rec.info["policy"])
        result.add_scene(records, info, tags)
    return result if result is not None else BenchmarkResult.empty(list(saved or []) + list(extra))


def true_part_estimator(parts: Sequence[str], base: str = "orm") -> OfflineEstimator:
    """An :data:`OfflineEstimator`: the saved estimator ``base`` with the box parts ``parts`` (names
    in :data:`~probe.eval.metrics.BOX_FIELDS`) taken from the ground truth at every step: how much IoU each part costs.

    Each predicted slot gets the truth of the obstacle it was assigned (``record.perm``); slots
    assigned none keep their answer. It uses the truth, so it is an error budget, not an estimator
    to report.
    """
    if not parts or not set(parts) <= set(BOX_FIELDS):
        raise ValueError(f"true_part_estimator: parts {list(parts)} must be a non-empty subset of {list(BOX_FIELDS)}")
    cols = [BOX_FIELDS.index(p) for p in parts]

    def estimate(record: EpisodeRecord):
        if base not in record.predictions:
            raise ValueError(f"{record.source_dir}: episode {record.scene} holds no predictions of '{base}' "
                             f"(saved: {sorted(record.predictions)})")
        saved = record.predictions[base]
        boxes = np.array(saved["boxes"], dtype=np.float64)
        for k, s in enumerate(np.asarray(record.perm)[:boxes.shape[1]]):
            if s >= 0:
                boxes[:, k, cols] = record.true_boxes[:, s, cols]
        return boxes, saved["static_logit"]

    return estimate


def orm_estimator(reconstructor: Reconstructor) -> OfflineEstimator:
    """An :data:`OfflineEstimator`: ``reconstructor`` over a saved episode's inputs
    (:meth:`~probe.orm.Reconstructor.episode`), the answer it gave, or would have given, online.

    For comparing checkpoints on the same rollouts without simulating again: the ORM does not steer
    the robot, so its answer on the saved inputs is the answer it would have given in the run.
    """
    channels = reconstructor.channels

    def estimate(record: EpisodeRecord):
        missing = [c for c in channels if c not in record.inputs]
        if missing:
            raise ValueError(f"{record.source_dir}: episode {record.scene} holds no input(s) {missing} "
                             f"(saved inputs: {sorted(record.inputs)})")
        contact, static, boxes = reconstructor.episode(record.inputs).numpy()
        return boxes, static, contact

    return estimate


# ----------------------------------------------------------------------------- running
@dataclass
class BenchmarkResult:
    """What :func:`evaluate` returns.

    ``records``: estimator → per-obstacle records (all difficulties); ``scenes``: one dict per
    scene (difficulty, index, policy, frames, success, fell, timeout, blowup, touched);
    ``unassigned``: estimator → count; ``timing``: difficulty → wall time and step counts;
    ``episodes``: the saved :class:`~probe.eval.figures.EpisodeRecord` paths; ``detection``:
    estimator → {"obstacles": per touched obstacle, "scenes": per scene} (:mod:`probe.eval.detection`).
    """

    estimators: list[str]
    records: dict[str, list[dict]]
    scenes: list[dict]
    unassigned: dict[str, int]
    timing: dict[str, dict]
    episodes: list[str]
    detection: dict[str, dict[str, list[dict]]] = field(default_factory=dict)

    @classmethod
    def empty(cls, names: list[str]) -> "BenchmarkResult":
        return cls(names, {k: [] for k in names}, [], {k: 0 for k in names}, {}, [],
                   {k: {"obstacles": [], "scenes": []} for k in names})

    def add_scene(self, records: Mapping[str, list[dict]], info: Mapping, tags: Mapping) -> None:
        """One scored scene (:func:`~probe.eval.scoring.score_episode`'s output) with ``tags`` on every record."""
        for k, rs in records.items():
            for r in rs:
                r.update(tags)
            self.records[k].extend(rs)
            self.unassigned[k] += info["unassigned"][k]
        for k, (obstacles, scene) in info.get("detection", {}).items():
            for o in obstacles:
                o.update(tags)
            self.detection[k]["obstacles"].extend(obstacles)
            self.detection[k]["scenes"].append({**scene, **tags})


def run_fingerprint(cfg: BenchmarkConfig, orms: Mapping[str, str]) -> dict:
    """What fixes a difficulty's results: the config (less threads) and every checkpoint by content."""
    conf = {k: v for k, v in asdict(cfg).items() if k not in ("nthread", "torch_threads")}
    paths = dict(orms) | ({"loc": cfg.loc_checkpoint} | {f"nav{i}": p for i, p in enumerate(cfg.nav_checkpoints)}
                          if cfg.controller == "policy" else {})
    deploy = {name: rec.settings.to_dict() for name, rec in load_reconstructors(cfg, orms).items()}
    return {"config": conf, "sha256": {k: file_sha256(p) for k, p in paths.items()}, "deploy": deploy}


def _part_path(state_dir: Path, difficulty: str) -> Path:
    return Path(state_dir) / f"{difficulty}.json"


def _load_part(path: Path, fingerprint: dict, names: list[str]) -> BenchmarkResult | None:
    """A finished difficulty saved in ``output_dir/partial/`` by a run of the same benchmark, else None."""
    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: unreadable partial benchmark result ({err}); delete it to rerun that difficulty") from err
    if saved.get("fingerprint") != _json_round_trip(fingerprint) or saved.get("estimators") != names:
        return None
    return _part_from(saved)


def _part_from(saved: dict) -> BenchmarkResult:
    return BenchmarkResult(saved["estimators"], saved["records"], saved["scenes"], saved["unassigned"],
                           saved["timing"], saved["episodes"], saved["detection"])


def _builtin(o):
    """``json.dumps`` default: NumPy scalars and arrays as Python (NaN kept, unlike :func:`json_ready`)."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def _json_round_trip(o):
    return json.loads(json.dumps(o, default=_builtin))


def _merge(into: BenchmarkResult, part: BenchmarkResult, scenes: bool = True) -> None:
    for k in into.estimators:
        into.records[k].extend(part.records[k])
        into.unassigned[k] += part.unassigned[k]
        for part_name in ("obstacles", "scenes"):
            into.detection[k][part_name].extend(part.detection[k][part_name])
    if scenes:
        into.scenes.extend(part.scenes)
    into.timing.update(part.timing)
    into.episodes.extend(part.episodes)


def _checked_estimators(cfg: BenchmarkConfig, orms: Mapping[str, str] | None) -> dict[str, str]:
    """``orms`` (None: ``{"orm": cfg.orm_checkpoint}``, nothing if that is ""), once ``cfg`` is checked against it."""
    if orms is None:
        orms = {"orm": cfg.orm_checkpoint} if cfg.orm_checkpoint else {}
    if "baseline" in orms:
        raise ValueError("orms: the name 'baseline' is reserved for the non-learned estimator")
    if not orms and not cfg.baseline:
        raise ValueError("nothing to evaluate: orm_checkpoint is '' and baseline is false")
    bad = [d for d in cfg.difficulties if d not in DIFFICULTIES]
    if bad or not cfg.difficulties:
        raise ValueError(f"difficulties must be a non-empty subset of {DIFFICULTIES}, got {cfg.difficulties}")
    if cfg.n < 1 or cfg.num_envs < 1:
        raise ValueError(f"n and num_envs must be >= 1, got n={cfg.n}, num_envs={cfg.num_envs}")
    return dict(orms)


def evaluate(cfg: BenchmarkConfig, orms: Mapping[str, str] | None = None, *, episode_dir: str | Path | None = None,
             state_dir: str | Path | None = None, log: Callable[[str], None] | None = print) -> BenchmarkResult:
    """Runs the benchmark of ``cfg``.

    Args:
        orms: estimator name → ORM checkpoint; None means ``{"orm": cfg.orm_checkpoint}`` (nothing
            if that is ""). The baseline joins as ``"baseline"`` when ``cfg.baseline``.
        episode_dir: where the first ``cfg.keep_episodes`` scenes of each difficulty are saved
            (``<difficulty>_<i>.npz`` :class:`~probe.eval.figures.EpisodeRecord` + the scene's compiled model ``.mjb``); None saves nothing.
        state_dir: each finished difficulty is written there (``<difficulty>.json``, atomically) and
            a later call with the same :func:`run_fingerprint` takes it from there instead of
            running it again, so a killed run resumes at its first unfinished difficulty. Every
            difficulty's result goes through that JSON, resumed or not, so both give the same
            numbers. None: nothing kept.
        log: progress lines (None: silent).
    """
    orms = _checked_estimators(cfg, orms)
    loaded = load_reconstructors(cfg, orms)
    names = list(loaded) + (["baseline"] if cfg.baseline else [])
    result = BenchmarkResult.empty(names)
    fingerprint = run_fingerprint(cfg, orms) if state_dir is not None else None
    for difficulty in cfg.difficulties:
        part = None
        if state_dir is not None:
            part = _load_part(_part_path(state_dir, difficulty), fingerprint, names)
            if part is not None and log is not None:
                log(f"{difficulty}: resumed from {_part_path(state_dir, difficulty)}")
        if part is None:
            part = BenchmarkResult.empty(names)
            if cfg.workers == 1:
                _run_difficulty(cfg, difficulty, loaded, part, episode_dir, log)
            else:
                _run_sharded(cfg, difficulty, orms, part, episode_dir, log)
            if state_dir is not None:
                # Through JSON and back, so that a fresh difficulty and a resumed one are the same data.
                # NaN stays NaN here (json_ready would make it None), as the records hold it.
                saved = _json_round_trip(
                    {"fingerprint": fingerprint, "estimators": names, "records": part.records, "scenes": part.scenes,
                     "unassigned": part.unassigned, "timing": part.timing, "episodes": part.episodes,
                     "detection": part.detection})
                atomic_write_json(str(_part_path(state_dir, difficulty)), saved)
                part = _part_from(saved)
        _merge(result, part)
    return result


#: The BenchmarkConfig fields that fix the rollouts (scenes, policies, physics); the rest choose estimators.
ROLLOUT_FIELDS = ("seed", "controller", "loc_checkpoint", "nav_checkpoints", "n", "num_envs", "time_limit",
                  "domain_randomization", "scripted_speed", "workers")
#: Their values in runs from before a field existed.
_ROLLOUT_DEFAULTS = {"workers": 1}


def rescore(cfg: BenchmarkConfig, orms: Mapping[str, str] | None, rollouts_dir: str | Path, *,
            log: Callable[[str], None] | None = print) -> BenchmarkResult:
    """The benchmark of ``cfg`` scored on the rollouts of an earlier :func:`evaluate` run, without simulating.

    The ORM only observes, so its answer on a saved episode's inputs is the one it would have
    given online (:func:`orm_estimator`, with each checkpoint's deploy settings as in
    :func:`evaluate`); the baseline is the run's own saved answer. A new checkpoint gets its
    Table I on the very same scenes at the ORM's cost alone.

    Args:
        orms: estimator name → ORM checkpoint, as for :func:`evaluate`.
        rollouts_dir: the ``output_dir`` of the run whose episodes are rescored, as ``eval_benchmark`` writes it:
            ``metrics.json`` (its config), ``scenes.jsonl`` and ``episodes/`` holding every scene
            that did not blow up (``keep_episodes >= n``). Its :data:`ROLLOUT_FIELDS` must equal
            ``cfg``'s, its π_loc and π_nav checkpoints must be ``cfg``'s by content (where its
            ``partial/`` records them), and it must cover ``cfg.difficulties``.
    Returns:
        A :class:`BenchmarkResult` whose ``scenes`` are the run's and whose ``timing`` is the
        rescoring's (``rescored_from`` names the run); ``episodes`` is empty.
    """
    src = Path(rollouts_dir)
    orms = _checked_estimators(cfg, orms)
    metrics_path, scenes_path = src / "metrics.json", src / "scenes.jsonl"
    for path in (metrics_path, scenes_path):
        if not path.is_file():
            raise ValueError(f"rollouts_from: {path} is missing; give the output_dir of a finished eval_benchmark run")
    ran = json.loads(metrics_path.read_text(encoding="utf-8")).get("config", {})
    for name in ROLLOUT_FIELDS:
        if ran.get(name, _ROLLOUT_DEFAULTS.get(name)) != _json_round_trip(getattr(cfg, name)):
            raise ValueError(f"{metrics_path}: config.{name} is {ran.get(name)!r} there and {getattr(cfg, name)!r} "
                             "here; rescoring needs the same rollouts")
    absent = [d for d in cfg.difficulties if d not in ran.get("difficulties", [])]
    if absent:
        raise ValueError(f"{metrics_path}: the run has no {absent} scenes (config.difficulties "
                         f"{ran.get('difficulties')})")
    # Same paths are not the same policies: the run's partial/ records its checkpoints by content.
    policy_sha = run_fingerprint(cfg, {})["sha256"]  # π_loc and π_nav only (no ORMs passed)
    policy_path = {"loc": cfg.loc_checkpoint} | {f"nav{i}": p for i, p in enumerate(cfg.nav_checkpoints)}
    for difficulty in cfg.difficulties:
        part = _part_path(src / "partial", difficulty)
        if not part.is_file():
            continue
        ran_sha = json.loads(part.read_text(encoding="utf-8")).get("fingerprint", {}).get("sha256", {})
        for name, sha in policy_sha.items():
            if ran_sha.get(name) != sha:
                raise ValueError(f"{part}: the run's {name} checkpoint is not {policy_path[name]} by content "
                                 f"(sha256 {str(ran_sha.get(name))[:12]} there); rescoring needs the same rollouts")
    scenes = [json.loads(line) for line in scenes_path.read_text(encoding="utf-8").splitlines() if line.strip()]

    reconstructors = load_reconstructors(cfg, orms)
    extra = {name: orm_estimator(rec) for name, rec in reconstructors.items()}
    thresholds = {name: rec.settings.contact_threshold for name, rec in reconstructors.items()}
    saved = ["baseline"] if cfg.baseline else []  # the only estimator taken from the run's own answers
    names = list(orms) + saved
    result = BenchmarkResult.empty(names)
    for difficulty in cfg.difficulties:
        t_start = time.perf_counter()
        ran_scenes = [s for s in scenes if s["difficulty"] == difficulty]
        paths = [src / "episodes" / f"{difficulty}_{s['scene']:04d}.npz" for s in ran_scenes if not s["blowup"]]
        lost = [p for p in paths if not p.is_file()]
        if len(ran_scenes) != cfg.n or lost:
            raise ValueError(f"{src}: holds {len(ran_scenes)} {difficulty} scenes in scenes.jsonl (n = {cfg.n}) and "
                             f"lacks {len(lost)} of their episodes (first: {lost[0] if lost else None}); "
                             "run eval_benchmark with keep_episodes >= n to rescore it")
        last_log = time.perf_counter()
        for i, path in enumerate(paths):
            _merge(result, _score_saved([path], extra, saved, thresholds), scenes=False)
            if log is not None and time.perf_counter() - last_log > 30:
                last_log = time.perf_counter()
                log(f"{difficulty}: {i + 1}/{len(paths)} episodes rescored, {last_log - t_start:.0f} s")
        result.scenes.extend(ran_scenes)
        wall = time.perf_counter() - t_start
        result.timing[difficulty] = {"wall_s": wall, "scenes": int(cfg.n), "s_per_scene": wall / cfg.n,
                                     "rescored_from": str(src)}
        if log is not None:
            log(f"{difficulty}: {cfg.n} scenes rescored from {src} in {wall:.1f} s")
    return result


class _BenchmarkScenes:
    """The scene stream of one difficulty: scene ``i`` from ``RandomState(scene_key(seed, d, i))``,
    π_nav ``i % M`` of the round robin."""

    def __init__(self, cfg: BenchmarkConfig, difficulty: str, task, n_policies: int, shard: tuple[int, int] = (0, 1)):
        self.cfg, self.difficulty, self.task, self.m = cfg, difficulty, task, n_policies
        self.next, self.step = shard  # scenes shard[0], shard[0] + shard[1], ...

    def __call__(self) -> Scene | None:
        i = self.next
        if i >= self.cfg.n:
            return None
        self.next += self.step
        key = scene_key(self.cfg.seed, self.difficulty, i)
        spec = self.task.sample_episode(np.random.RandomState(key))
        # The scene's pushes are keyed by its key too: the same in whichever env and worker it runs.
        return Scene(spec=spec, tag=i, policy=i % self.m, seed=int(mix(*key)))


def _shard_size(n: int, shard: tuple[int, int]) -> int:
    w, n_w = shard
    return len(range(w, n, n_w))


def _run_shard(cfg: BenchmarkConfig, difficulty: str, orms: Mapping[str, str], shard: tuple[int, int],
               episode_dir, log) -> BenchmarkResult:
    """One worker process of :func:`_run_sharded`: its scenes on its share of the envs."""
    import torch

    torch.set_num_threads(cfg.torch_threads)
    loaded = load_reconstructors(cfg, orms)
    part = BenchmarkResult.empty(list(loaded) + (["baseline"] if cfg.baseline else []))
    # One physics thread per worker: the workers are the parallelism.
    _run_difficulty(dataclasses.replace(cfg, nthread=1), difficulty, loaded, part, episode_dir, log, shard=shard)
    return part


def _run_sharded(cfg: BenchmarkConfig, difficulty: str, orms: Mapping[str, str], result: BenchmarkResult,
                 episode_dir, log) -> None:
    """``cfg.n`` scenes of ``difficulty`` in ``cfg.workers`` processes (:func:`_run_shard`), merged
    into ``result`` in scene order: a run's records do not depend on which worker finished first."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    t_start = time.perf_counter()
    n_w = min(cfg.workers, cfg.n)
    from probe.data.collect import die_with_parent

    # spawn: a fresh interpreter per worker (forking a process that holds torch's and MuJoCo's
    # threads is unsafe); a killed run leaves no worker behind still writing episodes.
    with ProcessPoolExecutor(max_workers=n_w, mp_context=multiprocessing.get_context("spawn"),
                             initializer=die_with_parent) as pool:
        # Worker 0 reports its progress (print crosses the process boundary; a caller's logger may not).
        parts = [pool.submit(_run_shard, cfg, difficulty, dict(orms), (w, n_w), episode_dir,
                             print if log is not None and w == 0 else None) for w in range(n_w)]
        parts = [p.result() for p in parts]
    by_scene = lambda r: r["scene"]  # noqa: E731
    for part in parts:
        _merge(result, part)
    for k in result.estimators:
        result.records[k].sort(key=by_scene)
        for part_name in ("obstacles", "scenes"):
            result.detection[k][part_name].sort(key=by_scene)
    result.scenes.sort(key=by_scene)
    result.episodes.sort()
    wall = time.perf_counter() - t_start
    nav_steps = sum(p.timing[difficulty]["nav_steps"] for p in parts)
    envs = sum(p.timing[difficulty]["num_envs"] for p in parts)
    env_steps = sum(p.timing[difficulty]["env_steps"] for p in parts)
    # Each worker steps its own batch: ms per env step of one worker is its wall time over its own
    # env steps, so the merged figure counts each worker's steps at its own batch size.
    result.timing[difficulty] = {**parts[0].timing[difficulty], "wall_s": wall, "scenes": int(cfg.n),
                                 "s_per_scene": wall / cfg.n, "num_envs": envs, "workers": n_w, "nav_steps": nav_steps,
                                 "env_steps": env_steps, "ms_per_env_step": 1e3 * wall * n_w / max(1, env_steps)}
    if log is not None:
        log(f"{difficulty}: {cfg.n} scenes in {wall:.1f} s ({wall / cfg.n:.3f} s/scene, {n_w} workers x "
            f"B={envs // n_w})")


def _run_difficulty(cfg, difficulty, reconstructors: Mapping[str, Reconstructor], result: BenchmarkResult,
                    episode_dir, log, shard: tuple[int, int] = (0, 1)) -> None:
    """Runs the scenes of ``difficulty`` (those of ``shard`` = (w, W): w, w + W, ...) through
    :func:`~probe.eval.rollout.run_rollouts`, scoring each finished episode
    (:func:`~probe.eval.scoring.score_episode`) into ``result``."""
    t_start = time.perf_counter()
    n_w = shard[1]
    B = min(max(1, cfg.num_envs // n_w), _shard_size(cfg.n, shard))
    hierarchy = benchmark_hierarchy(cfg, difficulty, B)
    probe_env = hierarchy.probe_env
    task, S = probe_env.task, probe_env.n_slots
    streamed: dict = {}
    if cfg.orm_online:
        streamed = {name: rec.stream(B) for name, rec in reconstructors.items()}
    if cfg.baseline:
        streamed["baseline"] = StallBaseline(BaselineConfig.from_scene_config(task.scene_config, dt=hierarchy.dt,
                                                                              n_slots=S), B, reset_key=None)
    names = list(reconstructors) + (["baseline"] if cfg.baseline else [])
    thresholds = {name: rec.settings.contact_threshold for name, rec in reconstructors.items()}
    category = CATEGORY[difficulty]
    M = len(cfg.nav_checkpoints) if cfg.controller == "policy" else 1
    last_log = [time.perf_counter()]

    def score(ep: Episode, info: dict, model_path: Path | None) -> None:
        i = int(ep.scene.tag)
        answers = dict(ep.estimates)
        if not cfg.orm_online:  # each ORM once over the finished episode
            answers.update({name: rec.episode(ep.frames).numpy() for name, rec in reconstructors.items()})
        answers = {k: answers[k] for k in names}
        preds = {k: (boxes, static, contact) for k, (contact, static, boxes) in answers.items()}
        recs, sinfo = score_episode(category, ep.touched, ep.true_boxes, ep.present, ep.static, preds,
                                    thresholds=thresholds, dt=hierarchy.dt)
        result.add_scene(recs, sinfo, {"scene": i, "difficulty": difficulty, "policy": int(ep.scene.policy)})
        if model_path is not None:
            result.episodes.append(str(_save_episode(episode_dir, difficulty, i, scene_key(cfg.seed, difficulty, i),
                                                     hierarchy.dt, model_path, ep, sinfo, answers, info)))

    # With the ORM run per finished episode, one worker thread answers and scores each episode while
    # the batch steps on: the policies' forward passes leave a core idle between physics steps.
    # One worker keeps the episodes in the order they ended, so the records are as a serial run's.
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="benchmark-orm") if not cfg.orm_online else None
    pending: list[Future] = []

    def on_episode(ep: Episode) -> None:
        i = int(ep.scene.tag)
        info = {"difficulty": difficulty, "scene": i, "policy": int(ep.scene.policy), "frames": ep.n_frames,
                "success": ep.success, "fell": ep.fell, "timeout": ep.timeout, "blowup": ep.blowup,
                "touched": ep.touched.any(0)[ep.present].tolist()}
        result.scenes.append(info)
        if ep.blowup:
            return
        model_path = None
        if episode_dir is not None and i < cfg.keep_episodes:
            # The env's compiled model is rewritten at its next reset: save it now.
            model_path = _save_model(episode_dir, difficulty, i, probe_env.sim.models[ep.env])
        if pool is None:
            score(ep, info, model_path)
        else:
            pending.append(pool.submit(score, ep.copy(), info, model_path))

    def progress(done: int) -> None:
        if log is not None and time.perf_counter() - last_log[0] > 30:
            last_log[0] = time.perf_counter()
            who = f" (worker {shard[0]} of {n_w})" if n_w > 1 else ""
            log(f"{difficulty}: {done}/{_shard_size(cfg.n, shard)} scenes{who}, {time.perf_counter() - t_start:.0f} s")

    try:
        stats = run_rollouts(hierarchy, _BenchmarkScenes(cfg, difficulty, task, M, shard), time_limit=cfg.time_limit,
                             estimators=streamed, on_episode=on_episode, progress=progress)
        for job in pending:
            job.result()  # re-raises a failed episode's error here
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    wall = time.perf_counter() - t_start
    precision = {k: (stats.precision.get(k) if cfg.orm_online else "fp32, whole episodes") for k in reconstructors}
    env_steps = stats.nav_steps * B
    result.timing[difficulty] = {"wall_s": wall, "scenes": int(cfg.n), "s_per_scene": wall / cfg.n,
                                 "num_envs": B, "nav_steps": stats.nav_steps, "env_steps": env_steps,
                                 "ms_per_env_step": 1e3 * wall / max(1, env_steps),
                                 "orm_precision": precision}
    if log is not None and n_w == 1:
        log(f"{difficulty}: {cfg.n} scenes in {wall:.1f} s ({wall / cfg.n:.3f} s/scene, B={B})")


def _save_model(directory, difficulty, index, model) -> Path:
    """The scene's compiled model as ``<difficulty>_<index>.mjb`` beside its episode."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{difficulty}_{index:04d}.mjb"
    mujoco.mj_saveModel(model, str(path), None)
    return path


def _save_episode(directory, difficulty, index, key, dt, model_path: Path, ep: Episode, sinfo, answers, info):
    directory = Path(directory)
    stem = f"{difficulty}_{index:04d}"
    rec = EpisodeRecord(
        difficulty=difficulty, scene=list(key), dt=dt, robot_pose=ep.frames["pose"].copy(),
        true_boxes=ep.true_boxes.copy(), present=ep.present.copy(), static=ep.static.copy(),
        window=sinfo["window"].copy(), perm=sinfo["perm"].copy(),
        predictions={k: {"boxes": np.asarray(b, np.float32).copy(), "contact_logit": np.asarray(c, np.float32).copy(),
                         "static_logit": np.asarray(s, np.float32).copy()} for k, (c, s, b) in answers.items()},
        qpos=ep.qpos.copy(), model_path=Path(model_path).name, info=dict(info),
        inputs={k: v.copy() for k, v in ep.frames.items()})
    return rec.save(directory / f"{stem}.npz")


# ----------------------------------------------------------------------------- reporting
def _accuracy(records: list[dict]) -> dict[str, float | None]:
    groups: dict[str, list[bool]] = {}
    for r in records:
        groups.setdefault(f"{r['category']} {r['type']}", []).append(bool(r["static_correct"]))
    order = {f"{c} {t}": i for i, (c, t) in enumerate(TABLE_ROWS)}
    return {k: float(np.mean(v)) for k, v in sorted(groups.items(), key=lambda kv: order.get(kv[0], 99))}


def summarise_result(result: BenchmarkResult, main: str | None = None) -> dict:
    """metrics.json content: ``table`` (the main estimator's Table I rows, keys
    :data:`~probe.eval.tables.TABLE_KEYS`), ``table_ci`` (with ``<metric>_ci`` 95 % half-widths),
    ``baseline_table``, ``paired`` (each other ORM's name → the main one minus it per row, paired on
    the same obstacles: :func:`probe.eval.tables.paired_deltas`), ``detection`` (the main estimator as a detector, Table I's layout,
    :func:`probe.eval.detection.summarise_detection`), per-estimator tables / detection /
    static-call accuracy / unassigned counts, episode statistics per difficulty and timing."""
    main = main or result.estimators[0]
    per = {}
    for name in result.estimators:
        summary = summarise(result.records[name])
        per[name] = {"table": metrics_table(summary), "table_ci": metrics_table(summary, with_ci=True),
                     "detection": _detection(result, name),
                     "static_accuracy": _accuracy(result.records[name]), "unassigned": result.unassigned[name]}
    episodes = {}
    for d in dict.fromkeys(s["difficulty"] for s in result.scenes):
        sc = [s for s in result.scenes if s["difficulty"] == d]
        rate = lambda key: float(np.mean([s[key] for s in sc]))  # noqa: E731
        episodes[d] = {"scenes": len(sc), "success_rate": rate("success"), "fall_rate": rate("fell"),
                       "timeout_rate": rate("timeout"), "blowups": int(sum(s["blowup"] for s in sc)),
                       "interaction_rate": float(np.mean([any(s["touched"]) for s in sc])),
                       "mean_frames": float(np.mean([s["frames"] for s in sc]))}
    total_wall = sum(v["wall_s"] for v in result.timing.values())
    total_scenes = sum(v["scenes"] for v in result.timing.values())
    out = {"estimator": main, "table": per[main]["table"], "table_ci": per[main]["table_ci"],
           "detection": per[main]["detection"]}
    if "baseline" in per and main != "baseline":
        out["baseline_table"] = per["baseline"]["table"]
    # Every other ORM (compare_orms) against the main one on the same obstacles: whether a
    # checkpoint beats another is a paired question.
    others = [n for n in result.estimators if n not in (main, "baseline")]
    if others:
        out["paired"] = {n: paired_deltas(result.records[main], result.records[n]) for n in others}
    out.update(estimators=per, episodes=episodes,
               timing={"per_difficulty": result.timing, "wall_s": total_wall,
                       "s_per_scene": total_wall / max(1, total_scenes)})
    return out


_TITLES = {"orm": "ORM", "baseline": "Non-learned baseline (stall detection, prior-mean box)"}


def _detection(result: BenchmarkResult, name: str) -> list[dict]:
    det = result.detection.get(name, {"obstacles": [], "scenes": []})
    return summarise_detection(det["obstacles"], det["scenes"], result.records[name])


def write_result(result: BenchmarkResult, output_dir: str | Path, *, main: str | None = None,
                 extra: Mapping | None = None) -> dict:
    """Writes ``metrics.json``, ``table.md`` (every estimator, then the paired differences), ``table.csv`` (main) and
    ``table_<name>.md/.csv`` per estimator, ``detection.md`` (every estimator as a detector),
    ``records.jsonl`` and ``scenes.jsonl``; returns the metrics dict. ``extra`` is merged into metrics.json (config, seeds)."""
    out = Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    main = main or result.estimators[0]
    metrics = summarise_result(result, main)
    metrics.update(extra or {})
    atomic_write_json(str(out / "metrics.json"), json_ready(metrics))
    sections = []
    for name in result.estimators:
        summary = summarise(result.records[name])
        write_tables(summary, markdown_path=out / f"table_{name}.md", csv_path=out / f"table_{name}.csv")
        if name == main:
            write_tables(summary, csv_path=out / "table.csv")
        sections.append(f"## {_TITLES.get(name, name)}\n\n{table_markdown(summary)}")
    for name, rows in metrics.get("paired", {}).items():
        sections.append(f"## {_TITLES.get(main, main)} − {name}, paired\n\n"
                        f"{paired_markdown(rows, _TITLES.get(main, main), name)}")
    (out / "table.md").write_text("\n".join(sections), encoding="utf-8")
    (out / "detection.md").write_text("\n".join(
        detection_markdown(metrics["estimators"][name]["detection"], title=_TITLES.get(name, name))
        for name in result.estimators), encoding="utf-8")
    with open(out / "records.jsonl", "w", encoding="utf-8") as f:
        for name in result.estimators:
            for r in result.records[name]:
                f.write(json.dumps(json_ready({"estimator": name, **r})) + "\n")
    with open(out / "scenes.jsonl", "w", encoding="utf-8") as f:
        for s in result.scenes:
            f.write(json.dumps(json_ready(s)) + "\n")
    return metrics


def json_ready(o):
    """JSON-ready copy: NumPy scalars/arrays to Python, non-finite floats to None (strict JSON)."""
    if isinstance(o, Mapping):
        return {str(k): json_ready(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_ready(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_ready(o.tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(float(o)) else None
    if isinstance(o, Path):
        return str(o)
    return o
