"""Recipe ``train_locomotion``: PPO for π_loc on the batched Go1 env, checkpointed and resumable.

    probe run train_locomotion --config train_locomotion_cpu

TorchRL parts throughout (see :mod:`probe.policies.trainer`): a ``Collector`` on
``TransformedEnv(ProbeEnv, loc_transforms)``, ``GAE``, ``ClipPPOLoss``, a ``ReplayBuffer`` of
minibatches; the student adaptation module is regressed onto the privileged physics in the same
optimiser step. ``resume=true`` continues from ``output_dir/checkpoint.pt``. ``device: cuda`` puts
the networks and the training batches on the GPU; the physics stays on the CPU.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from probe.config import constrained
from probe.devices import DEVICES, resolve_device
from probe.envs.factory import EnvConfig, build_env
from probe.policies.locomotion import LocoPolicy, LocoPolicyConfig, loc_transforms
from probe.policies.ppo import PPOConfig
from probe.policies.trainer import train_ppo
from probe.seeding import seed_everything


@dataclass
class Config:
    output_dir: str = "outputs/train_locomotion"
    seed: int = 0
    env: EnvConfig = field(default_factory=lambda: EnvConfig(task="locomotion", num_envs=64, difficulty=None,
                                                             time_limit=20.0))
    policy: LocoPolicyConfig = field(default_factory=LocoPolicyConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    adaptation_coeff: float = 1.0  # weight of the student's regression onto the privileged physics
    checkpoint_every: int = 25  # iterations
    resume: bool = False
    torch_threads: int = 1  # the physics threads take the cores while collecting
    # Where the networks train: "cpu", or "cuda" (the current GPU; CUDA_VISIBLE_DEVICES picks it). The
    # MuJoCo scenes step on the CPU either way. Refused at launch on a machine without CUDA.
    device: str = constrained("cpu", choices=DEVICES)


def tracking_errors(data: TensorDict) -> dict:
    """Mean planar-velocity and yaw-rate tracking errors (m/s, rad/s) over a batch of steps."""
    nxt = data["next"]
    cmd = data["command"]
    return {"lin_vel_error": float((nxt["base_lin_vel"][..., :2] - cmd[..., :2]).norm(dim=-1).mean()),
            "yaw_rate_error": float((nxt["base_ang_vel"][..., 2] - cmd[..., 2]).abs().mean()),
            "fall_rate": float(nxt["terminated"].sum() / nxt["done"].sum().clamp(min=1)),
            "std": float(data["scale"].mean())}


def main(cfg: Config) -> None:
    device = resolve_device(cfg.device)  # first: a GPU config on a machine without one stops here
    torch.set_num_threads(cfg.torch_threads)
    seed_everything(cfg.seed)
    if cfg.policy.action_scale != cfg.env.action_scale:
        raise ValueError(f"policy.action_scale ({cfg.policy.action_scale}) must equal env.action_scale "
                         f"({cfg.env.action_scale})")
    probe_env = build_env(cfg.env, cfg.seed)
    env = TransformedEnv(probe_env, loc_transforms(cfg.policy.history))
    policy = LocoPolicy(cfg.policy)

    def adaptation_loss(mb):
        z = policy.adaptation_net(mb["loc_history"])
        return cfg.adaptation_coeff * torch.nn.functional.mse_loss(z, mb["privileged"])

    train_ppo(env=env, probe_env=probe_env, collect_policy=policy.policy, actor=policy.actor, critic=policy.critic,
              networks=policy, cfg=cfg.ppo, num_envs=cfg.env.num_envs, output_dir=cfg.output_dir, kind="locomotion",
              arch_config={"policy": asdict(cfg.policy)},
              manifest={"recipe": "train_locomotion", "config": asdict(cfg), "seed": cfg.seed},
              resume=cfg.resume, checkpoint_every=cfg.checkpoint_every, extra_loss=adaptation_loss,
              batch_log=tracking_errors, desc="train_locomotion", device=device)
