"""The one partial-reset rollout runner: B scenes in lockstep through the hierarchy, observed.

:func:`run_rollouts` drives a :class:`~probe.policies.hierarchy.Hierarchy` (π_nav over π_loc over
the batched :class:`~probe.envs.ProbeEnv`, or the scripted stand-in) over a stream of scenes. A
scene that ends (goal, fall, time limit) hands its env to the next scene at once (a partial
reset), so no env idles while the slowest scene of a batch finishes. At every 25 Hz step each
*estimator* observes the step's frame; at each episode's end the caller's ``on_episode`` gets the
whole episode (:class:`Episode`): the frames it asked for, the estimators' answers, the outcome.

Frames: frame ``j`` of an episode is the observation at 50 Hz control step ``2j`` (the reset
observation for ``j = 0``), i.e. the state in which π_nav issues its ``j``-th command; the
terminal observation is not a frame. That is the dataset's layout (``record_every = 2``), so an
ORM sees here the steps it was trained on.

Estimators only observe (they never steer the robot), so several can be compared on exactly the
same rollouts. The protocol (:class:`StreamEstimator`) is what
:meth:`probe.orm.Reconstructor.stream` and the non-learned baseline provide.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import ExplorationType, set_exploration_type

__all__ = ["Episode", "RolloutStats", "Scene", "StreamEstimator", "FRAME_KEYS", "run_rollouts"]

#: Per-frame keys of the 25 Hz frame (``low_level`` of the last 50 Hz step) and their widths.
FRAME_KEYS = {"joint_pos": 12, "joint_vel": 12, "joint_torque": 12, "pose": 3, "command": 3}


class StreamEstimator(Protocol):
    """What observes a rollout, one 25 Hz step at a time for the B envs.

    ``reset(mask)``: new episodes start in every env (``mask`` None) or where ``mask`` (B,) is True;
    ``observe(frame)``: ``frame`` a TensorDict of batch [B] (the keys of :data:`FRAME_KEYS` and the
    obstacle labels) → ``(contact_logit (B, K), static_logit (B, K), boxes (B, K, 5))``.
    """

    n_slots: int

    def reset(self, mask: torch.Tensor | None) -> None: ...

    def observe(self, frame: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]: ...


@dataclass
class Scene:
    """One scene to run: ``spec`` (an episode spec of the task's sampler; None: the env's own next
    episode, drawn from its per-scene stream), ``tag`` (the caller's name for it, handed back with
    the episode), ``policy`` (the π_nav of the round robin) and ``seed`` (in [0, 2**32): keys the
    episode's pushes and commands, :meth:`~probe.envs.ProbeEnv.seed_next_episode`, so that they
    do not depend on which env runs the scene or after what; None: the env's per-episode stream)."""

    spec: Any
    tag: Any = None
    policy: int = 0
    seed: int | None = None


@dataclass
class Episode:
    """A finished episode, as :func:`run_rollouts` hands it to ``on_episode``.

    ``frames``: key → (T, ...) float32 (the :data:`FRAME_KEYS` asked for); ``touched`` (T, S) bool,
    ``true_boxes`` (T, S, 5) float32 (x, y, θ, w, l), ``present``/``static`` (S,) bool; ``qpos``
    (T, nq) float32; ``estimates``: name → (contact_logit (T, K), static_logit (T, K), boxes
    (T, K, 5)) float32; the outcome flags; ``env``: the env index that ran it (its compiled model is
    ``probe_env.sim.models[env]`` until that env's next reset).
    """

    scene: Scene
    env: int
    frames: dict[str, np.ndarray]
    touched: np.ndarray
    true_boxes: np.ndarray
    present: np.ndarray
    static: np.ndarray
    qpos: np.ndarray
    estimates: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]
    success: bool
    fell: bool
    timeout: bool
    blowup: bool

    @property
    def n_frames(self) -> int:
        return int(self.touched.shape[0])

    def copy(self) -> "Episode":
        """An episode that owns its arrays: the runner's are views of buffers the next episode of
        the same env overwrites."""
        own = lambda a: None if a is None else np.array(a)  # noqa: E731
        return dataclasses.replace(
            self, frames={k: own(v) for k, v in self.frames.items()}, touched=own(self.touched),
            true_boxes=own(self.true_boxes), present=own(self.present), static=own(self.static),
            qpos=own(self.qpos), estimates={k: tuple(own(a) for a in v) for k, v in self.estimates.items()})


@dataclass
class RolloutStats:
    nav_steps: int = 0
    episodes: int = 0
    precision: dict[str, str] = field(default_factory=dict)


@torch.no_grad()
def run_rollouts(hierarchy, scenes: Callable[[], Scene | None], *, time_limit: float,
                 estimators: Mapping[str, StreamEstimator] | None = None,
                 on_episode: Callable[[Episode], None], frame_keys: Sequence[str] = tuple(FRAME_KEYS),
                 record_qpos: bool = True, progress: Callable[[int], None] | None = None,
                 on_step: Callable[[int], None] | None = None,
                 exploration: ExplorationType = ExplorationType.DETERMINISTIC) -> RolloutStats:
    """Runs scenes from ``scenes()`` (None: no more) through ``hierarchy`` until all have ended.

    Args:
        hierarchy: a :class:`~probe.policies.hierarchy.Hierarchy` of batch B; its navigator (or, with
            none, the ``command`` already in the env's TensorDict) steers.
        scenes: called whenever an env is free; returns the next :class:`Scene` or None.
        time_limit: s; an episode is cut after ``ceil(time_limit / dt)`` frames.
        estimators: name → :class:`StreamEstimator`, stepped at every frame.
        on_episode: receives each finished :class:`Episode`, in the order episodes end.
        frame_keys: which :data:`FRAME_KEYS` to keep per frame.
        record_qpos: keep the physics state per frame (for rendering).
        progress: called with the number of finished episodes after each one.
        on_step: called with the number of 25 Hz steps taken after each one.
        exploration: how the navigator acts (deterministic: the policies' means, as deployed).
    """
    env, probe_env, navigator = hierarchy.env, hierarchy.probe_env, hierarchy.navigator
    task, S = probe_env.task, probe_env.n_slots
    B = int(probe_env.batch_size[0])
    T_max = int(math.ceil(time_limit / hierarchy.dt - 1e-6))
    estimators = dict(estimators or {})
    nq = probe_env.sim.nominal.nq

    # Per-env buffers of the running episode, frame-indexed: (B, T_max, ...), allocated once.
    buf_touched = np.zeros((B, T_max, S), dtype=bool)
    buf_true = np.zeros((B, T_max, S, 5), dtype=np.float32)
    buf_qpos = np.zeros((B, T_max, nq), dtype=np.float32) if record_qpos else None
    buf_frames = {k: np.zeros((B, T_max, FRAME_KEYS[k]), dtype=np.float32) for k in frame_keys}
    buf_est = {k: (np.zeros((B, T_max, e.n_slots), dtype=np.float32), np.zeros((B, T_max, e.n_slots), dtype=np.float32),
                   np.zeros((B, T_max, e.n_slots, 5), dtype=np.float32)) for k, e in estimators.items()}
    present0 = np.zeros((B, S), dtype=bool)  # the running scene's boxes (fixed per episode)
    static0 = np.zeros((B, S), dtype=bool)
    running: list[Scene | None] = [None] * B
    active = np.zeros(B, dtype=bool)  # env b runs a scene (else a throwaway episode): no per-step loop over envs
    policy = np.zeros(B, dtype=np.int64)

    def assign(b: int) -> None:
        scene = scenes()
        running[b] = scene
        active[b] = scene is not None
        policy[b] = 0  # an idle env runs a throwaway episode under the first π_nav
        if scene is not None:
            if scene.spec is not None:
                probe_env.queue_episode(b, scene.spec, seed=scene.seed)
            elif scene.seed is not None:
                probe_env.seed_next_episode(b, scene.seed)
            policy[b] = scene.policy

    for b in range(B):
        assign(b)
    td = env.reset()
    is_init = torch.ones(B, dtype=torch.bool)
    t = np.zeros(B, dtype=np.int64)
    rows = np.arange(B)
    stats = RolloutStats()
    for est in estimators.values():
        est.reset(None)
    with set_exploration_type(exploration):
        while active.any():
            frame = td.get("low_level")[:, -1]
            buf_true[rows, t] = torch.cat([frame.get("obstacles_pose"), frame.get("obstacles_size")], -1).numpy()
            buf_touched[rows, t] = frame.get("obstacles_touched").numpy()
            if buf_qpos is not None:
                buf_qpos[rows, t] = probe_env.sim.qpos
            for k, buf in buf_frames.items():
                buf[rows, t] = frame.get(k).numpy()
            for name, est in estimators.items():
                for buf, value in zip(buf_est[name], est.observe(frame)):
                    buf[rows, t] = value.float().numpy()
            if bool(is_init.any()):
                idx = is_init.numpy()
                present0[idx] = frame.get("obstacles_present").numpy()[idx]
                static0[idx] = frame.get("obstacles_static").numpy()[idx]
            if navigator is not None:
                td.set("policy_index", torch.from_numpy(policy.copy()))
                td = navigator(td)
            nxt = env.step(td).get("next")
            stats.nav_steps += 1
            if on_step is not None:
                on_step(stats.nav_steps)
            t += 1
            done = nxt.get("done").reshape(-1).numpy() | (t >= T_max)
            is_init = torch.zeros(B, dtype=torch.bool)
            if not done.any():
                td = nxt
                continue
            ended = np.flatnonzero(done)
            for b in ended:
                scene = running[b]
                if scene is None:
                    continue
                n = int(t[b])
                blowup = bool(nxt.get("physics_blowup")[b, 0])
                success = bool(nxt.get("success")[b, 0])
                on_episode(Episode(
                    scene=scene, env=int(b), frames={k: v[b, :n] for k, v in buf_frames.items()},
                    touched=buf_touched[b, :n], true_boxes=buf_true[b, :n], present=present0[b].copy(),
                    static=static0[b].copy(), qpos=buf_qpos[b, :n] if buf_qpos is not None else None,
                    estimates={k: tuple(a[b, :n] for a in v) for k, v in buf_est.items()},
                    success=success, fell=bool(nxt.get("terminated")[b, 0]) and not success,
                    timeout=bool(nxt.get("truncated")[b, 0]) and not blowup, blowup=blowup))
                stats.episodes += 1
                if progress is not None:
                    progress(stats.episodes)
            for b in ended:
                assign(int(b))
            # Every ended env restarts (idle ones too, on a throwaway episode, so that no fallen robot
            # keeps stepping); the others' state is untouched by a partial reset.
            mask = torch.from_numpy(done)
            nxt.set("_reset", mask[:, None])
            td = env.reset(nxt)
            is_init = mask.clone()
            for est in estimators.values():
                est.reset(is_init if not bool(is_init.all()) else None)
            t[done] = 0
    stats.precision = {k: getattr(e, "precision", "") for k, e in estimators.items()}
    return stats
