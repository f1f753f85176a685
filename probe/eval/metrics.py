"""Obstacle-estimation metrics of PROBE (paper §V "Evaluation Metrics").

Box convention (the only one in PROBE; :func:`box_corners` is its single definition)
----------------------------------------------------------------------------------
A box is the row ``(x, y, theta, w, l)``: centre ``(x, y)`` in metres in the robot's start
frame, yaw ``theta`` in radians (counter-clockwise from the world x-axis), width ``w`` along
the box's local x-axis and length ``l`` along its local y-axis, both full side lengths in
metres. At ``theta = 0`` a box spans ``x ± w/2`` and ``y ± l/2``; the corridor boxes of the
paper (0.4 m wide, up to 1.7 m long, spawned at yaw 0) lie across the corridor.

Metrics, all per obstacle and per time-step
-------------------------------------------
``iou``    rotated IoU, area(A ∩ B) / area(A ∪ B), in [0, 1]. Negative predicted sizes are
           clipped to 0 for the geometry (an empty box scores 0, a sign-flipped size earns
           no overlap); IoU is 0 when both boxes are empty and NaN when a box is not finite.
``x, y``   absolute position errors, metres.
``theta``  absolute yaw error, radians, taken modulo ``theta_period`` (default π): a box is
           the same set under ``theta + π``, so the default error lies in [0, π/2] and agrees
           with the IoU, which cannot tell the two apart. ``theta_period=2π`` gives the plain
           wrapped difference in [0, π]. (Sizes keep their labels, so π/2 is not a symmetry.)
``shape``  absolute size error, metres: by default the mean of ``|w - ŵ|`` and ``|l - l̂|``;
           ``shape="length"`` (``|l - l̂|`` only, the wording of the paper) and
           ``shape="width"`` are available, and ``w``/``l`` are always returned separately.

Inputs may be NumPy arrays or torch tensors (any device); they are converted to float64
NumPy at the boundary and every function returns NumPy.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

__all__ = [
    "BOX_FIELDS",
    "METRIC_NAMES",
    "box_corners",
    "rotated_iou",
    "angle_error",
    "box_errors",
    "contact_window_bounds",
    "FinalMetrics",
    "metrics_at_final",
    "WindowCurve",
    "window_curves",
]

BOX_FIELDS = ("x", "y", "theta", "w", "l")
#: The metrics of Table I, in its column order.
METRIC_NAMES = ("iou", "x", "y", "theta", "shape")
_SHAPE_MODES = ("mean", "length", "width")
# Local corners of a unit box in counter-clockwise order, scaled by (w, l) below.
_UNIT_CORNERS = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])


def _to_numpy(a, name: str, dtype=np.float64) -> np.ndarray:
    """Converts a NumPy array, torch tensor or nested sequence to a NumPy array."""
    if hasattr(a, "detach") and hasattr(a, "cpu"):  # torch.Tensor, without importing torch
        a = a.detach().cpu().numpy()
    try:
        return np.asarray(a, dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be numeric array-like, got {type(a).__name__}") from err


def _as_boxes(a, name: str, min_ndim: int = 1, shape_doc: str = "(..., 5)") -> np.ndarray:
    a = _to_numpy(a, name)
    if a.ndim < min_ndim or a.shape[-1] != 5:
        raise ValueError(f"{name} must have shape {shape_doc} (x, y, theta, w, l), got {a.shape}")
    return a


def _as_window(window, name: str = "window") -> np.ndarray:
    """Boolean contact-window labels; accepts bool or 0/1 integer arrays."""
    if hasattr(window, "detach") and hasattr(window, "cpu"):
        window = window.detach().cpu().numpy()
    window = np.asarray(window)
    if window.dtype == bool:
        return window
    if np.issubdtype(window.dtype, np.integer) and np.isin(window, (0, 1)).all():
        return window.astype(bool)
    raise ValueError(f"{name} must be boolean (or 0/1 integers), got dtype {window.dtype}")


def box_corners(boxes) -> np.ndarray:
    """Corners of boxes ``(..., 5)`` = (x, y, theta, w, l) → ``(..., 4, 2)`` in metres, CCW.

    Sizes below 0 are clipped to 0 (an empty box). This is where the box convention of the
    module docstring is written down in code; :func:`probe.orm.box_iou.box_corners_torch` is
    its torch twin for training losses, and a test checks that the two agree.
    """
    boxes = _as_boxes(boxes, "boxes")
    cx, cy, th = boxes[..., 0], boxes[..., 1], boxes[..., 2]
    size = np.clip(boxes[..., 3:5], 0.0, None)                     # (..., 2): (w, l)
    local = _UNIT_CORNERS * size[..., None, :]                     # (..., 4, 2)
    c, s = np.cos(th)[..., None], np.sin(th)[..., None]
    wx = cx[..., None] + c * local[..., 0] - s * local[..., 1]
    wy = cy[..., None] + s * local[..., 0] + c * local[..., 1]
    return np.stack([wx, wy], axis=-1)


def rotated_iou(pred, true) -> np.ndarray:
    """Rotated IoU of boxes ``pred`` and ``true``, both ``(..., 5)`` (broadcast) → ``(...)``.

    Vectorised with shapely 2 (one ``polygons``/``intersection``/``area`` call for all
    pairs). The union area is taken as area(A) + area(B) − area(A ∩ B), equal to
    ``area(union(A, B))`` and one overlay operation cheaper.
    """
    pred = _as_boxes(pred, "pred")
    true = _as_boxes(true, "true")
    try:
        pred, true = np.broadcast_arrays(pred, true)
    except ValueError as err:
        raise ValueError(f"pred {pred.shape} and true {true.shape} do not broadcast") from err
    shape = pred.shape[:-1]
    p, t = pred.reshape(-1, 5), true.reshape(-1, 5)
    finite = np.isfinite(p).all(-1) & np.isfinite(t).all(-1)
    # GEOS rejects NaN rings, so non-finite pairs get a placeholder box and a NaN result.
    p = np.where(finite[:, None], p, 0.0)
    t = np.where(finite[:, None], t, 0.0)
    poly_p = shapely.polygons(box_corners(p))
    poly_t = shapely.polygons(box_corners(t))
    inter = shapely.area(shapely.intersection(poly_p, poly_t))
    union = shapely.area(poly_p) + shapely.area(poly_t) - inter
    safe = np.where(union > 0.0, union, 1.0)
    iou = np.where(union > 0.0, np.clip(inter / safe, 0.0, 1.0), 0.0)
    iou[~finite] = np.nan
    return iou.reshape(shape)


def angle_error(pred_theta, true_theta, period: float = np.pi) -> np.ndarray:
    """Absolute angular error modulo ``period`` (radians), broadcast → values in [0, period/2].

    ``period=π`` (default) treats θ and θ + π as the same box; ``period=2π`` is the ordinary
    wrapped difference in [0, π].
    """
    if not period > 0:
        raise ValueError(f"period must be positive, got {period!r}")
    d = np.mod(_to_numpy(pred_theta, "pred_theta") - _to_numpy(true_theta, "true_theta"), period)
    return np.minimum(d, period - d)


def box_errors(pred, true, *, theta_period: float = np.pi, shape: str = "mean") -> dict[str, np.ndarray]:
    """All per-box metrics of ``pred`` vs ``true`` (``(..., 5)``, broadcast).

    Returns a dict of ``(...)`` arrays: ``iou``, ``x``, ``y`` (m), ``theta`` (rad, see
    :func:`angle_error`), ``shape`` (m, per ``shape`` = "mean" | "length" | "width"),
    ``w``, ``l`` (m).
    """
    if shape not in _SHAPE_MODES:
        raise ValueError(f"shape must be one of {_SHAPE_MODES}, got {shape!r}")
    pred = _as_boxes(pred, "pred")
    true = _as_boxes(true, "true")
    iou = rotated_iou(pred, true)                       # also checks that the shapes broadcast
    abs_err = np.abs(pred - true)
    out = {
        "iou": iou,
        "x": abs_err[..., 0],
        "y": abs_err[..., 1],
        "theta": angle_error(pred[..., 2], true[..., 2], theta_period),
        "w": abs_err[..., 3],
        "l": abs_err[..., 4],
    }
    out["shape"] = {"mean": 0.5 * (out["w"] + out["l"]), "length": out["l"], "width": out["w"]}[shape]
    return out


def contact_window_bounds(window) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First and last step of each obstacle's contact window.

    ``window``: ``(..., T, N)`` bool, True while obstacle n is in its contact window.
    Returns ``(t_first, t_final, valid)``, each ``(..., N)``: step indices (int64, −1 where
    the obstacle never enters its window) and ``valid`` = window non-empty. Steps between
    the first and last True count as the window even if the label has gaps.
    """
    window = _as_window(window)
    if window.ndim < 2:
        raise ValueError(f"window must have shape (..., T, N), got {window.shape}")
    T = window.shape[-2]
    valid = window.any(axis=-2)
    t_first = np.argmax(window, axis=-2)
    t_final = T - 1 - np.argmax(window[..., ::-1, :], axis=-2)
    t_first = np.where(valid, t_first, -1).astype(np.int64)
    t_final = np.where(valid, t_final, -1).astype(np.int64)
    return t_first, t_final, valid


def _check_trajectories(pred, true, window):
    pred = _as_boxes(pred, "pred", min_ndim=3, shape_doc="(..., T, N, 5)")
    true = _as_boxes(true, "true", min_ndim=3, shape_doc="(..., T, N, 5)")
    if true.shape != pred.shape:
        raise ValueError(f"true must have the shape of pred {pred.shape}, got {true.shape}")
    window = _as_window(window)
    if window.shape != pred.shape[:-1]:
        raise ValueError(f"window must have shape {pred.shape[:-1]} (..., T, N), got {window.shape}")
    return pred, true, window


@dataclass(frozen=True)
class FinalMetrics:
    """Metrics of each obstacle at ``t_final`` of its contact window; every field ``(..., N)``.

    ``t_first``/``t_final`` are step indices (−1 if ``valid`` is False); metric fields
    (``iou``, ``x``, ``y``, ``theta``, ``shape``, ``w``, ``l``) are NaN where not ``valid``.
    ``pred_final``/``true_final`` are the boxes at ``t_final``, ``(..., N, 5)``.
    """

    t_first: np.ndarray
    t_final: np.ndarray
    valid: np.ndarray
    iou: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    shape: np.ndarray
    w: np.ndarray
    l: np.ndarray  # noqa: E741 (the paper's symbol)
    pred_final: np.ndarray = field(repr=False)
    true_final: np.ndarray = field(repr=False)


def metrics_at_final(pred, true, window, *, theta_period: float = np.pi, shape: str = "mean") -> FinalMetrics:
    """Per-obstacle metrics at the last step of each obstacle's contact window (paper §V).

    ``pred``, ``true``: ``(..., T, N, 5)`` boxes per step (ground truth at every step, since a
    pushed box moves); ``window``: ``(..., T, N)`` bool contact-window labels. With the
    paper's labels (window of obstacle i = [t_i^first, max_j t_j^final]) every contacted
    obstacle's last True step is the scene's t_final; per-obstacle windows work the same way.
    """
    pred, true, window = _check_trajectories(pred, true, window)
    t_first, t_final, valid = contact_window_bounds(window)
    idx = np.clip(t_final, 0, None)[..., None, :, None]           # (..., 1, N, 1)
    pred_f = np.take_along_axis(pred, idx, axis=-3)[..., 0, :, :]  # (..., N, 5)
    true_f = np.take_along_axis(true, idx, axis=-3)[..., 0, :, :]
    err = box_errors(pred_f, true_f, theta_period=theta_period, shape=shape)
    err = {k: np.where(valid, v, np.nan) for k, v in err.items()}
    return FinalMetrics(t_first=t_first, t_final=t_final, valid=valid,
                        pred_final=pred_f, true_final=true_f, **err)


@dataclass(frozen=True)
class WindowCurve:
    """Metrics as a function of time within the contact window, averaged over obstacles.

    ``grid``: ``(K,)`` normalised-time bin centres in [0, 1] (``mode="normalised"``) or steps
    since first contact 0..K−1 (``mode="steps"``). ``count``: ``(K,)`` obstacles contributing
    to each bin. ``total``/``total_sq``: metric name → ``(K,)`` sum (of squares) over
    obstacles of the obstacle's value in the bin. Curves of separate batches add with ``+``.
    """

    mode: str
    grid: np.ndarray
    count: np.ndarray
    total: dict
    total_sq: dict

    def mean(self) -> dict[str, np.ndarray]:
        """Metric name → ``(K,)`` mean over obstacles (NaN where ``count`` is 0)."""
        n = np.where(self.count > 0, self.count, np.nan)
        return {k: v / n for k, v in self.total.items()}

    def std(self) -> dict[str, np.ndarray]:
        """Metric name → ``(K,)`` sample std over obstacles (NaN where ``count`` < 2)."""
        n = self.count.astype(np.float64)
        out = {}
        for k, s in self.total.items():
            with np.errstate(invalid="ignore", divide="ignore"):
                var = (self.total_sq[k] - s * s / n) / (n - 1)
            out[k] = np.where(n > 1, np.sqrt(np.clip(var, 0.0, None)), np.nan)
        return out

    def __add__(self, other: "WindowCurve") -> "WindowCurve":
        if not isinstance(other, WindowCurve):
            return NotImplemented
        if other.mode != self.mode or other.grid.shape != self.grid.shape or not np.allclose(other.grid, self.grid):
            raise ValueError("other must be a WindowCurve with the same mode and grid")
        return WindowCurve(self.mode, self.grid, self.count + other.count,
                           {k: v + other.total[k] for k, v in self.total.items()},
                           {k: v + other.total_sq[k] for k, v in self.total_sq.items()})


def window_curves(pred, true, window, *, mode: str = "normalised", n_bins: int = 20,
                  max_steps: int | None = None, select=None, theta_period: float = np.pi,
                  shape: str = "mean") -> WindowCurve:
    """Metrics over each obstacle's contact window, as curves averaged over obstacles.

    ``pred``, ``true``: ``(..., T, N, 5)``; ``window``: ``(..., T, N)`` bool; ``select``:
    optional ``(..., N)`` bool choosing the obstacles (e.g. the movable ones).

    ``mode="normalised"``: step t of a window [t_first, t_final] sits at
    u = (t − t_first) / (t_final − t_first) (u = 1 for a one-step window) and falls in one of
    ``n_bins`` equal bins of [0, 1]; an obstacle's steps in a bin are averaged first so that
    every obstacle weighs the same whatever its window length, then obstacles are averaged.
    ``mode="steps"``: the curve is indexed by steps since first contact, 0..``max_steps``−1
    (default T), one value per obstacle per step; later steps are dropped. Only steps where
    ``window`` is True contribute.
    """
    if mode not in ("normalised", "steps"):
        raise ValueError(f"mode must be 'normalised' or 'steps', got {mode!r}")
    pred, true, window = _check_trajectories(pred, true, window)
    T, N = window.shape[-2:]
    if select is not None:
        select = _as_window(select, "select")
        if select.shape != window.shape[:-2] + (N,):
            raise ValueError(f"select must have shape {window.shape[:-2] + (N,)} (..., N), got {select.shape}")
        window = window & select[..., None, :]
    if mode == "normalised":
        if not (isinstance(n_bins, (int, np.integer)) and n_bins >= 1):
            raise ValueError(f"n_bins must be a positive integer, got {n_bins!r}")
        K = int(n_bins)
        grid = (np.arange(K) + 0.5) / K
    else:
        K = T if max_steps is None else max_steps
        if not (isinstance(K, (int, np.integer)) and K >= 1):
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        K = int(K)
        grid = np.arange(K, dtype=np.float64)

    t_first, t_final, _ = contact_window_bounds(window)
    # Flatten leading dims: scenes (L) × steps (T) × obstacles (N); one obstacle id per (l, n).
    w = window.reshape(-1, T, N)
    l_idx, t_idx, n_idx = np.nonzero(w)
    obs = l_idx * N + n_idx
    tf, tl = t_first.reshape(-1)[obs], t_final.reshape(-1)[obs]
    if mode == "normalised":
        span = tl - tf
        u = np.where(span > 0, (t_idx - tf) / np.where(span > 0, span, 1), 1.0)
        bins = np.minimum((u * K).astype(np.int64), K - 1)
        keep = np.ones_like(bins, dtype=bool)
    else:
        bins = t_idx - tf
        keep = bins < K
    obs, bins = obs[keep], bins[keep]
    p = pred.reshape(-1, T, N, 5)[l_idx[keep], t_idx[keep], n_idx[keep]]
    q = true.reshape(-1, T, N, 5)[l_idx[keep], t_idx[keep], n_idx[keep]]
    err = box_errors(p, q, theta_period=theta_period, shape=shape)

    n_obs = w.shape[0] * N
    key = obs * K + bins                               # one cell per (obstacle, bin)
    cell_n = np.bincount(key, minlength=n_obs * K).reshape(n_obs, K)
    filled = cell_n > 0
    count = filled.sum(axis=0)
    total, total_sq = {}, {}
    for name, v in err.items():                        # loop over metric names, not pairs
        cell = np.bincount(key, weights=v, minlength=n_obs * K).reshape(n_obs, K)
        cell = np.where(filled, cell / np.where(filled, cell_n, 1), 0.0)
        total[name] = cell.sum(axis=0)
        total_sq[name] = (cell * cell).sum(axis=0)
    return WindowCurve(mode, grid, count, total, total_sq)
