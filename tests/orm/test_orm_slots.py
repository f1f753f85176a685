"""Slot correspondence: predicted slot k = k-th obstacle touched; untouched follow in scene order."""
import pytest
import torch
from tensordict import TensorDict

from probe.orm import first_contact_order, order_obstacles_by_first_contact, permute_slots


def _contact(T, N, first):
    """first[i] = first contact step of scene slot i, or None."""
    c = torch.zeros(T, N, dtype=torch.bool)
    for i, t in enumerate(first):
        if t is not None:
            c[t:, i] = True
    return c


@pytest.mark.parametrize(
    "first,expected",
    [
        ([None, 3, 1], [2, 1, 0]),  # slot 2 first, slot 1 next, slot 0 never
        ([2, None, None], [0, 1, 2]),  # untouched keep scene order
        ([4, 4, 1], [2, 0, 1]),  # tie at t=4 broken by scene slot
        ([None, None, None], [0, 1, 2]),
        ([0, 5, 2], [0, 2, 1]),
    ],
)
def test_first_contact_order(first, expected):
    assert first_contact_order(_contact(8, 3, first)).tolist() == expected


def test_padding_is_ignored():
    c = _contact(6, 3, [None, 1, 5])
    mask = torch.tensor([True] * 4 + [False] * 2)  # slot 2's contact only in padding
    assert first_contact_order(c, mask).tolist() == [1, 0, 2]
    with pytest.raises(ValueError, match="mask shape"):
        first_contact_order(c, mask[:3])


def test_permute_slots_shapes():
    perm = torch.tensor([[2, 0, 1], [0, 1, 2]])  # (B, N)
    x = torch.arange(2 * 4 * 3 * 2).reshape(2, 4, 3, 2)  # (B, T, N, 2)
    y = permute_slots(x, perm, slot_dim=2)
    assert torch.equal(y[0], x[0][:, [2, 0, 1]])
    assert torch.equal(y[1], x[1])
    with pytest.raises(ValueError):
        permute_slots(x, perm, slot_dim=3)


def test_permute_slots_keeps_the_first_k_of_a_truncated_perm():
    perm = torch.tensor([[2, 0], [1, 2]])  # (B, K=2) of N=3 slots
    x = torch.arange(2 * 4 * 3).reshape(2, 4, 3)  # (B, T, N)
    y = permute_slots(x, perm, slot_dim=2)
    assert y.shape == (2, 4, 2)
    assert torch.equal(y[0], x[0][:, [2, 0]]) and torch.equal(y[1], x[1][:, [1, 2]])
    with pytest.raises(ValueError):
        permute_slots(x[..., :1], perm, slot_dim=2)  # fewer slots than the perm names


def test_order_tensordict(trajectories):
    td = trajectories(B=2, T=12, N=3)
    c = torch.stack([_contact(12, 3, [6, None, 2]), _contact(12, 3, [None, 1, None])])
    td["obstacles", "contact"] = c
    before = td.clone()
    out = order_obstacles_by_first_contact(td)
    assert torch.equal(out["obstacles", "scene_slot"][:, 0], torch.tensor([[2, 0, 1], [1, 0, 2]]))
    assert (out["obstacles", "scene_slot"] == out["obstacles", "scene_slot"][:, :1]).all()  # fixed over time
    for key in ("contact", "static", "pose", "size", "present", "touched"):
        assert torch.equal(out["obstacles", key][0], before["obstacles", key][0][:, [2, 0, 1]]), key
        assert torch.equal(out["obstacles", key][1], before["obstacles", key][1][:, [1, 0, 2]]), key
    assert (td == before).all()  # input untouched
    # Predicted slot k is active exactly when k obstacles or more have been touched.
    n_touched = out["obstacles", "contact"].sum(-1)
    assert torch.equal(out["obstacles", "contact"][0, :, 0], n_touched[0] >= 1)
    # Idempotent, and the index composes.
    again = order_obstacles_by_first_contact(out)
    assert (again == out).all()


def test_order_needs_obstacles():
    with pytest.raises(ValueError, match="obstacle"):
        order_obstacles_by_first_contact(TensorDict({"mask": torch.ones(3, dtype=torch.bool)}, [3]))
