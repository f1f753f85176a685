"""Controllers over PROBE's envs: the trained hierarchy as one 50 Hz controller, and the 25 Hz navigators.

:class:`ForwardCommand` is the scripted π_nav stand-in; :class:`RoundRobinNavigator` runs several
π_nav over one batch (scene ``b`` follows the policy in ``td["policy_index"][b]``). Both write
``command`` for :class:`~probe.policies.hierarchy.NavigationEnv` (see
:func:`~probe.policies.hierarchy.build_hierarchy`).

:class:`HierarchyController` runs π_nav every ``decimation`` steps and π_loc every step on the
50 Hz :class:`~probe.envs.ProbeEnv`, keeping both histories in the TensorDict under ``"hier"``
(so :class:`probe.data.ControllerMixture` can run it on a sub-batch). It reproduces what
:class:`~probe.policies.hierarchy.NavigationEnv` with :func:`~probe.policies.locomotion.loc_transforms`
and :func:`~probe.policies.navigation.nav_transforms` feed the policies during training, step for
step (a test checks the actions match), but for scenes that start at different times.

State (batch B): ``hier/t`` (B,) steps since the episode began; ``hier/command`` (B, 3) π_nav's
current command; ``hier/loc_history`` (B, 30 · 39); ``hier/nav_buffer`` (B, 750, 8) the last 30 s
of navigation observations, oldest first.
"""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import ExplorationType, set_exploration_type

from probe.policies.hierarchy import COMMAND_LIMIT, NAV_OBS_DIM, nav_observation
from probe.policies.locomotion import _Q0, PROPRIO_DIM, LocoPolicy, load_locomotion_policy, loc_observation
from probe.policies.navigation import NavPolicy, load_navigation_policy

__all__ = ["ForwardCommand", "RoundRobinNavigator", "HierarchyController", "make_hierarchy_controller"]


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


class HierarchyController(TensorDictModuleBase):
    """π_nav (25 Hz) over π_loc (50 Hz) as a ``td -> td`` module writing ``command`` and ``action``.

    Args:
        loc: π_loc. nav: π_nav.
        decimation: π_loc steps per π_nav step (2).
        deterministic: mean actions (inference mode, as deployed) or samples from π_nav.
    """

    def __init__(self, loc: LocoPolicy, nav: NavPolicy, decimation: int = 2, deterministic: bool = True):
        super().__init__()
        if nav.config.privileged_actor:
            raise ValueError("HierarchyController: this π_nav is the sighted oracle (policy.privileged_actor); "
                             "collection runs π_nav blind, as the paper's policies are")
        self.loc, self.nav = loc.eval(), nav.eval()
        # Built once: the deployed modules share the policies' weights (see their docstrings).
        self.loc_deployed, self.nav_deployed = loc.deployed, nav.deployed
        self.decimation = decimation
        self.exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        cfg = nav.config
        self.length, self.stride = cfg.history_steps, cfg.stride
        # Tap positions in the oldest-first buffer: the newest step and every stride-th before it.
        self.register_buffer("taps", torch.arange(self.length - 1 - (cfg.n_taps - 1) * self.stride, self.length,
                                                  self.stride), persistent=False)
        self.history = loc.config.history
        self.in_keys = ["is_init", "gravity", "joint_pos", "joint_vel", "prev_action", "command", "clock", "pose",
                        "planar_vel"]
        self.out_keys = ["command", "action", ("hier", "t"), ("hier", "command"), ("hier", "loc_history"),
                         ("hier", "nav_buffer")]

    def _state(self, td: TensorDictBase):
        b = td.batch_size[0]
        if ("hier", "t") not in td.keys(include_nested=True):
            td.set(("hier", "t"), torch.zeros(b, dtype=torch.int64))
            td.set(("hier", "command"), torch.zeros(b, 3))
            td.set(("hier", "loc_history"), torch.zeros(b, self.history * PROPRIO_DIM))
            td.set(("hier", "nav_buffer"), torch.zeros(b, self.length, NAV_OBS_DIM))
        h = td.get("hier")
        return h["t"], h["command"], h["loc_history"], h["nav_buffer"]

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        t, command, loc_hist, nav_buf = self._state(td)
        init = td["is_init"].reshape(-1)
        if bool(init.any()):  # episodes start: their histories and command restart from zero
            t = torch.where(init, torch.zeros_like(t), t)
            command = torch.where(init[:, None], torch.zeros_like(command), command)
            loc_hist = torch.where(init[:, None], torch.zeros_like(loc_hist), loc_hist)
            nav_buf = torch.where(init[:, None, None], torch.zeros_like(nav_buf), nav_buf)
        with set_exploration_type(self.exploration):
            due = t % self.decimation == 0
            if bool(due.any()):
                # The navigation step: its observation carries the previous command (zero at the start).
                # π_nav runs on every scene of the batch and the due ones take its command: on a
                # sub-batch the matrix products round differently (another GEMM shape), which
                # would change the recorded data.
                obs = nav_observation(td["pose"], td["planar_vel"], command)
                shifted = torch.cat([nav_buf[:, 1:], obs[:, None]], 1)
                nav_buf = torch.where(due[:, None, None], shifted, nav_buf)
                nav_td = td.empty()
                nav_td.set("nav_history", nav_buf[:, self.taps].flatten(1))
                # DeployedNav: the actor's deterministic command without its distribution (same bits);
                # under RANDOM it runs the actor itself.
                new = self.nav_deployed(nav_td)["command"].clamp(-COMMAND_LIMIT, COMMAND_LIMIT)
                command = torch.where(due[:, None], new, command)
            # π_loc's inputs as loc_transforms and NavigationEnv build them.
            proprio = torch.cat([td["gravity"], td["joint_pos"] - _Q0, 0.05 * td["joint_vel"], td["prev_action"]], -1)
            loc_hist = torch.cat([loc_hist[:, PROPRIO_DIM:], proprio], -1)
            # π_loc always acts deterministically (DeployedLoco: the student, then the actor's mean).
            action = self.loc_deployed.act(loc_hist, loc_observation(proprio, command, td["clock"]), td["clock"],
                                           command)
        td.set("command", command)
        td.set("action", action)
        td.set(("hier", "t"), t + 1)
        td.set(("hier", "command"), command)
        td.set(("hier", "loc_history"), loc_hist)
        td.set(("hier", "nav_buffer"), nav_buf)
        return td


def make_hierarchy_controller(checkpoint: str | None, env=None, loc_checkpoint: str = "probe/checkpoints/locomotion/pi_loc.pt",
                              deterministic: bool = True) -> HierarchyController:
    """The collection factory (``controller: probe.policies.controller:make_hierarchy_controller``):
    ``checkpoint`` is a blind π_nav checkpoint (the sighted oracle is refused), ``loc_checkpoint`` π_loc's."""
    if not checkpoint:
        raise ValueError("make_hierarchy_controller: a π_nav checkpoint path is required")
    loc, _ = load_locomotion_policy(loc_checkpoint)
    if env is not None and getattr(env, "action_scale", loc.config.action_scale) != loc.config.action_scale:
        raise ValueError(f"{loc_checkpoint}: π_loc action_scale {loc.config.action_scale} differs from the env's "
                         f"{env.action_scale}")
    nav, _ = load_navigation_policy(checkpoint, blind_for="collection")  # an oracle: one line, a CheckpointError
    return HierarchyController(loc, nav, deterministic=deterministic)
