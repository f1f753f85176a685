"""Env throughput against raw MuJoCo, on one Hard scene and one trotting action sequence.

    python benchmarks/env_throughput.py [--steps 500] [--batch 128] [--rounds 3]

1. Records an action sequence: the scripted trot at vx = 0.3 m/s walking into the boxes of a Hard
   scene (so the solver works as it does in training, not on a robot standing still).
2. Raw MuJoCo: one MjData of that scene, ``mj_step(nstep=substeps)`` per control step, one core.
3. ProbeEnv at B = 1 and batched at B (both cores), replaying the same actions in the same scene.
Prints control steps/s, each env rate as a ratio to 2 x the raw single-core rate, and last a JSON
line with ``ratio_batched``. The machines are noisy (±30 % between back-to-back runs of the same
loop), so the three measurements are taken in ``rounds`` interleaved rounds, each env rate is
divided by the raw rate of its own round, and the median over rounds is reported.
"""
from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np
import torch

from probe.envs import DomainRandomization, make_env
from probe.envs.go1 import DEFAULT_JOINT_POS
from probe.policies.gait import TrotGait

SCENE_SEED = 7


def make(batch):
    env = make_env("navigation", num_envs=batch, difficulty="hard", seed=0, dr=DomainRandomization(enabled=False))
    # Every scene of the batch gets the same episode: the same Hard scene.
    env.random_states = [np.random.RandomState(SCENE_SEED) for _ in range(batch)]
    return env


def record_actions(steps):
    env = make(1)
    td = env.reset()
    gait = TrotGait(out_key="action")
    actions = []
    for _ in range(steps):
        td["command"] = torch.tensor([[0.3, 0.0, 0.0]])
        td = gait(td)
        actions.append(td["action"].clone())
        td = env.step(td)["next"]
    pose = td["pose"][0]
    touched = td["obstacles", "touched"][0]
    return torch.cat(actions), env, pose, touched


def raw_rate(env, actions):
    sim = env.sim
    model = sim.models[0]
    data = mujoco.MjData(model)
    state0 = sim.state[0].copy()
    sim.reset(np.array([0]), [np.random.RandomState(SCENE_SEED)])
    mujoco.mj_setState(model, data, sim.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    sim.state[0] = state0
    ctrl = DEFAULT_JOINT_POS + env._scale * actions.numpy().astype(np.float64)
    n = sim.substeps
    t = time.perf_counter()
    for c in ctrl:
        data.ctrl[:] = c
        mujoco.mj_step(model, data, nstep=n)
    return len(ctrl) / (time.perf_counter() - t)


def env_rate(batch, actions):
    env = make(batch)
    td = env.reset()
    seq = actions[:, None, :].expand(-1, batch, -1).contiguous()
    t = time.perf_counter()
    for a in seq:
        td["action"] = a
        td["command"] = torch.tensor([[0.3, 0.0, 0.0]]).expand(batch, -1)
        td = env.step(td)["next"]
    return batch * len(seq) / (time.perf_counter() - t)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    actions, env, pose, touched = record_actions(args.steps)
    rounds = []
    for _ in range(args.rounds):
        raw = raw_rate(env, actions)
        rounds.append((raw, env_rate(1, actions), env_rate(args.batch, actions)))
    raw, one, batched = (float(np.median([r[i] for r in rounds])) for i in range(3))
    r1 = float(np.median([r[1] / (2 * r[0]) for r in rounds]))
    rb = float(np.median([r[2] / (2 * r[0]) for r in rounds]))
    print(f"scene: hard (seed {SCENE_SEED}); {args.steps} control steps of {env.dt * 1e3:.0f} ms "
          f"({env.sim.substeps} substeps); trot ends at x = {pose[0]:.2f} m, boxes touched: {touched.tolist()}")
    print(f"medians over {args.rounds} interleaved rounds")
    print(f"{'what':<34}{'control steps/s':>16}{'ratio to 2x raw':>18}")
    print(f"{'raw MuJoCo, 1 core':<34}{raw:>16.0f}{0.5:>18.3f}")
    print(f"{'ProbeEnv B=1':<34}{one:>16.0f}{r1:>18.3f}")
    print(f"{f'ProbeEnv B={args.batch}, 2 threads':<34}{batched:>16.0f}{rb:>18.3f}")
    print(json.dumps({"raw_steps_per_s": round(raw, 1), "env_b1_steps_per_s": round(one, 1),
                      "env_batched_steps_per_s": round(batched, 1), "batch": args.batch, "rounds": args.rounds,
                      "ratio_b1": round(r1, 3), "ratio_batched": round(rb, 3)}))


if __name__ == "__main__":
    main()
