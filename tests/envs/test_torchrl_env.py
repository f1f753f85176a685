import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from probe.envs import DomainRandomization, make_env


@pytest.mark.parametrize("task,kwargs", [("navigation", {"difficulty": "hard"}), ("locomotion", {})])
def test_specs(task, kwargs):
    env = make_env(task, num_envs=3, seed=0, **kwargs)
    check_env_specs(env, seed=0)
    td = env.rollout(4, break_when_any_done=False)
    assert td.batch_size == torch.Size([3, 4])
    for key in ("joint_pos", "joint_vel", "joint_torque", "pose", "gravity"):
        assert td["next", key].dtype == torch.float32
    assert td["next", "obstacles", "pose"].shape[-2:] == (env.n_slots, 3)


def _rollout(seed, steps=40):
    env = make_env("navigation", num_envs=3, difficulty=("easy", "medium", "hard"), seed=seed)
    gen = torch.Generator().manual_seed(0)
    actions = 0.3 * torch.randn(steps, 3, 12, generator=gen)
    td = env.reset()
    out = []
    for a in actions:
        td["action"] = a
        td = env.step(td)
        out.append(td["next"].clone())
        td = td["next"]
    return torch.stack(out)


def test_seed_reproduces_the_rollout_bit_for_bit():
    a, b = _rollout(5), _rollout(5)
    assert (a == b).all()
    c = _rollout(6)
    assert not torch.equal(a["obstacles", "pose"][0], c["obstacles", "pose"][0])


def test_scene_depends_only_on_its_own_seed():
    e2 = make_env("navigation", num_envs=2, difficulty="hard", seed=9)
    e4 = make_env("navigation", num_envs=4, difficulty="hard", seed=9)
    p2 = e2.reset()["obstacles", "pose"]
    # Scene b's episodes come from mix(seed, b, k): scenes 0 and 1 are the same whatever B is.
    assert torch.equal(p2, e4.reset()["obstacles", "pose"][:2])


def _standing_with_pushes(num_envs, steps=500):
    """Scenes at the default pose (action 0) with a push every 1 s on average; auto-resets."""
    env = make_env("navigation", num_envs=num_envs, difficulty="hard", seed=7,
                   dr=DomainRandomization(push_interval_s=1.0))
    pushes = np.zeros(num_envs, np.int64)
    add = env.sim.add_base_velocity

    def counted(hit, dv):
        pushes[:] += hit
        add(hit, dv)

    env.sim.add_base_velocity = counted
    td = env.reset()
    out = []
    for _ in range(steps):
        td["action"] = torch.zeros(num_envs, 12)
        td, nxt = env.step_and_maybe_reset(td)
        out.append(td["next"].exclude("reward_terms").clone())
        td = nxt
    return torch.stack(out, 1), pushes, env


def test_pushes_and_resets_of_a_scene_do_not_depend_on_the_batch():
    one, p1, _ = _standing_with_pushes(1)
    four, p4, _ = _standing_with_pushes(4)
    eight, p8, env8 = _standing_with_pushes(8)
    assert p1[0] > 0 and (p4 > 0).all()  # the pushes under test did happen
    assert (one[0] == four[0]).all()
    assert (four == eight[:4]).all()
    assert (p4 == p8[:4]).all()
    assert env8.episode_count.min() >= 1


def test_partial_reset_keeps_other_scenes():
    env = make_env("navigation", num_envs=2, difficulty="hard", seed=1)
    td = env.reset()
    for _ in range(5):
        td["action"] = torch.zeros(2, 12)
        td = env.step(td)["next"]
    before = td["pose"].clone()
    td["_reset"] = torch.tensor([[True], [False]])
    after = env.reset(td)
    assert torch.equal(after["pose"][1], before[1])
    assert torch.allclose(after["pose"][0], torch.zeros(3))
    assert after["elapsed"][0, 0] == 0 and after["elapsed"][1, 0] > 0


def test_physics_blowup_resets_one_scene_and_spares_the_rest():
    env = make_env("navigation", num_envs=3, difficulty="hard", seed=2, dr=DomainRandomization(enabled=False))
    td = env.reset()
    td["action"] = torch.zeros(3, 12)
    td = env.step(td)["next"]
    clean = make_env("navigation", num_envs=3, difficulty="hard", seed=2, dr=DomainRandomization(enabled=False))
    ref = clean.reset()
    ref["action"] = torch.zeros(3, 12)
    ref = clean.step(ref)["next"]
    # Poison scene 1: an absurd velocity makes MuJoCo's integrator diverge.
    env.sim.state[1, env.sim._qvel] = 1e12
    clean_state = env.sim.state[[0, 2]].copy()
    td["action"] = torch.zeros(3, 12)
    out = env.step(td)["next"]
    ref["action"] = torch.zeros(3, 12)
    ref = clean.step(ref)["next"]
    assert out["physics_blowup"].squeeze(-1).tolist() == [False, True, False]
    assert out["truncated"].squeeze(-1).tolist() == [False, True, False]
    assert env.blowup_count == 1
    assert torch.isfinite(out["joint_pos"]).all()
    # The other scenes evolve exactly as in an untouched env.
    assert torch.equal(out["pose"][[0, 2]], ref["pose"][[0, 2]])
    assert not np.array_equal(env.sim.state[[0, 2]], clean_state)
    # The next reset of the blown-up scene gives a clean episode.
    out["_reset"] = out["done"].clone()
    again = env.reset(out)
    assert torch.allclose(again["pose"][1], torch.zeros(3)) and torch.isfinite(again["joint_vel"]).all()


def test_navigation_command_enters_through_the_tensordict():
    env = make_env("navigation", num_envs=2, difficulty="easy", seed=0)
    td = env.reset()
    td["action"] = torch.zeros(2, 12)
    td["command"] = torch.tensor([[0.3, 0.0, 0.1], [0.9, -0.9, 0.0]])  # out of range: clamped
    out = env.step(td)["next"]
    assert torch.allclose(out["command"], torch.tensor([[0.3, 0.0, 0.1], [0.4, -0.4, 0.0]]))


def test_locomotion_commands_are_sampled_in_range():
    env = make_env("locomotion", num_envs=8, seed=3)
    cmd = env.reset()["command"]
    assert (cmd.abs() <= 0.4).all() and cmd.abs().sum() > 0


def test_packed_step_is_the_step_output_and_its_columns_tile_it():
    env_a = make_env("navigation", num_envs=2, difficulty="hard", seed=3)
    env_b = make_env("navigation", num_envs=2, difficulty="hard", seed=3)
    start = env_a.reset()
    env_b.reset()
    action, command = torch.full((2, 12), 0.1), torch.tensor([[0.3, 0.0, 0.1], [0.2, 0.1, 0.0]])
    td = env_a.step(start.update({"action": action, "command": command}))["next"]
    flat, flags = env_b.step_packed(action, command)
    assert flat.dtype == torch.float32 and flags.dtype == torch.bool
    out = env_b.output_tensordict(flat, flags)
    assert set(out.keys(True, True)) == set(td.keys(True, True))
    for key in td.keys(True, True):
        assert torch.equal(out[key], td[key]), key
    # The columns cover each tensor once, in order: 3 slots of pose (3) and size (2), 6 reward terms.
    for cols, width in ((env_b.float_columns, flat.shape[1]), (env_b.flag_columns, flags.shape[1])):
        edges = [(c.start, c.stop) for c in cols.values()]
        assert edges[0][0] == 0 and edges[-1][1] == width
        assert all(a[1] == b[0] for a, b in zip(edges, edges[1:]))
    assert env_b.float_columns["obstacles", "pose"].stop - env_b.float_columns["obstacles", "pose"].start == 9
    # The 6 reward terms and the reward close the float row, in one slice.
    assert env_b.reward_columns == slice(flat.shape[1] - 7, flat.shape[1])
    assert torch.equal(flat[:, env_b.reward_columns][:, -1:], td["reward"])
    sub = env_b.output_tensordict(flat, flags, keys=("pose", "obstacles"), with_reward=False)
    assert set(sub.keys()) == {"pose", "obstacles"}
