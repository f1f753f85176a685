"""Ground-truth contact labels of the obstacles.

Per control step and obstacle slot, a box is *touched* (authors' thresholds, GUIDE §2) when the
planar contact force on it from the robot exceeds ``force_threshold`` (direct contact), or the
planar force from another box exceeds it (indirect contact: a box pushed by a box), or it moved
faster than ``speed_threshold`` during the step. The authors checked "moved > 0.01 m in a step"
at 25 Hz; PROBE states it as a speed (0.25 m/s) so that it holds at any control rate. A touch is
remembered for ``memory_s`` (the authors' 20 steps at 25 Hz = 0.8 s) to bridge the gaps between
footfalls and pushes.

From the touch flags of a whole trajectory follow the contact windows of the paper (§IV-D):
obstacle i's window runs from its first touch ``t_first_i`` to ``t_final``, the last touch of
*any* obstacle.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["LabelConfig", "TouchTracker", "contact_windows", "window_bounds"]


@dataclass(frozen=True)
class LabelConfig:
    force_threshold: float = 1.0  # N, planar
    speed_threshold: float = 0.25  # m/s
    memory_s: float = 0.8  # s
    # The authors also flagged a movable box as touched while it stood > 0.01 m from its start pose.
    # That makes every pushed box "touched" until the episode ends; off by default (see module doc).
    displaced_threshold: float | None = None  # m


class TouchTracker:
    """Batched touch flags with memory; all arrays are (B, S).

    Args:
        n_envs, n_slots: batch and obstacle-slot counts.
        dt: control step (s).
        config: thresholds.
    """

    def __init__(self, n_envs: int, n_slots: int, dt: float, config: LabelConfig = LabelConfig()):
        self.config = config
        self.dt = dt
        self.memory_steps = max(1, int(round(config.memory_s / dt)))
        self._since = np.full((n_envs, n_slots), self.memory_steps, dtype=np.int64)
        self.ever = np.zeros((n_envs, n_slots), bool)
        self.raw = np.zeros((n_envs, n_slots), bool)

    def reset(self, mask: np.ndarray) -> None:
        self._since[mask] = self.memory_steps
        self.ever[mask] = False
        self.raw[mask] = False

    def update(self, robot_box_force, box_box_force, box_xy, prev_box_xy, start_box_xy, present, static):
        """Advances one control step and returns the touched flags (B, S) bool.

        Args:
            robot_box_force: (B, S, 3) net force between the robot and each box (N, world frame).
            box_box_force: (B, S, S, 3) net force between box pairs (N); zero diagonal.
            box_xy, prev_box_xy, start_box_xy: (B, S, 2) box positions now, one step ago, at reset.
            present, static: (B, S) bool.
        """
        c = self.config
        f2 = c.force_threshold ** 2
        direct = (robot_box_force[..., :2] ** 2).sum(-1) > f2
        indirect = ((box_box_force[..., :2] ** 2).sum(-1) > f2).any(axis=-1)  # (B, S)
        moved = ((box_xy - prev_box_xy) ** 2).sum(-1) > (c.speed_threshold * self.dt) ** 2
        raw = direct | indirect | moved
        if c.displaced_threshold is not None:
            raw |= ~static & (np.linalg.norm(box_xy - start_box_xy, axis=-1) > c.displaced_threshold)
        raw &= present
        self.raw = raw
        self._since = np.where(raw, 0, np.minimum(self._since + 1, self.memory_steps))
        touched = self._since < self.memory_steps
        self.ever |= touched
        return touched


def window_bounds(touched):
    """First-touch step per obstacle and last-touch step of any obstacle.

    Args:
        touched: (..., T, N) bool (numpy or torch).

    Returns:
        t_first: (..., N) int, -1 for obstacles never touched; t_final: (...,) int, -1 if none.
    """
    is_torch = isinstance(touched, torch.Tensor)
    t = touched.cpu().numpy() if is_torch else np.asarray(touched)
    t = t.astype(bool)
    n_steps = t.shape[-2]
    any_t = t.any(axis=-2)
    t_first = np.where(any_t, t.argmax(axis=-2), -1)
    anyobs = t.any(axis=-1)  # (..., T)
    last = n_steps - 1 - anyobs[..., ::-1].argmax(axis=-1)
    t_final = np.where(anyobs.any(axis=-1), last, -1)
    if is_torch:
        return torch.as_tensor(t_first), torch.as_tensor(t_final)
    return t_first, t_final


def contact_windows(touched):
    """The paper's contact-window label: 1 on [t_first_i, t_final]; (..., T, N) bool like ``touched``."""
    is_torch = isinstance(touched, torch.Tensor)
    t_first, t_final = window_bounds(touched)
    if is_torch:
        t_first, t_final = t_first.numpy(), t_final.numpy()
    n_steps = np.asarray(touched.shape[-2])
    steps = np.arange(int(n_steps))
    shape = (1,) * (t_first.ndim - 1)
    steps = steps.reshape(shape + (-1, 1))
    win = (steps >= t_first[..., None, :]) & (t_first[..., None, :] >= 0) & (steps <= t_final[..., None, None])
    return torch.as_tensor(win) if is_torch else win
