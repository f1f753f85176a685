"""The scripted stand-in controller: seeded per episode, bounded, sidesteps when stalled."""
import math

import pytest
import torch
from tensordict import TensorDict

from probe.data.scripted import ScriptedNavigator, ScriptedNavParams, make_scripted_controller, seeded_uniform


def _td(pose, t, init, seed=(1, 2)):
    b = len(seed)
    return TensorDict({"pose": torch.tensor(pose, dtype=torch.float32).reshape(b, 3),
                       "elapsed": torch.full((b, 1), float(t)),
                       "is_init": torch.full((b, 1), init, dtype=torch.bool),
                       "episode_seed": torch.tensor(seed, dtype=torch.int64)}, [b])


def test_seeded_uniform_is_deterministic_and_in_range():
    s = torch.arange(10000, dtype=torch.int64)
    u = seeded_uniform(s, 1)
    assert torch.equal(u, seeded_uniform(s, 1)) and not torch.equal(u, seeded_uniform(s, 2))
    assert float(u.min()) >= 0 and float(u.max()) < 1
    assert abs(float(u.mean()) - 0.5) < 0.02


def test_per_episode_draws_follow_the_seed():
    p = ScriptedNavParams()
    nav = ScriptedNavigator(p)
    a = nav(_td([0.0] * 6, 0.0, True, seed=(5, 6)))
    b = nav(_td([0.0] * 6, 0.0, True, seed=(5, 7)))
    assert a["scripted", "y_target"][0] == b["scripted", "y_target"][0]
    assert a["scripted", "y_target"][1] != b["scripted", "y_target"][1]
    speed = a["scripted", "speed"]
    assert bool(((speed >= p.speed[0]) & (speed <= p.speed[1])).all())
    assert bool((a["scripted", "y_target"].abs() <= p.lateral).all())


def test_state_is_kept_between_steps_and_reset_on_is_init():
    nav = ScriptedNavigator()
    td = nav(_td([0.0] * 6, 0.0, True))
    td["scripted", "y_target"] = torch.tensor([0.3, -0.3])
    td["is_init"] = torch.tensor([[False], [True]])
    td["elapsed"] = torch.full((2, 1), 0.02)
    out = nav(td)
    assert out["scripted", "y_target"][0] == pytest.approx(0.3)  # carried
    assert out["scripted", "y_target"][1] != pytest.approx(-0.3)  # re-drawn from the seed


def test_heading_loop_hand_computed():
    # At y = y*, heading 0 and yaw 0.2: err = -0.2, wz = yaw_sign * k_yaw * err = -1 * 1.5 * -0.2 = 0.3.
    p = ScriptedNavParams(lateral=0.0)
    td = ScriptedNavigator(p)(_td([0.0, 0.0, 0.2] * 2, 0.0, True))
    assert td["command"][:, 2].tolist() == pytest.approx([0.3, 0.3], abs=1e-6)
    assert td["command"][:, 1].abs().max() == 0  # no sideways command
    # Lateral error 1 m to the left: heading target clipped to max_heading, command clipped to 0.4.
    td = ScriptedNavigator(p)(_td([0.0, -1.0, 0.0] * 2, 0.0, True))
    assert td["command"][:, 2].tolist() == pytest.approx([-0.4, -0.4])
    assert bool((td["command"].abs() <= 0.4 + 1e-6).all())


def test_stall_triggers_a_sidestep():
    p = ScriptedNavParams(stall_window_s=1.0, sidestep_s=0.5, stall_progress=0.1)
    nav = ScriptedNavigator(p)
    td = nav(_td([0.5, 0.0, 0.0] * 2, 0.0, True))
    y0 = td["scripted", "y_target"].clone()
    side0 = td["scripted", "side_dir"].clone()
    # One window later the robot is still at x = 0.5 (blocked) in scene 0, moved 0.5 m in scene 1.
    td["pose"] = torch.tensor([[0.5, 0.0, 0.0], [1.0, 0.0, 0.0]])
    td["elapsed"] = torch.full((2, 1), 1.0)
    td["is_init"] = torch.zeros(2, 1, dtype=torch.bool)
    td = nav(td)
    assert td["command"][0, 0] == pytest.approx(-p.backoff)  # backing off
    assert td["command"][1, 0] > 0
    assert td["scripted", "side_dir"][0] == -side0[0] and td["scripted", "side_dir"][1] == side0[1]
    assert td["scripted", "y_target"][0] == pytest.approx(float(-side0[0]) * p.sidestep_shift)
    assert td["scripted", "y_target"][1] == y0[1]
    # The next check waits for the sidestep plus a window.
    assert td["scripted", "check_t"][0] == pytest.approx(1.0 + p.stall_window_s + p.sidestep_s)


def test_full_controller_writes_command_and_action():
    ctrl = make_scripted_controller()
    td = _td([0.0] * 6, 0.0, True)
    td["clock"] = torch.zeros(2, 8)
    out = ctrl(td)
    assert out["command"].shape == (2, 3) and out["action"].shape == (2, 12)
    assert torch.isfinite(out["action"]).all()
    assert {"command", "action"} <= set(ctrl.out_keys)
    assert math.isfinite(float(out["action"].abs().max()))
