"""A new PROBE task defined outside the package: a wider corridor with cylindrical pillars.

    python examples/pillar_corridor.py                        # 8 scenes, 20 s each
    python examples/pillar_corridor.py --num-envs 2 --seconds 2 --output /tmp/pillars.pt

``PillarCorridor`` subclasses the composer :class:`probe.envs.Navigation` task:

* the corridor is 3 m wide instead of 2 m (``CorridorConfig(half_width=1.5)``);
* the static obstacles are cylinders (pillars) instead of boxes: their geoms are switched to
  ``type="cylinder"`` before the scene is compiled, ``sample_scene`` gives them a diameter,
  and ``write_episode`` writes cylinder sizes into the compiled model (the stock writer knows
  boxes only). The movable obstacle stays a box.

Everything downstream is unchanged: :class:`probe.envs.ProbeEnv` steps 8 scenes in C threads,
contact labels come from the same MJCF sensors, and the ORM's labels stay boxes: a pillar of
diameter d is labelled by its bounding square (w = l = d).

The script rolls the scripted trot through the scenes (each with its own small yaw rate, so
the paths spread), records 25 Hz frames until each scene's first episode ends, labels contact
windows, and saves a TensorDict [B, T] with the keys of :mod:`probe.data.recording` plus a
``mask`` of valid frames.
"""
from __future__ import annotations

import argparse
import math

import numpy as np
import torch
from tensordict import TensorDict

from probe.envs import CorridorConfig, DomainRandomization, Navigation, ProbeEnv, contact_windows
from probe.policies.gait import TrotGait
from probe.seeding import derive_seeds, seed_everything

PILLAR_DIAMETER = (0.2, 0.35)  # m


class PillarCorridor(Navigation):
    """Navigation in a 3 m wide corridor whose static obstacles are cylinders."""

    def __init__(self, difficulty="hard", **kwargs):
        kwargs.setdefault("corridor", CorridorConfig(half_width=1.5))
        super().__init__(difficulty, **kwargs)
        self.pillar_slots = [k for k, b in enumerate(self.boxes) if b.static]
        for k in self.pillar_slots:
            # Before compilation (ProbeEnv compiles root_entity.mjcf_model): a cylinder geom.
            self.boxes[k].geom.type = "cylinder"
            self.boxes[k].geom.rgba = [0.3, 0.5, 0.9, 1.0]

    def sample_scene(self, random_state):
        scene = super().sample_scene(random_state)
        for k in self.pillar_slots:
            # Draw even for absent slots: the random stream then does not depend on presence.
            d = random_state.uniform(*PILLAR_DIAMETER)
            if scene.present[k]:
                scene.w[k] = scene.l[k] = d  # a pillar's label: its bounding square
        return scene

    def write_episode(self, model, nominal, qpos, qvel, episode, layout):
        super().write_episode(model, nominal, qpos, qvel, episode, layout)
        scene = episode.scene
        for k in self.pillar_slots:
            g = layout.box_geom[k]
            r, half_h = scene.w[k] / 2, scene.h[k] / 2
            # A cylinder's size is (radius, half height); the stock writer wrote box half-sizes.
            model.geom_size[g] = [r, half_h, 0.0]
            model.geom_rbound[g] = math.hypot(r, half_h)
            model.geom_aabb[g] = [0.0, 0.0, 0.0, r, r, half_h]


def collect(num_envs: int, seconds: float, seed: int) -> TensorDict:
    """25 Hz frames [B, T] of the trot walking through ``num_envs`` pillar corridors."""
    task = PillarCorridor("hard", time_limit=seconds, dr=DomainRandomization(push_interval_s=0.0))
    env = ProbeEnv(task, num_envs=num_envs, seed=seed, nthread=2)
    gait = TrotGait(out_key="action")
    rng = np.random.default_rng(int(derive_seeds(seed, 1, stream=100)[0]))
    command = torch.zeros(num_envs, 3)
    command[:, 0] = 0.3
    command[:, 2] = torch.from_numpy(rng.uniform(-0.15, 0.15, num_envs)).float()

    def policy(td):
        td["command"] = command
        return gait(td)

    steps = int(round(seconds / env.dt))
    with torch.no_grad():
        td = env.rollout(steps, policy, break_when_any_done=False)
    keys = ["joint_pos", "joint_vel", "joint_torque", "pose", "obstacles"]
    # Frame j = the observation at control step 2j: the reset observation, then every other "next".
    frames = torch.cat([td[:, :1].select(*keys), td["next"][:, 1::2].select(*keys)], dim=1)
    # Frame j >= 1 is "next" of step 2j - 1; it belongs to the first episode if no step before
    # it ended one (the env restarts a scene right after its episode ends).
    done = td["next", "done"][..., 0]
    first_end = torch.where(done.any(1), done.int().argmax(1), torch.full((num_envs,), steps))
    step_of_frame = (2 * torch.arange(frames.shape[1]) - 1).clamp(min=0)
    mask = step_of_frame[None, :] <= first_end[:, None]
    touched = frames["obstacles", "touched"] & mask[..., None]
    frames.set(("obstacles", "touched"), touched)
    frames.set(("obstacles", "contact"), contact_windows(touched))
    frames.set("mask", mask)
    return frames


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--output", default="pillar_trajectories.pt")
    args = p.parse_args(argv)
    seed_everything(args.seed)
    frames = collect(args.num_envs, args.seconds, args.seed)
    ob = frames["obstacles"]
    for b in range(args.num_envs):
        n = int(frames["mask"][b].sum())
        hit = [("pillar" if bool(ob["static"][b, 0, k]) else "box") + f" {k}"
               for k in range(ob["present"].shape[-1]) if bool(ob["contact"][b, :, k].any())]
        print(f"scene {b}: {n} frames ({n / 25:.1f} s), x {float(frames['pose'][b, n - 1, 0]):.2f} m; "
              f"touched: {', '.join(hit) or 'nothing'}")
    torch.save(frames, args.output)
    print(f"saved {tuple(frames.batch_size)} frames to {args.output}")


if __name__ == "__main__":
    main()
