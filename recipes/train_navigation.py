"""Recipe ``train_navigation``: PPO for π_nav over the frozen π_loc (25 Hz over 50 Hz).

    probe run train_navigation --config train_navigation_cpu_1

The env is :class:`~probe.policies.hierarchy.NavigationEnv` on Easy/Medium/Hard corridors, π_nav
reads the strided 30 s history (:mod:`probe.policies.navigation`) and the critic the boxes' ground
truth. The paper's M = 3 policies differ in seed and reward combination: one config each.
``difficulty_schedule`` changes the mix of difficulties the scenes are drawn from at given frame
counts, within the one run (a curriculum; a resumed run takes the phase of its frames).
``device: cuda`` puts π_nav's networks and the training batches on the GPU; the physics and the
frozen π_loc, which step with it, stay on the CPU.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from tensordict import TensorDict

from probe.config import constrained
from probe.devices import DEVICES, resolve_device
from probe.envs.factory import DIFFICULTIES, EnvConfig
from probe.policies.hierarchy import build_hierarchy
from probe.policies.navigation import NavPolicy, NavPolicyConfig
from probe.policies.ppo import PPOConfig
from probe.policies.trainer import train_ppo
from probe.seeding import seed_everything


@dataclass
class DifficultyPhase:
    """From ``from_frames`` trained frames on, new episodes draw their difficulty uniformly from ``difficulty``
    (a name repeated is drawn that much more often)."""

    from_frames: int = constrained(1, ge=1)
    difficulty: list[str] = constrained(default_factory=lambda: ["hard"], choices=DIFFICULTIES)

    def __post_init__(self) -> None:
        if not self.difficulty:
            raise ValueError("difficulty: a phase needs at least one difficulty")


@dataclass
class Config:
    output_dir: str = "outputs/train_navigation"
    seed: int = 0
    policy_id: str = "nav1"
    loc_checkpoint: str = "probe/checkpoints/locomotion/pi_loc.pt"
    env: EnvConfig = field(default_factory=lambda: EnvConfig(task="navigation", num_envs=64,
                                                             difficulty=["easy", "medium", "hard"], time_limit=60.0))
    # Later phases of the difficulty mix (``env.difficulty`` is the first), from_frames increasing.
    difficulty_schedule: list[DifficultyPhase] = field(default_factory=list)
    policy: NavPolicyConfig = field(default_factory=NavPolicyConfig)
    ppo: PPOConfig = field(default_factory=lambda: PPOConfig(steps_per_env=32, entropy_coeff=0.01))
    checkpoint_every: int = 25
    resume: bool = False
    torch_threads: int = 1
    # Where π_nav trains: "cpu", or "cuda" (the current GPU; CUDA_VISIBLE_DEVICES picks it). The MuJoCo
    # scenes and the frozen π_loc step on the CPU either way. Refused at launch on a machine without CUDA.
    device: str = constrained("cpu", choices=DEVICES)

    def __post_init__(self) -> None:
        starts = [p.from_frames for p in self.difficulty_schedule]
        if any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError(f"difficulty_schedule: from_frames must increase from phase to phase, got {starts}")

    def difficulties_at(self, frames: int) -> tuple[str, ...]:
        """The difficulty mix new episodes draw from after ``frames`` trained frames."""
        mix = self.env.difficulty
        for phase in self.difficulty_schedule:
            if frames >= phase.from_frames:
                mix = phase.difficulty
        return tuple(mix)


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

    def follow_schedule(frames: int) -> None:
        h.probe_env.task.difficulties = cfg.difficulties_at(frames)

    train_ppo(env=h.env, probe_env=h.probe_env, collect_policy=policy.actor, actor=policy.actor, critic=policy.critic,
              networks=policy, cfg=cfg.ppo, num_envs=cfg.env.num_envs, output_dir=cfg.output_dir, kind="navigation",
              arch_config={"policy": policy.config_dict()},
              manifest={"recipe": "train_navigation", "config": asdict(cfg), "seed": cfg.seed,
                        "policy_id": cfg.policy_id},
              resume=cfg.resume, checkpoint_every=cfg.checkpoint_every, batch_log=navigation_stats,
              desc=f"train_navigation[{cfg.policy_id}]", device=device,
              before_batch=follow_schedule if cfg.difficulty_schedule else None)
