"""Input normalisation and target scaling of the ORM, with exact inverses.

All functions are elementwise on the trailing dimension and broadcast over any leading
batch/time dimensions.
"""
from __future__ import annotations

import math

import torch
from torch import nn

from .config import CHANNEL_DIMS, ORMConfig

__all__ = [
    "InputNormalizer",
    "wrap_angle",
    "wrap_normalized_angle",
    "normalize_targets",
    "denormalize_targets",
]


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """Wraps angles (rad) to (−π, π]; same shape as ``theta``."""
    return math.pi - torch.remainder(math.pi - theta, 2.0 * math.pi)


def wrap_normalized_angle(theta_over_pi: torch.Tensor) -> torch.Tensor:
    """Wraps angles expressed in units of π (yaw/π) to (−1, 1]; same shape."""
    return 1.0 - torch.remainder(1.0 - theta_over_pi, 2.0)


def _scale_tensor(scale, ref: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(scale, dtype=ref.dtype, device=ref.device)


def normalize_targets(
    pose: torch.Tensor, size: torch.Tensor, config: ORMConfig | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Physical obstacle labels → network units.

    Args:
        pose: (..., 3) x, y (m), yaw (rad). size: (..., 2) w, l (m).
    Returns:
        ``(pose_norm, size_norm)``: (x·0.25, y, yaw/π) and (w, l)/1.7 with the default config.
    """
    config = config or ORMConfig()
    if pose.shape[-1] != 3:
        raise ValueError(f"pose must have a trailing dim of 3 (x, y, yaw), got shape {tuple(pose.shape)}")
    if size.shape[-1] != 2:
        raise ValueError(f"size must have a trailing dim of 2 (w, l), got shape {tuple(size.shape)}")
    return pose * _scale_tensor(config.target_pose_scale, pose), size * _scale_tensor(config.target_size_scale, size)


def denormalize_targets(
    pose_norm: torch.Tensor, size_norm: torch.Tensor, config: ORMConfig | None = None, *, wrap: bool = True
) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`normalize_targets`: network units → (x, y, yaw) m/rad and (w, l) m.

    With ``wrap`` the yaw is wrapped to (−π, π], which leaves in-range labels unchanged, so
    ``denormalize_targets(*normalize_targets(p, s)) == (p, s)`` for yaw in (−π, π].
    """
    config = config or ORMConfig()
    pose = pose_norm / _scale_tensor(config.target_pose_scale, pose_norm)
    if wrap:
        pose = torch.cat([pose[..., :2], wrap_angle(pose[..., 2:3])], dim=-1)
    return pose, size_norm / _scale_tensor(config.target_size_scale, size_norm)


class InputNormalizer(nn.Module):
    """Concatenates the input channels of an input set and normalises them.

    ``forward(*channels)`` takes the channels of ``config.channels`` in order, each shaped
    (..., d_c) in physical units (rad, rad/s, Nm, m/rad), and returns (..., in_features).
    ``inverse`` maps the result back to the list of physical channels.

    Examples:
        >>> import torch
        >>> from probe.orm import ORMConfig, InputNormalizer
        >>> norm = InputNormalizer(ORMConfig(input_set="E"))
        >>> tau, pose = torch.zeros(5, 12), torch.tensor([[4.0, 0.5, 3.14159265]]).expand(5, 3)
        >>> norm(tau, pose)[0, -3:]
        tensor([1.0000, 0.5000, 1.0000])
    """

    def __init__(self, config: ORMConfig) -> None:
        super().__init__()
        self.channels = config.channels
        offsets, scales = [], []
        for name in self.channels:
            dim = CHANNEL_DIMS[name]
            if name == "joint_pos":
                offsets.append(torch.tensor(config.q_default))
                scales.append(torch.full((dim,), config.joint_pos_scale))
            elif name == "joint_vel":
                offsets.append(torch.zeros(dim))
                scales.append(torch.full((dim,), config.joint_vel_scale))
            elif name == "joint_torque":
                offsets.append(torch.zeros(dim))
                scales.append(torch.full((dim,), config.joint_torque_scale))
            else:  # pose
                offsets.append(torch.zeros(dim))
                scales.append(torch.tensor(config.pose_scale))
        # Buffers (not parameters): the scales are fixed constants, saved with the weights.
        self.register_buffer("offset", torch.cat(offsets).float())
        self.register_buffer("scale", torch.cat(scales).float())
        self._dims = [CHANNEL_DIMS[c] for c in self.channels]

    def forward(self, *channels: torch.Tensor) -> torch.Tensor:
        if len(channels) != len(self.channels):
            raise ValueError(f"expected {len(self.channels)} input channels {self.channels}, got {len(channels)}")
        for name, dim, x in zip(self.channels, self._dims, channels):
            if x.shape[-1] != dim:
                raise ValueError(f"input '{name}' must have a trailing dim of {dim}, got shape {tuple(x.shape)}")
        x = torch.cat([c.to(self.scale.dtype) for c in channels], dim=-1) if len(channels) > 1 else channels[0].to(self.scale.dtype)
        return (x - self.offset) * self.scale

    def inverse(self, x: torch.Tensor) -> list[torch.Tensor]:
        """(..., in_features) normalised → list of physical channels."""
        return list(torch.split(x / self.scale + self.offset, self._dims, dim=-1))
