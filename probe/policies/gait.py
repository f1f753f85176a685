"""A scripted trot: the gait prior of π_loc and a non-learned controller on its own.

Each leg follows a periodic joint trajectory around the home pose, driven by the env's trot
clock (``clock`` = sin, cos of 2π(φ + offset_leg), diagonal pairs half a cycle apart):

    thigh = -A_leg cos(2πφ)          (stance sweeps the foot backwards, swing brings it forward)
    knee  = -lift · max(0, -sin 2πφ)  (the foot is lifted during swing only)
    hip   =  lat · cos(2πφ)           (abduction sway for sideways commands)

with A_leg = stride_x · vx ∓ stride_yaw · yaw_rate (right legs −, left legs +) and
lat = stride_y · vy. Offsets are in joint radians and returned divided by the env's action scale,
so that ``action = gait`` plays the trot through the env unchanged. An open-loop trot of this
shape walks the Go1 (GUIDE §4); it is not robust to contact, which is what π_loc learns on top.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn

__all__ = ["TrotParams", "TrotGait", "trot_offsets"]


@dataclass(frozen=True)
class TrotParams:
    stride_x: float = 0.6  # rad of thigh swing per m/s of forward command
    stride_y: float = 0.5  # rad of abduction sway per m/s of sideways command
    stride_yaw: float = 0.35  # rad of differential thigh swing per rad/s of yaw command
    lift: float = 0.6  # rad of knee flexion at mid-swing
    base_stride: float = 0.05  # rad of thigh swing when the command is zero (stepping in place)
    action_scale: float = 0.25  # the env's rad per unit action
    hip_scale: float = 0.5  # the env's extra factor on hip abduction


# Legs FR, FL, RR, RL: +1 for right legs, -1 for left legs.
_SIDE = np.array([1.0, -1.0, 1.0, -1.0], dtype=np.float32)


def trot_offsets(clock: torch.Tensor, command: torch.Tensor, p: TrotParams = TrotParams()) -> torch.Tensor:
    """Joint offsets in action units.

    Args:
        clock: (..., 8) sin and cos of each leg's phase angle.
        command: (..., 3) vx, vy (m/s), yaw rate (rad/s).

    Returns:
        (..., 12) action (joint offset / action scale), legs FR, FL, RR, RL × (hip, thigh, calf).

    No gradient flows through it (it has no parameters and reads no learnt tensor). On the CPU the
    same elementwise float ops run in numpy: torch dispatches each of its ~20 ops on a few numbers
    for ~4 µs, which made the offsets a third of π_loc's step at B = 1; the results are the same bits.
    """
    if clock.device.type == "cpu":
        c = clock.detach().numpy()
        return torch.from_numpy(_offsets(c, command.detach().numpy(), p, _SIDE.astype(c.dtype, copy=False), np))
    return _offsets(clock, command, p, torch.from_numpy(_SIDE).to(clock), torch)


def _offsets(clock, command, p: TrotParams, side, xp):
    """:func:`trot_offsets` on numpy arrays (``xp = numpy``) or tensors (``xp = torch``)."""
    sin, cos = clock[..., :4], clock[..., 4:]
    vx, vy, wz = command[..., 0:1], command[..., 1:2], command[..., 2:3]
    amp = p.stride_x * vx - p.stride_yaw * wz * side + p.base_stride
    thigh = -amp * cos
    # max(-sin, 0) as torch.clamp computes it, signed zeros included (numpy's maximum returns +0 for -0).
    knee = -p.lift * (xp.clip(-sin, 0.0, None) if xp is torch else xp.where(sin > 0, 0.0, -sin))
    hip = p.stride_y * vy * cos
    q = xp.stack([hip / p.hip_scale, thigh, knee], -1)  # (..., 4, 3)
    return q.reshape(*q.shape[:-2], 12) / p.action_scale


class _Trot(nn.Module):
    def __init__(self, params: TrotParams):
        super().__init__()
        self.params = params

    def forward(self, clock, command):
        return trot_offsets(clock, command, self.params)


class TrotGait(TensorDictModule):
    """TensorDictModule ``(clock, command) -> out_key`` of :func:`trot_offsets`.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"clock": torch.zeros(2, 8), "command": torch.zeros(2, 3)}, [2])
    >>> TrotGait()(td)["gait_action"].shape
    torch.Size([2, 12])
    """

    def __init__(self, params: TrotParams = TrotParams(), out_key="gait_action"):
        super().__init__(_Trot(params), in_keys=["clock", "command"], out_keys=[out_key])
