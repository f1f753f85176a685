"""build_env from a recipe's env section (probe.envs.factory)."""
import numpy as np
import pytest

from probe.envs.factory import EnvConfig, build_env
from probe.envs.scenes import SceneConfig


def test_scene_ranges_reach_the_sampler():
    cfg = EnvConfig(task="navigation", num_envs=4, nthread=1, difficulty=["hard"],
                    scene=SceneConfig(movable_length=(1.4, 1.7)))
    env = build_env(cfg, seed=0)
    lengths = [env.task.sample_scene(np.random.RandomState(k)).l[0] for k in range(20)]
    assert min(lengths) >= 1.4 and max(lengths) <= 1.7
    # The episodes the batch starts on use the same ranges.
    env.reset()
    assert all(1.4 <= ep.scene.l[0] <= 1.7 for ep in env.sim.episodes)


def test_default_scene_is_the_evaluations():
    env = build_env(EnvConfig(task="navigation", num_envs=1, nthread=1), seed=0)
    assert env.task.scene_config == SceneConfig()


@pytest.mark.parametrize("scene, message", [
    (SceneConfig(goal_x=3.0), "env.scene: half_width 1.0 and goal_x 3.0 must be the corridor's"),
    (SceneConfig(half_width=0.9), "env.scene: half_width 0.9 and goal_x 3.4 must be the corridor's"),
])
def test_scene_must_match_the_corridor(scene, message):
    with pytest.raises(ValueError, match=message):
        build_env(EnvConfig(task="navigation", num_envs=1, nthread=1, scene=scene), seed=0)


def test_locomotion_takes_no_scene():
    with pytest.raises(ValueError, match="env.scene: locomotion"):
        build_env(EnvConfig(task="locomotion", num_envs=1, nthread=1, difficulty=None, scene=SceneConfig()), seed=0)
