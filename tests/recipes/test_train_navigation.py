import os
from dataclasses import asdict

import torch

from probe.checkpoint import save_checkpoint
from probe.envs.factory import EnvConfig
from probe.policies.locomotion import LocoPolicy, LocoPolicyConfig
from probe.policies.navigation import NavPolicyConfig, load_navigation_policy
from probe.policies.ppo import PPOConfig
from recipes.train_navigation import Config, main


def test_tiny_navigation_training_round_trip(tmp_path):
    loc_cfg = LocoPolicyConfig(actor_hidden=[16], critic_hidden=[16], adaptation_hidden=[16])
    loc_path = str(tmp_path / "pi_loc.pt")
    save_checkpoint(loc_path, "locomotion", {"policy": asdict(loc_cfg)}, {"policy": LocoPolicy(loc_cfg).state_dict()})
    out = str(tmp_path / "nav")
    cfg = Config(output_dir=out, loc_checkpoint=loc_path,
                 env=EnvConfig(task="navigation", num_envs=2, nthread=1, difficulty=["easy"], time_limit=60.0),
                 policy=NavPolicyConfig(actor_hidden=[16], critic_hidden=[16]),
                 ppo=PPOConfig(steps_per_env=4, total_frames=8, update_threads=1, minibatches=2), checkpoint_every=1)
    main(cfg)
    policy, meta = load_navigation_policy(os.path.join(out, "checkpoint.pt"))
    assert meta["iteration"] == 1 and meta["policy_id"] == "nav1"
    assert policy.config.actor_hidden == [16]


def test_device_cpu_trains_the_weights_of_a_config_without_the_key(tmp_path, checkpoint_tensors):
    loc_cfg = LocoPolicyConfig(actor_hidden=[16], critic_hidden=[16], adaptation_hidden=[16])
    loc_path = str(tmp_path / "pi_loc.pt")
    torch.manual_seed(0)
    save_checkpoint(loc_path, "locomotion", {"policy": asdict(loc_cfg)}, {"policy": LocoPolicy(loc_cfg).state_dict()})

    def run(out, **kw):
        main(Config(output_dir=str(out), loc_checkpoint=loc_path,
                    env=EnvConfig(task="navigation", num_envs=2, nthread=1, difficulty=["easy"], time_limit=60.0),
                    policy=NavPolicyConfig(actor_hidden=[16], critic_hidden=[16]),
                    ppo=PPOConfig(steps_per_env=4, total_frames=16, update_threads=1, minibatches=2),
                    checkpoint_every=1, **kw))
        return torch.load(out / "checkpoint.pt", weights_only=False)

    assert Config().device == "cpu"
    a, b = run(tmp_path / "a"), run(tmp_path / "b", device="cpu")
    assert a["meta"]["iteration"] == 2 and "cuda" not in a["state"]
    ta, tb = dict(checkpoint_tensors(a["state"])), dict(checkpoint_tensors(b["state"]))
    assert ta.keys() == tb.keys()
    for k in ta:  # weights, optimiser state, RNGs: on the CPU and bit for bit
        assert ta[k].device.type == "cpu" and torch.equal(ta[k], tb[k]), k
