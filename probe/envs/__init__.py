"""Simulation layer: the Go1, the corridor, boxes, composer tasks and the batched TorchRL env."""
from probe.envs.arena import Corridor, CorridorConfig, FlatGround, PhysicsOptions
from probe.envs.go1 import Go1, PDGains
from probe.envs.labels import LabelConfig, TouchTracker, contact_windows, window_bounds
from probe.envs.props import Box
from probe.envs.scenes import DIFFICULTIES, Scene, SceneConfig, SceneError, sample_scene
from probe.envs.tasks import CommandConfig, DomainRandomization, Locomotion, Navigation
from probe.envs.torchrl_env import ProbeEnv

__all__ = [
    "Box", "CommandConfig", "Corridor", "CorridorConfig", "DIFFICULTIES", "DomainRandomization", "FlatGround",
    "Go1", "LabelConfig", "Locomotion", "Navigation", "PDGains", "PhysicsOptions", "ProbeEnv", "Scene",
    "SceneConfig", "SceneError", "TouchTracker", "contact_windows", "make_env", "sample_scene", "window_bounds",
]


def make_env(task: str = "navigation", num_envs: int = 16, seed: int = 0, nthread: int = 2,
             action_scale: float = 0.25, gait_frequency: float = 3.0, **task_kwargs) -> ProbeEnv:
    """Builds the composer task named ``task`` ("locomotion" or "navigation") and its batched env."""
    tasks = {"locomotion": Locomotion, "navigation": Navigation}
    if task not in tasks:
        raise ValueError(f"unknown task '{task}'; expected one of {sorted(tasks)}")
    return ProbeEnv(tasks[task](**task_kwargs), num_envs=num_envs, seed=seed, nthread=nthread,
                    action_scale=action_scale, gait_frequency=gait_frequency)
