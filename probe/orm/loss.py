"""The ORM training objective (paper §IV-C) as a TorchRL ``LossModule``.

Per trajectory, with ``Δ_i`` the contact window of obstacle ``i`` (``("obstacles",
"contact")`` ∧ ``"mask"``) and the sum over obstacles whose window is non-empty:

    L = Σ_i 1/|Δ_i| Σ_{t∈Δ_i} [ α_static·BCE(static) + Σ_c α_pose,c·e_c² + Σ_c α_size,c·e_c² ]
        + α_contact · Σ_{i=1..N} 1/|valid| Σ_{t valid} BCE(contact)        (default, see below)

Errors ``e`` are in normalised units (x·0.25, y, yaw/π, (w, l)/1.7); the yaw error is
wrapped to (−1, 1] (i.e. (−π, π]). Terms are averaged over the trajectories of the batch.

Mapping of the authors' weights (GUIDE §2) to α's — the defaults:

* contact 1/3 → ``alpha_contact = 1/3``; movable 1 → ``alpha_static = 1`` (static and
  movable are the same binary label with the sign flipped, BCE is symmetric);
* x 5, y 10, yaw 20 → ``alpha_pose = (5, 10, 20)``, one weight per coordinate's squared
  error (the paper's single ``α3·MSE(x, y, θ)`` is ``alpha_pose = α3`` as a float, which is
  spread as α3/3 per coordinate);
* size 3 → ``alpha_size = 3.0`` = 3·MSE(w, l) = (1.5, 1.5) per coordinate;
* their "confidence 1" term has no counterpart among the paper's outputs and is not used.

Contact BCE over the whole trajectory (``contact_over_trajectory=True``, the default):
inside its own window the contact label is 1 by definition, so a window-masked BCE (the
paper's equation read literally, ``False``) is minimised by always answering "in
contact" and never teaches *when* a window opens — which is what tells the rest of the
system that a slot has become meaningful. The default therefore scores the contact logit
of every slot (touched, untouched and absent) at every valid step, averaged over the
valid steps; the other terms stay masked by the window as in the paper.

An IoU term (``alpha_iou`` > 0) adds ``α_iou · (1 − IoU)`` of the predicted
and true boxes in metres (:func:`~probe.orm.box_iou.rotated_box_iou`), window-masked like the
pose term: the metric Table I reports. Squared error alone is minimised by the mean of the
boxes a history allows, which scores a low IoU where those differ; the IoU term scores the box
as Table I does (trained with it, the model draws a box it is unsure of larger, docs/findings.md).

Slots: labels are reordered by first contact before scoring (see :mod:`probe.orm.slots`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from .box_iou import rotated_box_iou
from .config import ORMConfig
from .normalization import denormalize_targets, normalize_targets, wrap_normalized_angle
from .slots import first_contact_order, permute_slots

__all__ = ["ORMLoss"]


def _coord_weights(value: float | Sequence[float], n: int, name: str) -> torch.Tensor:
    if isinstance(value, (int, float)):
        return torch.full((n,), float(value) / n)
    w = torch.as_tensor(value, dtype=torch.float32).flatten()
    if w.numel() != n:
        raise ValueError(f"{name} must be a float or {n} per-coordinate weights, got {value!r}")
    return w


class ORMLoss(LossModule):
    """ORM loss: returns a TensorDict with ``loss_contact``, ``loss_static``, ``loss_pose``,
    ``loss_size`` (scalars, already weighted; the trainer sums every ``loss_*`` entry), with
    ``alpha_iou`` > 0 also ``loss_iou``, and
    ``n_touched`` (mean number of touched obstacles per trajectory, detached, for logging).

    Input: a trajectory TensorDict of batch ``[..., T]`` with the data-contract keys; if
    ``orm`` is given it is run first (on a shallow copy) to produce the predictions,
    otherwise the predictions must already be in the TensorDict. An ORM built with custom
    ``out_keys`` needs the matching ``set_keys(contact_logit=..., ...)``.

    Args:
        orm: the :class:`~probe.orm.ORM` (or any module writing the prediction keys), or None.
        config: normalisation constants (default: ``orm.config`` or :class:`ORMConfig`).
        alpha_contact, alpha_static: BCE weights. alpha_pose: float (× MSE over x, y, yaw)
            or 3 per-coordinate weights. alpha_size: float (× MSE over w, l) or 2 weights.
        contact_over_trajectory: score contact at every valid step (True) or only inside
            each obstacle's window (False, the equation read literally).
        reorder_slots: reorder labels by first contact (idempotent; False if the data
            pipeline already did).
        alpha_iou: weight of the rotated-IoU term ``1 − IoU`` (0: off).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from probe.orm import ORM, ORMConfig, ORMLoss
        >>> orm = ORM(ORMConfig(input_set="A", d_model=16, n_layers=1, d_ff=32, decoder_hidden=16))
        >>> B, T, N = 2, 8, 3
        >>> contact = torch.zeros(B, T, N, dtype=torch.bool); contact[:, 3:, 0] = True
        >>> td = TensorDict({"joint_pos": torch.randn(B, T, 12), "mask": torch.ones(B, T, dtype=torch.bool),
        ...     "obstacles": {"contact": contact, "static": torch.zeros(B, T, N, dtype=torch.bool),
        ...                   "pose": torch.zeros(B, T, N, 3), "size": torch.ones(B, T, N, 2)}}, [B, T])
        >>> losses = ORMLoss(orm)(td)
        >>> sorted(k for k in losses.keys() if k.startswith("loss_"))
        ['loss_contact', 'loss_pose', 'loss_size', 'loss_static']
        >>> total = sum(v for k, v in losses.items() if k.startswith("loss_")); total.backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (``set_keys``).

        Attributes:
            contact_logit, static_logit: predictions (..., T, N).
            pose_norm, size_norm: predictions in normalised units (..., T, N, 3 / 2).
            contact, static: bool labels (..., T, N). pose, size: physical labels (..., T, N, 3 / 2).
            mask: bool valid steps (..., T).
        """

        contact_logit: NestedKey = ("orm", "contact_logit")
        static_logit: NestedKey = ("orm", "static_logit")
        pose_norm: NestedKey = ("orm", "pose_norm")
        size_norm: NestedKey = ("orm", "size_norm")
        contact: NestedKey = ("obstacles", "contact")
        static: NestedKey = ("obstacles", "static")
        pose: NestedKey = ("obstacles", "pose")
        size: NestedKey = ("obstacles", "size")
        mask: NestedKey = "mask"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_contact", "loss_static", "loss_pose", "loss_size", "n_touched"]

    def __init__(
        self,
        orm: TensorDictModuleBase | None = None,
        *,
        config: ORMConfig | None = None,
        alpha_contact: float = 1.0 / 3.0,
        alpha_static: float = 1.0,
        alpha_pose: float | Sequence[float] = (5.0, 10.0, 20.0),
        alpha_size: float | Sequence[float] = 3.0,
        contact_over_trajectory: bool = True,
        reorder_slots: bool = True,
        alpha_iou: float = 0.0,
    ) -> None:
        super().__init__()
        self.orm = orm
        self.config = config or getattr(orm, "config", None) or ORMConfig()
        self.alpha_contact = float(alpha_contact)
        self.alpha_static = float(alpha_static)
        self.register_buffer("alpha_pose", _coord_weights(alpha_pose, 3, "alpha_pose"))
        self.register_buffer("alpha_size", _coord_weights(alpha_size, 2, "alpha_size"))
        self.contact_over_trajectory = bool(contact_over_trajectory)
        self.reorder_slots = bool(reorder_slots)
        if alpha_iou < 0:
            raise ValueError(f"alpha_iou must be >= 0, got {alpha_iou!r}")
        self.alpha_iou = float(alpha_iou)
        self.out_keys = self.out_keys[:4] + ["loss_iou"] * (self.alpha_iou > 0) + self.out_keys[4:]
        self._in_keys = None

    @property
    def functional(self) -> bool:
        # The ORM is held as a plain submodule: supervised training needs no target copies.
        return False

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._in_keys = None  # recomputed from the new tensor_keys

    @property
    def in_keys(self) -> list[NestedKey]:
        if self._in_keys is None:
            k = self.tensor_keys
            keys = [k.contact, k.static, k.pose, k.size, k.mask]
            if self.orm is not None:
                keys = list(self.orm.in_keys) + keys
            else:
                keys = [k.contact_logit, k.static_logit, k.pose_norm, k.size_norm] + keys
            self._in_keys = keys
        return self._in_keys

    @in_keys.setter
    def in_keys(self, value) -> None:
        self._in_keys = value

    def _get(self, td: TensorDictBase, key: NestedKey, shape: tuple[int, ...] | None, name: str) -> torch.Tensor:
        value = td.get(key, None)
        if value is None:
            raise ValueError(f"ORMLoss: input TensorDict has no {name!r} entry at key {key!r}")
        if shape is not None and tuple(value.shape) != shape:
            raise ValueError(f"ORMLoss: {name!r} at key {key!r} must have shape {shape}, got {tuple(value.shape)}")
        return value

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims < 1:
            raise ValueError("ORMLoss needs a trajectory TensorDict with batch [..., T]")
        td = tensordict.copy()  # shallow: the caller's TensorDict is left as it was
        if self.orm is not None:
            td = self.orm(td)
        k = self.tensor_keys
        contact_logit = self._get(td, k.contact_logit, None, "contact_logit")
        lead_T, N = tuple(contact_logit.shape[:-1]), contact_logit.shape[-1]
        if lead_T != tuple(td.batch_size):
            raise ValueError(f"ORMLoss: 'contact_logit' must be shaped batch + (N,) = {tuple(td.batch_size)} + (N,), got {tuple(contact_logit.shape)}")
        static_logit = self._get(td, k.static_logit, lead_T + (N,), "static_logit")
        pose_norm = self._get(td, k.pose_norm, lead_T + (N, 3), "pose_norm")
        size_norm = self._get(td, k.size_norm, lead_T + (N, 2), "size_norm")
        # The scene may have more obstacle slots M than the model (e.g. N_max = 2 on Hard scenes):
        # with slots in first-contact order the model's N slots are the first N obstacles touched,
        # and the later ones go unsupervised.
        M = self._get(td, k.contact, None, "contact").shape[-1]
        if M < N or (M > N and not self.reorder_slots):
            raise ValueError(f"ORMLoss: the labels have {M} obstacle slots and the model {N}; "
                             + ("need at least as many labelled slots" if M < N else "more labelled slots than "
                                "the model's need reorder_slots=True (the first N obstacles touched are kept)"))
        contact = self._get(td, k.contact, lead_T + (M,), "contact").bool()
        static = self._get(td, k.static, lead_T + (M,), "static")
        pose = self._get(td, k.pose, lead_T + (M, 3), "pose")
        size = self._get(td, k.size, lead_T + (M, 2), "size")
        mask = self._get(td, k.mask, lead_T, "mask").bool()

        if self.reorder_slots:
            perm = first_contact_order(contact, mask)[..., :N]
            slot_dim = len(lead_T)
            contact, static, pose, size = (permute_slots(x, perm, slot_dim) for x in (contact, static, pose, size))

        valid = mask.unsqueeze(-1)  # (..., T, 1)
        win = contact & valid  # (..., T, N)
        n_win = win.sum(-2)  # (..., N)
        inv_n = 1.0 / n_win.to(pose_norm.dtype).clamp_min(1.0)  # (..., N)

        def window_sum(per_step: torch.Tensor) -> torch.Tensor:
            # Σ_i 1/|Δ_i| Σ_{t∈Δ_i} (·); untouched obstacles have an empty window and add 0.
            return (torch.where(win, per_step, 0.0).sum(-2) * inv_n).sum(-1)

        # Zero the labels outside the window first: labels of absent/untouched obstacles may
        # be NaN, and NaN·0 in the backward of where() would poison the gradients.
        win_f = win.unsqueeze(-1)
        pose_t, size_t = normalize_targets(
            torch.where(win_f, pose, 0.0).to(pose_norm.dtype), torch.where(win_f, size, 0.0).to(size_norm.dtype), self.config
        )
        pose_sq, size_sq = self._squared_errors(pose_norm, size_norm, pose_t, size_t)
        bce_static = F.binary_cross_entropy_with_logits(static_logit, static.to(static_logit.dtype), reduction="none")
        bce_contact = F.binary_cross_entropy_with_logits(contact_logit, contact.to(contact_logit.dtype), reduction="none")

        if self.contact_over_trajectory:
            n_valid = mask.sum(-1, keepdim=True).clamp_min(1).to(bce_contact.dtype)  # (..., 1)
            contact_term = (torch.where(valid, bce_contact, 0.0).sum(-2) / n_valid).sum(-1)
        else:
            contact_term = window_sum(bce_contact)

        out = {
            "loss_contact": self.alpha_contact * contact_term.mean(),
            "loss_static": self.alpha_static * window_sum(bce_static).mean(),
            "loss_pose": window_sum(pose_sq).mean(),
            "loss_size": window_sum(size_sq).mean(),
        }
        if self.alpha_iou > 0:
            # Only the window's steps enter window_sum, so the IoU (a polygon clipping per box
            # pair, the loss's costliest term) is computed at those alone, a few % of the
            # (..., T, N) grid, and scattered back into zeros: the same loss and gradients. The
            # labels inside the window are finite.
            pred_pose, pred_size = denormalize_targets(pose_norm, size_norm, self.config, wrap=False)
            at = win.nonzero(as_tuple=True)
            iou_win = rotated_box_iou(torch.cat([pred_pose, pred_size], -1)[at],
                                      torch.cat([pose, size], -1)[at].to(pred_pose.dtype))
            iou = pred_pose.new_zeros(win.shape).index_put(at, iou_win)
            out["loss_iou"] = self.alpha_iou * window_sum(1.0 - iou).mean()
        out["n_touched"] = (n_win > 0).sum(-1).to(pose_norm.dtype).mean().detach()
        return TensorDict(out, batch_size=[])

    def _squared_errors(self, pose_norm, size_norm, pose_t, size_t) -> tuple[torch.Tensor, torch.Tensor]:
        """Weighted squared errors of normalised poses (..., 3) and sizes (..., 2) → (...), (...); yaw wrapped."""
        e_pose = pose_norm - pose_t
        e_pose = torch.cat([e_pose[..., :2], wrap_normalized_angle(e_pose[..., 2:3])], dim=-1)
        return (e_pose.square() * self.alpha_pose).sum(-1), ((size_norm - size_t).square() * self.alpha_size).sum(-1)
