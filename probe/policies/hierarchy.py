"""The hierarchy: π_nav's 25 Hz commands drive the frozen π_loc at 50 Hz.

:class:`NavigationEnv` is a TorchRL ``EnvBase`` whose action is the velocity command
(vx, vy, ω) ∈ [-0.4, 0.4]³. Each of its steps runs ``decimation`` (2) steps of the 50 Hz
:class:`~probe.envs.ProbeEnv` underneath, with π_loc turning the command into joint targets.
Everything the low level saw at full rate stays in the output under ``low_level`` (batch
``[B, decimation]``), so the data layer can record proprioception at 50 Hz or 25 Hz.

Observation ``nav_obs`` (8) per 25 Hz step, the authors' layout and scaling (GUIDE §2):
[x / 4, y, yaw / π, 2.5 ẋ, 2.5 ẏ, 2.5 · previous command (vx, vy, ω)].

:func:`build_hierarchy` is the one place that assembles the stack (``ProbeEnv`` → π_loc's
transforms → :class:`NavigationEnv` → π_nav's transforms, and the navigator that writes
``command``); training, the evaluations, the benchmark and the demo all take it from there.
"""
from __future__ import annotations

import gc
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, NamedTuple, Sequence, Union

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, ExplorationType, TransformedEnv, set_exploration_type

from probe.policies.locomotion import _Q0, PROPRIO_DIM, loc_observation

if TYPE_CHECKING:
    from probe.envs.factory import EnvConfig
    from probe.envs.torchrl_env import ProbeEnv
    from probe.policies.locomotion import LocoPolicy
    from probe.policies.navigation import NavPolicy

__all__ = ["NavigationEnv", "NAV_OBS_DIM", "LOW_LEVEL_KEYS", "nav_observation", "Hierarchy", "build_hierarchy"]

NAV_OBS_DIM = 8
COMMAND_LIMIT = 0.4
# What the data layer needs from every 50 Hz step.
LOW_LEVEL_KEYS = ("joint_pos", "joint_vel", "joint_torque", "pose", "planar_vel", "command",
                  ("obstacles", "present"), ("obstacles", "static"), ("obstacles", "pose"), ("obstacles", "size"),
                  ("obstacles", "touched"), "physics_blowup")


def nav_observation(pose: torch.Tensor, planar_vel: torch.Tensor, prev_command: torch.Tensor) -> torch.Tensor:
    """π_nav's per-step input (..., 8) from pose (..., 3), planar velocity (..., 3, world frame) and the
    previous command (..., 3): [x/4, y, yaw/π, 2.5 ẋ, 2.5 ẏ, 2.5 vx_prev, 2.5 vy_prev, 2.5 ω_prev]."""
    return torch.cat([pose[..., :1] * 0.25, pose[..., 1:2], pose[..., 2:3] / math.pi, 2.5 * planar_vel[..., :2],
                      2.5 * prev_command], -1)


class NavigationEnv(EnvBase):
    """25 Hz navigation over a frozen low-level policy.

    A navigation step's ``reward`` and ``reward_terms/<name>`` are sums over its ``decimation``
    50 Hz steps, up to the one where the episode ends; the other keys are the last such step's.

    Args:
        base: the 50 Hz env, a ``TransformedEnv`` of a navigation :class:`~probe.envs.ProbeEnv`
            with π_loc's transforms.
        loc_policy: π_loc (``td -> td`` writing ``action``); run deterministically, without grad.
        decimation: low-level steps per navigation step (2: 50 Hz under 25 Hz).
    """

    def __init__(self, base, loc_policy, decimation: int = 2):
        super().__init__(device=base.device, batch_size=base.batch_size)
        if decimation < 1:
            raise ValueError(f"decimation must be >= 1, got {decimation}")
        self.base = base
        self.loc_policy = loc_policy
        for p in getattr(loc_policy, "parameters", lambda: [])():
            p.requires_grad_(False)
        self.decimation = decimation
        self.dt = base.base_env.dt * decimation
        b = self.batch_size[0]
        # What carries over from one step to the next, in a plain object: rebinding an EnvBase
        # attribute goes through nn.Module's and EnvBase's __setattr__ at every step.
        self._carry = _Carry(prev_command=torch.zeros(b, 3))
        base_obs = base.observation_spec
        obs = Composite(
            nav_obs=Unbounded(shape=(b, NAV_OBS_DIM)),
            pose=base_obs["pose"].clone(), planar_vel=base_obs["planar_vel"].clone(),
            elapsed=base_obs["elapsed"].clone(), success=base_obs["success"].clone(),
            physics_blowup=base_obs["physics_blowup"].clone(), obstacles=base_obs["obstacles"].clone(),
            reward_terms=base_obs["reward_terms"].clone(),
            low_level=Composite({self._flat(k): self._ll_spec(base_obs, k) for k in LOW_LEVEL_KEYS},
                                shape=(b, decimation)),
            shape=(b,),
        )
        self.observation_spec = obs
        self.action_spec = Composite(command=Bounded(-COMMAND_LIMIT, COMMAND_LIMIT, shape=(b, 3)), shape=(b,))
        self.reward_spec = Unbounded(shape=(b, 1))
        self.done_spec = base.output_spec["full_done_spec"].clone()
        # The fused path (see _fused_history): None, or the history length of π_loc's CatFrames.
        self._fused = self._fused_history(base, loc_policy)
        if self._fused is not None:
            self._reward_columns = base.base_env.reward_columns  # summed over the substeps

    @staticmethod
    def _fused_history(base, loc_policy) -> int | None:
        """The history length N when ``base`` is a ``ProbeEnv`` under exactly
        ``loc_transforms(N)`` and ``loc_policy`` a :class:`~probe.policies.locomotion.DeployedLoco`.

        Then each 50 Hz substep of :meth:`_step` calls ``ProbeEnv._step`` and π_loc's networks
        directly and computes the two transforms' outputs itself (the same tensor operations, so the
        same bits), without TorchRL's per-call step machinery; resets still go through ``base``.
        Any other composition takes the generic path."""
        from torchrl.envs import CatFrames, Compose

        from probe.envs.torchrl_env import ProbeEnv
        from probe.policies.locomotion import DeployedLoco, LocoInputs

        transform = getattr(base, "transform", None)
        if not isinstance(getattr(base, "base_env", None), ProbeEnv) or not isinstance(loc_policy, DeployedLoco):
            return None
        ts = list(transform.transforms) if isinstance(transform, Compose) else [transform]
        if len(ts) != 2 or type(ts[0]) is not LocoInputs or type(ts[1]) is not CatFrames:
            return None
        cat = ts[1]
        if (list(cat.in_keys), list(cat.out_keys), cat.padding, cat.padding_value, cat.dim) != \
                (["loc_proprio"], ["loc_history"], "constant", 0.0, -1):
            return None
        return int(cat.N)

    @staticmethod
    def _flat(key) -> str:
        return key if isinstance(key, str) else "_".join(key)

    def _ll_spec(self, base_obs, key):
        spec = base_obs[key]
        b = self.batch_size[0]
        return spec.__class__(**{**_spec_kwargs(spec), "shape": (b, self.decimation, *spec.shape[1:])})

    def _set_seed(self, seed):
        self.base.set_seed(seed)
        return seed

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(-1)
            c = self._carry
            inner = c.inner.clone(False) if c.inner is not None else TensorDict(batch_size=self.batch_size)
            inner.set("_reset", mask.unsqueeze(-1))
            out = self.base.reset(inner)
        else:
            mask = torch.ones(self.batch_size[0], dtype=torch.bool)
            out = self.base.reset()
        c = self._carry
        c.prev_command = torch.where(mask[:, None], torch.zeros(3), c.prev_command)
        c.inner = out.exclude("_reset")
        if self._fused is not None:
            # CatFrames restarted the scenes that reset; the others' history is the fused path's
            # (CatFrames' own buffer did not see their last steps).
            hist = c.inner.get("loc_history")
            c.hist = hist.clone() if c.hist is None or mask.all() else torch.where(mask[:, None], hist, c.hist)
            proprio, clock = c.inner.get("loc_proprio"), c.inner.get("clock")
            if c.loc is not None and not bool(mask.all()):
                # A partial reset's output holds the reset scenes only (TorchRL fills the others from
                # the input, which the fused path does not keep): theirs are the carry's.
                proprio = torch.where(mask[:, None], proprio, c.loc.proprio)
                clock = torch.where(mask[:, None], clock, c.loc.clock)
            c.loc = _LocInputs(proprio, clock, c.hist.clone())
            c.inner.set("loc_history", c.loc.history)
        return self._output(c.inner, low=None)

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        command = tensordict["command"].clamp(-COMMAND_LIMIT, COMMAND_LIMIT)
        self._carry.prev_command = command  # nav_obs holds the command this step executes
        with torch.inference_mode(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return self._fused_step(command) if self._fused is not None else self._generic_step(command)

    def _generic_step(self, command: torch.Tensor) -> TensorDictBase:
        """``decimation`` steps of ``base`` with ``loc_policy``, through TorchRL's step machinery."""
        inner = self._carry.inner
        steps, reward, terms = [], None, None
        ended = torch.zeros(self.batch_size[0], 1, dtype=torch.bool)
        for _ in range(self.decimation):
            inner.set("command", command)
            if "loc_proprio" in inner.keys():
                # loc_transforms built π_loc's observation with the command the env last received;
                # π_loc must see the one it is about to track.
                inner.set("loc_obs", loc_observation(inner["loc_proprio"], command, inner["clock"]))
            inner = self.loc_policy(inner)
            nxt = self.base.step(inner)["next"]
            # Steps after an episode ended inside this navigation step do not count.
            r = torch.where(ended, 0.0, nxt["reward"])
            t = nxt["reward_terms"].apply(lambda v: torch.where(ended, 0.0, v))
            reward = r if reward is None else reward + r
            terms = t if terms is None else terms + t
            first_end = nxt["done"] & ~ended
            if steps and bool(ended.any()):
                # Keep the ending step's observation for envs that ended at an earlier substep.
                nxt = _where(ended, steps[-1], nxt)
            ended = ended | first_end
            steps.append(nxt)
            inner = nxt
        self._carry.inner = inner
        low = [[s.get(k) for s in steps] for k in LOW_LEVEL_KEYS]
        out = self._output(inner, low)
        out.set("reward", reward)
        out.set("reward_terms", terms)
        out.set("done", ended)
        out.set("terminated", inner["terminated"])
        out.set("truncated", inner["truncated"])
        return out

    def _fused_step(self, command: torch.Tensor) -> TensorDictBase:
        """:meth:`_generic_step`'s result, computed from ``ProbeEnv.step_packed``'s tensors: π_loc
        on tensors, the two transforms' outputs computed here (the same tensor operations, so the
        same bits), and one TensorDict per navigation step, every key a view into the substeps'
        stacked tensors."""
        pe = self.base.base_env
        fcol, gcol = pe.float_columns, pe.flag_columns
        c = self._carry
        flats, flagss, rewards = [], [], None
        rcols = self._reward_columns
        ended = torch.zeros(self.batch_size[0], 1, dtype=torch.bool)
        for _ in range(self.decimation):
            flat, flags = self._fused_substep(command)
            # Steps after an episode ended inside this navigation step do not count.
            r = torch.where(ended, 0.0, flat[:, rcols])
            rewards = r if rewards is None else rewards + r
            first_end = flags[:, gcol["done"]] & ~ended
            if flats and bool(ended.any()):
                # Keep the ending step's observation for envs that ended at an earlier substep
                # (π_loc's inputs too, as the generic path keeps them; the running history goes on).
                flat, flags = torch.where(ended, flats[-1], flat), torch.where(ended, flagss[-1], flags)
                c.loc = _LocInputs(*(torch.where(ended, a, b) for a, b in zip(prev_loc, c.loc)))
            ended = ended | first_end
            flats.append(flat)
            flagss.append(flags)
            prev_loc = c.loc
        c.inner = None  # the fused path carries c.loc and c.hist; a partial reset needs only its mask
        b, d, s = self.batch_size[0], self.decimation, pe.n_slots
        stacked, stacked_flags = torch.stack(flats, 1), torch.stack(flagss, 1)  # (B, D, F), (B, D, G)
        low = {}
        for key in LOW_LEVEL_KEYS:
            src, cols = (stacked, fcol) if key in fcol else (stacked_flags, gcol)
            v = src[..., cols[key]]
            if key in (("obstacles", "pose"), ("obstacles", "size")):
                v = v.view(b, d, s, -1)
            low[self._flat(key)] = v
        # The step's reward and reward terms: sums over its substeps (the packed row's reward terms
        # and reward columns, summed together).
        summed = flat.clone()
        summed[:, rcols] = rewards
        out = pe.output_tensordict(summed, flags, keys=self._OUTPUT_KEYS)
        out.set("nav_obs", nav_observation(out.get("pose"), out.get("planar_vel"), c.prev_command))
        out.set("low_level", TensorDict(low, batch_size=(b, d)))
        out.set("done", ended)
        return out

    # The 25 Hz output's keys from the last 50 Hz step (done: the navigation step's, set apart),
    # reward and reward terms summed over the substeps.
    _OUTPUT_KEYS = ("pose", "planar_vel", "elapsed", "success", "physics_blowup", "obstacles", "reward_terms",
                    "reward", "terminated", "truncated")

    def _fused_substep(self, command: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One 50 Hz step: π_loc on the command it is about to track, then ``ProbeEnv.step_packed``;
        updates π_loc's inputs in the carry (LocoInputs' proprioception and CatFrames' shift, on the
        same tensors as the transforms) and returns the packed output."""
        c = self._carry
        obs = loc_observation(c.loc.proprio, command, c.loc.clock)
        action = self.loc_policy.act(c.loc.history, obs, c.loc.clock, command)
        pe = self.base.base_env
        flat, flags = pe.step_packed(action, command)
        col = pe.float_columns
        proprio = torch.cat([flat[:, col["gravity"]], flat[:, col["joint_pos"]] - _Q0,
                             0.05 * flat[:, col["joint_vel"]], flat[:, col["prev_action"]]], -1)
        c.hist = torch.cat([c.hist[:, PROPRIO_DIM:], proprio], -1)
        c.loc = _LocInputs(proprio, flat[:, col["clock"]], c.hist)
        return flat, flags

    def _output(self, inner: TensorDictBase, low: list | None) -> TensorDictBase:
        """The 25 Hz output from the last 50 Hz one; ``low``: per key of LOW_LEVEL_KEYS, its value at
        each substep (None at a reset: the reset observation at every substep)."""
        out = inner.select("pose", "planar_vel", "elapsed", "success", "physics_blowup", "obstacles", "reward_terms",
                           "done", "terminated", "truncated", strict=False)
        out.set("nav_obs", nav_observation(inner["pose"], inner["planar_vel"], self._carry.prev_command))
        if low is None:
            low = [[inner.get(k)] * self.decimation for k in LOW_LEVEL_KEYS]
        # One tensor stack per key (not a TensorDict stack, which dispatches per leaf).
        out.set("low_level", TensorDict({self._flat(k): torch.stack(v, 1) for k, v in zip(LOW_LEVEL_KEYS, low)},
                                        batch_size=(self.batch_size[0], self.decimation)))
        return out


class _LocInputs(NamedTuple):
    """π_loc's inputs after a 50 Hz step, on the fused path: ``loc_proprio`` (B, 39), ``clock`` (B, 8)
    and ``loc_history`` (B, N · 39)."""

    proprio: torch.Tensor
    clock: torch.Tensor
    history: torch.Tensor


@dataclass
class _Carry:
    """NavigationEnv's state between steps: the previous command (B, 3); on the generic path the
    last 50 Hz output (``inner``); on the fused path π_loc's running history (B, N · 39), as
    CatFrames' buffer would hold it, and π_loc's next inputs."""

    prev_command: torch.Tensor
    inner: TensorDictBase | None = None
    hist: torch.Tensor | None = None
    loc: _LocInputs | None = None


def _where(cond, a: TensorDictBase, b: TensorDictBase) -> TensorDictBase:
    """Per env (cond (B, 1)), the entries of ``a`` where cond else ``b``."""
    out = b.clone(False)
    in_a = set(a.keys(include_nested=True, leaves_only=True))
    for key in b.keys(include_nested=True, leaves_only=True):
        if key in in_a:
            va, vb = a[key], b[key]
            c = cond.reshape(cond.shape[0], *([1] * (vb.ndim - 1)))
            out.set(key, torch.where(c, va, vb))
    return out


def _spec_kwargs(spec) -> dict:
    from torchrl.data import Bounded as _B, Categorical as _C

    if isinstance(spec, _C):
        return {"n": spec.space.n, "dtype": spec.dtype}
    if isinstance(spec, _B):
        return {"low": spec.space.low.flatten()[0].item(), "high": spec.space.high.flatten()[0].item(), "dtype": spec.dtype}
    return {"dtype": spec.dtype}


# ----------------------------------------------------------------------------- the builder
@dataclass
class Hierarchy:
    """The navigation stack of one config, as :func:`build_hierarchy` assembles it.

    Attributes:
        env: the 25 Hz env whose step takes ``command`` (B, 3): :class:`NavigationEnv`, under
            π_nav's transforms when a π_nav is used: ``nav_history``, and ``nav_critic_obs`` for a
            ``nav_policy`` (a critic in training, the sighted oracle).
        probe_env: the batched physics env underneath (``queue_episode``, ``sim``, ``task``, ``n_slots``).
        navigator: writes ``command``: one π_nav (its :class:`~probe.policies.navigation.DeployedNav`),
            several round robin by ``td["policy_index"]``
            (:class:`~probe.policies.controller.RoundRobinNavigator`), the scripted
            :class:`~probe.policies.controller.ForwardCommand`, or None (π_loc without a π_nav: the
            caller sets ``command``).
        dt: the navigation step (s), 0.04.
        loc: π_loc (None for the scripted trot).
        navs: the π_nav policies the navigator runs, in ``policy_index`` order.
    """

    env: EnvBase
    probe_env: "ProbeEnv"
    navigator: TensorDictModuleBase | None
    dt: float
    loc: "LocoPolicy | None" = None
    navs: list = field(default_factory=list)


def build_hierarchy(env_cfg: "EnvConfig", seed: int, *, loc_checkpoint: str | None,
                    nav_checkpoints: Sequence[str] = (),
                    nav_policy: Union["NavPolicy", Callable[[int], "NavPolicy"], None] = None,
                    scripted_speed: float = 0.3) -> Hierarchy:
    """The hierarchy for ``env_cfg`` (a navigation task), its ``ProbeEnv`` seeded with ``seed``.

    Args:
        loc_checkpoint: π_loc's checkpoint; None runs the scripted stand-in instead: the open-loop
            trot (:class:`~probe.policies.gait.TrotGait`) under
            :class:`~probe.policies.controller.ForwardCommand` at ``scripted_speed`` (m/s).
        nav_checkpoints: blind π_nav checkpoints, run round robin by ``td["policy_index"]`` (one: its
            actor). They must share one history (steps, stride): the env keeps a single history
            transform. A sighted oracle's is refused (``eval_navigation`` passes it as ``nav_policy``).
        nav_policy: instead of checkpoints, a π_nav in training: a ``NavPolicy``, or a function
            ``n_slots -> NavPolicy`` called once the env exists (the recipe creates its policy after
            π_loc, so its initial weights come from the same point of the torch RNG as always).

    Raises:
        ValueError: π_loc's action scale differs from the env's, π_nav histories differ, or the
            arguments combine π_nav with the scripted trot or checkpoints with ``nav_policy``.
        probe.checkpoint.CheckpointError: a missing or mismatched checkpoint, or a sighted oracle π_nav.
    """
    _freeze_imports()
    return _assemble(env_cfg, seed, loc_checkpoint, nav_checkpoints, nav_policy, scripted_speed)


def _freeze_imports() -> None:
    """Moves what is alive now (after importing the stack's modules: ~415 K objects, nearly all of
    them imports) out of the cyclic garbage collector's scans: a full collection over them took
    ~190 ms, a stall every few hundred navigation steps. Garbage is collected first, so nothing
    dead is frozen; the stack built after this call stays collectable."""
    import probe.envs.factory  # noqa: F401 - dm_control and MuJoCo, the bulk of the objects
    import probe.policies.controller  # noqa: F401
    import probe.policies.gait  # noqa: F401
    import probe.policies.locomotion  # noqa: F401
    import probe.policies.navigation  # noqa: F401

    gc.collect()
    gc.freeze()


def _assemble(env_cfg, seed, loc_checkpoint, nav_checkpoints, nav_policy, scripted_speed) -> Hierarchy:
    from probe.envs.factory import build_env
    from probe.policies.controller import ForwardCommand, RoundRobinNavigator

    if env_cfg.task != "navigation":
        raise ValueError(f"env.task: the hierarchy runs the navigation task, got {env_cfg.task!r}")
    if nav_checkpoints and nav_policy is not None:
        raise ValueError("build_hierarchy: pass nav_checkpoints or nav_policy, not both")
    if loc_checkpoint is None:
        if nav_checkpoints or nav_policy is not None:
            raise ValueError("build_hierarchy: π_nav needs π_loc (loc_checkpoint), not the scripted trot")
        from probe.policies.gait import TrotGait

        probe_env = build_env(env_cfg, seed)
        env = NavigationEnv(TransformedEnv(probe_env), TrotGait(out_key="action"))
        return Hierarchy(env=env, probe_env=probe_env, navigator=ForwardCommand(scripted_speed), dt=env.dt)

    from probe.policies.locomotion import load_locomotion_policy, loc_transforms
    from probe.policies.navigation import load_navigation_policy, nav_transforms

    loc, _ = load_locomotion_policy(loc_checkpoint)
    if loc.config.action_scale != env_cfg.action_scale:
        raise ValueError(f"{loc_checkpoint}: π_loc was trained with action_scale {loc.config.action_scale}, "
                         f"env.action_scale is {env_cfg.action_scale}")
    # The oracle reads the boxes' ground truth: a reference row of eval_navigation (which passes it
    # as nav_policy), never the robot of Table I, the demo or the viewer.
    navs = [load_navigation_policy(p, blind_for="the hierarchy")[0] for p in nav_checkpoints]
    for path, nav in zip(nav_checkpoints, navs):
        ref = navs[0].config
        if (nav.config.history_steps, nav.config.stride) != (ref.history_steps, ref.stride):
            raise ValueError(f"{path}: π_nav history ({nav.config.history_steps} steps, stride {nav.config.stride}) "
                             f"differs from {nav_checkpoints[0]}'s ({ref.history_steps}, {ref.stride}); "
                             "the round robin shares one history transform")
    probe_env = build_env(env_cfg, seed)
    if nav_policy is not None:
        navs = [nav_policy if isinstance(nav_policy, torch.nn.Module) else nav_policy(probe_env.n_slots)]
    base = TransformedEnv(probe_env, loc_transforms(loc.config.history))
    nav_env = NavigationEnv(base, loc.deployed)
    if not navs:
        return Hierarchy(env=nav_env, probe_env=probe_env, navigator=None, dt=nav_env.dt, loc=loc)
    # Deployed blind π_nav (checkpoints) read the history only: the boxes' ground truth in
    # nav_critic_obs is for a critic in training or the sighted oracle, both passed as nav_policy.
    env = TransformedEnv(nav_env, nav_transforms(navs[0].config, critic_inputs=nav_policy is not None))
    navigator = navs[0].deployed if len(navs) == 1 else RoundRobinNavigator([n.deployed for n in navs])
    return Hierarchy(env=env, probe_env=probe_env, navigator=navigator, dt=nav_env.dt, loc=loc, navs=navs)
