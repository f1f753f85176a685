"""``probe demo``: one sampled corridor, π_nav over π_loc, the streaming ORM online, and scores.

:func:`run_demo` samples a scene (Hard by default), lets the trained navigation policy drive the
trained locomotion policy through it for up to T_max = 60 s, feeds every 25 Hz step to a
:class:`~probe.orm.StreamingORM` as it happens, and at the end scores each touched obstacle at
the end of its contact window (rotated IoU, x, y, θ, shape errors; :mod:`probe.eval.metrics`),
with predicted slots matched to obstacles by order of first contact (:mod:`probe.orm.slots`).
It writes to ``output_dir``:

* ``reconstruction.png``: top-down panels at key moments (:func:`probe.eval.figures.reconstruction_figure`):
  path, true boxes, estimates and their IoU;
* ``animation.gif``: the MuJoCo render beside the evolving reconstruction
  (:func:`probe.eval.figures.animate_episode`; the top-down panel alone without offscreen GL);
* ``episode.npz`` + ``scene.mjb``: the episode as a :class:`probe.eval.figures.EpisodeRecord`,
  to redraw the figures;
* ``estimates.csv`` / ``estimates.json``: as ``probe reconstruct`` writes them;
* ``episode.csv``: the episode as a proprioceptive log (:mod:`probe.logs`), so that
  ``probe reconstruct probe-demo/episode.csv`` reproduces the estimates offline;
* ``metrics.json``: the per-obstacle scores.

Checkpoints (no fallback: a missing one is an error naming it): ``locomotion/pi_loc.pt``,
``navigation/nav1.pt`` and ``orm/orm.pt`` under ``probe/checkpoints``, or under the folder named
by ``PROBE_CHECKPOINT_DIR`` / ``--checkpoint-dir``.

:class:`SceneRunner` (also used by ``probe view``) steps one scene at 25 Hz with either the
policies or, without them, the scripted trot walking straight ahead.
"""
from __future__ import annotations

import json
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tensordict import TensorDict

from probe.reconstruct import Estimates, checkpoint_dir, load_orm, shown_path, write_estimates
from probe.errors import UserError

__all__ = ["CHECKPOINT_FILES", "DemoError", "DemoResult", "SceneRunner", "checkpoint_paths", "load_policies",
           "run_demo", "episode_record"]

#: Checkpoints the demo needs, relative to the checkpoint folder.
CHECKPOINT_FILES = {"loc": "locomotion/pi_loc.pt", "nav": "navigation/nav1.pt", "orm": "orm/orm.pt"}
NAV_DECIMATION = 2  # 25 Hz over the 50 Hz env
ORM_KEYS = ("joint_pos", "joint_vel", "joint_torque", "pose")


class DemoError(UserError, ValueError):
    """A user-facing problem (missing or unusable checkpoint); one line."""


def checkpoint_paths(directory: str | os.PathLike | None = None) -> dict[str, Path]:
    """{"loc", "nav", "orm": path} under :func:`probe.reconstruct.checkpoint_dir`."""
    root = checkpoint_dir(directory)
    return {k: root / v for k, v in CHECKPOINT_FILES.items()}


def load_policies(paths: dict[str, Path]):
    """(π_loc, π_nav) from ``paths["loc"]``, ``paths["nav"]``; :class:`DemoError` if unusable."""
    from probe.checkpoint import CheckpointError
    from probe.policies.locomotion import load_locomotion_policy
    from probe.policies.navigation import load_navigation_policy

    try:
        loc, _ = load_locomotion_policy(str(paths["loc"]))
        nav, _ = load_navigation_policy(str(paths["nav"]))
    except CheckpointError as e:
        raise DemoError(str(e)) from None
    return loc, nav


# ----------------------------------------------------------------------------- one scene at 25 Hz


class SceneRunner:
    """One Navigation scene stepped at 25 Hz (two 50 Hz control steps per :meth:`step`).

    Args:
        difficulty: "easy" | "medium" | "hard".
        seed: the scene's seed (scene and physics randomisation; episodes after the first follow
            from it too).
        loc, nav: π_loc (:class:`~probe.policies.locomotion.LocoPolicy`) and π_nav
            (:class:`~probe.policies.navigation.NavPolicy`); both None: the scripted trot with
            the constant ``command`` (vx, vy, yaw rate).
        time_limit: episode length (s), T_max.

    Random base pushes (a training-time robustness device) are off; the rest of the domain
    randomisation is as in training. :meth:`reset` and :meth:`step` return a *frame*: a
    TensorDict (batch []) with ``joint_pos``, ``joint_vel``, ``joint_torque`` (12,), ``pose`` (3,),
    ``obstacles/{present, static, pose, size, touched}``, ``elapsed`` (1,), ``done``,
    ``success``, ``terminated`` (1,) bool, ``qpos`` (nq,) float64: the 50 Hz observation at every other control step,
    the 25 Hz sampling the ORM was trained on.
    """

    def __init__(self, difficulty: str = "hard", seed: int = 0, *, loc=None, nav=None, time_limit: float = 60.0,
                 command=(0.3, 0.0, 0.0)):
        from probe.envs import DomainRandomization, Navigation, ProbeEnv

        if (loc is None) != (nav is None):
            raise ValueError("pass both π_loc and π_nav, or neither (scripted trot)")
        action_scale = loc.config.action_scale if loc is not None else 0.25
        task = Navigation(difficulty, time_limit=time_limit, dr=DomainRandomization(push_interval_s=0.0))
        self.probe_env = ProbeEnv(task, num_envs=1, seed=seed, nthread=1, action_scale=action_scale)
        self.task = task
        self.dt = NAV_DECIMATION * self.probe_env.dt
        self.policies = loc is not None
        if self.policies:
            from torchrl.envs import TransformedEnv

            from probe.policies.hierarchy import NavigationEnv
            from probe.policies.locomotion import loc_transforms
            from probe.policies.navigation import nav_transforms

            base = TransformedEnv(self.probe_env, loc_transforms(loc.config.history))
            self.env = TransformedEnv(NavigationEnv(base, loc.deployed, decimation=NAV_DECIMATION),
                                      nav_transforms(nav.config))
            self.actor = nav.actor
        else:
            from probe.policies.gait import TrotGait

            self.env = self.probe_env
            self.gait = TrotGait(out_key="action")
            self.command = torch.tensor(command, dtype=torch.float32).reshape(1, 3)
        self._td = None

    @property
    def controller(self) -> str:
        return "pi_nav over pi_loc" if self.policies else "scripted trot"

    def _frame(self, td: TensorDict) -> TensorDict:
        src = td["low_level"][:, -1] if self.policies else td
        frame = TensorDict({k: src[k][0] for k in ORM_KEYS}, batch_size=[])
        frame.set("obstacles", td["obstacles"][0].select("present", "static", "pose", "size", "touched").clone())
        for k in ("elapsed", "done", "success", "terminated"):
            frame.set(k, td[k][0].clone())
        frame.set("qpos", torch.from_numpy(self.probe_env.sim.qpos[0].copy()))  # for rendering the episode
        return frame

    def reset(self) -> TensorDict:
        """Starts a new episode; returns its first frame."""
        with torch.no_grad():
            self._td = self.env.reset()
        return self._frame(self._td)

    def step(self) -> TensorDict:
        """Advances 1/25 s (stops early inside it if the episode ends); returns the new frame."""
        from torchrl.envs import ExplorationType, set_exploration_type

        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            if self.policies:
                self._td = self.env.step(self.actor(self._td))["next"]
            else:
                td = self._td
                for _ in range(NAV_DECIMATION):
                    td.set("command", self.command)
                    td = self.env.step(self.gait(td))["next"]
                    if bool(td["done"].any()):
                        break
                self._td = td
        return self._frame(self._td)

    # ------------------------------------------------------------------ physics, for rendering
    @property
    def model(self):
        """The scene's compiled ``MjModel`` (rewritten in place at every reset: keep the reference)."""
        return self.probe_env.sim.models[0]

    def sync(self, data) -> None:
        """Copies the scene's current physics state into an ``MjData`` of :attr:`model`."""
        import mujoco

        mujoco.mj_setState(self.model, data, self.probe_env.sim.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(self.model, data)


# ----------------------------------------------------------------------------- the demo


@dataclass
class DemoResult:
    outcome: str
    seconds: float  # episode time (s)
    wall_s: float
    estimates: Estimates
    pose: np.ndarray  # (T, 3)
    obstacles: list[dict]  # per obstacle: scene slot, type, touched, ORM slot, metrics
    files: list[Path] = field(default_factory=list)


def _outcome(frame: TensorDict, time_limit: float) -> str:
    t = float(frame["elapsed"])
    if bool(frame["success"]):
        return f"goal reached in {t:.1f} s"
    if bool(frame["terminated"]):
        return f"fell after {t:.1f} s"
    if bool(frame["done"]):
        return f"time limit {time_limit:g} s reached"
    return f"stopped after {t:.1f} s"


def _score(frames: TensorDict, est: Estimates, difficulty: str, dt: float) -> list[dict]:
    """Per present obstacle (in Table I's row order): its type, whether touched, the ORM slot matched
    to it (k-th touched ↔ slot k) and, if touched, the metrics at the end of its contact window."""
    from probe.envs.labels import contact_windows
    from probe.eval.metrics import metrics_at_final
    from probe.eval.tables import static_type_labels
    from probe.orm.slots import first_contact_order

    ob = frames["obstacles"]
    present, static = ob["present"][0].numpy(), ob["static"][0].numpy()
    window = contact_windows(ob["touched"]).numpy()  # (T, S)
    perm = first_contact_order(torch.from_numpy(window)).numpy()  # predicted slot k -> scene slot
    truth = torch.cat([ob["pose"], ob["size"]], -1).numpy().astype(np.float64)  # (T, S, 5)
    S, N = truth.shape[1], est.n_slots
    pred = np.full(truth.shape, np.nan)
    pred[:, :min(S, N)] = est.boxes[:, :min(S, N)]
    final = metrics_at_final(pred, truth[:, perm], window[:, perm])
    types = static_type_labels(static, truth[0, :, 0], category=difficulty.capitalize(), present=present)
    slot_of = {int(s): k for k, s in enumerate(perm)}
    out = []
    for s in range(S):
        if not present[s]:
            continue
        k = slot_of[s]
        rec = {"scene_slot": s, "type": str(types[s]), "static": bool(static[s]), "touched": bool(final.valid[k]),
               "orm_slot": k if final.valid[k] and k < N else None}
        if rec["orm_slot"] is not None:
            i = int(final.t_final[k])
            rec.update({"t_first": float(final.t_first[k]) * dt, "t_final": i * dt,
                        **{m: float(getattr(final, m)[k]) for m in ("iou", "x", "y", "theta", "shape")},
                        "p_static": float(est.static_prob[i, k]), "p_contact": float(est.contact_prob[i, k]),
                        "estimate": [float(v) for v in final.pred_final[k]],
                        "truth": [float(v) for v in final.true_final[k]]})
        out.append(rec)
    return sorted(out, key=lambda o: (o["type"] != "Movable", o["type"]))  # Table I's row order


def _table(obstacles: list[dict]) -> list[str]:
    lines = [f"{'obstacle':<10}{'touched':<9}{'IoU':>6}{'x (m)':>8}{'y (m)':>8}{'θ (rad)':>9}{'shape (m)':>11}"
             f"{'p_static':>10}"]
    for o in obstacles:
        name = o["type"] or f"slot {o['scene_slot']}"
        if o["orm_slot"] is None:
            why = "touched, but the ORM has fewer slots" if o["touched"] else "never touched: nothing to estimate"
            lines.append(f"{name:<10}{'yes' if o['touched'] else 'no':<9}{why:>52}")
            continue
        ok = (o["p_static"] >= 0.5) == o["static"]
        lines.append(f"{name:<10}{'yes':<9}{o['iou']:>6.3f}{o['x']:>8.3f}{o['y']:>8.3f}{o['theta']:>9.3f}"
                     f"{o['shape']:>11.3f}{o['p_static']:>7.2f} {'ok' if ok else 'wrong'}")
    return lines


def episode_record(frames: TensorDict, est: Estimates, logits: tuple[np.ndarray, np.ndarray], *, dt: float,
                   difficulty: str, seed: int, info: dict, model_path: str | None = None,
                   source_dir: str | None = None):
    """The demo episode as a :class:`probe.eval.figures.EpisodeRecord` (what the benchmark's
    figures draw). ``logits``: the ORM's (contact, static) logits, (T, K) each."""
    from probe.envs.labels import contact_windows
    from probe.eval.figures import EpisodeRecord
    from probe.orm.slots import first_contact_order

    ob = frames["obstacles"]
    window = contact_windows(ob["touched"])
    return EpisodeRecord(
        difficulty=difficulty, scene=[int(seed)], dt=float(dt),
        robot_pose=frames["pose"].double().numpy(),
        true_boxes=torch.cat([ob["pose"], ob["size"]], -1).double().numpy(),
        present=ob["present"][0].numpy(), static=ob["static"][0].numpy(), window=window.numpy(),
        perm=first_contact_order(window).numpy(),
        predictions={"ORM": {"boxes": est.boxes, "contact_logit": logits[0], "static_logit": logits[1]}},
        qpos=frames["qpos"].numpy(), model_path=model_path, info=info, source_dir=source_dir)


def run_demo(*, seed: int = 0, difficulty: str = "hard", output_dir: str | os.PathLike = "probe-demo",
             checkpoint_dir: str | os.PathLike | None = None, max_seconds: float | None = None,
             progress: bool = True, animation: bool = True, render: bool = True, animation_stride: int = 10,
             mirror_average: bool = False, smooth_half_life: float = 0.0,
             out: Callable[[str], None] = print) -> DemoResult:
    """Runs the demo (module docstring); ``out`` receives the report lines.

    ``mirror_average``: stream the ORM as Table I does (``eval_benchmark_cpu``), over the scene
    and its reflection about the centre line, averaged (:class:`~probe.orm.MirrorAveragedStream`;
    ``probe reconstruct`` then no longer reproduces the estimates, since it streams plainly).
    ``smooth_half_life`` (s, 0: none): filter the box estimate over time as Table I does
    (:class:`~probe.orm.SmoothedStream`; ``eval_benchmark_cpu`` uses 0.5 s, after mirror averaging;
    ``probe reconstruct`` does not filter either).

    ``render``: put the MuJoCo render beside the top-down panel of the animation (needs an
    offscreen GL backend, else the panel alone); ``animation_stride``: 25 Hz steps per image.

    Raises:
        DemoError / ReconstructError: a missing or unusable checkpoint (one line).
    """
    from tqdm import tqdm

    from probe.envs.scenes import DIFFICULTIES
    from probe.data import mirror_joint_map
    from probe.orm import MirrorAveragedStream, SmoothedStream, StreamingORM
    from probe.seeding import seed_everything

    if difficulty not in DIFFICULTIES:
        raise DemoError(f"unknown difficulty '{difficulty}'; expected one of {', '.join(DIFFICULTIES)}")
    paths = checkpoint_paths(checkpoint_dir)
    missing = [shown_path(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise DemoError(f"missing checkpoint{'s' if len(missing) > 1 else ''}: {', '.join(missing)} (train them, "
                        f"see docs/training.md, or point PROBE_CHECKPOINT_DIR at a folder holding "
                        f"{', '.join(CHECKPOINT_FILES.values())})")
    seed_everything(seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small networks, one scene: a second thread only waits for the core
    try:
        loc, nav = load_policies(paths)
        orm = load_orm(paths["orm"])
        time_limit = 60.0 if max_seconds is None else float(max_seconds)
        runner = SceneRunner(difficulty, seed, loc=loc, nav=nav, time_limit=time_limit)
        if mirror_average:
            index, sign = mirror_joint_map()
            stream = MirrorAveragedStream(orm, 1, joint_index=index, joint_sign=sign, reset_key=None)
        else:
            stream = StreamingORM(orm, batch_size=1, reset_key=None)
        if smooth_half_life > 0:
            stream = SmoothedStream(stream, smooth_half_life / runner.dt, reset_key=None)
        cfg = orm.config
        n_steps = int(round(time_limit / runner.dt))
        start = time.time()
        frames, outs = [], []
        frame = runner.reset()
        bar = tqdm(total=n_steps, desc=f"demo: {difficulty} scene, seed {seed}", unit="step", file=sys.stderr,
                   disable=not progress, dynamic_ncols=True)
        while True:
            # The ORM sees each 25 Hz step once, as it happens (online); nothing is recomputed.
            o = stream.step(*(frame[c][None] for c in cfg.channels))
            frames.append(frame)
            outs.append([x[0].clone() for x in o[:4]])
            if bool(frame["done"]) or len(frames) > n_steps:
                break
            frame = runner.step()
            bar.update(1)
            if len(frames) % 25 == 0:
                bar.set_postfix(x=f"{float(frame['pose'][0]):.2f} m",
                                contacts=int((torch.sigmoid(o[0][0]) >= 0.5).sum()))
        bar.close()
        wall = time.time() - start
    finally:
        torch.set_num_threads(threads)
    traj = torch.stack(frames)  # [T]
    contact, static, pose_o, size_o = (torch.stack([x[i] for x in outs]) for i in range(4))
    t = np.arange(len(frames)) * runner.dt
    est = Estimates(t=t, contact_prob=torch.sigmoid(contact).numpy().astype(np.float64),
                    static_prob=torch.sigmoid(static).numpy().astype(np.float64),
                    boxes=torch.cat([pose_o, size_o], -1).numpy().astype(np.float64))
    obstacles = _score(traj, est, difficulty, runner.dt)
    outcome = _outcome(frames[-1], time_limit)
    pose = traj["pose"].numpy().astype(np.float64)

    out_dir = Path(output_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        files = list(write_estimates(out_dir, est, pose=pose, meta={
            "source": "probe demo", "seed": seed, "difficulty": difficulty,
            "checkpoints": {k: shown_path(p) for k, p in paths.items()}}))
        import mujoco

        from probe.eval import figures

        mujoco.mj_saveModel(runner.model, str(out_dir / "scene.mjb"), None)
        files.append(out_dir / "scene.mjb")
        c = runner.task.root_entity.config
        geometry = figures.CorridorGeometry(half_width=c.half_width, back_x=c.back_x, front_x=c.front_x,
                                            goal_x=c.goal_x, wall_thickness=c.wall_thickness)
        record = episode_record(traj, est, (contact.numpy().astype(np.float64), static.numpy().astype(np.float64)),
                                dt=runner.dt, difficulty=difficulty, seed=seed, model_path="scene.mjb",
                                source_dir=str(out_dir),
                                info={"outcome": outcome, "controller": runner.controller})
        files.append(record.save(out_dir / "episode.npz"))
        files.append(figures.reconstruction_figure(record, out_dir / "reconstruction.png", geometry=geometry))
        if animation:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "no GL backend: top-down only" is fine here
                files.append(figures.animate_episode(record, out_dir / "animation.gif", stride=animation_stride,
                                                     render=render and figures.gl_backend() is not None,
                                                     geometry=geometry))
        from probe.logs import ProprioLog, write_log

        log = ProprioLog(t=t, joint_pos=traj["joint_pos"].double().numpy(), joint_vel=traj["joint_vel"].double().numpy(),
                         joint_torque=traj["joint_torque"].double().numpy(), pose=pose)
        files.append(write_log(out_dir / "episode.csv", log, rate_hz=1.0 / runner.dt))
        metrics_path = out_dir / "metrics.json"
        with metrics_path.open("w", encoding="utf-8") as f:
            json.dump({"seed": seed, "difficulty": difficulty, "outcome": outcome, "episode_s": float(t[-1]),
                       "wall_s": wall, "mirror_average": bool(mirror_average),
                       "smooth_half_life": float(smooth_half_life), "obstacles": obstacles}, f, indent=2)
        files.append(metrics_path)
    except OSError as e:
        raise DemoError(f"cannot write to '{shown_path(out_dir)}': {e.strerror or e}") from None

    out(f"probe demo: {difficulty} scene (seed {seed}), {runner.controller}: {outcome}; "
        f"{len(frames)} ORM steps in {wall:.1f} s wall")
    for line in _table(obstacles):
        out("  " + line)
    out("wrote " + ", ".join(shown_path(p) for p in files))
    return DemoResult(outcome=outcome, seconds=float(t[-1]), wall_s=wall, estimates=est, pose=pose,
                      obstacles=obstacles, files=files)

