"""rotated_box_iou against hand-computed overlaps, shapely, and its own finite differences."""
import math

import numpy as np
import pytest
import torch

from probe.eval.metrics import rotated_iou
from probe.orm import rotated_box_iou
from probe.orm.box_iou import box_corners_torch


def iou(a, b):
    return float(rotated_box_iou(torch.tensor(a, dtype=torch.float64), torch.tensor(b, dtype=torch.float64)))


@pytest.mark.parametrize(
    "a, b, expected",
    [
        ((0, 0, 0, 1, 1), (0, 0, 0, 1, 1), 1.0),  # identical
        ((0, 0, 0, 1, 1), (3, 0, 0, 1, 1), 0.0),  # disjoint
        ((0, 0, 0, 1, 1), (0.2, 0.1, 0, 2, 2), 0.25),  # contained: 1 / 4
        ((0, 0, 0, 1, 1), (0.5, 0, 0, 1, 1), 1 / 3),  # half shifted: 0.5 / 1.5
        ((0, 0, 0, 1, 1), (0, 0, math.pi / 2, 1, 1), 1.0),  # a square turned by 90°
        ((0, 0, 0, 2, 1), (0, 0, math.pi / 2, 2, 1), 1 / 3),  # 2×1 turned by 90°: 1 / (2 + 2 − 1)
        ((0, 0, 0, 1, 1), (0, 0, math.pi / 4, 1, 1), 1 / math.sqrt(2)),  # octagon 2(√2 − 1) over 2 − that
        ((0, 0, 0, 1, 1), (1, 0, 0, 1, 1), 0.0),  # touching edges
        ((0, 0, 0, 0, 0), (0, 0, 0, 0, 0), 0.0),  # two empty boxes
    ],
)
def test_hand_computed(a, b, expected):
    assert iou(a, b) == pytest.approx(expected, abs=1e-9)
    assert iou(b, a) == pytest.approx(expected, abs=1e-9)


def test_corners_counter_clockwise():
    c = box_corners_torch(torch.tensor([1.0, 2.0, math.pi / 2, 2.0, 1.0]))
    # w = 2 along the box's x axis, which the 90° yaw turns onto the world's y axis.
    assert torch.allclose(c, torch.tensor([[1.5, 1.0], [1.5, 3.0], [0.5, 3.0], [0.5, 1.0]]), atol=1e-6)


def test_matches_shapely_batched():
    rs = np.random.RandomState(0)
    n = 2000
    a = np.column_stack([rs.uniform(-0.5, 0.5, (n, 2)), rs.uniform(-4, 4, n), rs.uniform(0.2, 1.2, (n, 2))])
    b = np.column_stack([rs.uniform(-0.5, 0.5, (n, 2)), rs.uniform(-4, 4, n), rs.uniform(0.2, 1.2, (n, 2))])
    a[:200, 2] = b[:200, 2] = 0.0  # parallel edges, as static boxes at yaw 0 give
    got = rotated_box_iou(torch.tensor(a).view(40, 50, 5), torch.tensor(b).view(40, 50, 5))
    assert got.shape == (40, 50)
    np.testing.assert_allclose(got.flatten().numpy(), rotated_iou(a, b), atol=1e-9)


def test_gradient_by_hand_and_finite_differences():
    # Unit squares shifted by d along x: IoU = (1 − d) / (1 + d), dIoU/dd = −2 / (1 + d)² = −8/9 at d = 0.5.
    pred = torch.tensor([0.5, 0.0, 0.0, 1.0, 1.0], dtype=torch.float64, requires_grad=True)
    rotated_box_iou(pred, torch.tensor([0.0, 0.0, 0.0, 1.0, 1.0], dtype=torch.float64)).backward()
    assert pred.grad[0].item() == pytest.approx(-8 / 9, abs=1e-9)
    rs = np.random.RandomState(1)
    a = torch.tensor(np.column_stack([rs.uniform(-0.3, 0.3, (20, 2)), rs.uniform(-3, 3, 20), rs.uniform(0.3, 1, (20, 2))]), requires_grad=True)
    b = torch.tensor(np.column_stack([rs.uniform(-0.3, 0.3, (20, 2)), rs.uniform(-3, 3, 20), rs.uniform(0.3, 1, (20, 2))]))
    assert torch.autograd.gradcheck(lambda x: rotated_box_iou(x, b), (a,), eps=1e-7, atol=1e-5)


def test_bad_shape_is_refused():
    with pytest.raises(ValueError, match="trailing dim of 5"):
        rotated_box_iou(torch.zeros(3, 4), torch.zeros(3, 5))


def test_corners_equal_the_evaluation_convention():
    from probe.eval.metrics import box_corners

    boxes = np.array([[1.0, -0.5, 0.7, 0.4, 1.2], [0.0, 0.3, -2.9, 0.3, -0.1]])  # a negative size is empty
    np.testing.assert_allclose(box_corners_torch(torch.tensor(boxes)).numpy(), box_corners(boxes), atol=1e-12)
