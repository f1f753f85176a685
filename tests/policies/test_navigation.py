import torch
from tensordict import TensorDict

from probe.policies.navigation import NavPolicy, NavPolicyConfig, StridedHistory


def test_strided_history_ring_buffer():
    h = StridedHistory(length=7, stride=3, dim=1)  # taps at t, t-3, t-6
    td = TensorDict({"nav_obs": torch.tensor([[1.0], [10.0]])}, [2])
    out = h._reset(None, td.clone())
    assert out["nav_history"].tolist() == [[0.0, 0.0, 1.0], [0.0, 0.0, 10.0]]
    for v in range(2, 9):
        out = h._call(TensorDict({"nav_obs": torch.tensor([[float(v)], [10.0 * v]])}, [2]))
    # After values 1..8 the taps (oldest first) are 2, 5, 8.
    assert out["nav_history"][0].tolist() == [2.0, 5.0, 8.0]
    # A reset of env 1 only clears env 1's past.
    reset = TensorDict({"_reset": torch.tensor([[False], [True]])}, [2])
    out = h._reset(reset, TensorDict({"nav_obs": torch.tensor([[9.0], [-1.0]])}, [2]))
    assert out["nav_history"][1].tolist() == [0.0, 0.0, -1.0]
    assert out["nav_history"][0].tolist() == [2.0, 5.0, 8.0]  # env 0 did not step: its history is unchanged


def test_policy_outputs_stay_in_the_command_range():
    torch.manual_seed(0)
    cfg = NavPolicyConfig(actor_hidden=[8], critic_hidden=[8])
    assert cfg.n_taps == 75
    pol = NavPolicy(cfg, n_slots=3)
    td = TensorDict({"nav_history": 100 * torch.randn(64, 600), "nav_critic_obs": torch.randn(64, 624)}, [64])
    from torchrl.envs import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.RANDOM):
        out = pol.actor(td)
    assert out["command"].abs().max() <= 0.4
    assert pol.critic(td)["state_value"].shape == (64, 1)


def test_oracle_actor_reads_the_boxes_and_the_blind_one_does_not():
    torch.manual_seed(0)
    history = torch.randn(4, 600)
    boxes, other = torch.randn(4, 24), torch.randn(4, 24)  # the same history, other boxes (3 slots × 8)
    for privileged, key, width in ((False, "nav_history", 600), (True, "nav_critic_obs", 624)):
        pol = NavPolicy(NavPolicyConfig(actor_hidden=[8], critic_hidden=[8], privileged_actor=privileged), n_slots=3)
        assert pol.actor_key == key and pol.actor_net[0].in_features == width  # 600 = 75 taps × 8, + 3 × 8
        for p in pol.actor_net.parameters():
            p.data.normal_(0, 0.3)  # the last layer starts near zero; make the inputs show
        cmds = []
        for b in (boxes, other):
            td = TensorDict({"nav_history": history, "nav_critic_obs": torch.cat([history, b], -1)}, [4])
            cmd = pol.deployed(td.clone())["command"]
            assert torch.equal(cmd, pol.actor(td.clone())["command"])  # the deployed actor reads the same key
            cmds.append(cmd)
        assert torch.equal(cmds[0], cmds[1]) is not privileged  # only the oracle's command follows the boxes


def test_load_reads_blind_checkpoints_as_before_and_the_oracle(tmp_path):
    from probe.checkpoint import save_checkpoint
    from probe.policies.navigation import load_navigation_policy

    torch.manual_seed(0)
    blind = NavPolicy(NavPolicyConfig(actor_hidden=[8], critic_hidden=[8]), n_slots=3)
    # A blind policy's config has no privileged_actor: the layout of the shipped checkpoints.
    assert blind.config_dict() == {"history_steps": 750, "stride": 10, "actor_hidden": [8], "critic_hidden": [8],
                                   "init_log_std": -0.5, "n_slots": 3}
    oracle = NavPolicy(NavPolicyConfig(actor_hidden=[8], critic_hidden=[8], privileged_actor=True), n_slots=3)
    assert oracle.config_dict()["privileged_actor"] is True
    cases = {"blind": (blind, blind.config_dict()),
             "blind_flag": (blind, {**blind.config_dict(), "privileged_actor": False}),  # written while c660f08's option existed
             "oracle": (oracle, oracle.config_dict())}
    td = TensorDict({"nav_history": torch.randn(2, 600), "nav_critic_obs": torch.randn(2, 624)}, [2])
    for name, (pol, arch) in cases.items():
        path = str(tmp_path / f"{name}.pt")
        save_checkpoint(path, "navigation", {"policy": arch}, {"policy": pol.state_dict()})
        loaded, _ = load_navigation_policy(path)
        assert loaded.config.privileged_actor is (name == "oracle")
        assert all(torch.equal(a, b) for a, b in zip(loaded.state_dict().values(), pol.state_dict().values()))
        assert torch.equal(loaded.deployed(td.clone())["command"], pol.deployed(td.clone())["command"])


import os

import pytest

_SHIPPED = os.path.join(os.path.dirname(__file__), "..", "..", "probe", "checkpoints")


@pytest.mark.parametrize("policy_id", ["nav1", "nav2", "nav3"])
def test_shipped_policy_reaches_the_goal_in_an_empty_corridor(policy_id):
    if not os.path.exists(os.path.join(_SHIPPED, "navigation", f"{policy_id}.pt")):
        pytest.skip(f"no shipped π_nav checkpoint {policy_id}.pt in this checkout")
    from probe.envs.factory import EnvConfig
    from probe.policies.navigation import load_navigation_policy
    from probe.policies.hierarchy import build_hierarchy
    from torchrl.envs import ExplorationType, set_exploration_type

    policy, _ = load_navigation_policy(os.path.join(_SHIPPED, "navigation", f"{policy_id}.pt"))
    env = build_hierarchy(EnvConfig(task="navigation", num_envs=2, nthread=1, difficulty=["empty"]), 5,
                          loc_checkpoint=os.path.join(_SHIPPED, "locomotion", "pi_loc.pt"), nav_policy=policy).env
    td = env.reset()
    reached = torch.zeros(2, dtype=torch.bool)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(int(30 / 0.04)):  # 30 s
            td = env.step(policy.actor(td))["next"]
            reached |= td["success"].squeeze(-1)
            if reached.all():
                break
    assert reached.all()
