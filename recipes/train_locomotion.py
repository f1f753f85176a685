"""Recipe ``train_locomotion``: PPO for π_loc on the batched Go1 env, checkpointed and resumable.

    probe run train_locomotion --config train_locomotion_cpu

TorchRL parts throughout: ``Collector`` on a ``TransformedEnv(ProbeEnv, loc_transforms)``, ``GAE``,
``ClipPPOLoss``, a ``ReplayBuffer`` sampling minibatches without replacement; the student
adaptation module is regressed onto the privileged physics in the same optimiser step. The
learning rate adapts to the policy's KL divergence as in rsl_rl. ``resume=true`` restores
networks, optimiser, learning rate, iteration, frame count and every RNG from
``output_dir/checkpoint.pt``; episodes restart from fresh resets.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.record.loggers import CSVLogger
from tqdm import tqdm

from probe.checkpoint import load_checkpoint, save_checkpoint
from probe.envs.factory import EnvConfig, build_env
from probe.policies.locomotion import LocoPolicy, LocoPolicyConfig, loc_transforms
from probe.policies.ppo import PPOConfig, PPOUpdater
from probe.seeding import rng_state, seed_everything, set_rng_state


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
    torch_threads: int = 1  # the physics threads take the cores; the MLPs are small


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=os.path.dirname(__file__)).stdout.strip()
    except Exception:  # noqa: BLE001 - not a git checkout
        return "unknown"


def _env_rng_state(env) -> dict:
    base = env.base_env
    return {"scenes": [rs.get_state() for rs in base.random_states], "rng": base.rng.bit_generator.state}


def _set_env_rng_state(env, state: dict) -> None:
    base = env.base_env
    for rs, s in zip(base.random_states, state["scenes"]):
        rs.set_state(s)
    base.rng.bit_generator.state = state["rng"]


def tracking_errors(data: TensorDict) -> dict:
    """Mean planar-velocity and yaw-rate tracking errors (m/s, rad/s) over a batch of steps."""
    nxt = data["next"]
    v = nxt["base_lin_vel"][..., :2]
    cmd = data["command"]
    return {"lin_vel_error": (v - cmd[..., :2]).norm(dim=-1).mean(),
            "yaw_rate_error": (nxt["base_ang_vel"][..., 2] - cmd[..., 2]).abs().mean()}


def main(cfg: Config) -> None:
    torch.set_num_threads(cfg.torch_threads)
    os.makedirs(cfg.output_dir, exist_ok=True)
    ckpt_path = os.path.join(cfg.output_dir, "checkpoint.pt")
    seed_everything(cfg.seed)
    if cfg.policy.action_scale != cfg.env.action_scale:
        raise ValueError(f"policy.action_scale ({cfg.policy.action_scale}) must equal env.action_scale "
                         f"({cfg.env.action_scale})")
    env = TransformedEnv(build_env(cfg.env, cfg.seed), loc_transforms(cfg.policy.history))
    policy = LocoPolicy(cfg.policy)
    optim = torch.optim.Adam(policy.parameters(), lr=cfg.ppo.lr)
    p = cfg.ppo
    iteration, frames, wall, lr = 0, 0, 0.0, p.lr
    if cfg.resume and os.path.exists(ckpt_path):
        ck = load_checkpoint(ckpt_path, "locomotion_train", {"policy": asdict(cfg.policy)})
        policy.load_state_dict(ck["state"]["policy"])
        optim.load_state_dict(ck["state"]["optim"])
        iteration, frames, wall, lr = (ck["meta"][k] for k in ("iteration", "frames", "wall_s", "lr"))
        set_rng_state(ck["state"]["rng"])
        _set_env_rng_state(env, ck["state"]["env_rng"])
        print(f"resumed from {ckpt_path} at iteration {iteration} ({frames} frames)")
    elif cfg.resume:
        print(f"resume=true but {ckpt_path} does not exist: starting from scratch")

    gae = GAE(gamma=p.gamma, lmbda=p.lmbda, value_network=policy.critic, average_gae=False)
    loss_fn = ClipPPOLoss(policy.actor, policy.critic, clip_epsilon=p.clip_epsilon, entropy_coeff=p.entropy_coeff,
                          critic_coeff=p.critic_coeff, loss_critic_type="l2", normalize_advantage=True)
    frames_per_batch = p.steps_per_env * cfg.env.num_envs
    collector = Collector(env, policy.policy, frames_per_batch=frames_per_batch, total_frames=-1,
                          auto_register_policy_transforms=False)

    def adaptation_loss(mb):
        return cfg.adaptation_coeff * torch.nn.functional.mse_loss(policy.adaptation_net(mb["loc_history"]),
                                                                   mb["privileged"])

    updater = PPOUpdater(loss_fn, optim, policy.parameters(), p, frames_per_batch, extra_loss=adaptation_loss)
    updater.set_lr(lr)
    logger = CSVLogger(exp_name="log", log_dir=cfg.output_dir)
    try:
        from torchrl.record.loggers import TensorboardLogger

        tb = TensorboardLogger(exp_name="tb", log_dir=cfg.output_dir)
    except Exception:  # noqa: BLE001 - tensorboard not installed
        tb = None
    scales = env.base_env.task.reward_scales
    terms = [k for k, v in scales.items() if v != 0]
    manifest = {"recipe": "train_locomotion", "config": asdict(cfg), "git_commit": git_commit(), "seed": cfg.seed}
    max_iters = math.ceil(p.total_frames / frames_per_batch)
    bar = tqdm(total=max_iters, initial=iteration, desc="train_locomotion", dynamic_ncols=True)
    t_start = time.time() - wall

    def checkpoint():
        lr = updater.lr
        meta = {"iteration": iteration, "frames": frames, "wall_s": time.time() - t_start, "lr": lr, **manifest}
        state = {"policy": policy.state_dict(), "optim": optim.state_dict(), "rng": rng_state(),
                 "env_rng": _env_rng_state(env)}
        save_checkpoint(ckpt_path, "locomotion_train", {"policy": asdict(cfg.policy)}, state, meta)

    t_prev = time.time()
    for data in collector:
        if iteration >= max_iters or (time.time() - t_start) / 60 > p.max_wall_minutes:
            break
        with torch.no_grad():
            gae(data)
        stats = updater.update(data.reshape(-1))
        lr = updater.lr
        collector.update_policy_weights_()
        iteration += 1
        frames += frames_per_batch
        if iteration % 5 == 0 or iteration == 1:
            nxt = data["next"]
            ends = nxt["done"].sum().clamp(min=1)
            log = dict(stats)
            log.update({f"reward/{k}": float(nxt["reward_terms", k].mean()) / env.base_env.dt for k in terms})
            log.update({k: float(v) for k, v in tracking_errors(data).items()})
            log.update({"fall_rate": float(nxt["terminated"].sum() / ends), "episodes": float(nxt["done"].sum()),
                        "lr": lr, "std": float(data["scale"].mean()),
                        "frames": frames, "fps": frames_per_batch / max(1e-6, time.time() - t_prev),
                        "wall_min": (time.time() - t_start) / 60, "physics_blowups": float(env.base_env.blowup_count)})
            for k, v in log.items():
                logger.log_scalar(k, v, step=frames)
                if tb is not None:
                    tb.log_scalar(k, v, step=frames)
            bar.set_postfix(lin=f"{log['lin_vel_error']:.3f}", yaw=f"{log['yaw_rate_error']:.3f}",
                            fall=f"{log['fall_rate']:.2f}", kl=f"{log['kl']:.3f}", lr=f"{lr:.1e}")
        bar.update(1)
        t_prev = time.time()
        if iteration % cfg.checkpoint_every == 0:
            checkpoint()
    checkpoint()
    collector.shutdown()
    bar.close()
    final = {"iteration": iteration, "frames": frames, "wall_s": time.time() - t_start}
    with open(os.path.join(cfg.output_dir, "train_summary.json"), "w") as f:
        json.dump(final, f, indent=2)
    print(f"trained {iteration} iterations, {frames} frames in {final['wall_s'] / 60:.1f} min; checkpoint {ckpt_path}")
