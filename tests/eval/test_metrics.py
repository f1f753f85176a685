"""Metrics of probe.eval.metrics against hand-computed values."""
import math

import numpy as np
import pytest
import shapely
import shapely.affinity
import torch

from probe.eval import (
    angle_error,
    box_corners,
    box_errors,
    contact_window_bounds,
    metrics_at_final,
    rotated_iou,
    window_curves,
)

PI = math.pi


# ----------------------------------------------------------------------------- convention
def test_corners_follow_the_width_along_local_x_convention():
    # w = 1 along local x, l = 2 along local y; at θ = 0 the box spans x ± 0.5, y ± 1.
    c = box_corners([3.0, -1.0, 0.0, 1.0, 2.0])
    assert c.shape == (4, 2)
    np.testing.assert_allclose(c.min(0), [2.5, -2.0])
    np.testing.assert_allclose(c.max(0), [3.5, 0.0])
    # Rotated by +90° (CCW) the local x-axis points along world y: spans x ± 1, y ± 0.5.
    c = box_corners([0.0, 0.0, PI / 2, 1.0, 2.0])
    np.testing.assert_allclose(c.min(0), [-1.0, -0.5], atol=1e-12)
    np.testing.assert_allclose(c.max(0), [1.0, 0.5], atol=1e-12)


def test_corners_batch_shape():
    assert box_corners(np.zeros((2, 3, 5))).shape == (2, 3, 4, 2)


# ----------------------------------------------------------------------------- IoU by hand
@pytest.mark.parametrize(
    "pred, true, expected",
    [
        ([0, 0, 0, 1, 1], [0, 0, 0, 1, 1], 1.0),                     # identical
        ([1, 2, 0.7, 0.4, 1.3], [1, 2, 0.7, 0.4, 1.3], 1.0),         # identical, rotated
        ([0, 0, 0, 1, 1], [5, 0, 0, 1, 1], 0.0),                     # disjoint
        ([0, 0, 0, 1, 1], [1, 0, 0, 1, 1], 0.0),                     # touching edge: area 0
        ([0, 0, 0, 1, 1], [0, 0, 0, 2, 2], 0.25),                    # 1×1 inside 2×2
        ([0, 0, PI / 2, 1, 1], [0, 0, 0, 1, 1], 1.0),                # square turned 90°
        ([0, 0, PI / 2, 1, 2], [0, 0, 0, 1, 2], 1.0 / 3.0),          # 1×2 turned 90°: 1 / 3
        ([0.5, 0, 0, 1, 1], [0, 0, 0, 1, 1], 0.5 / 1.5),             # offset 0.5 in x
        ([0, 0.5, 0, 1, 1], [0, 0, 0, 1, 1], 0.5 / 1.5),             # offset 0.5 in y
        ([0, 0, PI, 1, 2], [0, 0, 0, 1, 2], 1.0),                    # θ + π is the same box
        ([0, 0, PI / 4, 1, 1], [0, 0, 0, 1, 1], 1.0 / math.sqrt(2)),  # octagon 2(√2−1) / (4−2√2)
    ],
)
def test_rotated_iou_hand_computed(pred, true, expected):
    iou = rotated_iou(np.array(pred, float), np.array(true, float))
    assert iou.shape == ()
    assert iou == pytest.approx(expected, abs=1e-9)


def test_rotated_iou_is_symmetric_and_batched():
    pred = np.array([[0, 0, 0, 1, 1], [0.5, 0, 0, 1, 1], [0, 0, 0, 2, 2]], float)
    true = np.array([[0, 0, 0, 1, 1], [0, 0, 0, 1, 1], [0, 0, 0, 1, 1]], float)
    np.testing.assert_allclose(rotated_iou(pred, true), [1, 1 / 3, 0.25])
    np.testing.assert_allclose(rotated_iou(true, pred), [1, 1 / 3, 0.25])
    # Any batch shape (..., 5) → (...), with broadcasting of a single truth box.
    stacked = np.stack([pred, pred])                                  # (2, 3, 5)
    assert rotated_iou(stacked, true).shape == (2, 3)
    np.testing.assert_allclose(rotated_iou(pred, true[0]), [1, 1 / 3, 0.25])


def test_rotated_iou_matches_independent_per_pair_shapely():
    rng = np.random.default_rng(0)
    n = 200
    true = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-0.5, 0.5, n), rng.uniform(-PI, PI, n),
                            rng.uniform(0.2, 0.6, n), rng.uniform(0.3, 1.7, n)])
    pred = true + rng.normal(0, [0.15, 0.15, 0.4, 0.1, 0.2], (n, 5))
    pred[:, 3:] = np.abs(pred[:, 3:])

    def reference(b):  # built another way: axis-aligned box, rotated about its centre by shapely
        x, y, th, w, l = b
        return shapely.affinity.rotate(shapely.box(x - w / 2, y - l / 2, x + w / 2, y + l / 2),
                                       th, origin=(x, y), use_radians=True)

    expected = [reference(p).intersection(reference(t)).area / reference(p).union(reference(t)).area
                for p, t in zip(pred, true)]
    np.testing.assert_allclose(rotated_iou(pred, true), expected, atol=1e-9)


def test_rotated_iou_degenerate_and_non_finite():
    unit = [0, 0, 0, 1, 1]
    assert rotated_iou([0, 0, 0, -1, 1], unit) == 0.0        # negative size: empty box
    assert rotated_iou([0, 0, 0, 0, 0], [0, 0, 0, 0, 0]) == 0.0  # both empty: defined as 0
    out = rotated_iou([[np.nan, 0, 0, 1, 1], unit], [unit, unit])
    assert np.isnan(out[0]) and out[1] == 1.0


def test_rotated_iou_accepts_torch_and_returns_numpy():
    pred = torch.tensor([[0.5, 0, 0, 1, 1]], requires_grad=True)
    true = torch.tensor([[0.0, 0, 0, 1, 1]], dtype=torch.float64)
    out = rotated_iou(pred, true)
    assert isinstance(out, np.ndarray)
    np.testing.assert_allclose(out, [1 / 3])


def test_bad_shapes_name_the_argument():
    with pytest.raises(ValueError, match="pred"):
        rotated_iou(np.zeros((3, 4)), np.zeros((3, 5)))
    with pytest.raises(ValueError, match="true"):
        rotated_iou(np.zeros((3, 5)), np.zeros(4))
    with pytest.raises(ValueError, match="broadcast"):
        rotated_iou(np.zeros((3, 5)), np.zeros((2, 5)))
    with pytest.raises(ValueError, match="window"):
        metrics_at_final(np.zeros((4, 2, 5)), np.zeros((4, 2, 5)), np.zeros((4, 3), bool))
    with pytest.raises(ValueError, match="true"):
        metrics_at_final(np.zeros((4, 2, 5)), np.zeros((4, 1, 5)), np.zeros((4, 2), bool))
    with pytest.raises(ValueError, match="pred"):
        metrics_at_final(np.zeros((2, 5)), np.zeros((2, 5)), np.zeros(2, bool))
    with pytest.raises(ValueError, match="window"):
        contact_window_bounds(np.full((4, 2), 0.5))
    with pytest.raises(ValueError, match="shape"):
        box_errors(np.zeros(5), np.zeros(5), shape="area")


# ----------------------------------------------------------------------------- angles and errors
def test_angle_error_wraps():
    # Default period π: θ and θ + π are the same box, error in [0, π/2].
    assert angle_error(0.1, 2 * PI - 0.1) == pytest.approx(0.2)
    assert angle_error(PI - 0.1, 0.0) == pytest.approx(0.1)
    assert angle_error(PI, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert angle_error(PI / 2, 0.0) == pytest.approx(PI / 2)
    # Period 2π: plain wrapped difference in [0, π].
    assert angle_error(3.0, -3.0, period=2 * PI) == pytest.approx(2 * PI - 6.0)
    assert angle_error(PI, 0.0, period=2 * PI) == pytest.approx(PI)
    assert angle_error(-0.3, 0.4, period=2 * PI) == pytest.approx(0.7)
    with pytest.raises(ValueError, match="period"):
        angle_error(0.0, 0.0, period=0.0)


def test_box_errors_by_hand():
    pred = np.array([1.2, -0.1, PI + 0.05, 0.5, 1.0])
    true = np.array([1.0, 0.2, 0.0, 0.4, 1.3])
    e = box_errors(pred, true)
    assert e["x"] == pytest.approx(0.2)
    assert e["y"] == pytest.approx(0.3)
    assert e["theta"] == pytest.approx(0.05)                    # modulo π
    assert e["w"] == pytest.approx(0.1) and e["l"] == pytest.approx(0.3)
    assert e["shape"] == pytest.approx(0.2)                     # mean of |Δw|, |Δl|
    assert box_errors(pred, true, shape="length")["shape"] == pytest.approx(0.3)
    assert box_errors(pred, true, theta_period=2 * PI)["theta"] == pytest.approx(PI - 0.05)


# ----------------------------------------------------------------------------- t_final
def _hand_trajectory():
    """T = 5 steps, N = 2 obstacles. Obstacle 0 is in its window at steps 1..3; obstacle 1 never.

    Truth is a unit square at the origin; at t_final = 3 the prediction of obstacle 0 is
    the square moved 0.5 m in x (IoU 1/3) with l 0.2 too long; other steps are far off.
    """
    T, N = 5, 2
    true = np.tile(np.array([0.0, 0.0, 0.0, 1.0, 1.0]), (T, N, 1))
    pred = np.tile(np.array([9.0, 9.0, 1.0, 1.0, 1.0]), (T, N, 1))
    pred[3, 0] = [0.5, 0.0, 0.0, 1.0, 1.2]
    window = np.zeros((T, N), bool)
    window[1:4, 0] = True
    return pred, true, window


def test_contact_window_bounds_by_hand():
    window = np.array([[0, 0, 1], [1, 0, 1], [1, 0, 0], [0, 0, 1]], bool)  # (T=4, N=3), gap in col 2
    t_first, t_final, valid = contact_window_bounds(window)
    np.testing.assert_array_equal(t_first, [1, -1, 0])
    np.testing.assert_array_equal(t_final, [2, -1, 3])
    np.testing.assert_array_equal(valid, [True, False, True])


def test_metrics_at_final_by_hand():
    pred, true, window = _hand_trajectory()
    m = metrics_at_final(pred, true, window)
    np.testing.assert_array_equal(m.t_first, [1, -1])
    np.testing.assert_array_equal(m.t_final, [3, -1])
    np.testing.assert_array_equal(m.valid, [True, False])
    # IoU of 1×1.2 at x = 0.5 vs unit square: overlap 0.5 × 1 = 0.5, union 1.2 + 1 − 0.5 = 1.7.
    assert m.iou[0] == pytest.approx(0.5 / 1.7)
    assert m.x[0] == pytest.approx(0.5) and m.y[0] == 0.0 and m.theta[0] == 0.0
    assert m.shape[0] == pytest.approx(0.1)
    for name in ("iou", "x", "y", "theta", "shape"):
        assert np.isnan(getattr(m, name)[1])
    np.testing.assert_allclose(m.pred_final[0], [0.5, 0, 0, 1, 1.2])


def test_metrics_at_final_leading_batch_and_torch():
    pred, true, window = _hand_trajectory()
    # Second scene: obstacle 1 touched only at step 0, where it is predicted exactly.
    pred2, window2 = pred.copy(), np.zeros_like(window)
    pred2[0, 1] = true[0, 1]
    window2[0, 1] = True
    m = metrics_at_final(torch.tensor(np.stack([pred, pred2])), torch.tensor(np.stack([true, true])),
                         torch.tensor(np.stack([window, window2])))
    assert m.iou.shape == (2, 2)
    np.testing.assert_array_equal(m.t_final, [[3, -1], [-1, 0]])
    assert m.iou[0, 0] == pytest.approx(0.5 / 1.7) and m.iou[1, 1] == pytest.approx(1.0)


# ----------------------------------------------------------------------------- curves
def _curve_trajectory():
    """T = 5, N = 2. Obstacle 0: window steps 1..3, x errors 0.1, 0.2, 0.3.
    Obstacle 1: window steps 0..4, x error 1 throughout."""
    T, N = 5, 2
    true = np.tile(np.array([0.0, 0.0, 0.0, 1.0, 1.0]), (T, N, 1))
    pred = true.copy()
    pred[1:4, 0, 0] = [0.1, 0.2, 0.3]
    pred[:, 1, 0] = 1.0
    window = np.zeros((T, N), bool)
    window[1:4, 0] = True
    window[:, 1] = True
    return pred, true, window


def test_window_curve_normalised_by_hand():
    pred, true, window = _curve_trajectory()
    c = window_curves(pred, true, window, mode="normalised", n_bins=2)
    np.testing.assert_allclose(c.grid, [0.25, 0.75])
    np.testing.assert_array_equal(c.count, [2, 2])
    # Obstacle 0: u = 0, 0.5, 1 → bin 0 holds 0.1, bin 1 holds mean(0.2, 0.3) = 0.25.
    # Obstacle 1: error 1 in both bins. Obstacles weigh equally.
    np.testing.assert_allclose(c.mean()["x"], [(0.1 + 1) / 2, (0.25 + 1) / 2])
    np.testing.assert_allclose(c.mean()["iou"][0], ((1 - 0.1) / (1 + 0.1) + 0.0) / 2)


def test_window_curve_steps_by_hand_select_and_merge():
    pred, true, window = _curve_trajectory()
    c = window_curves(pred, true, window, mode="steps", max_steps=4)
    np.testing.assert_allclose(c.grid, [0, 1, 2, 3])
    np.testing.assert_array_equal(c.count, [2, 2, 2, 1])
    np.testing.assert_allclose(c.mean()["x"], [0.55, 0.6, 0.65, 1.0])
    np.testing.assert_allclose(c.std()["x"][:3], np.std([[0.1, 1], [0.2, 1], [0.3, 1]], axis=1, ddof=1))
    assert np.isnan(c.std()["x"][3])
    only0 = window_curves(pred, true, window, mode="steps", max_steps=4, select=[True, False])
    np.testing.assert_array_equal(only0.count, [1, 1, 1, 0])
    np.testing.assert_allclose(only0.mean()["x"][:3], [0.1, 0.2, 0.3])
    assert np.isnan(only0.mean()["x"][3])
    merged = only0 + only0
    np.testing.assert_array_equal(merged.count, [2, 2, 2, 0])
    np.testing.assert_allclose(merged.mean()["x"][:3], [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="select"):
        window_curves(pred, true, window, select=[True])
    with pytest.raises(ValueError, match="mode"):
        window_curves(pred, true, window, mode="seconds")
