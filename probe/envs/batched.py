"""B scenes stepped together in C threads.

:class:`BatchedScenes` keeps one compiled ``MjModel`` per scene (so sizes, masses, frictions and
gains differ per scene without recompiling) and the scenes' physics states in one (B, nstate)
array, and advances all of them by one control step with a persistent ``mujoco.rollout.Rollout``:
a single call per control step, the physics substeps running in ``nthread`` C threads with no
Python between them (GUIDE §4). Everything else here is vectorised numpy over the batch.
"""
from __future__ import annotations

import copy

import mujoco
import numpy as np
from dm_control import mjcf
from mujoco import rollout

from probe.envs.layout import SceneLayout
from probe.envs.tasks import Episode, ProbeTask

__all__ = ["BatchedScenes"]

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


class BatchedScenes:
    """Physics of B scenes of one task.

    Args:
        task: the composer task that builds the scene and samples episodes.
        num_envs: B.
        nthread: C threads stepping the scenes (2 on the project's 2-core machines).
        chunk_size: scenes a thread takes at a time (None: B / nthread, one chunk per thread: MuJoCo's
            default of B / (10 nthread) made a control step of 32 scenes on one thread 8.0 ms against
            6.2 ms, with the same results, since every scene steps on its own).
    """

    def __init__(self, task: ProbeTask, num_envs: int, nthread: int = 2, chunk_size: int | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.task = task
        self.num_envs = num_envs
        physics = mjcf.Physics.from_mjcf_model(task.root_entity.mjcf_model)
        self.nominal = copy.deepcopy(physics.model.ptr)
        self.layout: SceneLayout = task.layout_for(self.nominal)
        self.models = [copy.deepcopy(self.nominal) for _ in range(num_envs)]
        self.nthread = max(1, min(nthread, num_envs))
        self._datas = [mujoco.MjData(self.nominal) for _ in range(self.nthread)]
        self._rollout = rollout.Rollout(nthread=self.nthread)
        self.chunk_size = chunk_size if chunk_size is not None else -(-num_envs // self.nthread)
        self.nstate = mujoco.mj_stateSize(self.nominal, _STATE)
        m = self.nominal
        self._qpos = slice(1, 1 + m.nq)
        self._qvel = slice(1 + m.nq, 1 + m.nq + m.nv)
        self.substeps = int(round(task.control_timestep / m.opt.timestep))
        self.dt = self.substeps * m.opt.timestep
        self.state = np.zeros((num_envs, self.nstate))
        self.sensordata = np.zeros((num_envs, m.nsensordata))
        self._out_state = np.zeros((num_envs, self.substeps, self.nstate))
        self._out_sensor = np.zeros((num_envs, self.substeps, m.nsensordata))
        self._ctrl = np.zeros((num_envs, self.substeps, m.nu))
        self._scratch = mujoco.MjData(self.nominal)
        lay = self.layout
        pairs = lay.box_box_force[lay.box_box_force[..., 0] >= 0].reshape(-1, 3)
        self._force_idx = np.unique(np.concatenate([lay.robot_box_force.reshape(-1, 3), pairs]), axis=0)
        self.episodes: list[Episode | None] = [None] * num_envs
        s = self.layout.n_slots
        # Per-scene ground truth that the state does not carry (static boxes, sizes, flags).
        self.present = np.zeros((num_envs, s), bool)
        self.static = np.tile(self.layout.box_static, (num_envs, 1))
        self.box_size = np.zeros((num_envs, s, 2))
        self.static_pose = np.zeros((num_envs, s, 3))
        self.start_box_xy = np.zeros((num_envs, s, 2))
        self.privileged = np.zeros((num_envs, 6))

    def __del__(self):
        ro = getattr(self, "_rollout", None)
        if ro is not None:
            try:
                ro.close()
            except Exception:  # noqa: BLE001 - interpreter shutdown
                pass

    # ------------------------------------------------------------------ reset
    def reset(self, index: np.ndarray, random_states) -> None:
        """Samples and writes a new episode into each scene in ``index`` (int array).

        ``random_states[b]`` is scene b's ``numpy.random.RandomState``: a scene's episodes depend
        on its own stream only.
        """
        for b in np.asarray(index, dtype=np.int64):
            self.set_episode(int(b), self.task.sample_episode(random_states[b]))

    def set_episode(self, b: int, episode: Episode) -> None:
        """Starts scene ``b`` on a given episode (a sampled one, or a hand-made scene in tests)."""
        d = self._scratch
        self.task.write_episode(self.models[b], self.nominal, d.qpos, d.qvel, episode, self.layout)
        d.time = 0.0
        d.act[:] = 0.0
        d.ctrl[:] = 0.0
        mujoco.mj_forward(self.models[b], d)
        mujoco.mj_getState(self.models[b], d, self.state[b], _STATE)
        self.sensordata[b] = d.sensordata
        self.episodes[b] = episode
        sc = episode.scene
        self.present[b] = sc.present
        self.box_size[b] = np.stack([sc.w, sc.l], -1)
        self.static_pose[b] = np.stack([sc.x, sc.y, sc.yaw], -1)
        self.start_box_xy[b] = np.stack([sc.x, sc.y], -1)
        self.privileged[b] = episode.privileged

    def set_box_velocity(self, b: int, slot: int, velocity) -> None:
        """Sets the planar velocity (m/s) of movable box ``slot`` in scene ``b`` (scripted pushes)."""
        cols = self._qvel.start + self.layout.box_qvel[slot, :2]
        if cols.min() < self._qvel.start:
            raise ValueError(f"obstacle slot {slot} is static; only movable boxes have a velocity")
        self.state[b, cols] = velocity

    # ------------------------------------------------------------------ step
    def step(self, ctrl: np.ndarray) -> np.ndarray:
        """Advances every scene by one control step with joint targets ``ctrl`` (B, 12) rad.

        Returns ``blown_up`` (B,) bool: scenes whose state became non-finite or that MuJoCo reset
        after an instability; their state is left as it was and the caller must reset them.
        """
        self._ctrl[:] = ctrl[:, None, :]
        t0 = self.state[:, 0].copy()
        self._rollout.rollout(self.models, self._datas, self.state, self._ctrl, nstep=self.substeps,
                              state=self._out_state, sensordata=self._out_sensor, skip_checks=True,
                              chunk_size=self.chunk_size)
        new = self._out_state[:, -1]
        # MuJoCo resets a diverging mjData to qpos0 and restarts its clock: a time that did not
        # advance by the control step, or anything non-finite, marks a blow-up.
        expected = t0 + self.dt
        ok = np.isfinite(new).all(axis=1) & (np.abs(new[:, 0] - expected) < 0.5 * self.nominal.opt.timestep)
        ok &= np.abs(new[:, self._qvel]).max(axis=1) < 1e3
        if ok.all():
            self.state[:] = new
            self.sensordata[:] = self._out_sensor[:, -1]
            self._max_forces(slice(None))
        else:
            self.state[ok] = new[ok]
            self.sensordata[ok] = self._out_sensor[ok, -1]
            self._max_forces(ok)
        return ~ok

    def _max_forces(self, rows):
        """Keeps, per force sensor, the substep with the largest planar force, so that short pushes
        between control steps are not missed."""
        idx = self._force_idx
        if idx.shape[0] == 0:
            return
        f = self._out_sensor[rows][:, :, idx]  # (b, substeps, n, 3)
        planar = f[..., 0] ** 2 + f[..., 1] ** 2  # (b, substeps, n)
        best = planar.argmax(axis=1)  # (b, n)
        chosen = np.take_along_axis(f, best[:, None, :, None], axis=1)[:, 0]  # (b, n, 3)
        if isinstance(rows, slice):
            self.sensordata[:, idx] = chosen
        else:
            sd = self.sensordata[rows]
            sd[:, idx] = chosen
            self.sensordata[rows] = sd

    # ------------------------------------------------------------------ views
    @property
    def qpos(self) -> np.ndarray:
        return self.state[:, self._qpos]

    @property
    def qvel(self) -> np.ndarray:
        return self.state[:, self._qvel]

    @property
    def time(self) -> np.ndarray:
        return self.state[:, 0]

    def add_base_velocity(self, mask: np.ndarray, dv: np.ndarray) -> None:
        """Pushes: adds planar velocity ``dv`` (n, 2) m/s to the trunk of the scenes in ``mask``."""
        cols = self._qvel.start + self.layout.root_qvel[:2]
        rows = np.flatnonzero(mask)
        self.state[rows[:, None], cols[None, :]] += dv

    def read(self) -> dict:
        """``SceneLayout.read`` of all scenes, static boxes' poses filled in; values (B, ...)."""
        r = self.layout.read(self.qpos, self.qvel, self.sensordata)
        if self.layout.n_slots:
            r["box_pose"] = np.where(self.static[..., None], self.static_pose, r["box_pose"])
        return r
