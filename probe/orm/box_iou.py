"""Differentiable rotated IoU of planar boxes, for training on the metric Table I reports.

Boxes are ``(..., 5)`` = (x, y, yaw, w, l) in metres and radians, the convention of
:func:`probe.eval.metrics.box_corners` (``w`` along the box's own x axis). The evaluation scores
with shapely (:func:`probe.eval.metrics.rotated_iou`); this is the same quantity in torch, so
that a loss can follow its gradient.

The intersection of two convex quadrilaterals is the convex polygon whose vertices are the
corners of each box that lie inside the other, plus the crossings of their edges: at most
4 + 4 + 16 = 24 candidate points. The valid candidates are ordered by angle about their mean
and the polygon's area is the shoelace sum over them. The ordering is piecewise constant, so
the area's gradient is that of the shoelace sum with respect to the points, which is exact
wherever the set of vertices does not change.
"""
from __future__ import annotations

import torch

__all__ = ["box_corners_torch", "rotated_box_iou"]

# Unit corners (±1/2) in counter-clockwise order, as probe.eval.metrics lays them out: (−,−), (+,−), (+,+), (−,+).
_UNIT = ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))


def box_corners_torch(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 5) boxes → (..., 4, 2) corners (m), counter-clockwise; sizes below 0 count as 0."""
    unit = boxes.new_tensor(_UNIT)  # (4, 2)
    size = boxes[..., 3:5].clamp_min(0.0)
    local = unit * size.unsqueeze(-2)  # (..., 4, 2)
    c, s = torch.cos(boxes[..., 2:3]), torch.sin(boxes[..., 2:3])  # (..., 1)
    wx = boxes[..., 0:1] + c * local[..., 0] - s * local[..., 1]
    wy = boxes[..., 1:2] + s * local[..., 0] + c * local[..., 1]
    return torch.stack([wx, wy], dim=-1)


def _inside(points: torch.Tensor, boxes: torch.Tensor, tol: float) -> torch.Tensor:
    """Whether each of ``points`` (..., P, 2) lies in its box (..., 5), edges included → (..., P)."""
    d = points - boxes[..., None, 0:2]
    c, s = torch.cos(boxes[..., None, 2]), torch.sin(boxes[..., None, 2])
    u = c * d[..., 0] + s * d[..., 1]
    v = -s * d[..., 0] + c * d[..., 1]
    half = boxes[..., None, 3:5].clamp_min(0.0) / 2
    return (u.abs() <= half[..., 0] + tol) & (v.abs() <= half[..., 1] + tol)


def _edge_crossings(ca: torch.Tensor, cb: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Crossings of the 4 edges of each of two quads (..., 4, 2) → points (..., 16, 2), valid (..., 16)."""
    p, r = ca.unsqueeze(-2), (ca.roll(-1, dims=-2) - ca).unsqueeze(-2)  # (..., 4, 1, 2): a's edges
    q, s = cb.unsqueeze(-3), (cb.roll(-1, dims=-2) - cb).unsqueeze(-3)  # (..., 1, 4, 2): b's edges
    cross = lambda a, b: a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]  # noqa: E731
    denom = cross(r, s)  # (..., 4, 4); 0 for parallel edges
    qp = q - p
    ok = denom.abs() > eps
    safe = torch.where(ok, denom, torch.ones_like(denom))
    t = cross(qp, s) / safe  # position along a's edge
    u = cross(qp, r) / safe  # position along b's edge
    valid = ok & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    points = p + t.unsqueeze(-1) * r  # (..., 4, 4, 2)
    return points.flatten(-3, -2), valid.flatten(-2)


def rotated_box_iou(pred: torch.Tensor, true: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """IoU of rotated boxes, differentiable in both arguments.

    Args:
        pred, true: (..., 5) boxes (x, y, yaw, w, l), broadcastable; m and rad.
        eps: guards the union against empty boxes (two empty boxes give 0).
    Returns:
        (...) IoU in [0, 1]; equals :func:`probe.eval.metrics.rotated_iou` up to float error.
    """
    if pred.shape[-1] != 5 or true.shape[-1] != 5:
        raise ValueError(f"boxes must have a trailing dim of 5 (x, y, yaw, w, l), got {tuple(pred.shape)} and {tuple(true.shape)}")
    pred, true = torch.broadcast_tensors(pred, true)
    ca, cb = box_corners_torch(pred), box_corners_torch(true)
    crossings, crossing_ok = _edge_crossings(ca, cb, 1e-12)
    points = torch.cat([ca, cb, crossings], dim=-2)  # (..., 24, 2)
    valid = torch.cat([_inside(ca, true, 1e-6), _inside(cb, pred, 1e-6), crossing_ok], dim=-1)  # (..., 24)
    n = valid.sum(-1, keepdim=True)  # (..., 1)
    w = valid.to(points.dtype).unsqueeze(-1)
    centre = (points * w).sum(-2, keepdim=True) / n.clamp_min(1).unsqueeze(-1)
    rel = (points - centre).detach()
    angle = torch.atan2(rel[..., 1], rel[..., 0])
    # Invalid points sort last and are replaced by the first sorted (valid) point, so each
    # adds a zero-length edge to the shoelace sum.
    order = torch.where(valid, angle, torch.full_like(angle, 10.0)).argsort(dim=-1)
    sorted_pts = points.gather(-2, order.unsqueeze(-1).expand_as(points))
    sorted_ok = valid.gather(-1, order).unsqueeze(-1)
    sorted_pts = torch.where(sorted_ok, sorted_pts, sorted_pts[..., :1, :])
    nxt = sorted_pts.roll(-1, dims=-2)
    twice_area = (sorted_pts[..., 0] * nxt[..., 1] - sorted_pts[..., 1] * nxt[..., 0]).sum(-1)
    inter = torch.where(n.squeeze(-1) >= 3, twice_area / 2, torch.zeros_like(twice_area)).clamp_min(0.0)
    area_p = pred[..., 3].clamp_min(0.0) * pred[..., 4].clamp_min(0.0)
    area_t = true[..., 3].clamp_min(0.0) * true[..., 4].clamp_min(0.0)
    union = area_p + area_t - inter
    return inter / union.clamp_min(eps)
