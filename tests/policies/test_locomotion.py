import os

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, TransformedEnv, set_exploration_type

from probe.checkpoint import CheckpointError, save_checkpoint
from probe.envs import make_env
from probe.policies.gait import trot_offsets
from probe.policies.locomotion import LocoPolicy, LocoPolicyConfig, load_locomotion_policy, loc_transforms

SMALL = LocoPolicyConfig(actor_hidden=[16], critic_hidden=[16], adaptation_hidden=[16])
SHIPPED = os.path.join(os.path.dirname(__file__), "..", "..", "probe", "checkpoints", "locomotion", "pi_loc.pt")


def _inputs(b=4):
    g = torch.Generator().manual_seed(0)
    return TensorDict({"loc_history": torch.randn(b, 30 * 39, generator=g), "loc_obs": torch.randn(b, 50, generator=g),
                       "clock": torch.randn(b, 8, generator=g), "command": torch.rand(b, 3, generator=g) * 0.8 - 0.4}, [b])


def test_a_fresh_policy_plays_the_scripted_trot():
    torch.manual_seed(0)
    policy = LocoPolicy(SMALL)
    td = _inputs()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy.policy(td)
    expected = trot_offsets(td["clock"], td["command"], SMALL.trot())
    assert (out["action"] - expected).abs().max() < 0.05  # last layer starts near zero
    assert out["z_phys"].shape == (4, 6)


def test_deployed_is_the_policy_mean_and_holds_no_weights_of_its_own():
    torch.manual_seed(0)
    policy = LocoPolicy(SMALL)
    for p in policy.mean_net.mlp.parameters():  # away from the near-zero init, so the residual counts
        p.data.normal_(0.0, 0.3)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = policy.policy(_inputs())["action"]
        out = policy.deployed(_inputs())
    assert torch.equal(out["action"], expected)
    assert "action_log_prob" not in out.keys() and "scale" not in out.keys()
    assert not any(k.startswith("deployed") for k in policy.state_dict())


def test_the_student_is_trained_by_regression_only():
    policy = LocoPolicy(SMALL)
    td = policy.adaptation(_inputs())
    loc = policy.actor(td)["loc"]
    loc.sum().backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in policy.adaptation_net.parameters())


def test_checkpoint_round_trip_and_mismatch(tmp_path):
    torch.manual_seed(0)
    policy = LocoPolicy(SMALL)
    from dataclasses import asdict

    path = str(tmp_path / "pi_loc.pt")
    save_checkpoint(path, "locomotion", {"policy": asdict(SMALL)}, {"policy": policy.state_dict()}, {"seed": 0})
    loaded, meta = load_locomotion_policy(path)
    td = _inputs()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(loaded.policy(td.clone())["action"], policy.policy(td.clone())["action"])
    assert meta["seed"] == 0
    bad = str(tmp_path / "bad.pt")
    wrong = asdict(SMALL) | {"actor_hidden": [32]}
    save_checkpoint(bad, "locomotion", {"policy": wrong}, {"policy": policy.state_dict()})
    with pytest.raises(CheckpointError, match="bad.pt: weights do not match"):
        load_locomotion_policy(bad)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt: not a readable checkpoint"):
        load_locomotion_policy(str(junk))
    with pytest.raises(CheckpointError, match="nowhere.pt: checkpoint not found"):
        load_locomotion_policy(str(tmp_path / "nowhere.pt"))


def test_resume_restores_the_exact_state(tmp_path):
    from recipes.train_locomotion import Config, main
    from probe.envs.factory import EnvConfig
    from probe.policies.ppo import PPOConfig

    out = str(tmp_path / "run")
    cfg = Config(output_dir=out, env=EnvConfig(task="locomotion", num_envs=2, difficulty=None, time_limit=20.0,
                                                nthread=1),
                 policy=SMALL, ppo=PPOConfig(steps_per_env=4, total_frames=16, update_threads=1), checkpoint_every=1)
    main(cfg)
    saved = torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)
    assert saved["meta"]["iteration"] == 2 and saved["meta"]["frames"] == 16
    # Resume with a larger budget: it must start from exactly what was saved.
    import probe.policies.trainer as trainer

    seen = {}
    original = trainer.PPOUpdater.update

    def spy(self, batch):
        if not seen:
            seen["weights"] = [p.detach().clone() for p in self.params]
            seen["lr"] = self.lr
            seen["adam_steps"] = [s["step"].clone() for s in self.optim.state.values()]
        return original(self, batch)

    trainer.PPOUpdater.update = spy
    try:
        cfg.resume = True
        cfg.ppo.total_frames = 24
        main(cfg)
    finally:
        trainer.PPOUpdater.update = original
    expected = [v for v in saved["state"]["policy"].values()]
    assert all(torch.equal(a, b) for a, b in zip(seen["weights"], expected))
    assert seen["lr"] == saved["meta"]["lr"]
    assert all(int(s) == int(next(iter(saved["state"]["optim"]["state"].values()))["step"]) for s in seen["adam_steps"])
    assert torch.load(os.path.join(out, "checkpoint.pt"), weights_only=False)["meta"]["iteration"] == 3


@pytest.mark.skipif(not os.path.exists(SHIPPED), reason="no shipped π_loc checkpoint in this checkout")
def test_shipped_policy_walks_forward():
    """At 0.3 m/s forward, the shipped π_loc walks at least 1 m in 10 s without falling."""
    policy, meta = load_locomotion_policy(SHIPPED)
    for key in ("recipe", "git_commit", "seed", "frames", "wall_s", "evaluation"):
        assert key in meta
    from probe.envs.tasks import CommandConfig

    env = make_env("locomotion", num_envs=2, seed=123, commands=CommandConfig(vx=(0.3, 0.3), vy=(0, 0),
                                                                             yaw_rate=(0, 0), zero_prob=0.0))
    env = TransformedEnv(env, loc_transforms(policy.config.history))
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(500):
            td = env.step(policy.policy(td))["next"]
            assert not td["terminated"].any()
    assert (td["pose"][:, 0] > 1.0).all()
