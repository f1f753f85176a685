"""Recipe ``train_navigation``: PPO for π_nav over the frozen π_loc (25 Hz over 50 Hz).

    probe run train_navigation --config train_navigation_cpu_1

The env is :class:`~probe.policies.hierarchy.NavigationEnv` on Easy/Medium/Hard corridors, π_nav
reads the strided 30 s history (:mod:`probe.policies.navigation`) and the critic the boxes' ground
truth. The paper's M = 3 policies differ in seed and reward combination: one config each.
``device: cuda`` puts π_nav's networks and the training batches on the GPU; the physics and the
frozen π_loc, which step with it, stay on the CPU.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDict

from probe.config import constrained
from probe.devices import DEVICES, resolve_device
from probe.envs.factory import EnvConfig
from probe.policies.hierarchy import build_hierarchy
from probe.policies.navigation import NavPolicy, NavPolicyConfig
from probe.policies.ppo import PPOConfig
from probe.policies.trainer import train_ppo
from probe.seeding import seed_everything


@dataclass
class Config:
    output_dir: str = "outputs/train_navigation"
    seed: int = 0
    policy_id: str = "nav1"
    loc_checkpoint: str = "probe/checkpoints/locomotion/pi_loc.pt"
    env: EnvConfig = field(default_factory=lambda: EnvConfig(task="navigation", num_envs=64,
                                                             difficulty=["easy", "medium", "hard"], time_limit=60.0))
    policy: NavPolicyConfig = field(default_factory=NavPolicyConfig)
    ppo: PPOConfig = field(default_factory=lambda: PPOConfig(steps_per_env=32, entropy_coeff=0.01))
    checkpoint_every: int = 25
    resume: bool = False
    torch_threads: int = 1
    # Where π_nav trains: "cpu", or "cuda" (the current GPU; CUDA_VISIBLE_DEVICES picks it). The MuJoCo
    # scenes and the frozen π_loc step on the CPU either way. Refused at launch on a machine without CUDA.
    device: str = constrained("cpu", choices=DEVICES)


def navigation_stats(data: TensorDict) -> dict:
    nxt = data["next"]
    ends = nxt["done"].sum().clamp(min=1)
    return {"success_rate": float(nxt["success"].sum() / ends), "x": float(nxt["pose"][..., 0].mean()),
            "episodes_ended": float(nxt["done"].sum())}


def main(cfg: Config) -> None:
    device = resolve_device(cfg.device)  # first: a GPU config on a machine without one stops here
    torch.set_num_threads(cfg.torch_threads)
    seed_everything(cfg.seed)
    h = build_hierarchy(cfg.env, cfg.seed, loc_checkpoint=cfg.loc_checkpoint,
                        nav_policy=lambda n_slots: NavPolicy(cfg.policy, n_slots=n_slots))
    policy = h.navs[0]
    train_ppo(env=h.env, probe_env=h.probe_env, collect_policy=policy.actor, actor=policy.actor, critic=policy.critic,
              networks=policy, cfg=cfg.ppo, num_envs=cfg.env.num_envs, output_dir=cfg.output_dir, kind="navigation",
              arch_config={"policy": policy.config_dict()},
              manifest={"recipe": "train_navigation", "config": asdict(cfg), "seed": cfg.seed,
                        "policy_id": cfg.policy_id},
              resume=cfg.resume, checkpoint_every=cfg.checkpoint_every, batch_log=navigation_stats,
              desc=f"train_navigation[{cfg.policy_id}]", device=device)
