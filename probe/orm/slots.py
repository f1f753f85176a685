"""Which predicted slot stands for which obstacle.

The ORM emits ``N_max`` slots per step without knowing the scene's slot order (the
movable box first, then static boxes), which the robot cannot observe. Slots are
therefore matched to obstacles by **order of first contact**: predicted slot ``k`` is
the ``k``-th obstacle whose contact window opens (ties broken by scene slot); obstacles
never touched follow in scene-slot order. The order is fixed per trajectory and never
changes once an obstacle has been touched, so it is consistent with a causal model: at
step ``t`` the first ``n(t)`` slots are exactly the obstacles touched so far.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["first_contact_order", "permute_slots", "order_obstacles_by_first_contact"]


def first_contact_order(contact: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Scene slots sorted by first contact.

    Args:
        contact: (..., T, N) bool contact-window labels.
        mask: (..., T) bool valid steps, or None (all valid).
    Returns:
        (..., N) int64 ``perm`` with ``perm[..., k]`` = scene slot of predicted slot ``k``.
    """
    if contact.dim() < 2:
        raise ValueError(f"contact must be shaped (..., T, N), got {tuple(contact.shape)}")
    c = contact.bool()
    if mask is not None:
        if mask.shape != c.shape[:-1]:
            raise ValueError(f"mask shape {tuple(mask.shape)} must equal contact shape without N {tuple(c.shape[:-1])}")
        c = c & mask.bool().unsqueeze(-1)
    T = c.shape[-2]
    # argmax returns the first maximal index: the first contact step.
    first = torch.where(c.any(-2), c.to(torch.int32).argmax(-2), torch.full_like(c[..., 0, :], T, dtype=torch.int64))
    return torch.argsort(first, dim=-1, stable=True)


def permute_slots(x: torch.Tensor, perm: torch.Tensor, slot_dim: int) -> torch.Tensor:
    """Reorders ``x`` along ``slot_dim`` by ``perm``.

    Args:
        x: (*lead, [T,] M, *feat) with M at ``slot_dim`` (non-negative).
        perm: (*lead, K) from :func:`first_contact_order` (K = M), or its first K < M entries:
            the result then holds only those K slots. Dims between ``lead`` and the slot dim
            (e.g. time) are broadcast.
    """
    n_lead = perm.dim() - 1
    K = perm.shape[-1]
    if slot_dim < n_lead or x.shape[slot_dim] < K:
        raise ValueError(f"cannot permute dim {slot_dim} of shape {tuple(x.shape)} by perm of shape {tuple(perm.shape)}")
    idx = perm.reshape(*perm.shape[:-1], *([1] * (slot_dim - n_lead)), K, *([1] * (x.dim() - slot_dim - 1)))
    return torch.gather(x, slot_dim, idx.expand(*x.shape[:slot_dim], K, *x.shape[slot_dim + 1:]))


def order_obstacles_by_first_contact(
    td: TensorDictBase,
    *,
    obstacles_key: NestedKey = "obstacles",
    contact_key: NestedKey = "contact",
    mask_key: NestedKey | None = "mask",
    index_key: NestedKey | None = "scene_slot",
) -> TensorDictBase:
    """Returns a shallow copy of trajectory ``td`` (batch ``[..., T]``) with every entry under
    ``obstacles_key`` (shaped ``[..., T, N, *]``) reordered by first contact.

    ``(obstacles_key, index_key)`` receives the scene slot of each new slot, (..., T, N) int64,
    so predictions can be mapped back to scene slots. Idempotent. ``td`` is not modified.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from probe.orm import order_obstacles_by_first_contact
        >>> contact = torch.zeros(1, 4, 3, dtype=torch.bool)
        >>> contact[0, 1:, 2] = True   # scene slot 2 touched first (t=1)
        >>> contact[0, 3:, 0] = True   # scene slot 0 touched at t=3; slot 1 never
        >>> td = TensorDict({"obstacles": {"contact": contact, "size": torch.arange(3.).expand(1, 4, 3)}}, [1, 4])
        >>> out = order_obstacles_by_first_contact(td, mask_key=None)
        >>> out["obstacles", "scene_slot"][0, 0].tolist(), out["obstacles", "size"][0, 0].tolist()
        ([2, 0, 1], [2.0, 0.0, 1.0])
    """
    if td.batch_dims < 1:
        raise ValueError("order_obstacles_by_first_contact needs a trajectory TensorDict with batch [..., T]")
    obstacles = td.get(obstacles_key, None)
    if not isinstance(obstacles, TensorDictBase):
        raise ValueError(f"trajectory TensorDict has no obstacle sub-TensorDict at {obstacles_key!r}")
    contact = obstacles.get(contact_key, None)
    if contact is None:
        raise ValueError(f"obstacle labels have no {contact_key!r} entry")
    mask = td.get(mask_key) if mask_key is not None and mask_key in td.keys(include_nested=True) else None
    perm = first_contact_order(contact, mask)  # (..., N)
    slot_dim = td.batch_dims
    reordered = obstacles.apply(lambda x: permute_slots(x, perm, slot_dim))
    # An existing index (td ordered before) was permuted by ``apply`` above, which composes
    # the two orders; otherwise the index is ``perm`` itself.
    if index_key is not None and index_key not in obstacles.keys(include_nested=True):
        reordered.set(index_key, perm.unsqueeze(-2).expand(*contact.shape).clone())
    out = td.copy()
    out.set(obstacles_key, reordered)
    return out
