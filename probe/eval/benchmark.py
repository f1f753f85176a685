"""The simulation benchmark of PROBE (paper §V, Table I): the hierarchy on fresh scenes, the ORM
online, per-obstacle metrics at the end of each contact window.

Per difficulty, ``n`` fresh scenes run through π_nav over π_loc (25 Hz over 50 Hz,
:class:`~probe.policies.hierarchy.NavigationEnv`), ``num_envs`` at a time in lockstep; a scene
that ends (goal, fall, T_max) is replaced by the next one at once (partial reset), so no env idles
while the slowest scene of a batch finishes. At every 25 Hz step every *estimator* — the ORM, run
by :class:`~probe.orm.StreamingORM` and reset per scene through its mask, and the non-learned
:class:`~probe.eval.baseline.StallBaseline` — consumes the step's proprioception, and its outputs
are recorded beside the ground-truth labels. Estimators only observe: several ORMs (the input-set
ablation) are scored on exactly the same trajectories in one pass.

Frames: frame ``j`` of a scene is the observation at 50 Hz control step ``2j`` (the reset
observation for ``j = 0``), i.e. the state in which π_nav issues its ``j``-th command; the
terminal observation is not a frame. This is the layout of the training dataset
(:mod:`probe.data.recording`, ``record_every = 2``), so the ORM sees at evaluation the steps it
was trained on.

Scoring a finished scene (:func:`score_episode`): contact windows from the recorded touch flags
(:func:`probe.envs.labels.contact_windows`); predicted slot ``k`` is the ``k``-th obstacle whose
window opens (:func:`probe.orm.first_contact_order`, the rule the ORM was trained with); the
metrics of :func:`probe.eval.metrics.metrics_at_final` at each obstacle's ``t_final``; Table I
types by :func:`probe.eval.tables.static_type_labels`. An obstacle touched after all of an
estimator's slots are taken (e.g. the third box of a Hard scene for an ORM with N_max = 2) has
no prediction: it is left out of that estimator's rows and counted as ``unassigned``. Scenes that
end in a physics blow-up are dropped (counted).

Seed streams. Scene ``i`` of difficulty ``d`` (index in :data:`~probe.envs.scenes.DIFFICULTIES`)
is sampled from ``numpy.random.RandomState([EVAL_SCENE_TAG, seed, d, i])`` (:func:`scene_key`):
MT19937 seeded by ``init_by_array`` with a 4-word key. Everything PROBE trains on seeds its
scene generators with a single 32-bit integer — π_loc/π_nav training (``ProbeEnv``: one
``RandomState(uint32)`` per env, continued across episodes) and the ORM dataset
(``RandomState(scene_seed)`` per episode, :mod:`probe.data.recording`) — which MT19937 expands by
``init_genrand``; the two seeding paths give unrelated generator states, so no benchmark scene
replays a training scene, whatever seeds those runs used. A scene depends only on ``(seed, d,
i)``, not on the batch size or on which env runs it. Per-env streams of the benchmark env (the
base pushes of domain randomisation, ``env.rng``) come from ``derive_seeds(seed, 1,
STREAM_EVAL_ENV + d)``; they do depend on the batching. π_nav policy of scene ``i``:
``nav_checkpoints[i % M]`` (round robin).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Literal, Mapping, Sequence

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import ExplorationType, TransformedEnv, set_exploration_type

from probe.checkpoint import atomic_write_json, file_sha256
from probe.data.augment import MirrorCorridor, mirror_joint_map
from probe.envs.factory import EnvConfig, build_env
from probe.envs.labels import contact_windows
from probe.envs.scenes import DIFFICULTIES
from probe.eval.baseline import BaselineConfig, StallBaseline
from probe.eval.figures import EpisodeRecord
from probe.eval.metrics import BOX_FIELDS, metrics_at_final
from probe.eval.tables import (
    TABLE_ROWS,
    metrics_table,
    records_from_final,
    static_type_labels,
    summarise,
    table_markdown,
    write_tables,
)
from probe.orm.slots import first_contact_order
from probe.seeding import derive_seeds

__all__ = [
    "EVAL_SCENE_TAG",
    "STREAM_EVAL_ENV",
    "BenchmarkConfig",
    "BenchmarkResult",
    "ForwardCommand",
    "RoundRobinNavigator",
    "scene_key",
    "build_benchmark_env",
    "score_episode",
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
_CATEGORY = {"easy": "Easy", "medium": "Medium", "hard": "Hard"}
# Per-frame inputs saved with kept episodes (the ORM's channels and the baseline's command).
_INPUT_DIMS = {"joint_pos": 12, "joint_vel": 12, "joint_torque": 12, "pose": 3, "command": 3}


@dataclass
class BenchmarkConfig:
    """What the benchmark runs (the ``eval_benchmark`` recipe's config, less ``output_dir``).

    ``controller``: ``"policy"`` (π_nav checkpoints over π_loc) or ``"scripted"`` (a stand-in: the
    open-loop trot driven straight ahead at ``scripted_speed`` with a heading hold; no checkpoint
    needed). ``orm_checkpoint``: "" evaluates the baseline only. ``n``: scenes per difficulty.
    ``keep_episodes``: the first k scenes of each difficulty are saved whole (for figures).
    """

    seed: int = 3000
    controller: Literal["policy", "scripted"] = "policy"
    loc_checkpoint: str = "probe/checkpoints/locomotion/pi_loc.pt"
    nav_checkpoints: list[str] = field(default_factory=lambda: [
        "probe/checkpoints/navigation/nav1.pt", "probe/checkpoints/navigation/nav2.pt",
        "probe/checkpoints/navigation/nav3.pt"])
    orm_checkpoint: str = "probe/checkpoints/orm/orm.pt"
    baseline: bool = True
    difficulties: list[str] = field(default_factory=lambda: ["easy", "medium", "hard"])
    n: int = 1000
    num_envs: int = 64
    nthread: int = 2
    time_limit: float = 60.0
    domain_randomization: bool = True
    scripted_speed: float = 0.3
    orm_precision: Literal["fp32", "bf16", "int8", "auto"] = "fp32"  # StreamingORM's; timing records the resolved one
    # False: run each ORM once over each finished episode (one causal forward, fp32, as rescoring does)
    # instead of streaming it step by step. The ORM only observes, so the answers are the online
    # ones (to float32 rounding) at a fraction of the cost; orm_precision then does not apply.
    orm_online: bool = True
    # Estimators (ORM names: "orm", or those passed to evaluate) run with mirror test-time averaging
    # (probe.orm.MirrorAveragedStream): each scene is also read reflected about the corridor's
    # centre line and the two answers averaged, at twice the ORM's cost.
    mirror_average: list[str] = field(default_factory=list)
    # ORM name → half-life (s) of the causal filter on its box estimate (probe.orm.SmoothedStream),
    # applied after mirror averaging; names not listed are not filtered.
    smooth_half_life: dict[str, float] = field(default_factory=dict)
    keep_episodes: int = 2
    torch_threads: int = 1


def scene_key(seed: int, difficulty: str, index: int) -> list[int]:
    """The ``RandomState`` key of benchmark scene ``index`` of ``difficulty`` (see module doc)."""
    if difficulty not in DIFFICULTIES:
        raise ValueError(f"difficulty must be one of {DIFFICULTIES}, got {difficulty!r}")
    for name, v in (("seed", seed), ("index", index)):
        if not (isinstance(v, (int, np.integer)) and 0 <= v < 2 ** 32):
            raise ValueError(f"{name} must be an integer in [0, 2**32), got {v!r}")
    return [EVAL_SCENE_TAG, int(seed), DIFFICULTIES.index(difficulty), int(index)]


# ----------------------------------------------------------------------------- controllers
class ForwardCommand(TensorDictModuleBase):
    """Scripted π_nav stand-in: ``command = (speed, 0, clip(yaw_sign · yaw_gain · (−yaw), ±limit))``.

    Walks straight down the corridor holding the start heading, so the robot meets whatever box
    lies on its line; it neither avoids nor goes around anything. For tests and for runs without
    π_nav checkpoints. ``yaw_sign = −1`` because the open-loop :class:`~probe.policies.gait.TrotGait`
    turns clockwise on a positive yaw-rate command (see ``probe.data.scripted``); set 1 for a gait
    that follows the env's convention (ω > 0 = counter-clockwise).
    """

    def __init__(self, speed: float = 0.3, yaw_gain: float = 1.5, limit: float = 0.4, yaw_sign: float = -1.0):
        super().__init__()
        self.speed, self.yaw_gain, self.limit, self.yaw_sign = float(speed), float(yaw_gain), float(limit), float(yaw_sign)
        self.in_keys, self.out_keys = ["pose"], ["command"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        yaw = td.get("pose")[..., 2]
        lim = self.limit
        cmd = torch.stack([torch.full_like(yaw, self.speed).clamp(-lim, lim), torch.zeros_like(yaw),
                           (-self.yaw_sign * self.yaw_gain * yaw).clamp(-lim, lim)], -1)
        td.set("command", cmd)
        return td


class RoundRobinNavigator(TensorDictModuleBase):
    """Several π_nav actors over one batch: scene ``b`` follows ``actors[td[index_key][b]]``.

    Every actor runs on the whole batch (an MLP on the history: cheap next to the physics) and
    the commands are picked per scene, so the batch never splits into sub-batches.
    """

    def __init__(self, actors: Sequence[TensorDictModuleBase], index_key: str = "policy_index"):
        super().__init__()
        if not actors:
            raise ValueError("RoundRobinNavigator needs at least one actor")
        self.actors = torch.nn.ModuleList(actors)
        self.index_key = index_key
        self.in_keys = sorted({k for a in actors for k in a.in_keys}, key=str) + [index_key]
        self.out_keys = ["command"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        idx = td.get(self.index_key).reshape(-1)
        inputs = td.select(*[k for k in self.in_keys if k != self.index_key])
        command = None
        for k, actor in enumerate(self.actors):
            c = actor(inputs.clone(False)).get("command")
            command = c if command is None else torch.where((idx == k)[:, None], c, command)
        td.set("command", command)
        return td


def build_benchmark_env(cfg: BenchmarkConfig, difficulty: str, num_envs: int):
    """(env, probe_env, navigator) for one difficulty: a 25 Hz env whose step takes ``command``.

    ``policy``: π_loc from ``loc_checkpoint`` under π_nav's history transform; the navigator runs
    the ``nav_checkpoints`` round robin by ``policy_index``. ``scripted``: the trot under
    :class:`ForwardCommand`.
    """
    from probe.policies.gait import TrotGait
    from probe.policies.hierarchy import NavigationEnv

    d = DIFFICULTIES.index(difficulty)
    env_seed = int(derive_seeds(cfg.seed, 1, stream=STREAM_EVAL_ENV + d)[0])
    env_cfg = EnvConfig(task="navigation", num_envs=num_envs, nthread=cfg.nthread, difficulty=[difficulty],
                        time_limit=cfg.time_limit, domain_randomization=cfg.domain_randomization)
    if cfg.controller == "scripted":
        probe_env = build_env(env_cfg, env_seed)
        env = NavigationEnv(TransformedEnv(probe_env), TrotGait(out_key="action"))
        return env, probe_env, ForwardCommand(cfg.scripted_speed)
    if cfg.controller != "policy":
        raise ValueError(f"controller must be 'policy' or 'scripted', got {cfg.controller!r}")
    from probe.policies.locomotion import load_locomotion_policy, loc_transforms
    from probe.policies.navigation import load_navigation_policy, nav_transforms

    if not cfg.nav_checkpoints:
        raise ValueError("nav_checkpoints: controller=policy needs at least one π_nav checkpoint")
    loc, _ = load_locomotion_policy(cfg.loc_checkpoint)
    if loc.config.action_scale != env_cfg.action_scale:
        raise ValueError(f"{cfg.loc_checkpoint}: π_loc was trained with action_scale {loc.config.action_scale}, "
                         f"the benchmark env uses {env_cfg.action_scale}")
    navs = [load_navigation_policy(p)[0] for p in cfg.nav_checkpoints]
    ref = navs[0].config
    for path, nav in zip(cfg.nav_checkpoints, navs):
        if (nav.config.history_steps, nav.config.stride) != (ref.history_steps, ref.stride):
            raise ValueError(f"{path}: π_nav history ({nav.config.history_steps} steps, stride {nav.config.stride}) "
                             f"differs from {cfg.nav_checkpoints[0]}'s ({ref.history_steps}, {ref.stride}); "
                             "the round robin shares one history transform")
    probe_env = build_env(env_cfg, env_seed)
    base = TransformedEnv(probe_env, loc_transforms(loc.config.history))
    env = TransformedEnv(NavigationEnv(base, loc.deployed), nav_transforms(ref))
    return env, probe_env, RoundRobinNavigator([n.actor for n in navs])


# ----------------------------------------------------------------------------- estimators
class _Estimator:
    """Uniform adapter: ``step(frame (batch [B]), is_init (B,)) → (contact (B,K), static (B,K), boxes (B,K,5))``.

    An ``offline`` estimator is not stepped: ``episode(inputs)`` answers a finished episode at once,
    ``inputs`` channel → (T, d) → ``(contact (T, K), static (T, K), boxes (T, K, 5))``.
    """

    n_slots: int
    offline = False

    def step(self, frame: TensorDictBase, is_init: torch.Tensor):
        raise NotImplementedError


class _EpisodeORMEstimator(_Estimator):
    """An ORM run once over each finished episode (``orm_online: false``), as :func:`orm_estimator` runs it."""

    offline = True

    def __init__(self, orm, mirror_average: bool = False, half_life: float = 0.0):
        from probe.orm import ORM

        self.net = (orm.module if isinstance(orm, ORM) else orm).eval()
        self.mirror_average, self.half_life = mirror_average, half_life
        self.n_slots = self.net.config.n_slots

    def episode(self, inputs: Mapping[str, np.ndarray]):
        return _episode_answer(self.net, inputs, self.mirror_average, self.half_life)


class _ORMEstimator(_Estimator):
    def __init__(self, orm, batch_size: int, precision: str, mirror_average: bool = False, half_life: float = 0.0):
        """``half_life``: of the box filter, in steps (0: none)."""
        from probe.orm import MirrorAveragedStream, SmoothedStream, StreamingORM

        if mirror_average:
            index, sign = mirror_joint_map()
            self.stream = MirrorAveragedStream(orm.eval(), batch_size, joint_index=index, joint_sign=sign,
                                               precision=precision, reset_key=None)
        else:
            self.stream = StreamingORM(orm.eval(), batch_size=batch_size, precision=precision, reset_key=None)
        if half_life > 0:
            self.stream = SmoothedStream(self.stream, half_life, reset_key=None)
        self.channels = orm.config.channels  # env keys carry the channel names (torchrl_env.py)
        self.n_slots = orm.config.n_slots

    def step(self, frame, is_init):
        if bool(is_init.all()):
            self.stream.reset()  # mask-free fast path
        elif bool(is_init.any()):
            self.stream.reset(is_init)
        contact, static, pose, size = self.stream.step(*(frame.get(c) for c in self.channels))[:4]
        return contact, static, torch.cat([pose, size], -1)


class _BaselineEstimator(_Estimator):
    def __init__(self, config: BaselineConfig, batch_size: int):
        self.module = StallBaseline(config, batch_size, reset_key=None)
        self.n_slots = config.n_slots

    def step(self, frame, is_init):
        if bool(is_init.any()):
            self.module.reset(is_init)
        contact, static, pose, size = self.module.step(frame.get("pose"), frame.get("command"))
        return contact, static, torch.cat([pose, size], -1)


# ----------------------------------------------------------------------------- scoring
def score_episode(category: str, touched, true_boxes, present, static, predictions: Mapping[str, tuple]):
    """Per-obstacle records of one finished scene, for every estimator.

    Args:
        category: "Easy" | "Medium" | "Hard".
        touched: (T, S) bool touch flags per frame (the env's label, with memory).
        true_boxes: (T, S, 5) ground-truth (x, y, yaw, w, l) per frame.
        present, static: (S,) bool.
        predictions: name → (boxes (T, K, 5), static_logit (T, K)), slot k = k-th obstacle touched.
    Returns:
        ``(records, info)``: records = name → list of :func:`~probe.eval.tables.records_from_final`
        dicts (plus ``static_pred`` / ``static_correct``: the estimator's static call at t_final,
        logit > 0); info = {"perm": (S,) scene slot of each predicted slot, "window": (T, S) bool,
        "unassigned": name → obstacles touched beyond the estimator's slots}.
    """
    touched = np.asarray(touched, dtype=bool)
    true_boxes = np.asarray(true_boxes, dtype=np.float64)
    present, static = np.asarray(present, dtype=bool), np.asarray(static, dtype=bool)
    T, S = touched.shape
    window = contact_windows(touched)
    perm = first_contact_order(torch.from_numpy(window)).numpy()
    types = static_type_labels(static, true_boxes[0, :, 0], category=category, present=present)
    records, unassigned = {}, {}
    for name, (boxes, static_logit) in predictions.items():
        boxes, static_logit = np.asarray(boxes, dtype=np.float64), np.asarray(static_logit, dtype=np.float64)
        K = boxes.shape[1]
        if boxes.shape != (T, K, 5) or static_logit.shape != (T, K):
            raise ValueError(f"predictions['{name}']: boxes must be (T={T}, K, 5) and static_logit (T, K), "
                             f"got {boxes.shape} and {static_logit.shape}")
        k = min(K, S)
        pred = np.full((T, S, 5), np.nan)
        logit = np.full((T, S), np.nan)
        pred[:, perm[:k]] = boxes[:, :k]
        logit[:, perm[:k]] = static_logit[:, :k]
        assigned = np.zeros(S, dtype=bool)
        assigned[perm[:k]] = True
        final = metrics_at_final(pred, true_boxes, window)
        unassigned[name] = int((final.valid & ~assigned & present).sum())
        recs = records_from_final(final, category, np.where(assigned, types, ""))
        for rec in recs:
            called = bool(logit[rec["t_final"], rec["obstacle"]] > 0)
            rec["static_pred"] = called
            rec["static_correct"] = called == bool(static[rec["obstacle"]])
        records[name] = recs
    return records, {"perm": perm, "window": window, "unassigned": unassigned}


#: An offline estimator: a saved episode → (boxes (T, K, 5), static_logit (T, K)), slot k = k-th touched.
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
    return _score_saved(paths, extra, saved)[0]


def _score_saved(paths, extra, saved) -> tuple[dict[str, list[dict]], dict[str, int]]:
    """:func:`score_saved_episodes`, and the unassigned obstacles per estimator."""
    extra = dict(extra or {})
    out: dict[str, list[dict]] = {}
    unassigned: dict[str, int] = {}
    for path in paths:
        rec = EpisodeRecord.load(path)
        names = list(rec.predictions) if saved is None else list(saved)
        missing = [k for k in names if k not in rec.predictions]
        if missing:
            raise ValueError(f"{path}: holds no predictions of {missing} (saved: {sorted(rec.predictions)})")
        clash = sorted(set(extra) & set(names))
        if clash:
            raise ValueError(f"{path}: extra estimators {clash} have the names of estimators saved in the episode")
        preds = {k: (rec.predictions[k]["boxes"], rec.predictions[k]["static_logit"]) for k in names}
        preds.update({name: fn(rec) for name, fn in extra.items()})
        # The saved contact windows stand in for the touch flags: a window runs from the box's first
        # touch to the last touch of any box, so the windows of the windows are the windows.
        records, info = score_episode(_CATEGORY[rec.difficulty], rec.window, rec.true_boxes, rec.present, rec.static,
                                      preds)
        tags = {"scene": int(rec.scene[-1]), "difficulty": rec.difficulty}  # scene_key(...)[-1]: the index
        if "policy" in rec.info:
            tags["policy"] = int(rec.info["policy"])
        for name, rs in records.items():
            for r in rs:
                r.update(tags)
            out.setdefault(name, []).extend(rs)
            unassigned[name] = unassigned.get(name, 0) + info["unassigned"][name]
    return out, unassigned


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


def orm_estimator(orm, *, mirror_average: bool = True, half_life: float = 0.0) -> OfflineEstimator:
    """An :data:`OfflineEstimator` that runs ``orm`` (an :class:`~probe.orm.ORM` or ``ORMNet``) on a
    saved episode's inputs, as ``eval_benchmark`` streams it online.

    For comparing checkpoints on the same rollouts without simulating again: the ORM does not steer
    the robot, so its answer on the saved inputs is the answer it would have given in the run. One
    causal forward over the whole episode (what :class:`~probe.orm.StreamingORM` computes step by
    step); ``mirror_average`` also runs the reflected episode and combines the two looks with
    :func:`~probe.orm.mirror_average.combine_looks` (``eval_benchmark``'s ``mirror_average``);
    ``half_life`` (steps, 0: none) filters the boxes with :func:`~probe.orm.smooth_boxes`
    (``eval_benchmark``'s ``smooth_half_life``, there in seconds).
    """
    model = _EpisodeORMEstimator(orm, mirror_average, half_life)
    channels = model.net.config.channels

    def estimate(record: EpisodeRecord):
        missing = [c for c in channels if c not in record.inputs]
        if missing:
            raise ValueError(f"{record.source_dir}: episode {record.scene} holds no input(s) {missing} "
                             f"(saved inputs: {sorted(record.inputs)})")
        _, static, boxes = model.episode(record.inputs)
        return boxes, static

    return estimate


@torch.no_grad()
def _episode_answer(net, inputs: Mapping[str, np.ndarray], mirror_average: bool, half_life: float):
    """``net`` (an ``ORMNet``) over one whole episode: inputs channel → (T, d) → ``(contact (T, K),
    static (T, K), boxes (T, K, 5))`` float32 numpy, mirror-averaged and filtered as streamed."""
    from probe.orm import smooth_boxes
    from probe.orm.mirror_average import combine_looks

    cfg = net.config
    td = TensorDict({c: torch.as_tensor(np.asarray(inputs[c]), dtype=torch.float32)[None] for c in cfg.channels},
                    [1, len(inputs[cfg.channels[0]])])
    batch = torch.cat([td, MirrorCorridor(1.0)(td.clone())]) if mirror_average else td  # both looks in one forward
    raw = net(*(batch[c] for c in cfg.channels))
    outs = [[o[b] for o in raw] for b in range(batch.shape[0])]
    contact, static, pose, size = (combine_looks(*outs, cfg) if mirror_average else outs[0])[:4]
    boxes = smooth_boxes(torch.cat([pose, size], -1), contact, half_life)
    return contact.numpy(), static.numpy(), boxes.numpy()


# ----------------------------------------------------------------------------- running
@dataclass
class BenchmarkResult:
    """What :func:`evaluate` returns.

    ``records``: estimator → per-obstacle records (all difficulties); ``scenes``: one dict per
    scene (difficulty, index, policy, frames, success, fell, timeout, blowup, touched);
    ``unassigned``: estimator → count; ``timing``: difficulty → wall time and step counts;
    ``episodes``: the saved :class:`~probe.eval.figures.EpisodeRecord` paths.
    """

    estimators: list[str]
    records: dict[str, list[dict]]
    scenes: list[dict]
    unassigned: dict[str, int]
    timing: dict[str, dict]
    episodes: list[str]


def _load_orms(orms: Mapping[str, str]) -> dict:
    from probe.orm import load_orm_checkpoint

    return {name: load_orm_checkpoint(path) for name, path in orms.items()}


def run_fingerprint(cfg: BenchmarkConfig, orms: Mapping[str, str]) -> dict:
    """What fixes a difficulty's results: the config (less threads) and every checkpoint by content."""
    conf = {k: v for k, v in asdict(cfg).items() if k not in ("nthread", "torch_threads")}
    paths = dict(orms) | ({"loc": cfg.loc_checkpoint} | {f"nav{i}": p for i, p in enumerate(cfg.nav_checkpoints)}
                          if cfg.controller == "policy" else {})
    return {"config": conf, "sha256": {k: file_sha256(p) for k, p in paths.items()}}


def _part_path(state_dir: Path, difficulty: str) -> Path:
    return Path(state_dir) / f"{difficulty}.json"


def _load_part(path: Path, fingerprint: dict, names: list[str]) -> BenchmarkResult | None:
    """A finished difficulty saved by an earlier run of the same benchmark, else None."""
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
                           saved["timing"], saved["episodes"])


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


def _merge(into: BenchmarkResult, part: BenchmarkResult) -> None:
    for k in into.estimators:
        into.records[k].extend(part.records[k])
        into.unassigned[k] += part.unassigned[k]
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
    for field_name in ("mirror_average", "smooth_half_life"):
        unknown = sorted(set(getattr(cfg, field_name)) - set(orms))
        if unknown:
            raise ValueError(f"{field_name} names {unknown}, which are not ORMs of this run ({sorted(orms)})")
    bad = {k: v for k, v in cfg.smooth_half_life.items() if not (isinstance(v, (int, float)) and 0 <= v < math.inf)}
    if bad:
        raise ValueError(f"smooth_half_life must map ORM names to half-lives in seconds >= 0, got {bad}")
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
    loaded = _load_orms(orms)
    names = list(loaded) + (["baseline"] if cfg.baseline else [])
    result = BenchmarkResult(names, {k: [] for k in names}, [], {k: 0 for k in names}, {}, [])
    fingerprint = run_fingerprint(cfg, orms) if state_dir is not None else None
    for difficulty in cfg.difficulties:
        part = None
        if state_dir is not None:
            part = _load_part(_part_path(state_dir, difficulty), fingerprint, names)
            if part is not None and log is not None:
                log(f"{difficulty}: resumed from {_part_path(state_dir, difficulty)}")
        if part is None:
            part = BenchmarkResult(names, {k: [] for k in names}, [], {k: 0 for k in names}, {}, [])
            _run_difficulty(cfg, difficulty, loaded, part, episode_dir, log)
            if state_dir is not None:
                # Through JSON and back, so that a fresh difficulty and a resumed one are the same data.
                # NaN stays NaN here (json_ready would make it None), as the records hold it.
                saved = _json_round_trip(
                    {"fingerprint": fingerprint, "estimators": names, "records": part.records, "scenes": part.scenes,
                     "unassigned": part.unassigned, "timing": part.timing, "episodes": part.episodes})
                atomic_write_json(str(_part_path(state_dir, difficulty)), saved)
                part = _part_from(saved)
        _merge(result, part)
    return result


#: The BenchmarkConfig fields that fix the rollouts (scenes, policies, physics); the rest choose estimators.
ROLLOUT_FIELDS = ("seed", "controller", "loc_checkpoint", "nav_checkpoints", "n", "num_envs", "time_limit",
                  "domain_randomization", "scripted_speed")


def rescore(cfg: BenchmarkConfig, orms: Mapping[str, str] | None, rollouts_dir: str | Path, *,
            log: Callable[[str], None] | None = print) -> BenchmarkResult:
    """The benchmark of ``cfg`` scored on the rollouts of an earlier :func:`evaluate` run, without simulating.

    The ORM only observes, so its answer on a saved episode's inputs is the one it would have
    given online (:func:`orm_estimator`; ``cfg.mirror_average`` and ``cfg.smooth_half_life`` apply
    as in :func:`evaluate`); the baseline is the run's own saved answer. A new checkpoint gets its
    Table I on the very same scenes at the ORM's cost alone.

    Args:
        orms: estimator name → ORM checkpoint, as for :func:`evaluate`.
        rollouts_dir: the earlier run's ``output_dir``, as ``eval_benchmark`` writes it:
            ``metrics.json`` (its config), ``scenes.jsonl`` and ``episodes/`` holding every scene
            that did not blow up (``keep_episodes >= n``). Its :data:`ROLLOUT_FIELDS` must equal
            ``cfg``'s, its π_loc and π_nav checkpoints must be ``cfg``'s by content (where its
            ``partial/`` records them), and it must cover ``cfg.difficulties``.
    Returns:
        A :class:`BenchmarkResult` whose ``scenes`` are the run's and whose ``timing`` is the
        rescoring's (``rescored_from`` names the run); ``episodes`` is empty.
    """
    from probe.orm import load_orm_checkpoint

    src = Path(rollouts_dir)
    orms = _checked_estimators(cfg, orms)
    metrics_path, scenes_path = src / "metrics.json", src / "scenes.jsonl"
    for path in (metrics_path, scenes_path):
        if not path.is_file():
            raise ValueError(f"rollouts_from: {path} is missing; give the output_dir of a finished eval_benchmark run")
    ran = json.loads(metrics_path.read_text(encoding="utf-8")).get("config", {})
    for name in ROLLOUT_FIELDS:
        if ran.get(name) != _json_round_trip(getattr(cfg, name)):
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

    def offline(orm, mirror: bool, half_life_s: float) -> OfflineEstimator:
        # The filter's half-life is in steps of the episode's own dt, as _run_difficulty converts it.
        return lambda rec: orm_estimator(orm, mirror_average=mirror, half_life=half_life_s / rec.dt)(rec)

    extra = {name: offline(load_orm_checkpoint(path), name in cfg.mirror_average, cfg.smooth_half_life.get(name, 0.0))
             for name, path in orms.items()}
    saved = ["baseline"] if cfg.baseline else []  # the only estimator taken from the run's own answers
    names = list(orms) + saved
    result = BenchmarkResult(names, {k: [] for k in names}, [], {k: 0 for k in names}, {}, [])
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
            records, unassigned = _score_saved([path], extra, saved)
            for name in names:
                result.records[name].extend(records.get(name, []))
                result.unassigned[name] += unassigned.get(name, 0)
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


@torch.no_grad()
def _run_difficulty(cfg, difficulty, orms, result: BenchmarkResult, episode_dir, log) -> None:
    t_start = time.perf_counter()
    B = min(cfg.num_envs, cfg.n)
    env, probe_env, navigator = build_benchmark_env(cfg, difficulty, B)
    task, S = probe_env.task, probe_env.n_slots
    nav_dt = float(env.dt) if hasattr(env, "dt") else float(env.base_env.dt)
    T_max = int(math.ceil(cfg.time_limit / nav_dt - 1e-6))
    estimators: dict[str, _Estimator] = {
        name: (_ORMEstimator(orm, B, cfg.orm_precision, name in cfg.mirror_average,
                             cfg.smooth_half_life.get(name, 0.0) / nav_dt) if cfg.orm_online else
               _EpisodeORMEstimator(orm, name in cfg.mirror_average, cfg.smooth_half_life.get(name, 0.0) / nav_dt))
        for name, orm in orms.items()}
    if cfg.baseline:
        bcfg = BaselineConfig.from_scene_config(task.scene_config, dt=nav_dt, n_slots=S)
        estimators["baseline"] = _BaselineEstimator(bcfg, B)
    streamed = {k: e for k, e in estimators.items() if not e.offline}  # stepped with the scenes
    episodic = {k: e for k, e in estimators.items() if e.offline}  # run once per finished episode
    category = _CATEGORY[difficulty]
    M = len(cfg.nav_checkpoints) if cfg.controller == "policy" else 1
    nq = probe_env.sim.nominal.nq

    # Per-env buffers of the running scene, frame-indexed: (B, T_max, ...).
    buf_touched = np.zeros((B, T_max, S), dtype=bool)
    buf_true = np.zeros((B, T_max, S, 5), dtype=np.float32)
    buf_pose = np.zeros((B, T_max, 3), dtype=np.float32)
    buf_qpos = np.zeros((B, T_max, nq), dtype=np.float32)
    buf_inputs = {k: np.zeros((B, T_max, d), dtype=np.float32) for k, d in _INPUT_DIMS.items()}
    buf_pred = {k: np.zeros((B, T_max, e.n_slots, 5), dtype=np.float32) for k, e in estimators.items()}
    buf_static = {k: np.zeros((B, T_max, e.n_slots), dtype=np.float32) for k, e in estimators.items()}
    buf_contact = {k: np.zeros((B, T_max, e.n_slots), dtype=np.float32) for k, e in estimators.items()}

    present0 = np.zeros((B, S), dtype=bool)  # the running scene's boxes (fixed per episode)
    static0 = np.zeros((B, S), dtype=bool)
    scene_of = np.full(B, -1, dtype=np.int64)  # benchmark scene index run by each env, −1 idle
    next_scene = 0

    def assign(b: int) -> None:
        nonlocal next_scene
        if next_scene >= cfg.n:
            scene_of[b] = -1
            return
        key = scene_key(cfg.seed, difficulty, next_scene)
        probe_env.queue_episode(b, task.sample_episode(np.random.RandomState(key)))
        scene_of[b] = next_scene
        next_scene += 1

    for b in range(B):
        assign(b)
    td = env.reset()
    is_init = torch.ones(B, dtype=torch.bool)
    t = np.zeros(B, dtype=np.int64)
    rows = np.arange(B)
    steps = 0
    done_scenes = 0
    last_log = time.perf_counter()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        while (scene_of >= 0).any():
            frame = td.get("low_level")[:, -1]
            ob_pose, ob_size = frame.get("obstacles_pose"), frame.get("obstacles_size")
            buf_true[rows, t] = torch.cat([ob_pose, ob_size], -1).numpy()
            buf_touched[rows, t] = frame.get("obstacles_touched").numpy()
            buf_pose[rows, t] = frame.get("pose").numpy()
            buf_qpos[rows, t] = probe_env.sim.qpos
            for k, buf in buf_inputs.items():
                buf[rows, t] = frame.get(k).numpy()
            for name, est in streamed.items():
                contact, static, boxes = est.step(frame, is_init)
                buf_contact[name][rows, t] = contact.float().numpy()
                buf_static[name][rows, t] = static.float().numpy()
                buf_pred[name][rows, t] = boxes.float().numpy()
            if bool(is_init.any()):
                idx = is_init.numpy()
                present0[idx] = frame.get("obstacles_present").numpy()[idx]
                static0[idx] = frame.get("obstacles_static").numpy()[idx]
            td.set("policy_index", torch.from_numpy(np.where(scene_of >= 0, scene_of % M, 0)))
            td = navigator(td)
            nxt = env.step(td).get("next")
            steps += 1
            t += 1
            done = nxt.get("done").reshape(-1).numpy() | (t >= T_max)
            is_init = torch.zeros(B, dtype=torch.bool)
            if not done.any():
                td = nxt
                continue
            ended = np.flatnonzero(done)
            for b in ended:
                i = int(scene_of[b])
                if i < 0:
                    continue
                n_frames = int(t[b])
                blowup = bool(nxt.get("physics_blowup")[b, 0])
                success = bool(nxt.get("success")[b, 0])
                info = {"difficulty": difficulty, "scene": i, "policy": int(i % M), "frames": n_frames,
                        "success": success, "fell": bool(nxt.get("terminated")[b, 0]) and not success,
                        "timeout": bool(nxt.get("truncated")[b, 0]) and not blowup, "blowup": blowup,
                        "touched": buf_touched[b, :n_frames].any(0)[present0[b]].tolist()}
                result.scenes.append(info)
                done_scenes += 1
                if blowup:
                    continue
                if episodic:
                    inputs = {k: v[b, :n_frames] for k, v in buf_inputs.items()}
                    for name, est in episodic.items():
                        (buf_contact[name][b, :n_frames], buf_static[name][b, :n_frames],
                         buf_pred[name][b, :n_frames]) = est.episode(inputs)
                preds = {k: (buf_pred[k][b, :n_frames], buf_static[k][b, :n_frames]) for k in estimators}
                recs, sinfo = score_episode(category, buf_touched[b, :n_frames], buf_true[b, :n_frames],
                                            present0[b], static0[b], preds)
                for k, rs in recs.items():
                    for r in rs:
                        r.update(scene=i, difficulty=difficulty, policy=int(i % M))
                    result.records[k].extend(rs)
                    result.unassigned[k] += sinfo["unassigned"][k]
                if episode_dir is not None and i < cfg.keep_episodes:
                    result.episodes.append(str(_save_episode(
                        episode_dir, difficulty, i, scene_key(cfg.seed, difficulty, i), nav_dt, probe_env.sim.models[b],
                        buf_pose[b, :n_frames], buf_true[b, :n_frames], present0[b], static0[b], sinfo,
                        {k: (buf_pred[k][b, :n_frames], buf_contact[k][b, :n_frames], buf_static[k][b, :n_frames])
                         for k in estimators}, buf_qpos[b, :n_frames],
                        {k: v[b, :n_frames] for k, v in buf_inputs.items()}, info)))
            for b in ended:
                assign(int(b))
            # Every ended env restarts (idle ones too, on a throwaway episode, so that no fallen robot
            # keeps stepping); the others' state is untouched by a partial reset.
            mask = torch.from_numpy(done)
            nxt.set("_reset", mask[:, None])
            td = env.reset(nxt)
            is_init = mask.clone()
            t[done] = 0
            if log is not None and time.perf_counter() - last_log > 30:
                last_log = time.perf_counter()
                log(f"{difficulty}: {done_scenes}/{cfg.n} scenes, {time.perf_counter() - t_start:.0f} s")
    wall = time.perf_counter() - t_start
    result.timing[difficulty] = {"wall_s": wall, "scenes": int(cfg.n), "s_per_scene": wall / cfg.n,
                                 "num_envs": B, "nav_steps": steps,
                                 "ms_per_env_step": 1e3 * wall / max(1, steps * B),
                                 "orm_precision": {k: e.stream.precision if isinstance(e, _ORMEstimator)
                                                   else "fp32, whole episodes" for k, e in estimators.items()
                                                   if isinstance(e, (_ORMEstimator, _EpisodeORMEstimator))}}
    if log is not None:
        log(f"{difficulty}: {cfg.n} scenes in {wall:.1f} s ({wall / cfg.n:.3f} s/scene, B={B})")


def _save_episode(directory, difficulty, index, key, dt, model, pose, true, present, static, sinfo, preds, qpos,
                  inputs, info):
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    stem = f"{difficulty}_{index:04d}"
    model_path = directory / f"{stem}.mjb"
    mujoco.mj_saveModel(model, str(model_path), None)
    rec = EpisodeRecord(
        difficulty=difficulty, scene=list(key), dt=dt, robot_pose=pose.copy(), true_boxes=true.copy(),
        present=present.copy(), static=static.copy(), window=sinfo["window"].copy(), perm=sinfo["perm"].copy(),
        predictions={k: {"boxes": b.copy(), "contact_logit": c.copy(), "static_logit": s.copy()}
                     for k, (b, c, s) in preds.items()},
        qpos=qpos.copy(), model_path=model_path.name, info=dict(info), inputs={k: v.copy() for k, v in inputs.items()})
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
    ``baseline_table``, per-estimator tables / static-call accuracy / unassigned counts, episode
    statistics per difficulty and timing."""
    main = main or result.estimators[0]
    per = {}
    for name in result.estimators:
        summary = summarise(result.records[name])
        per[name] = {"table": metrics_table(summary), "table_ci": metrics_table(summary, with_ci=True),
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
    out = {"estimator": main, "table": per[main]["table"], "table_ci": per[main]["table_ci"]}
    if "baseline" in per and main != "baseline":
        out["baseline_table"] = per["baseline"]["table"]
    out.update(estimators=per, episodes=episodes,
               timing={"per_difficulty": result.timing, "wall_s": total_wall,
                       "s_per_scene": total_wall / max(1, total_scenes)})
    return out


_TITLES = {"orm": "ORM", "baseline": "Non-learned baseline (stall detection, prior-mean box)"}


def write_result(result: BenchmarkResult, output_dir: str | Path, *, main: str | None = None,
                 extra: Mapping | None = None) -> dict:
    """Writes ``metrics.json``, ``table.md`` (every estimator), ``table.csv`` (main) and
    ``table_<name>.md/.csv`` per estimator, ``records.jsonl`` and ``scenes.jsonl``; returns the
    metrics dict. ``extra`` is merged into metrics.json (config, seeds)."""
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
    (out / "table.md").write_text("\n".join(sections), encoding="utf-8")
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
