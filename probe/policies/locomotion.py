"""π_loc: the Go1's velocity-tracking policy (PPO), built from TorchRL parts.

Inputs (paper §IV-A): gravity in the trunk frame g, joint positions q, velocities q̇, the previous
action, the command c = (vx, vy, ω) and a latent physics vector z_phys; the trot clock adds the
gait command. Following Walk These Ways, z_phys is an explicit estimate of the randomised physics
(ground friction, payload, link masses, motor strength, Kp and Kd factors: the env's
``privileged`` vector): the *teacher* signal is that privileged vector, which the critic reads
directly, and the *student* adaptation module estimates it from a 30-step proprioceptive history,
trained by regression alongside PPO. The actor only ever sees the student's estimate, so the
deployed policy needs no privileged input.

The actor is a residual on the scripted trot (:mod:`probe.policies.gait`): the mean action is
``trot(clock, command) + MLP(obs, z_phys)``, a gait prior that PPO modulates (policies modulating
trajectory generators), which is what makes locomotion learnable on a CPU sample budget.

Tensor keys (batch ``B``): ``loc_proprio`` (39) = [g, q − q0, 0.05 q̇, a_prev];
``loc_obs`` (50) = [loc_proprio, 2.5 c, clock]; ``loc_history`` (30 · 39) from ``CatFrames``;
``critic_obs`` (67) = [loc_obs, privileged, v_b, ω_b, base height, foot contacts];
``z_phys`` (6); ``loc``/``scale``/``action`` (12).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import CatFrames, Compose, Transform
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator

from probe.envs.go1 import DEFAULT_JOINT_POS
from probe.envs.tasks import PRIVILEGED_DIM
from probe.policies.gait import TrotParams, trot_offsets
from probe.policies.inference import FrozenMLP

__all__ = ["LocoPolicyConfig", "LocoInputs", "loc_observation", "loc_transforms", "LocoPolicy", "DeployedLoco",
           "PROPRIO_DIM", "OBS_DIM", "CRITIC_DIM"]

PROPRIO_DIM = 3 + 12 + 12 + 12
OBS_DIM = PROPRIO_DIM + 3 + 8
CRITIC_DIM = OBS_DIM + PRIVILEGED_DIM + 3 + 3 + 1 + 4
_Q0 = torch.tensor(DEFAULT_JOINT_POS, dtype=torch.float32)


@dataclass
class LocoPolicyConfig:
    """Architecture of π_loc (checked against a checkpoint on load)."""

    actor_hidden: list[int] = field(default_factory=lambda: [512, 256, 128])
    critic_hidden: list[int] = field(default_factory=lambda: [512, 256, 128])
    adaptation_hidden: list[int] = field(default_factory=lambda: [256, 128])
    history: int = 30  # control steps of proprioception the student reads
    # In action units (0.25 rad): std ≈ 0.15 rad at the start. A smaller std makes the KL-adaptive
    # learning rate of PPO collapse (KL grows as Δμ²/σ²).
    init_log_std: float = -0.5
    action_scale: float = 0.25  # must equal the env's
    stride_x: float = 0.6
    stride_y: float = 0.5
    stride_yaw: float = 0.35
    lift: float = 0.6

    def trot(self) -> TrotParams:
        return TrotParams(stride_x=self.stride_x, stride_y=self.stride_y, stride_yaw=self.stride_yaw, lift=self.lift,
                          action_scale=self.action_scale)


def loc_observation(proprio: torch.Tensor, command: torch.Tensor, clock: torch.Tensor) -> torch.Tensor:
    """π_loc's observation (..., 50) = [proprio (39), 2.5 · command (3), clock (8)]."""
    return torch.cat([proprio, 2.5 * command, clock], -1)


class LocoInputs(Transform):
    """Builds π_loc's normalised inputs from a :class:`~probe.envs.ProbeEnv`'s observations."""

    def __init__(self):
        super().__init__(in_keys=[], out_keys=["loc_proprio", "loc_obs", "critic_obs"])

    def _call(self, td: TensorDictBase) -> TensorDictBase:
        q0 = _Q0.to(td.device) if td.device is not None else _Q0
        proprio = torch.cat([td["gravity"], td["joint_pos"] - q0, 0.05 * td["joint_vel"], td["prev_action"]], -1)
        obs = loc_observation(proprio, td["command"], td["clock"])
        critic = torch.cat([obs, td["privileged"], 2.0 * td["base_lin_vel"], 0.25 * td["base_ang_vel"],
                            td["base_height"], td["foot_contact"]], -1)
        td.set("loc_proprio", proprio)
        td.set("loc_obs", obs)
        td.set("critic_obs", critic)
        return td

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, spec: Composite) -> Composite:
        shape = spec.shape
        for key, dim in (("loc_proprio", PROPRIO_DIM), ("loc_obs", OBS_DIM), ("critic_obs", CRITIC_DIM)):
            spec[key] = Unbounded(shape=(*shape, dim), dtype=torch.float32, device=spec.device)
        return spec


def loc_transforms(history: int = 30) -> Compose:
    """The env-side transforms π_loc needs: its inputs and the student's history (zero-padded at resets)."""
    return Compose(LocoInputs(), CatFrames(N=history, dim=-1, in_keys=["loc_proprio"], out_keys=["loc_history"],
                                           padding="constant", padding_value=0.0))


class _ResidualMean(nn.Module):
    """mean action = trot(clock, command) + MLP([loc_obs, z_phys])."""

    def __init__(self, cfg: LocoPolicyConfig):
        super().__init__()
        self.trot = cfg.trot()
        self.mlp = MLP(in_features=OBS_DIM + PRIVILEGED_DIM, out_features=12, num_cells=cfg.actor_hidden,
                       activation_class=nn.ELU)
        last = [m for m in self.mlp.modules() if isinstance(m, nn.Linear)][-1]
        nn.init.uniform_(last.weight, -1e-3, 1e-3)  # start on the scripted trot
        nn.init.zeros_(last.bias)

    def forward(self, obs, z_phys, clock, command):
        # The student is trained by regression only: PPO's gradient must not reach it.
        return self.combine(obs, z_phys.detach(), clock, command, self.mlp)

    def combine(self, obs, z_phys, clock, command, mlp) -> torch.Tensor:
        """trot(clock, command) + mlp([obs, z_phys]): ``mlp`` is ``self.mlp`` or a
        :class:`~probe.policies.inference.FrozenMLP` of it (the deployed π_loc)."""
        return trot_offsets(clock, command, self.trot) + mlp(torch.cat([obs, z_phys], -1))


class DeployedLoco(TensorDictModuleBase):
    """The frozen π_loc: ``(loc_history, loc_obs, clock, command) -> (z_phys, action)``, the student
    then the actor's mean, as one module. :meth:`act` is the same computation on tensors, which
    :class:`~probe.policies.hierarchy.NavigationEnv` calls without building a TensorDict per step."""

    def __init__(self, adaptation_net: nn.Module, mean_net: "_ResidualMean"):
        super().__init__()
        self.adaptation_net, self.mean_net = adaptation_net, mean_net
        self.in_keys = ["loc_history", "loc_obs", "clock", "command"]
        self.out_keys = ["z_phys", "action"]
        self._adaptation, self._mlp = FrozenMLP(adaptation_net), FrozenMLP(mean_net.mlp)

    def act(self, history: torch.Tensor, obs: torch.Tensor, clock: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
        """action (B, 12) from loc_history (B, 30 · 39), loc_obs (B, 50), clock (B, 8), command (B, 3):
        ``forward``'s ops on the same tensors, without a module call per layer."""
        return self._z_and_action(history, obs, clock, command)[1]

    def _z_and_action(self, history, obs, clock, command) -> tuple[torch.Tensor, torch.Tensor]:
        z = self._adaptation(history)
        return z, self.mean_net.combine(obs, z, clock, command, self._mlp)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        z, action = self._z_and_action(td.get("loc_history"), td.get("loc_obs"), td.get("clock"), td.get("command"))
        td.set("z_phys", z)
        td.set("action", action)
        return td


class LocoPolicy(nn.Module):
    """π_loc's three networks and their TorchRL wrappers.

    Attributes:
        adaptation: TensorDictModule ``loc_history -> z_phys`` (the student).
        actor: ProbabilisticActor ``(loc_obs, z_phys, clock, command) -> action`` (IndependentNormal),
            what PPO optimises: it reads the z_phys recorded at collection time.
        policy: ``adaptation`` then ``actor``: what runs in the env while π_loc trains.
        deployed: ``adaptation`` then the actor's mean as ``action``: the frozen π_loc, equal to
            ``policy`` under deterministic exploration.
        critic: ValueOperator ``critic_obs -> state_value``.

    >>> policy = LocoPolicy(LocoPolicyConfig(actor_hidden=[32], critic_hidden=[32], adaptation_hidden=[32]))
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"loc_history": torch.zeros(2, 30 * 39), "loc_obs": torch.zeros(2, 50),
    ...                  "clock": torch.zeros(2, 8), "command": torch.zeros(2, 3)}, [2])
    >>> policy.policy(td)["action"].shape
    torch.Size([2, 12])
    """

    def __init__(self, cfg: LocoPolicyConfig = LocoPolicyConfig()):
        super().__init__()
        self.config = cfg
        self.adaptation_net = MLP(in_features=PROPRIO_DIM * cfg.history, out_features=PRIVILEGED_DIM,
                                  num_cells=cfg.adaptation_hidden, activation_class=nn.ELU)
        self.mean_net = _ResidualMean(cfg)
        self.scale_net = AddStateIndependentNormalScale(12, init_value=cfg.init_log_std)
        self.critic_net = MLP(in_features=CRITIC_DIM, out_features=1, num_cells=cfg.critic_hidden,
                              activation_class=nn.ELU)
        self.adaptation = TensorDictModule(self.adaptation_net, in_keys=["loc_history"], out_keys=["z_phys"])
        mean = TensorDictModule(self.mean_net, in_keys=["loc_obs", "z_phys", "clock", "command"], out_keys=["loc_mean"])
        scale = TensorDictModule(self.scale_net, in_keys=["loc_mean"], out_keys=["loc", "scale"])
        self.actor = ProbabilisticActor(
            TensorDictSequential(mean, scale), in_keys=["loc", "scale"], out_keys=["action"],
            distribution_class=IndependentNormal, return_log_prob=True,
        )
        self.policy = TensorDictSequential(self.adaptation, self.actor)
        self.critic = ValueOperator(self.critic_net, in_keys=["critic_obs"])

    @property
    def deployed(self) -> DeployedLoco:
        """The deterministic action (the distribution's mean) without building the distribution or
        its log-probability: what the hierarchy runs under π_nav. A property, so that checkpoints
        do not hold its (shared) weights twice."""
        return DeployedLoco(self.adaptation_net, self.mean_net)

    def config_dict(self) -> dict:
        return asdict(self.config)


def load_locomotion_policy(path: str) -> tuple[LocoPolicy, dict]:
    """Loads π_loc from a shipped checkpoint (kind ``locomotion``) or a training checkpoint
    (kind ``locomotion_train``); returns the policy in eval mode and the checkpoint's meta.

    Raises:
        probe.checkpoint.CheckpointError: missing, corrupt or mismatched file.
    """
    from probe.checkpoint import CheckpointError, load_checkpoint

    try:
        ck = load_checkpoint(path, "locomotion")
    except CheckpointError as e:
        if "expected 'locomotion'" not in str(e):
            raise
        ck = load_checkpoint(path, "locomotion_train")
    try:
        cfg = LocoPolicyConfig(**ck["config"]["policy"])
    except TypeError as e:
        raise CheckpointError(f"{path}: policy config does not match LocoPolicyConfig ({e})") from None
    policy = LocoPolicy(cfg)
    try:
        policy.load_state_dict(ck["state"]["policy"])
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not match the policy config ({e})") from None
    policy.eval()
    return policy, {**ck.get("meta", {}), "policy_config": ck["config"]["policy"]}
