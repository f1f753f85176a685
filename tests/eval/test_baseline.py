"""The non-learned baseline on hand-built pose/command streams (no simulation).

Trajectories are built from segments (duration s, actual forward speed m/s, commanded vx m/s)
along +x at yaw 0, 25 Hz; expected boxes follow from the rule in probe.eval.baseline by hand.
"""
import math

import pytest
import torch
from tensordict import TensorDict

from probe.envs.scenes import SceneConfig
from probe.eval.baseline import BaselineConfig, StallBaseline, run_baseline

DT = 0.04


def _trajectory(segments, x0=0.0, y=0.0, yaw=0.0):
    """pose (1, T, 3), command (1, T, 3) from (duration_s, speed, command_vx) segments; the robot
    moves along its heading ``yaw``."""
    poses, cmds, x = [], [], x0
    for duration, speed, vx in segments:
        for _ in range(int(round(duration / DT))):
            x += speed * DT
            poses.append([x * math.cos(yaw), y + x * math.sin(yaw), yaw])
            cmds.append([vx, 0.0, 0.0])
    return torch.tensor([poses]), torch.tensor([cmds])


def _final(out):
    return {k: out[k][0, -1] for k in out.keys()}


def test_default_priors_are_the_scene_sampler_means():
    base = BaselineConfig()
    derived = BaselineConfig.from_scene_config(SceneConfig())
    assert (base.box_width, base.movable_length, base.static_length) == pytest.approx((0.4, 1.05, 0.7))
    assert (derived.box_width, derived.movable_length, derived.static_length) == pytest.approx((0.4, 1.05, 0.7))
    narrow = BaselineConfig.from_scene_config(SceneConfig(width=(0.2, 0.4), static_length=(0.5, 0.9)), n_slots=2)
    assert (narrow.box_width, narrow.static_length, narrow.n_slots) == pytest.approx((0.3, 0.7, 2))


def test_blocked_robot_gets_a_static_prior_box_ahead_of_its_front():
    # Walks 2 s at 0.3 m/s (to x = 0.6), then stands blocked for 3 s while commanding 0.3 m/s.
    pose, cmd = _trajectory([(2.0, 0.3, 0.3), (3.0, 0.0, 0.3)])
    out = run_baseline(pose, cmd)
    f = _final(out)
    # Front at 0.6 + 0.3; centre half a prior width (0.2) further: (1.1, 0), yaw 0, 0.4 × 0.7 (static prior).
    torch.testing.assert_close(f["pose"][0], torch.tensor([1.1, 0.0, 0.0]))
    torch.testing.assert_close(f["size"][0], torch.tensor([0.4, 0.7]))
    assert f["contact_logit"].tolist() == [10.0, -10.0, -10.0]
    assert f["static_logit"].tolist() == [10.0, 0.0, 0.0]
    # Detection: the smoothed speed falls below 0.4 · 0.3 m/s about 12 steps after the stop
    # (0.3 · (1 − α)^n < 0.12 with α = 0.04 / 0.54), then 0.4 s (10 steps) of onset.
    opened = out["contact_logit"][0, :, 0] > 0
    first = int(opened.float().argmax())
    assert 50 + 12 + 10 - 3 <= first <= 50 + 12 + 10 + 3
    assert not opened[:first].any() and opened[first:].all()


def test_pushing_robot_makes_the_box_movable_and_carries_it():
    # 2 s free at 0.3 m/s, then 4 s pushing at 0.08 m/s (below the stall line 0.12 m/s).
    pose, cmd = _trajectory([(2.0, 0.3, 0.3), (4.0, 0.08, 0.3)])
    f = _final(run_baseline(pose, cmd))
    x_end = 0.6 + 4.0 * 0.08
    # Progress within the contact exceeds 0.15 m, so movable, with the movable prior length,
    # and it rides just ahead of the robot: centre x_end + 0.3 + 0.2.
    torch.testing.assert_close(f["pose"][0], torch.tensor([x_end + 0.5, 0.0, 0.0]), atol=1e-4, rtol=0)
    torch.testing.assert_close(f["size"][0], torch.tensor([0.4, 1.05]))
    assert f["static_logit"][0] == -10.0
    assert f["contact_logit"].tolist() == [10.0, -10.0, -10.0]


def test_push_that_gets_blocked_places_a_static_box_behind_the_pushed_one():
    # Free, pushing (movable), then blocked for 2 s: the pushed box has hit a box behind it.
    pose, cmd = _trajectory([(2.0, 0.3, 0.3), (4.0, 0.08, 0.3), (2.0, 0.0, 0.3)])
    f = _final(run_baseline(pose, cmd))
    x_end = 0.6 + 4.0 * 0.08
    movable_x = x_end + 0.5
    torch.testing.assert_close(f["pose"][0], torch.tensor([movable_x, 0.0, 0.0]), atol=1e-4, rtol=0)
    # Behind it, touching its far face: centre movable_x + 0.2 (its half width) + 0.2 (the new one's).
    torch.testing.assert_close(f["pose"][1], torch.tensor([movable_x + 0.4, 0.0, 0.0]), atol=1e-4, rtol=0)
    torch.testing.assert_close(f["size"][1], torch.tensor([0.4, 0.7]))
    assert f["contact_logit"].tolist() == [10.0, 10.0, -10.0]
    assert f["static_logit"].tolist() == [-10.0, 10.0, 0.0]


def test_heading_rotates_the_box_placement():
    yaw = math.pi / 2  # walking along +y
    pose, cmd = _trajectory([(2.0, 0.3, 0.3), (3.0, 0.0, 0.3)], yaw=yaw)
    f = _final(run_baseline(pose, cmd))
    torch.testing.assert_close(f["pose"][0], torch.tensor([0.0, 1.1, yaw]), atol=1e-5, rtol=0)


def test_no_detection_without_a_forward_command_or_before_the_test_is_armed():
    # Standing still commanding nothing: never a contact.
    pose, cmd = _trajectory([(4.0, 0.0, 0.0)])
    assert not (run_baseline(pose, cmd)["contact_logit"] > 0).any()
    # Standing still commanding 0.3 m/s from the start: nothing during the first 1.5 s (arming),
    # a contact 0.4 s after.
    pose, cmd = _trajectory([(3.0, 0.0, 0.3)])
    opened = run_baseline(pose, cmd)["contact_logit"][0, :, 0] > 0
    assert int(opened.float().argmax()) == round(1.5 / DT) + round(0.4 / DT) - 1


def test_free_walking_and_backing_off_detect_nothing():
    pose, cmd = _trajectory([(3.0, 0.3, 0.3), (2.0, -0.2, -0.2), (2.0, 0.25, 0.3)])
    assert not (run_baseline(pose, cmd)["contact_logit"] > 0).any()


def test_touching_the_same_box_again_reuses_its_slot():
    # Blocked at x = 0.6, backs off 0.3 m, walks back and is blocked at the same place again.
    pose, cmd = _trajectory([(2.0, 0.3, 0.3), (2.0, 0.0, 0.3), (1.5, -0.2, -0.2), (1.0, 0.3, 0.3), (2.0, 0.0, 0.3)])
    f = _final(run_baseline(pose, cmd))
    assert f["contact_logit"].tolist() == [10.0, -10.0, -10.0]
    # A block 1 m further on is another obstacle.
    pose, cmd = _trajectory([(2.0, 0.3, 0.3), (2.0, 0.0, 0.3), (2.0, 0.0, 0.0), (4.0, 0.3, 0.3), (2.0, 0.0, 0.3)])
    f = _final(run_baseline(pose, cmd))
    assert f["contact_logit"].tolist() == [10.0, 10.0, -10.0]
    assert f["pose"][1, 0] - f["pose"][0, 0] == pytest.approx(4.0 * 0.3, abs=1e-4)


def test_unopened_slots_hold_the_prior_box_ahead_of_the_robot_now():
    pose, cmd = _trajectory([(1.0, 0.3, 0.3)])
    f = _final(run_baseline(pose, cmd))
    x = 0.3 * 1.0
    torch.testing.assert_close(f["pose"], torch.tensor([[x + 0.5, 0.0, 0.0]] * 3), atol=1e-5, rtol=0)
    torch.testing.assert_close(f["size"], torch.tensor([[0.4, 0.875]] * 3))


def test_streaming_module_matches_offline_and_resets_per_stream():
    blocked, cmd_b = _trajectory([(2.0, 0.3, 0.3), (3.0, 0.0, 0.3)])
    free, cmd_f = _trajectory([(5.0, 0.3, 0.3)])
    pose, cmd = torch.cat([blocked, free]), torch.cat([cmd_b, cmd_f])
    offline = run_baseline(pose, cmd)
    est = StallBaseline(batch_size=2)
    T = pose.shape[1]
    for t in range(T):
        td = TensorDict({"pose": pose[:, t], "command": cmd[:, t],
                         "is_init": torch.full((2, 1), t == 0)}, [2])
        out = est(td)
    torch.testing.assert_close(out["baseline", "pose"], offline["pose"][:, -1])
    assert out["baseline", "contact_logit"][:, 0].tolist() == [10.0, -10.0]
    # Resetting stream 0 only clears its estimate; stream 1 keeps its state.
    est.reset(torch.tensor([True, False]))
    assert not est.opened[0].any() and int(est.t[0]) == 0 and int(est.t[1]) == T


def test_inputs_are_checked():
    est = StallBaseline(batch_size=2)
    with pytest.raises(ValueError, match=r"'pose' must be shaped \(2, 3\)"):
        est.step(torch.zeros(3, 3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="lacks"):
        est(TensorDict({"pose": torch.zeros(2, 3)}, [2]))
    with pytest.raises(ValueError, match="reset mask must have 2 entries"):
        est.reset(torch.ones(3, dtype=torch.bool))
    with pytest.raises(ValueError, match="BaselineConfig.speed_tau must be positive"):
        BaselineConfig(speed_tau=0.0)
    with pytest.raises(ValueError, match=r"\(B, T, 3\)"):
        run_baseline(torch.zeros(2, 3), torch.zeros(2, 3))
