"""PROBE's TorchRL environment: B Go1 scenes in one ``EnvBase`` (batch_size [B]).

Physics runs in :class:`~probe.envs.batched.BatchedScenes` (C threads, one call per control
step); episodes, rewards and termination come from the composer task, labels from
:class:`~probe.envs.labels.TouchTracker`. Per control step the env does a fixed amount of numpy
work over the whole batch and no Python loop over scenes, except to sample new episodes or
commands for the scenes that need one.

Keys (all float32 unless noted; shapes after the batch dimension):

========================  =====  ===========================================================
``gravity``               (3,)   gravity direction in the trunk frame
``joint_pos``             (12,)  q (rad), order FR, FL, RR, RL × (hip, thigh, calf)
``joint_vel``             (12,)  q̇ (rad/s)
``joint_torque``          (12,)  applied torque τ (Nm)
``prev_action``           (12,)  the action of the previous step
``command``               (3,)   (vx, vy, yaw rate) velocity command, body frame
``clock``                 (8,)   sin, cos of 2π(φ + offset) of the trot clock per foot
``base_lin_vel``          (3,)   trunk linear velocity, trunk frame (m/s)
``base_ang_vel``          (3,)   trunk angular velocity, trunk frame (rad/s)
``base_height``           (1,)   trunk height (m)
``pose``                  (3,)   ρ = (x, y, yaw) in the corridor frame (m, rad)
``planar_vel``            (3,)   (ẋ, ẏ, yaw rate), world frame
``foot_contact``          (4,)   1 where a foot touches the floor
``privileged``            (6,)   normalised randomised physics (teacher input)
``obstacles/present``     (S,)   bool
``obstacles/static``      (S,)   bool
``obstacles/pose``        (S,3)  box (x, y, yaw)
``obstacles/size``        (S,2)  box (w, l) (m)
``obstacles/touched``     (S,)   bool, touch flag with memory (labels.py)
``elapsed``               (1,)   episode time (s)
``success``               (1,)   bool, goal reached (navigation)
``physics_blowup``        (1,)   bool, the scene diverged this step and ends (truncated)
``reward_terms/<name>``   (1,)   each scaled reward term
action ``action``         (12,)  joint targets q* = q_default + scale · a (hip abduction ×0.5)
========================  =====  ===========================================================
"""
from __future__ import annotations

import functools
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from probe.envs.batched import BatchedScenes
from probe.envs.go1 import DEFAULT_JOINT_POS
from probe.envs.labels import TouchTracker
from probe.envs.rewards import RewardInputs, compute_rewards
from probe.envs.tasks import PRIVILEGED_DIM, Locomotion, Navigation, ProbeTask, fell
from probe.seeding import mix, uniform

__all__ = ["ProbeEnv", "TROT_OFFSETS"]

# Trot: diagonal pairs FR+RL and FL+RR half a cycle apart.
TROT_OFFSETS = np.array([0.0, 0.5, 0.5, 0.0])


class ProbeEnv(EnvBase):
    """Batched Go1 env for a :class:`Locomotion` or :class:`Navigation` task.

    Args:
        task: the composer task (its scene, episodes and rewards are used as they are).
        num_envs: B, scenes stepped together.
        seed: root seed. Every random draw of scene b's k-th episode (its scene, domain
            randomisation, commands and pushes) comes from the episode seed ``mix(seed, b, k)``
            (or one given by :meth:`seed_next_episode`), never from a batch-wide stream: scene b
            is the same whatever ``num_envs`` is.
        nthread: C threads of the physics.
        action_scale: rad per unit action (the authors' 0.25); hip abduction gets half of it.
        gait_frequency: trot clock (Hz).
        device: torch device of the outputs.

    >>> from probe.envs import make_env
    >>> env = make_env("navigation", num_envs=2, difficulty="hard", seed=0)
    >>> td = env.rollout(3)
    >>> td["next", "obstacles", "pose"].shape
    torch.Size([2, 3, 3, 3])
    """

    _hip = np.tile([0.5, 1.0, 1.0], 4)

    def __init__(self, task: ProbeTask, num_envs: int = 16, seed: int = 0, nthread: int = 2,
                 action_scale: float = 0.25, gait_frequency: float = 3.0, device="cpu"):
        super().__init__(device=device, batch_size=[num_envs])
        self.task = task
        self.num_envs = num_envs
        self.sim = BatchedScenes(task, num_envs, nthread=nthread)
        self.dt = self.sim.dt
        self.action_scale = action_scale
        self.gait_frequency = gait_frequency
        self.n_slots = self.sim.layout.n_slots
        b, s = num_envs, self.n_slots
        self._scale = self._hip * action_scale
        self.tracker = TouchTracker(b, s, self.dt, task.labels)
        self.elapsed = np.zeros(b)
        self.phase = np.zeros(b)
        self.command = np.zeros((b, 3))
        self.action = np.zeros((b, 12))
        self.prev_action = np.zeros((b, 12))
        self.prev_joint_vel = np.zeros((b, 12))
        self.prev_box_pose = np.zeros((b, s, 3))
        self.blowup_count = 0
        self._queued = {}
        self._is_loco = isinstance(task, Locomotion)
        # The corridor's goal line for the reward, read once (locomotion tasks have no goal of their own).
        self._goal_x = getattr(task, "goal_x", 3.4)
        self._make_specs()
        self._set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_specs(self):
        b, s = self.num_envs, self.n_slots
        f = torch.float32
        u = lambda *shape: Unbounded(shape=(b, *shape), dtype=f)  # noqa: E731
        flag = lambda *shape: Categorical(2, shape=(b, *shape), dtype=torch.bool)  # noqa: E731
        terms = self.task.reward_scales
        self._term_names = [k for k, v in terms.items() if v != 0]
        obs = {
            "gravity": u(3), "joint_pos": u(12), "joint_vel": u(12), "joint_torque": u(12),
            "prev_action": u(12), "command": u(3), "clock": u(8), "base_lin_vel": u(3), "base_ang_vel": u(3),
            "base_height": u(1), "pose": u(3), "planar_vel": u(3), "foot_contact": u(4),
            "privileged": u(PRIVILEGED_DIM), "elapsed": u(1), "success": flag(1), "physics_blowup": flag(1),
            "obstacles": Composite(present=flag(s), static=flag(s), pose=u(s, 3), size=u(s, 2), touched=flag(s),
                                   shape=(b,)),
            "reward_terms": Composite({k: u(1) for k, v in terms.items() if v != 0}, shape=(b,)),
        }
        self.observation_spec = Composite(obs, shape=(b,))
        self.action_spec = Bounded(low=-10.0, high=10.0, shape=(b, 12), dtype=f)
        self.reward_spec = u(1)
        self.done_spec = Composite(done=flag(1), terminated=flag(1), truncated=flag(1), shape=(b,))
        if not self._is_loco:
            # π_nav's command enters through the input TensorDict (see probe.policies.hierarchy).
            self.state_spec = Composite(command=Bounded(-0.4, 0.4, shape=(b, 3), dtype=f), shape=(b,))

    # ------------------------------------------------------------------ seeding
    # mix() keys of the pushes' counter-based draws, after (episode seed, step).
    _PUSH_HIT, _PUSH_ANGLE, _PUSH_SPEED = 1, 2, 3

    def _set_seed(self, seed: int | None):
        seed = 0 if seed is None else int(seed)
        if seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed}")
        self.seed = seed
        b = self.num_envs
        self.episode_count = np.zeros(b, np.int64)  # episodes started in each scene
        self.episode_seed = np.zeros(b, np.int64)  # seed of each scene's current episode, in [0, 2**32)
        self.episode_step = np.zeros(b, np.int64)  # control steps since it started
        self._next_seed: dict[int, int] = {}
        # Scene b's RandomState for its current episode (scene, randomisation, commands); replaced
        # at every reset of b by RandomState(episode seed).
        self.random_states = [np.random.RandomState(int(mix(seed, i, 0))) for i in range(b)]
        return seed

    def seed_next_episode(self, b: int, seed: int) -> None:
        """Makes the next reset of scene ``b`` draw everything from ``seed`` (in [0, 2**32)):
        ``task.sample_episode(RandomState(seed))`` and pushes keyed by ``seed``. Collection passes
        each episode's scene seed, so an episode is the same in whichever scene or run it ran."""
        if not 0 <= int(seed) < 2 ** 32:
            raise ValueError(f"episode seed must lie in [0, 2**32), got {seed}")
        self._next_seed[int(b)] = int(seed)

    def _begin_episodes(self, idx: np.ndarray) -> None:
        """Gives each scene in ``idx`` its next episode seed and a RandomState of it."""
        idx = np.asarray(idx, dtype=np.int64)
        if not idx.size:
            return
        seeds = mix(self.seed, idx, self.episode_count[idx]).reshape(-1)
        for j, b in enumerate(idx.tolist()):
            seeds[j] = self._next_seed.pop(b, seeds[j])
        self.episode_count[idx] += 1
        self.episode_seed[idx] = seeds
        self.episode_step[idx] = 0
        for b, s in zip(idx.tolist(), seeds.tolist()):
            self.random_states[b] = np.random.RandomState(s)

    def get_rng_state(self) -> dict:
        """Everything the env's future draws depend on, for checkpoints (plain data)."""
        return {"seed": self.seed, "episode_count": self.episode_count.copy(), "episode_seed": self.episode_seed.copy(),
                "episode_step": self.episode_step.copy(), "next_seed": dict(self._next_seed),
                "scenes": [rs.get_state() for rs in self.random_states]}

    def set_rng_state(self, state: dict) -> None:
        """Restores what :meth:`get_rng_state` returned (same ``num_envs``)."""
        self.seed = int(state["seed"])
        self.episode_count[:] = state["episode_count"]
        self.episode_seed[:] = state["episode_seed"]
        self.episode_step[:] = state["episode_step"]
        self._next_seed = {int(k): int(v) for k, v in state["next_seed"].items()}
        for rs, s in zip(self.random_states, state["scenes"]):
            rs.set_state(s)

    # ------------------------------------------------------------------ reset
    def set_episode(self, b: int, episode, seed: int | None = None) -> None:
        """Restarts scene ``b`` on a given :class:`~probe.envs.tasks.Episode` (hand-made scenes,
        replays); the next ``step`` continues from it. ``seed`` keys its pushes and commands
        (default: the scene's next ``mix(seed, b, k)``)."""
        mask = np.zeros(self.num_envs, bool)
        mask[b] = True
        if seed is not None:
            self.seed_next_episode(b, seed)
        self._begin_episodes(np.array([b]))
        self.sim.set_episode(b, episode)
        self._reset_bookkeeping(mask)

    def queue_episode(self, b: int, episode, seed: int | None = None) -> None:
        """Makes the next reset of scene ``b`` start ``episode`` instead of sampling one; ``seed``
        keys its pushes and commands (see :meth:`set_episode`)."""
        self._queued[int(b)] = episode
        if seed is not None:
            self.seed_next_episode(b, seed)

    def _reset_bookkeeping(self, mask):
        self.tracker.reset(mask)
        self.elapsed[mask] = 0.0
        self.phase[mask] = 0.0
        self.action[mask] = 0.0
        self.prev_action[mask] = 0.0
        self.prev_joint_vel[mask] = 0.0
        self.command[mask] = 0.0
        if self._is_loco:
            for i in np.flatnonzero(mask):
                self.command[i] = self.task.sample_command(self.random_states[i])
        if self.n_slots:
            self.prev_box_pose[mask] = self.sim.read()["box_pose"][mask]

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(self.num_envs).cpu().numpy()
        else:
            mask = np.ones(self.num_envs, bool)
        idx = np.flatnonzero(mask)
        queued = [b for b in idx if b in self._queued]
        self._begin_episodes(idx)
        for b in queued:
            self.sim.set_episode(int(b), self._queued.pop(b))
        self.sim.reset(np.setdiff1d(idx, queued), self.random_states)
        self._reset_bookkeeping(mask)
        read = self.sim.read()
        zeros = np.zeros(self.num_envs, bool)
        packed = self._pack(read, np.zeros_like(self.tracker.ever), zeros, zeros,
                            terms={k: np.zeros(self.num_envs) for k in self._term_names},
                            terminated=zeros, truncated=zeros, reward=np.zeros(self.num_envs))
        return self.output_tensordict(*packed, with_reward=False)

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        command = tensordict.get("command") if not self._is_loco and "command" in tensordict.keys() else None
        return self.output_tensordict(*self.step_packed(tensordict.get("action"), command))

    def step_packed(self, action: torch.Tensor, command: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One control step of every scene from ``action`` (B, 12) and, for navigation, the
        ``command`` (B, 3); returns the step's output packed as :meth:`output_tensordict` reads it:
        ``floats`` (B, F) float32 and ``flags`` (B, G) bool, a key's columns given by
        ``float_columns`` / ``flag_columns``. The hierarchy's fused path reads the columns it needs
        and builds one TensorDict per navigation step instead of one per control step."""
        # The per-scene arrays are updated in place: EnvBase is an nn.Module, and rebinding an
        # attribute would go through two __setattr__ layers at every control step.
        action = action.detach().cpu().numpy()
        if command is not None:
            self.command[:] = np.clip(command.detach().cpu().numpy().astype(np.float64), -0.4, 0.4)
        self.prev_action[:] = self.action
        self.action[:] = action
        self.prev_joint_vel[:] = self.sim.qvel[:, self.sim.layout.joint_qvel]
        blown = self.sim.step(DEFAULT_JOINT_POS + self._scale * self.action)
        if blown.any():
            self.blowup_count += int(blown.sum())
        np.add(self.elapsed, self.dt, out=self.elapsed)
        np.add(self.episode_step, 1, out=self.episode_step)
        self.phase[:] = (self.phase + self.gait_frequency * self.dt) % 1.0
        self._push()
        read = self.sim.read()
        if self.n_slots:
            touched = self.tracker.update(read["robot_box_force"], read["box_box_force"], read["box_pose"][..., :2],
                                          self.prev_box_pose[..., :2], self.sim.start_box_xy, self.sim.present,
                                          self.sim.static)
            self.prev_box_pose[:] = read["box_pose"]
        else:
            touched = np.zeros((self.num_envs, 0), bool)
        reached, timed_out, fallen = self._status(read)
        inputs = RewardInputs(read=read, command=self.command, action=self.action, prev_action=self.prev_action,
                              prev_joint_vel=self.prev_joint_vel, dt=self.dt,
                              goal_x=self._goal_x, reached_goal=reached, timed_out=timed_out,
                              fell=fallen)
        reward, terms = compute_rewards(self.task.reward_terms, self.task.reward_scales, inputs)
        if self._is_loco:
            self._resample_commands()
        return self._pack(read, touched, reached, blown, reward=reward, terms=terms,
                          terminated=reached | fallen, truncated=timed_out | blown)

    def _status(self, read):
        fallen = fell(read)
        if isinstance(self.task, Navigation):
            reached = read["pose"][:, 0] > self.task.goal_x
            timed_out = ~reached & (self.elapsed >= self.task.time_limit - 1e-9)
        else:
            reached = np.zeros(self.num_envs, bool)
            timed_out = self.elapsed >= self.task.time_limit - 1e-9
        return reached, timed_out & ~fallen, fallen

    def _push(self):
        dr = self.task.dr
        if not dr.enabled or dr.push_interval_s <= 0:
            return
        # Counter-based draws keyed by (episode seed, step): a scene's pushes depend on its own
        # episode only, not on the batch it shares (a batch-wide generator would make them).
        hit = uniform(self.episode_seed, self.episode_step, self._PUSH_HIT) < self.dt / dr.push_interval_s
        if hit.any():
            e, t = self.episode_seed[hit], self.episode_step[hit]
            angle = 2 * np.pi * uniform(e, t, self._PUSH_ANGLE)
            speed = dr.push_velocity * uniform(e, t, self._PUSH_SPEED)
            self.sim.add_base_velocity(hit, np.stack([np.cos(angle), np.sin(angle)], -1) * speed[:, None])

    def _resample_commands(self):
        period = max(1, int(round(self.task.commands.resample_s / self.dt)))
        steps = np.rint(self.elapsed / self.dt).astype(np.int64)
        for i in np.flatnonzero(steps % period == 0):
            self.command[i] = self.task.sample_command(self.random_states[i])

    # ------------------------------------------------------------------ output
    def _pack(self, read, touched, success, blown, *, terms, terminated, truncated, reward) -> tuple[torch.Tensor, torch.Tensor]:
        """The output as one float32 tensor (B, F), every float key converted at once, and one bool
        tensor (B, G) of the flags; the columns are ``float_columns`` and ``flag_columns``."""
        angle = 2 * np.pi * (self.phase[:, None] + TROT_OFFSETS)
        b = self.num_envs
        floats = [
            read["gravity"], read["joint_pos"], read["joint_vel"], read["joint_torque"], self.action, self.command,
            np.concatenate([np.sin(angle), np.cos(angle)], -1), read["base_lin_vel"], read["base_ang_vel"],
            read["base_pos"][:, 2:3], read["pose"], read["planar_vel"], read["foot_contact"], self.sim.privileged,
            self.elapsed[:, None], read["box_pose"].reshape(b, -1), self.sim.box_size.reshape(b, -1),
            *(terms[k][:, None] for k in self._term_names), reward[:, None],
        ]
        flat = torch.from_numpy(np.concatenate(floats, axis=1).astype(np.float32))
        flags = torch.from_numpy(np.concatenate([self.sim.present, self.sim.static, touched, success[:, None],
                                                 blown[:, None], (terminated | truncated)[:, None],
                                                 terminated[:, None], truncated[:, None]], axis=1))
        return flat, flags

    @functools.cached_property
    def _columns(self) -> tuple[dict, dict]:
        """(float_columns, flag_columns): each key's slice of :meth:`_pack`'s tensors, in its order."""
        s = self.n_slots
        widths = [("gravity", 3), ("joint_pos", 12), ("joint_vel", 12), ("joint_torque", 12), ("prev_action", 12),
                  ("command", 3), ("clock", 8), ("base_lin_vel", 3), ("base_ang_vel", 3), ("base_height", 1),
                  ("pose", 3), ("planar_vel", 3), ("foot_contact", 4), ("privileged", PRIVILEGED_DIM), ("elapsed", 1),
                  (("obstacles", "pose"), 3 * s), (("obstacles", "size"), 2 * s),
                  *((("reward_terms", k), 1) for k in self._term_names), ("reward", 1)]
        flags = [(("obstacles", "present"), s), (("obstacles", "static"), s), (("obstacles", "touched"), s),
                 ("success", 1), ("physics_blowup", 1), ("done", 1), ("terminated", 1), ("truncated", 1)]
        return tuple({k: slice(e - w, e) for (k, w), e in zip(cols, np.cumsum([w for _, w in cols]).tolist())}
                     for cols in (widths, flags))

    @functools.cached_property
    def _root_keys(self) -> frozenset:
        return frozenset(k if isinstance(k, str) else k[0] for cols in self._columns for k in cols)

    @property
    def float_columns(self) -> dict:
        """Key -> column slice of the float tensor :meth:`step_packed` returns."""
        return self._columns[0]

    @property
    def reward_columns(self) -> slice:
        """The float columns of the reward terms and of the reward, which follows them: one slice,
        so that a caller summing steps sums both in one op."""
        fcol = self.float_columns
        start = fcol["reward_terms", self._term_names[0]].start if self._term_names else fcol["reward"].start
        return slice(start, fcol["reward"].stop)

    @property
    def flag_columns(self) -> dict:
        """Key -> column slice of the bool tensor :meth:`step_packed` returns."""
        return self._columns[1]

    def output_tensordict(self, flat: torch.Tensor, flags: torch.Tensor, *, with_reward: bool = True,
                          keys: Sequence | None = None) -> TensorDict:
        """The env's output TensorDict from :meth:`step_packed`'s tensors (..., F) and (..., G), any
        leading shape; every key a view into them. ``keys``: only these root keys (default all)."""
        b, s = flat.shape[:-1], self.n_slots
        fcol, gcol = self._columns
        want = set(self._root_keys if keys is None else keys) - (set() if with_reward else {"reward"})
        source = {k: flat[..., c] for k, c in fcol.items() if k in want}
        source.update((k, flags[..., c]) for k, c in gcol.items() if k in want)
        # Nested TensorDicts built explicitly: from nested dicts the constructor is slower.
        if "obstacles" in want:
            source["obstacles"] = TensorDict(
                {"present": flags[..., gcol["obstacles", "present"]], "static": flags[..., gcol["obstacles", "static"]],
                 "pose": flat[..., fcol["obstacles", "pose"]].view(*b, s, 3),
                 "size": flat[..., fcol["obstacles", "size"]].view(*b, s, 2),
                 "touched": flags[..., gcol["obstacles", "touched"]]}, batch_size=b)
        if "reward_terms" in want:
            source["reward_terms"] = TensorDict({k: flat[..., fcol["reward_terms", k]] for k in self._term_names},
                                                batch_size=b)
        return TensorDict(source, batch_size=b)
