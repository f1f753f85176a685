"""Causal smoothing of the ORM's box estimates over time.

The ORM answers afresh at every step, its box wobbles from step to step, and Table I scores it at
a single step (the end of the contact window). An exponential filter over the steps of each slot
trades that wobble for a lag. Per slot ``k`` and
stream, with ``a = 1 − 2^(−1/h)`` for a half-life of ``h`` steps::

    b̄_t = b̄_{t−1} + a · (b_t − b̄_{t−1})        (yaw: the wrapped difference, result wrapped)

restarting at ``b̄_t = b_t`` on the step where slot k's contact logit first turns positive: that
is when the slot starts to stand for an obstacle (slot k is the k-th obstacle touched), and what
it held before is the prior, not that obstacle. Only the box (x, y, yaw, w, l) is filtered; the
contact and static logits pass through.

Measured (docs/findings.md): on the seed-5 validation split, the stage-7 ORM mirror-
averaged, IoU at t_final 0.4343 with no filter; half-lives of 4, 8, 12.5, 25 and 50 steps gave
0.4438, 0.4502, 0.4537, 0.4440 and 0.4164. Longer filters lag behind boxes that are being
pushed. A causal moving mean or median over the last 37 steps did no better (0.4543, 0.4544).

:func:`smooth_boxes` filters a whole recorded sequence (validation, offline rescoring);
:class:`BoxSmoother` is the same filter one step at a time, and :class:`SmoothedStream` puts it
behind any stream with :class:`~probe.orm.StreamingORM`'s interface. They compute the same.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .config import ORMConfig
from .normalization import normalize_targets
from .streaming import StepwiseModule

__all__ = ["BoxSmoother", "SmoothedStream", "smooth_boxes", "smoothing_factor"]


def smoothing_factor(half_life: float) -> float:
    """The filter's gain ``a = 1 − 2^(−1/h)`` for a half-life of ``h`` steps; ``h = 0``: 1 (no smoothing)."""
    if not (isinstance(half_life, (int, float)) and math.isfinite(half_life) and half_life >= 0):
        raise ValueError(f"half_life must be a finite number of steps >= 0, got {half_life!r}")
    return 1.0 if half_life == 0 else 1.0 - 0.5 ** (1.0 / half_life)


def _wrap(theta: np.ndarray) -> np.ndarray:
    """:func:`~probe.orm.normalization.wrap_angle` on a numpy array, to the same bits."""
    pi = theta.dtype.type(math.pi)
    return pi - np.remainder(pi - theta, theta.dtype.type(2.0 * math.pi))


def _run_filter(state: np.ndarray, seen: np.ndarray, fresh: np.ndarray, boxes: np.ndarray, logit: np.ndarray,
                gain: float) -> np.ndarray:
    """The filter over ``T`` steps of ``B`` streams; the one implementation of the update and the restarts.

    Args:
        state: (B, N, 5), the filtered box before the first step (updated in place), of ``boxes``' dtype.
        seen: (B, N) bool, whether the slot's contact logit was > 0 before (updated in place).
        fresh: (B,) bool, whether the first step is an episode's first (restart every slot).
        boxes: (B, T, N, 5) float; logit: (B, T, N).
    Returns:
        (B, T, N, 5), the filtered boxes.

    The restarts are known before the loop (a slot restarts where its logit first turns positive),
    so the loop over T holds only the update, in numpy: on arrays of a few dozen numbers each
    torch op's dispatch costs more than its arithmetic (about 9x slower for a 1000-step episode).
    """
    if boxes.shape[1] == 0:
        return boxes.copy()
    on = logit > 0
    seen_before = np.empty_like(on)  # on at some earlier step, of this stretch or before it
    seen_before[:, 0] = seen
    seen_before[:, 1:] = np.logical_or.accumulate(on, axis=1)[:, :-1] | seen[:, None]
    restart = on & ~seen_before
    restart[:, 0] |= fresh[:, None]
    gain = boxes.dtype.type(gain)
    out = np.empty_like(boxes)
    s = state
    for t in range(boxes.shape[1]):
        delta = boxes[:, t] - s
        delta[..., 2] = _wrap(delta[..., 2])
        s = s + gain * delta
        s[..., 2] = _wrap(s[..., 2])
        s = np.where(restart[:, t, :, None], boxes[:, t], s)
        out[:, t] = s
    state[...] = s
    seen |= on.any(axis=1)
    return out


def smooth_boxes(boxes: torch.Tensor, contact_logit: torch.Tensor, half_life: float) -> torch.Tensor:
    """The filtered boxes of whole sequences.

    Args:
        boxes: (..., T, N, 5) x, y (m), yaw (rad), w, l (m) of each slot at each step.
        contact_logit: (..., T, N) the ORM's contact logits (a slot restarts where it first turns > 0).
        half_life: in steps (25 Hz for the ORM); 0 returns ``boxes`` unchanged.
    Returns:
        (..., T, N, 5), same dtype and device; step 0 is the ORM's own answer.
    """
    if boxes.shape[-1] != 5 or boxes.shape[:-1] != contact_logit.shape or boxes.dim() < 3:
        raise ValueError(f"boxes must be (..., T, N, 5) and contact_logit (..., T, N), got {tuple(boxes.shape)} "
                         f"and {tuple(contact_logit.shape)}")
    if smoothing_factor(half_life) == 1.0:
        return boxes
    T, N = boxes.shape[-3:-1]
    flat = boxes.reshape(-1, T, N, 5)
    smoother = BoxSmoother(flat.shape[0], N, half_life)
    return smoother.run(flat, contact_logit.reshape(-1, T, N)).reshape(boxes.shape)


class BoxSmoother:
    """:func:`smooth_boxes` one step (or one stretch of steps) at a time, for ``batch_size`` streams
    of ``n_slots`` slots.

    ``step(boxes (B, N, 5), contact_logit (B, N)) → (B, N, 5)``; ``run(boxes (B, T, N, 5),
    contact_logit (B, T, N)) → (B, T, N, 5)`` continues over T steps; ``reset(mask)`` starts new
    episodes in all streams (None) or where ``mask`` (B,) is True: their next step is the ORM's own.
    The state is kept on the CPU in the inputs' dtype; outputs follow the inputs' device.
    """

    def __init__(self, batch_size: int, n_slots: int, half_life: float) -> None:
        self.gain = smoothing_factor(half_life)
        self.batch_size, self.n_slots = int(batch_size), int(n_slots)
        self.state = np.zeros((self.batch_size, self.n_slots, 5), np.float32)
        self.seen = np.zeros((self.batch_size, self.n_slots), bool)  # contact logit was > 0
        self.fresh = np.ones(self.batch_size, bool)  # next step is an episode's first

    def reset(self, mask: torch.Tensor | None = None) -> None:
        if mask is None:
            self.fresh[:] = True
            self.seen[:] = False
            return
        mask = np.asarray(torch.as_tensor(mask).reshape(-1).bool().cpu())
        if mask.shape[0] != self.batch_size:
            raise ValueError(f"reset mask must have {self.batch_size} entries (one per stream), got shape {tuple(mask.shape)}")
        self.fresh |= mask
        self.seen &= ~mask[:, None]

    def run(self, boxes: torch.Tensor, contact_logit: torch.Tensor) -> torch.Tensor:
        B, N = self.batch_size, self.n_slots
        if boxes.dim() != 4 or boxes.shape[0] != B or boxes.shape[2:] != (N, 5) or contact_logit.shape != boxes.shape[:-1]:
            raise ValueError(f"boxes must be ({B}, T, {N}, 5) and contact_logit ({B}, T, {N}), got "
                             f"{tuple(boxes.shape)} and {tuple(contact_logit.shape)}")
        x = boxes.detach().cpu().numpy()
        if self.state.dtype != x.dtype:  # follow the stream's dtype
            self.state = self.state.astype(x.dtype)
        out = _run_filter(self.state, self.seen, self.fresh, x, contact_logit.detach().cpu().numpy(), self.gain)
        if boxes.shape[1]:
            self.fresh[:] = False
        return torch.from_numpy(out).to(boxes.device)

    def step(self, boxes: torch.Tensor, contact_logit: torch.Tensor) -> torch.Tensor:
        if boxes.shape != (self.batch_size, self.n_slots, 5) or contact_logit.shape != boxes.shape[:-1]:
            raise ValueError(f"boxes must be ({self.batch_size}, {self.n_slots}, 5) and contact_logit "
                             f"({self.batch_size}, {self.n_slots}), got {tuple(boxes.shape)} and {tuple(contact_logit.shape)}")
        return self.run(boxes[:, None], contact_logit[:, None])[:, 0]


class SmoothedStream(StepwiseModule):
    """A stream (:class:`~probe.orm.StreamingORM`, :class:`~probe.orm.MirrorAveragedStream`) whose
    box estimate goes through :class:`BoxSmoother`.

    Same interface as the inner stream; ``step`` returns its outputs with pose, size and their
    normalised forms replaced by the filtered box.

    Args:
        stream: the inner stream; its ``reset_key`` should be None (this one resets it).
        half_life: in steps of the stream (25 Hz for the ORM).
        reset_key: as for ``StreamingORM``.
    """

    def __init__(self, stream: StepwiseModule, half_life: float, *, reset_key="is_init") -> None:
        super().__init__()
        self.stream = stream
        self.config: ORMConfig = stream.config
        self.batch_size = stream.batch_size
        self.in_keys, self.out_keys, self.reset_key = stream.in_keys, stream.out_keys, reset_key
        self.smoother = BoxSmoother(self.batch_size, self.config.n_slots, half_life)

    @property
    def precision(self) -> str:
        return self.stream.precision

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self.stream.reset(mask)
        self.smoother.reset(mask)

    def step(self, *channels: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.stream.step(*channels)
        contact, static, pose, size = out[:4]
        box = self.smoother.step(torch.cat([pose, size], -1), contact)
        pose, size = box[..., :3], box[..., 3:]
        pose_n, size_n = normalize_targets(pose, size, self.config)
        return (contact, static, pose, size, pose_n, size_n, *out[6:])

    def prefill(self, *channels: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Whole histories (B, T, d_c) at once, right after a full reset: the inner stream's
        prefill, its boxes filtered step by step; outputs (B, T, ...)."""
        out = self.stream.prefill(*channels)
        contact, static, pose, size = out[:4]
        box = torch.cat([pose, size], -1)
        box = self.smoother.run(box, contact)
        pose, size = box[..., :3], box[..., 3:]
        pose_n, size_n = normalize_targets(pose, size, self.config)
        return (contact, static, pose, size, pose_n, size_n, *out[6:])
