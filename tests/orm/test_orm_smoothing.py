"""The causal box filter (probe.orm.smoothing): hand-computed steps, restarts, the yaw wrap, and
the same answer from the whole-sequence function, the stepwise filter and the wrapped stream."""
import math

import pytest
import torch
from tensordict import TensorDict

from probe.orm import ORM, BoxSmoother, SmoothedStream, StreamingORM, smooth_boxes, smoothing_factor


def _boxes(x):
    """(T,) x positions → (T, 1, 5) boxes with y = yaw = 0 and a 0.4 × 1.0 size."""
    x = torch.as_tensor(x, dtype=torch.float64)
    box = torch.zeros(len(x), 1, 5, dtype=torch.float64)
    box[:, 0, 0] = x
    box[:, 0, 3:] = torch.tensor([0.4, 1.0], dtype=torch.float64)
    return box


def test_smoothing_factor():
    assert smoothing_factor(0) == 1.0  # no smoothing
    assert smoothing_factor(1) == pytest.approx(0.5)  # half the way per step
    assert smoothing_factor(2) == pytest.approx(1 - 2 ** -0.5)
    for bad in (-1.0, math.inf, "2"):
        with pytest.raises(ValueError, match="half_life must be a finite number of steps >= 0"):
            smoothing_factor(bad)


def test_a_step_in_x_is_followed_by_halves():
    # Half-life of one step: each step closes half the remaining gap to the ORM's answer.
    box = _boxes([0.0, 1.0, 1.0, 1.0])
    out = smooth_boxes(box, torch.ones(4, 1), half_life=1.0)
    assert out[:, 0, 0].tolist() == pytest.approx([0.0, 0.5, 0.75, 0.875])
    assert torch.equal(out[:, 0, 3:], box[:, 0, 3:])  # a constant size stays
    assert torch.equal(smooth_boxes(box, torch.ones(4, 1), half_life=0), box)


def test_a_slot_restarts_where_its_contact_logit_first_turns_positive():
    # Steps 0-1 hold the slot's prior (logit < 0); from step 2 it is an obstacle: the filter starts
    # from the ORM's answer there, not from the prior. A later dip of the logit does not restart it.
    box = _boxes([5.0, 5.0, 1.0, 2.0, 2.0])
    logit = torch.tensor([-1.0, -1.0, 2.0, -0.5, 1.0])[:, None]
    out = smooth_boxes(box, logit, half_life=1.0)
    assert out[:, 0, 0].tolist() == pytest.approx([5.0, 5.0, 1.0, 1.5, 1.75])


def test_yaw_is_filtered_across_the_wrap():
    # 3.0 rad and -3.1 rad are 0.183 rad apart through ±π: the filter moves halfway along that arc.
    box = _boxes([0.0, 0.0])
    box[:, 0, 2] = torch.tensor([3.0, -3.1], dtype=torch.float64)
    out = smooth_boxes(box, torch.ones(2, 1), half_life=1.0)
    step = (2 * math.pi - 6.1) / 2
    assert out[1, 0, 2].item() == pytest.approx(3.0 + step)


def test_box_smoother_steps_as_smooth_boxes_and_resets_per_stream():
    g = torch.Generator().manual_seed(0)
    boxes = torch.randn(2, 6, 3, 5, generator=g)
    logit = torch.randn(2, 6, 3, generator=g)
    whole = smooth_boxes(boxes, logit, half_life=2.0)
    smoother = BoxSmoother(batch_size=2, n_slots=3, half_life=2.0)
    steps = [smoother.step(boxes[:, t], logit[:, t]) for t in range(6)]
    assert torch.allclose(torch.stack(steps, 1), whole, atol=1e-6)
    # A new episode in stream 1 only: its next answer is the ORM's own, stream 0 filters on.
    smoother.reset(torch.tensor([False, True]))
    nxt = smoother.step(boxes[:, 0], logit[:, 0])
    assert torch.equal(nxt[1], boxes[1, 0])
    assert not torch.allclose(nxt[0], boxes[0, 0])
    with pytest.raises(ValueError, match=r"boxes must be \(2, 3, 5\)"):
        smoother.step(boxes[:, 0, :2], logit[:, 0, :2])
    with pytest.raises(ValueError, match="reset mask must have 2 entries"):
        smoother.reset(torch.ones(3, dtype=torch.bool))


def test_box_smoother_run_continues_across_stretches_to_the_same_bits():
    # A stream's prefill runs the filter over a stretch, its steps go on from there: the split
    # must not matter. Slot 0 turns on at step 3 (a restart inside the first stretch), slot 1 at
    # step 5 (inside the second), and float32 stays float32.
    g = torch.Generator().manual_seed(3)
    boxes = torch.randn(1, 8, 2, 5, generator=g)
    logit = -torch.ones(1, 8, 2)
    logit[0, 3:, 0] = 1.0
    logit[0, 5:, 1] = 1.0
    whole = smooth_boxes(boxes, logit, half_life=1.0)
    smoother = BoxSmoother(batch_size=1, n_slots=2, half_life=1.0)
    parts = torch.cat([smoother.run(boxes[:, :4], logit[:, :4]), smoother.run(boxes[:, 4:], logit[:, 4:])], 1)
    assert parts.dtype == torch.float32 and torch.equal(parts, whole)
    assert torch.equal(whole[0, 3, 0], boxes[0, 3, 0]) and torch.equal(whole[0, 5, 1], boxes[0, 5, 1])
    # x at step 4 of slot 0: half the way from the restart's answer to step 4's.
    assert whole[0, 4, 0, 0].item() == pytest.approx(0.5 * (boxes[0, 3, 0, 0] + boxes[0, 4, 0, 0]).item(), abs=1e-6)


def test_smooth_boxes_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match=r"boxes must be \(\.\.\., T, N, 5\)"):
        smooth_boxes(torch.zeros(4, 2, 5), torch.zeros(4, 3), 1.0)


def test_smoothed_stream_answers_as_the_filtered_forward(tiny_config):
    torch.manual_seed(0)
    orm = ORM(tiny_config(input_set="E")).eval()
    x = {"joint_torque": torch.randn(2, 30, 12), "pose": torch.randn(2, 30, 3)}
    stream = SmoothedStream(StreamingORM(orm, batch_size=2, reset_key=None), half_life=3.0)
    steps = []
    for t in range(30):
        out = stream(TensorDict({k: v[:, t] for k, v in x.items()}, [2]))
        steps.append(torch.cat([out["orm", "pose"], out["orm", "size"]], -1))
    full = orm(TensorDict(x, [2, 30]))
    box = torch.cat([full["orm", "pose"], full["orm", "size"]], -1)
    expected = smooth_boxes(box, full["orm", "contact_logit"], 3.0)
    assert torch.allclose(torch.stack(steps, 1), expected, atol=1e-5)
    assert not torch.allclose(expected, box, atol=1e-3)  # the filter did something
    # reset_key: a flagged stream starts over, inner stream and filter alike.
    first = {k: v[:, 0] for k, v in x.items()}
    out = stream(TensorDict({**first, "is_init": torch.tensor([True, False])}, [2]))
    assert torch.allclose(out["orm", "pose"][0], full["orm", "pose"][0, 0], atol=1e-5)
