import os
from dataclasses import asdict

import pytest
import torch

import recipes.train_navigation as train_navigation
from probe.checkpoint import save_checkpoint
from probe.envs.factory import EnvConfig
from probe.policies.locomotion import LocoPolicy, LocoPolicyConfig
from probe.policies.navigation import NavPolicyConfig, load_navigation_policy
from probe.policies.ppo import PPOConfig
from probe.config import ConfigError, load_config
from recipes.train_navigation import Config, DifficultyPhase, main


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


def test_difficulties_at_follows_the_schedule_and_the_config_refuses_phases_out_of_order(tmp_path):
    cfg = Config(env=EnvConfig(task="navigation", difficulty=["easy", "medium", "hard"]),
                 difficulty_schedule=[DifficultyPhase(from_frames=100, difficulty=["medium", "hard"]),
                                      DifficultyPhase(from_frames=250, difficulty=["hard"])])
    assert cfg.difficulties_at(0) == ("easy", "medium", "hard")
    assert cfg.difficulties_at(99) == ("easy", "medium", "hard")
    assert cfg.difficulties_at(100) == ("medium", "hard")
    assert cfg.difficulties_at(10_000) == ("hard",)
    path = tmp_path / "bad.yaml"
    path.write_text("difficulty_schedule:\n  - {from_frames: 200, difficulty: [hard]}\n"
                    "  - {from_frames: 200, difficulty: [easy]}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*difficulty_schedule: from_frames must increase.*\[200, 200\]"):
        load_config(Config, path)
    path.write_text("difficulty_schedule:\n  - {from_frames: 200, difficulty: [expert]}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*difficulty_schedule\.0\.difficulty"):
        load_config(Config, path)


def test_difficulty_schedule_switches_the_scenes_mix_at_its_frames_and_after_a_resume(tmp_path, monkeypatch):
    loc_cfg = LocoPolicyConfig(actor_hidden=[16], critic_hidden=[16], adaptation_hidden=[16])
    loc_path = str(tmp_path / "pi_loc.pt")
    save_checkpoint(loc_path, "locomotion", {"policy": asdict(loc_cfg)}, {"policy": LocoPolicy(loc_cfg).state_dict()})
    seen = []
    real = train_navigation.train_ppo

    def spy(**kw):  # records the task's mix each time the hook has run
        hook, task = kw["before_batch"], kw["probe_env"].task

        def recorded(frames):
            hook(frames)
            seen.append((frames, task.difficulties))
        return real(**{**kw, "before_batch": recorded})

    monkeypatch.setattr(train_navigation, "train_ppo", spy)

    def run(total_frames, resume):  # 2 scenes x 4 steps: 8 frames a batch
        main(Config(output_dir=str(tmp_path / "nav"), loc_checkpoint=loc_path, resume=resume,
                    env=EnvConfig(task="navigation", num_envs=2, nthread=1, difficulty=["easy"], time_limit=60.0),
                    difficulty_schedule=[DifficultyPhase(from_frames=8, difficulty=["hard"])],
                    policy=NavPolicyConfig(actor_hidden=[16], critic_hidden=[16]),
                    ppo=PPOConfig(steps_per_env=4, total_frames=total_frames, update_threads=1, minibatches=2),
                    checkpoint_every=1))

    run(16, resume=False)
    assert seen == [(0, ("easy",)), (8, ("hard",)), (16, ("hard",))]
    seen.clear()
    run(24, resume=True)  # the resumed run starts in the phase of its 16 frames
    assert seen[0] == (16, ("hard",))
