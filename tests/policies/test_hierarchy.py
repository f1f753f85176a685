import torch
from torchrl.envs import ExplorationType, TransformedEnv, set_exploration_type

from probe.envs import DomainRandomization, make_env
from probe.policies.hierarchy import NavigationEnv, nav_observation
from probe.policies.locomotion import LocoPolicy, LocoPolicyConfig, loc_transforms


class _CountingPolicy(torch.nn.Module):
    """Stand-in π_loc: zero joint offsets, and it records the commands it was given."""

    def __init__(self):
        super().__init__()
        self.commands = []

    def forward(self, td):
        self.commands.append(td["command"].clone())
        td.set("action", torch.zeros(td.batch_size[0], 12))
        return td


def _env(b=2, decimation=2, time_limit=60.0):
    base = TransformedEnv(make_env("navigation", num_envs=b, difficulty="easy", seed=0, time_limit=time_limit,
                                   dr=DomainRandomization(enabled=False)), loc_transforms(30))
    low = _CountingPolicy()
    return NavigationEnv(base, low, decimation=decimation), low


def test_two_low_level_steps_per_nav_step_and_commands_clamped():
    env, low = _env()
    td = env.reset()
    td["command"] = torch.tensor([[0.9, -0.9, 0.2], [0.1, 0.0, -1.0]])
    out = env.step(td)["next"]
    assert len(low.commands) == 2  # 50 Hz under 25 Hz
    clamped = torch.tensor([[0.4, -0.4, 0.2], [0.1, 0.0, -0.4]])
    assert all(torch.equal(c, clamped) for c in low.commands)
    assert out["low_level", "joint_pos"].shape == (2, 2, 12)
    assert torch.allclose(out["elapsed"], torch.full((2, 1), 0.04))
    assert abs(env.dt - 0.04) < 1e-9
    # The command reaches the 50 Hz env and comes back as the previous command in nav_obs.
    assert torch.allclose(out["low_level", "command"][:, 1], clamped)
    assert torch.allclose(out["nav_obs"][:, 5:], 2.5 * clamped)


def test_reward_is_the_sum_of_the_low_level_rewards():
    env, _ = _env(b=1)
    td = env.reset()
    td["command"] = torch.zeros(1, 3)
    out = env.step(td)["next"]
    # At the start pose: distance 3.4 m, time: two 0.02 s steps of the authors' per-second scales.
    expected = 2 * 0.02 * (-0.03 * 3.4 - 0.01)
    assert abs(float(out["reward"]) - expected) < 2e-3
    # Its terms are summed over the same two substeps: they add up to it.
    assert abs(float(out["reward_terms", "time"]) - 2 * 0.02 * -0.01) < 1e-7
    assert abs(float(out["reward_terms", "distance"]) - 2 * 0.02 * -0.03 * 3.4) < 2e-3
    assert abs(sum(float(v) for v in out["reward_terms"].values()) - float(out["reward"])) < 1e-7


def test_an_episode_ending_at_the_first_substep_reports_that_substep():
    # 3 control steps of 20 ms: the time limit falls on the first substep of the second nav step.
    env, _ = _env(b=2, time_limit=0.06)
    td = env.reset()
    td["command"] = torch.zeros(2, 3)
    first = env.step(td)["next"]
    assert not first["done"].any()
    td = first.clone()
    td["command"] = torch.zeros(2, 3)
    out = env.step(td)["next"]
    assert out["done"].all() and out["truncated"].all()
    assert torch.allclose(out["elapsed"], torch.full((2, 1), 0.06))  # not the 0.08 of the second substep
    assert torch.equal(out["low_level", "joint_pos"][:, 1], out["low_level", "joint_pos"][:, 0])
    # Only the first substep's reward counts: the timeout (-1, terminal) and the distance and time
    # terms over one 0.02 s step; the second substep would add another 0.02 s of them.
    expected = -1.0 + 0.02 * (-0.03 * (3.4 - out["pose"][:, :1]) - 0.01)
    assert torch.allclose(out["reward"], expected, atol=1e-5)
    # So do its terms: one 0.02 s of the time term, and the timeout.
    assert torch.allclose(out["reward_terms", "time"], torch.full((2, 1), 0.02 * -0.01))
    assert torch.equal(out["reward_terms", "timeout"], torch.full((2, 1), -1.0))


def test_nav_observation_scaling():
    obs = nav_observation(torch.tensor([[2.0, 0.5, torch.pi / 2]]), torch.tensor([[0.2, -0.4, 0.0]]),
                          torch.tensor([[0.4, 0.0, -0.4]]))
    assert torch.allclose(obs, torch.tensor([[0.5, 0.5, 0.5, 0.5, -1.0, 1.0, 0.0, -1.0]]))


def test_batched_hierarchy_with_the_real_policy_class():
    env, _ = _env(b=3)
    pol = LocoPolicy(LocoPolicyConfig(actor_hidden=[16], critic_hidden=[16], adaptation_hidden=[16]))
    env.loc_policy = pol.policy
    td = env.reset()
    for _ in range(3):
        td["command"] = torch.full((3, 3), 0.2)
        td = env.step(td)["next"]
    assert td["low_level", "joint_torque"].shape == (3, 2, 12)
    assert torch.isfinite(td["low_level", "joint_torque"]).all()


# ----------------------------------------------------------------------------- build_hierarchy
import dataclasses  # noqa: E402

import pytest  # noqa: E402

from probe.checkpoint import save_checkpoint  # noqa: E402
from probe.envs.factory import EnvConfig  # noqa: E402
from probe.policies.controller import ForwardCommand, RoundRobinNavigator  # noqa: E402
from probe.policies.hierarchy import build_hierarchy  # noqa: E402
from probe.policies.navigation import DeployedNav, NavPolicy, NavPolicyConfig  # noqa: E402

_TINY_LOC = LocoPolicyConfig(actor_hidden=[16], critic_hidden=[16], adaptation_hidden=[16])


def _env_cfg(**kw):
    return EnvConfig(**{"task": "navigation", "num_envs": 2, "nthread": 1, "difficulty": ["easy"],
                        "domain_randomization": False, **kw})


def _loc_ckpt(tmp_path, **kw):
    cfg = dataclasses.replace(_TINY_LOC, **kw)
    path = str(tmp_path / "pi_loc.pt")
    save_checkpoint(path, "locomotion", {"policy": dataclasses.asdict(cfg)}, {"policy": LocoPolicy(cfg).state_dict()})
    return path


def _nav_ckpt(tmp_path, name, **kw):
    pol = NavPolicy(NavPolicyConfig(actor_hidden=[8], critic_hidden=[8], **kw), n_slots=3)
    path = str(tmp_path / f"{name}.pt")
    save_checkpoint(path, "navigation", {"policy": pol.config_dict()}, {"policy": pol.state_dict()})
    return path


def test_build_hierarchy_scripted_is_the_trot_under_forward_command():
    h = build_hierarchy(_env_cfg(), 0, loc_checkpoint=None, scripted_speed=0.2)
    assert isinstance(h.navigator, ForwardCommand) and h.navigator.speed == 0.2
    assert isinstance(h.env, NavigationEnv) and h.env.base.base_env is h.probe_env
    assert abs(h.dt - 0.04) < 1e-9 and h.loc is None
    td = h.env.step(h.navigator(h.env.reset()))["next"]
    # At the start heading (yaw 0) the command is (0.2, 0, 0), and it reaches the 50 Hz env.
    assert torch.allclose(td["low_level", "command"][:, 1], torch.tensor([[0.2, 0.0, 0.0]] * 2))


def test_build_hierarchy_round_robin_over_checkpoints(tmp_path):
    loc = _loc_ckpt(tmp_path)
    paths = [_nav_ckpt(tmp_path, "a"), _nav_ckpt(tmp_path, "b")]
    h = build_hierarchy(_env_cfg(), 0, loc_checkpoint=loc, nav_checkpoints=paths)
    assert isinstance(h.navigator, RoundRobinNavigator) and len(h.navs) == 2
    td = h.env.reset()
    assert td["nav_history"].shape == (2, 600)
    assert "nav_critic_obs" not in td.keys()  # blind deployed π_nav: no ground truth computed
    td.set("policy_index", torch.tensor([0, 1]))
    assert h.navigator(td)["command"].shape == (2, 3)
    one = build_hierarchy(_env_cfg(), 0, loc_checkpoint=loc, nav_checkpoints=paths[:1])
    assert isinstance(one.navigator, DeployedNav)  # one π_nav: no policy_index needed


def test_build_hierarchy_nav_policy_factory_gets_the_env_slot_count(tmp_path):
    seen = []

    def make(n_slots):
        seen.append(n_slots)
        return NavPolicy(NavPolicyConfig(actor_hidden=[8], critic_hidden=[8]), n_slots=n_slots)

    h = build_hierarchy(_env_cfg(), 0, loc_checkpoint=_loc_ckpt(tmp_path), nav_policy=make)
    assert seen == [h.probe_env.n_slots] and h.navigator.actor is h.navs[0].actor
    assert "nav_critic_obs" in h.env.reset().keys()
    bare = build_hierarchy(_env_cfg(), 0, loc_checkpoint=_loc_ckpt(tmp_path))
    assert bare.navigator is None and isinstance(bare.env, NavigationEnv)


def test_build_hierarchy_refuses_mismatches(tmp_path):
    with pytest.raises(ValueError, match="action_scale 0.3"):
        build_hierarchy(_env_cfg(), 0, loc_checkpoint=_loc_ckpt(tmp_path, action_scale=0.3))
    loc = _loc_ckpt(tmp_path)
    paths = [_nav_ckpt(tmp_path, "a"), _nav_ckpt(tmp_path, "b", stride=5)]
    with pytest.raises(ValueError, match="b.pt: π_nav history .* stride 5"):
        build_hierarchy(_env_cfg(), 0, loc_checkpoint=loc, nav_checkpoints=paths)
    with pytest.raises(ValueError, match="not both"):
        build_hierarchy(_env_cfg(), 0, loc_checkpoint=loc, nav_checkpoints=paths[:1],
                        nav_policy=NavPolicy(NavPolicyConfig(), n_slots=3))
    with pytest.raises(ValueError, match="needs π_loc"):
        build_hierarchy(_env_cfg(), 0, loc_checkpoint=None, nav_checkpoints=paths[:1])
    # Table I, the demo and the viewer build through here: the sighted oracle is a reference only.
    from probe.checkpoint import CheckpointError

    oracle = _nav_ckpt(tmp_path, "oracle", privileged_actor=True)
    with pytest.raises(CheckpointError, match=r"^\S*oracle\.pt: a sighted oracle π_nav \(policy\.privileged_actor\)"):
        build_hierarchy(_env_cfg(), 0, loc_checkpoint=loc, nav_checkpoints=[paths[0], oracle])


def _rollout(h, steps, generic=False):
    """A fixed rollout: π_nav deterministic, scene 1 reset by hand at step 4, auto resets after ends."""
    from torchrl.envs.utils import step_mdp

    if generic:
        h.env.base_env._fused = None  # the TorchRL-composed path: base.step with π_loc's transforms
    out = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = h.env.reset()
        for i in range(steps):
            td = h.env.step(h.navigator(td))
            out.append(td.clone())
            td = step_mdp(td)
            done = td["done"].clone()
            if i == 4:
                done[1] = True
            if done.any():
                td.set("_reset", done)
                td = h.env.reset(td)
    return torch.stack(out)


def test_fused_hierarchy_step_equals_the_composed_one_bit_for_bit(tmp_path):
    torch.manual_seed(0)
    loc_cfg = _TINY_LOC
    loc = LocoPolicy(loc_cfg)
    for p in loc.mean_net.mlp.parameters():  # away from the near-zero init: π_loc's output must matter
        p.data.normal_(0, 0.3)
    loc_path = str(tmp_path / "pi_loc.pt")
    save_checkpoint(loc_path, "locomotion", {"policy": dataclasses.asdict(loc_cfg)}, {"policy": loc.state_dict()})
    nav = NavPolicy(NavPolicyConfig(actor_hidden=[8], critic_hidden=[8]), n_slots=3)
    for p in nav.actor_net.parameters():
        p.data.normal_(0, 0.1)
    nav_path = str(tmp_path / "nav.pt")
    save_checkpoint(nav_path, "navigation", {"policy": nav.config_dict()}, {"policy": nav.state_dict()})
    # 0.3 s = 15 control steps: every episode ends at the first substep of a nav step.
    cfg = _env_cfg(num_envs=3, difficulty=["easy", "hard"], domain_randomization=True, time_limit=0.3)
    fused = build_hierarchy(cfg, 4, loc_checkpoint=loc_path, nav_checkpoints=[nav_path])
    composed = build_hierarchy(cfg, 4, loc_checkpoint=loc_path, nav_checkpoints=[nav_path])
    assert fused.env.base_env._fused == 30
    a, b = _rollout(fused, 12), _rollout(composed, 12, generic=True)
    assert a["next", "done"].any() and a["next", "low_level", "joint_pos"].std() > 0
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    # The deployed π_nav is the actor's deterministic command.
    td = a[-1].select("nav_history").clone()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(nav.deployed(td.clone())["command"], nav.actor(td.clone())["command"])


def test_build_hierarchy_freezes_the_imports_and_leaves_the_stacks_collectable():
    import gc

    cfg = _env_cfg(num_envs=1, difficulty=["easy"])
    for _ in range(2):  # the first build may leave caches alive, which the second freezes
        build_hierarchy(cfg, 0, loc_checkpoint=None)
    frozen = gc.get_freeze_count()
    assert frozen > 100_000  # the imports: dm_control, MuJoCo, torch, TorchRL
    build_hierarchy(cfg, 0, loc_checkpoint=None)
    assert gc.get_freeze_count() == frozen  # the previous stack was garbage: collected, not frozen
