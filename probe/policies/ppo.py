"""The PPO update shared by π_loc and π_nav: minibatch epochs over one collected batch.

TorchRL supplies the pieces (``GAE``, ``ClipPPOLoss``, a ``ReplayBuffer`` sampling without
replacement); this module is the loop around them, with rsl_rl's KL-adaptive learning rate.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.objectives import ClipPPOLoss

from probe.config import constrained

__all__ = ["PPOConfig", "PPOUpdater"]


@dataclass
class PPOConfig:
    steps_per_env: int = constrained(32, ge=1)  # rollout length per iteration; frames per batch = steps × num_envs
    total_frames: int = constrained(12_000_000, ge=1)
    max_wall_minutes: float = constrained(85.0, ge=0)  # stop (and checkpoint) after this much training time
    epochs: int = constrained(5, ge=1)
    minibatches: int = constrained(4, ge=1)
    lr: float = constrained(1e-3, gt=0)
    desired_kl: float = 0.01  # adaptive learning rate (rsl_rl); 0 keeps lr fixed
    clip_epsilon: float = constrained(0.2, gt=0)
    gamma: float = constrained(0.99, ge=0, le=1)
    lmbda: float = constrained(0.95, ge=0, le=1)
    entropy_coeff: float = 0.005
    critic_coeff: float = 1.0
    max_grad_norm: float = 1.0
    update_threads: int = constrained(2, ge=1)


class PPOUpdater:
    """Runs ``epochs × minibatches`` clipped-PPO steps on a batch that already holds advantages.

    Args:
        loss_fn: a ``ClipPPOLoss``.
        optim: optimiser over ``params``.
        params: parameters whose gradient norm is clipped.
        cfg: PPO settings.
        frames_per_batch: batch size, for the replay buffer.
        extra_loss: optional ``minibatch -> (loss, name)`` added to the PPO loss (the student's regression).
        device: where the networks are: the batch is stored and its minibatches drawn there.
    """

    def __init__(self, loss_fn: ClipPPOLoss, optim: torch.optim.Optimizer, params, cfg: PPOConfig,
                 frames_per_batch: int, extra_loss: Callable[[TensorDictBase], torch.Tensor] | None = None,
                 device: torch.device | str = "cpu"):
        self.loss_fn, self.optim, self.params, self.cfg = loss_fn, optim, list(params), cfg
        self.extra_loss = extra_loss
        self.lr = cfg.lr
        self.device = torch.device(device)
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch, device=self.device),
                                   sampler=SamplerWithoutReplacement(),
                                   batch_size=max(1, frames_per_batch // cfg.minibatches))

    def set_lr(self, lr: float) -> None:
        self.lr = lr
        for g in self.optim.param_groups:
            g["lr"] = lr

    def _kl(self, mb: TensorDictBase, out) -> torch.Tensor:
        """KL(old || new) of the Gaussian policy, analytic from the stored ``loc``/``scale``.

        The sample estimate ClipPPOLoss reports (``kl_approx``) is too noisy on a minibatch to steer
        the learning rate: it keeps the rate at its floor whatever the step size.
        """
        if "loc" not in mb.keys() or "scale" not in mb.keys():
            return out["kl_approx"].detach()
        with torch.no_grad():
            new = self.loss_fn.actor_network.get_dist(mb.exclude("loc", "scale"))
            while not hasattr(new, "scale") and hasattr(new, "base_dist"):
                new = new.base_dist  # Independent / TanhNormal wrap the Gaussian; KL is invariant to tanh
            old_loc, old_scale = mb["loc"], mb["scale"]
            kl = (torch.log(new.scale / old_scale) + (old_scale ** 2 + (old_loc - new.loc) ** 2) / (2 * new.scale ** 2)
                  - 0.5).sum(-1)
        return kl.mean()

    def update(self, batch: TensorDictBase) -> dict:
        """``batch``: (N,) frames with ``advantage`` and ``value_target``. Returns mean losses and KL."""
        c = self.cfg
        self.buffer.empty()
        self.buffer.extend(batch)
        keys = ("loss_objective", "loss_critic", "loss_entropy")
        stats = {k: torch.zeros((), device=self.device) for k in (*keys, "loss_extra", "kl")}
        n = 0
        threads = torch.get_num_threads()
        torch.set_num_threads(c.update_threads)  # the physics threads are idle during the update
        try:
            for _ in range(c.epochs):
                for _ in range(c.minibatches):
                    mb = self.buffer.sample()
                    out = self.loss_fn(mb)
                    loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                    if self.extra_loss is not None:
                        extra = self.extra_loss(mb)
                        loss = loss + extra
                        stats["loss_extra"] += extra.detach()
                    self.optim.zero_grad(set_to_none=True)
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(self.params, c.max_grad_norm)
                    kl = self._kl(mb, out)
                    if c.desired_kl > 0:
                        # rsl_rl's schedule; one scalar read per minibatch, not per env step.
                        k = float(kl)
                        if k > 2 * c.desired_kl:
                            self.set_lr(max(1e-5, self.lr / 1.5))
                        elif k < c.desired_kl / 2:
                            self.set_lr(min(1e-2, self.lr * 1.5))
                    self.optim.step()
                    for key in keys:
                        stats[key] += out[key].detach()
                    stats["kl"] += kl
                    n += 1
        finally:
            torch.set_num_threads(threads)
        return {k: float(v) / max(n, 1) for k, v in stats.items()}
