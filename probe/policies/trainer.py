"""The PPO training loop shared by the π_loc and π_nav recipes.

One loop: a TorchRL ``Collector`` fills a batch, ``GAE`` writes advantages, :class:`PPOUpdater`
runs the epochs; every ``checkpoint_every`` iterations the networks, optimiser, learning rate,
counters and every RNG are written atomically to ``output_dir/checkpoint.pt``; a resumed run
continues from there (its episodes restart from fresh resets). Scalars go to a CSV logger
(TensorBoard as well when installed); a tqdm bar shows progress.

On ``device`` cuda the networks, PPO's loss, the optimiser state and the collected batch live on
the GPU while the env steps on the CPU: the collector moves each step's data between the two
(its ``env_device``, ``policy_device`` and ``storing_device``). Checkpoints hold CPU tensors.
"""
from __future__ import annotations

import math
import os
import time
from typing import Callable

import torch
from torch import nn
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.record.loggers import CSVLogger
from tqdm import tqdm

from probe.checkpoint import atomic_write_json, git_commit, load_checkpoint, save_checkpoint
from probe.devices import cuda_rng_state, set_cuda_rng_state, to_cpu
from probe.policies.ppo import PPOConfig, PPOUpdater
from probe.seeding import rng_state, set_rng_state

__all__ = ["train_ppo"]


def _env_rng_state(probe_env) -> dict:
    return probe_env.get_rng_state()


def _set_env_rng_state(probe_env, state: dict) -> None:
    probe_env.set_rng_state(state)


def train_ppo(*, env, probe_env, collect_policy, actor, critic, networks: nn.Module, cfg: PPOConfig, num_envs: int,
              output_dir: str, kind: str, arch_config: dict, manifest: dict, resume: bool, checkpoint_every: int,
              extra_loss: Callable | None = None, batch_log: Callable | None = None, desc: str = "train",
              device: torch.device | str = "cpu", before_batch: Callable[[int], None] | None = None) -> dict:
    """Trains ``actor``/``critic`` with PPO on ``env``; returns the final counters.

    Args:
        env: the TorchRL env the collector steps (transforms included).
        probe_env: the :class:`~probe.envs.ProbeEnv` underneath (its RNGs are checkpointed).
        collect_policy: what runs in the env (may include modules before ``actor``).
        networks: the module holding every trained parameter (saved as ``state["policy"]``).
        arch_config: architecture checked on resume (``{"policy": ...}``).
        extra_loss: ``minibatch -> loss`` added to PPO's (π_loc's student regression).
        batch_log: ``batch -> {name: float}`` logged every 5 iterations.
        device: where ``networks`` (moved there), the loss, the optimiser and the collected batches
            live (:func:`probe.devices.resolve_device`); the env stays where it is.
        before_batch: ``frames -> None``, called with the frames trained so far before each batch is
            collected (after a resume, with the checkpoint's): a curriculum on the env.
    """
    device = torch.device(device)
    os.makedirs(output_dir, exist_ok=True)
    ckpt_path = os.path.join(output_dir, "checkpoint.pt")
    networks.to(device)
    optim = torch.optim.Adam(networks.parameters(), lr=cfg.lr)
    iteration, frames, wall, lr = 0, 0, 0.0, cfg.lr
    if resume and os.path.exists(ckpt_path):
        ck = load_checkpoint(ckpt_path, f"{kind}_train", arch_config)
        networks.load_state_dict(ck["state"]["policy"])
        optim.load_state_dict(ck["state"]["optim"])  # moves the saved state to the parameters' device
        iteration, frames, wall, lr = (ck["meta"][k] for k in ("iteration", "frames", "wall_s", "lr"))
        set_rng_state(ck["state"]["rng"])
        set_cuda_rng_state(device, ck["state"])
        _set_env_rng_state(probe_env, ck["state"]["env_rng"])
        print(f"resumed from {ckpt_path} at iteration {iteration} ({frames} frames)")
    elif resume:
        print(f"resume=true but {ckpt_path} does not exist: starting from scratch")
    if before_batch is not None:  # before the collector resets the env for its first batch
        before_batch(frames)
    gae = GAE(gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=critic, average_gae=False)
    loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coeff,
                          critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True)
    frames_per_batch = cfg.steps_per_env * num_envs
    # On the CPU the collector keeps its defaults (everything where the env is); on a GPU it moves each
    # step's data to the policy and the collected batch to the GPU, and the actions back to the env.
    devices = {} if device.type == "cpu" else {"env_device": env.device or "cpu", "policy_device": device,
                                               "storing_device": device}
    collector = Collector(env, collect_policy, frames_per_batch=frames_per_batch, total_frames=-1,
                          auto_register_policy_transforms=False, **devices)
    updater = PPOUpdater(loss_fn, optim, networks.parameters(), cfg, frames_per_batch, extra_loss=extra_loss,
                         device=device)
    updater.set_lr(lr)
    loggers = [CSVLogger(exp_name="log", log_dir=output_dir)]
    try:
        from torchrl.record.loggers import TensorboardLogger

        loggers.append(TensorboardLogger(exp_name="tb", log_dir=output_dir))
    except Exception:  # noqa: BLE001 - tensorboard is optional
        pass
    manifest = {**manifest, "git_commit": git_commit()}
    max_iters = math.ceil(cfg.total_frames / frames_per_batch)
    bar = tqdm(total=max_iters, initial=iteration, desc=desc, dynamic_ncols=True)
    t_start = time.time() - wall

    def checkpoint():
        meta = {"iteration": iteration, "frames": frames, "wall_s": time.time() - t_start, "lr": updater.lr, **manifest}
        state = {"policy": to_cpu(networks.state_dict()), "optim": to_cpu(optim.state_dict()), "rng": rng_state(),
                 **cuda_rng_state(device), "env_rng": _env_rng_state(probe_env)}
        save_checkpoint(ckpt_path, f"{kind}_train", arch_config, state, meta)

    t_prev = time.time()
    for data in collector:
        if iteration >= max_iters or (time.time() - t_start) / 60 > cfg.max_wall_minutes:
            break
        with torch.no_grad():
            gae(data)
        stats = updater.update(data.reshape(-1))
        collector.update_policy_weights_()
        iteration += 1
        frames += frames_per_batch
        if iteration % 5 == 0 or iteration == 1:
            nxt = data["next"]
            log = dict(stats)
            ends = nxt["done"].sum()
            log.update({"episodes": float(ends), "terminated_share": float(nxt["terminated"].sum() / ends.clamp(min=1)),
                        "reward": float(nxt["reward"].mean()), "lr": updater.lr, "frames": frames,
                        "fps": frames_per_batch / max(1e-6, time.time() - t_prev),
                        "wall_min": (time.time() - t_start) / 60, "physics_blowups": float(probe_env.blowup_count)})
            if "reward_terms" in nxt.keys():
                for k in nxt["reward_terms"].keys():
                    log[f"reward/{k}"] = float(nxt["reward_terms", k].mean())
            extra = batch_log(data) if batch_log is not None else {}
            log.update(extra)
            for lg in loggers:
                for k, v in log.items():
                    lg.log_scalar(k, v, step=frames)
            bar.set_postfix({k: f"{v:.3g}" for k, v in list(extra.items())[:3]},
                            kl=f"{log['kl']:.3f}", lr=f"{updater.lr:.1e}")
        bar.update(1)
        t_prev = time.time()
        if iteration % checkpoint_every == 0:
            checkpoint()
        if before_batch is not None:
            before_batch(frames)
    checkpoint()
    collector.shutdown()
    bar.close()
    final = {"iteration": iteration, "frames": frames, "wall_s": time.time() - t_start}
    atomic_write_json(os.path.join(output_dir, "train_summary.json"), final)
    print(f"trained {iteration} iterations, {frames} frames in {final['wall_s'] / 60:.1f} min; checkpoint {ckpt_path}")
    return final
