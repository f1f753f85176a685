import dataclasses

import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, TransformedEnv, set_exploration_type

from probe.envs import DomainRandomization, make_env
from probe.policies.controller import HierarchyController
from probe.policies.hierarchy import NavigationEnv
from probe.policies.locomotion import LocoPolicy, LocoPolicyConfig, loc_transforms
from probe.policies.navigation import NavPolicy, NavPolicyConfig, nav_transforms


def _policies():
    torch.manual_seed(0)
    loc = LocoPolicy(LocoPolicyConfig(actor_hidden=[16], critic_hidden=[16], adaptation_hidden=[16]))
    nav = NavPolicy(NavPolicyConfig(actor_hidden=[16], critic_hidden=[16]))
    # A visible policy: non-trivial outputs, so a mismatch in inputs would show in the actions.
    for p in list(loc.mean_net.mlp.parameters()) + list(nav.actor_net.parameters()):
        p.data.normal_(0, 0.3)
    return loc.eval(), nav.eval()


def _env():
    return make_env("navigation", num_envs=2, difficulty="easy", seed=3, nthread=1,
                    dr=DomainRandomization(enabled=False))


def test_controller_reproduces_the_training_hierarchy():
    loc, nav = _policies()
    steps = 6
    # 1. The training path: NavigationEnv + transforms, π_nav deterministic.
    train = TransformedEnv(NavigationEnv(TransformedEnv(_env(), loc_transforms(30)), loc.policy),
                           nav_transforms(nav.config))
    td = train.reset()
    ref = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(steps):
            td = train.step(nav.actor(td))["next"]
            ref.append(td["low_level", "joint_pos"].clone())
    # 2. The controller on the raw 50 Hz env with the same seed.
    env = _env()
    ctrl = HierarchyController(loc, nav)
    td = env.reset()
    td.set("is_init", torch.ones(2, 1, dtype=torch.bool))
    got = []
    for k in range(2 * steps):
        td = ctrl(td)
        td = env.step(td)
        nxt = td["next"]
        got.append(nxt["joint_pos"].clone())
        td = td.exclude("next").update(nxt)
        td.set("is_init", torch.zeros(2, 1, dtype=torch.bool))
    got = torch.stack(got, 1).view(2, steps, 2, 12)
    assert torch.allclose(torch.stack(ref, 1), got, atol=1e-5)


def test_controller_resets_its_histories_at_episode_start():
    loc, nav = _policies()
    ctrl = HierarchyController(loc, nav)
    env = _env()
    td = env.reset()
    td.set("is_init", torch.ones(2, 1, dtype=torch.bool))
    td = ctrl(td)
    assert td["hier", "t"].tolist() == [1, 1]
    td.set("is_init", torch.tensor([[True], [False]]))
    td = ctrl(td)
    assert td["hier", "t"].tolist() == [1, 2]
    assert td["hier", "nav_buffer"][0, :-1].abs().sum() == 0  # env 0 restarted: only its newest step
    assert td["command"].abs().max() <= 0.4


def test_collection_refuses_the_sighted_oracle(tmp_path):
    import pytest

    from probe.checkpoint import CheckpointError, save_checkpoint
    from probe.data.controllers import PolicyConfig, make_controller

    loc, _ = _policies()
    oracle = NavPolicy(NavPolicyConfig(actor_hidden=[16], critic_hidden=[16], privileged_actor=True))
    with pytest.raises(ValueError, match="HierarchyController: this π_nav is the sighted oracle"):
        HierarchyController(loc, oracle)
    # Through collection's factory (what `probe run collect` calls): one named line, a CheckpointError.
    loc_path, oracle_path = str(tmp_path / "pi_loc.pt"), str(tmp_path / "oracle.pt")
    save_checkpoint(loc_path, "locomotion", {"policy": dataclasses.asdict(loc.config)}, {"policy": loc.state_dict()})
    save_checkpoint(oracle_path, "navigation", {"policy": oracle.config_dict()}, {"policy": oracle.state_dict()})
    policy = PolicyConfig(id="o", controller="probe.policies.controller:make_hierarchy_controller",
                          checkpoint=oracle_path, params={"loc_checkpoint": loc_path})
    with pytest.raises(CheckpointError, match=r"^\S*oracle\.pt: a sighted oracle π_nav \(policy\.privileged_actor\)"):
        make_controller(policy, _env())
