"""Shared fixtures of the ORM tests: tiny configs and synthetic trajectories (fixed seeds)."""
import math

import pytest
import torch
from tensordict import TensorDict

from probe.orm import ORMConfig


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny models run fastest on one intra-op thread; with the CPU shared, a second OpenMP
    thread that waits for a busy core can make a step 20× slower. Restored afterwards."""
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


@pytest.fixture
def tiny_config():
    """A 2-block, 32-d ORM with a 16-step context: fast, yet deep enough to test the cache."""

    def make(**overrides):
        base = dict(d_model=32, n_layers=2, n_heads=2, d_ff=64, decoder_hidden=32, context=16)
        return ORMConfig(**{**base, **overrides})

    return make


def _trajectories(B=2, T=24, N=3, seed=0, valid=None):
    """Trajectory TensorDict following the data contract, batch [B, T].

    Obstacle 0 (movable) is touched from step T//4, obstacle 2 (static) from T//2 in stream 0
    only; obstacle 1 is never touched. Poses move a little while touched.
    """
    g = torch.Generator().manual_seed(seed)
    q_default = torch.tensor((0.0, 0.9, -1.8) * 4)
    contact = torch.zeros(B, T, N, dtype=torch.bool)
    contact[:, T // 4:, 0] = True
    contact[0, T // 2:, 2] = True
    present = torch.ones(B, T, N, dtype=torch.bool)
    static = torch.zeros(B, T, N, dtype=torch.bool)
    static[..., 1:] = True
    pose = torch.zeros(B, T, N, 3)
    pose[..., 0] = torch.tensor([1.0, 2.0, 1.6])
    pose[..., 1] = torch.tensor([0.0, 0.4, -0.3])
    pose[..., 0, 0] += torch.linspace(0, 0.3, T)  # the movable box is pushed along x
    pose[..., 0, 2] = torch.linspace(0, 0.2, T)
    size = torch.tensor([[0.4, 1.2], [0.4, 0.8], [0.4, 1.6]]).expand(B, T, N, 2).clone()
    mask = torch.ones(B, T, dtype=torch.bool)
    if valid is not None:
        for b, n in enumerate(valid):
            mask[b, n:] = False
    return TensorDict(
        {
            "joint_pos": q_default + 0.2 * torch.randn(B, T, 12, generator=g),
            "joint_vel": 5.0 * torch.randn(B, T, 12, generator=g),
            "joint_torque": 8.0 * torch.randn(B, T, 12, generator=g),
            "pose": torch.cat([torch.rand(B, T, 2, generator=g), math.pi * (2 * torch.rand(B, T, 1, generator=g) - 1)], -1),
            "mask": mask,
            "obstacles": {
                "present": present,
                "contact": contact,
                "touched": contact.clone(),
                "static": static,
                "pose": pose,
                "size": size,
            },
        },
        batch_size=[B, T],
    )


@pytest.fixture
def trajectories():
    return _trajectories
