import os
from dataclasses import asdict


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
