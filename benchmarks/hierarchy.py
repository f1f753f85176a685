"""Whole-hierarchy throughput (π_nav over π_loc over ProbeEnv, batched) against raw MuJoCo.

    python benchmarks/hierarchy.py [--batch 64] [--nav-steps 150] [--rounds 3] [--nav CKPT]

1. Builds the navigation hierarchy on Hard scenes with :func:`probe.policies.hierarchy.build_hierarchy`:
   ``NavigationEnv`` (2 steps of the 50 Hz ``ProbeEnv`` with π_loc per 25 Hz step) under π_nav, deterministic.
2. Runs it for ``--nav-steps`` steps at B = 1 (recording the joint targets sent to scene 0),
   at B = ``--batch`` in one process (2 C threads for the physics, 1 torch thread for both
   networks), and at B = ``--batch`` as ``--workers`` processes of B / workers scenes with one
   physics thread each, started together (what ``eval_benchmark`` runs with ``workers: 2``): the
   rate is all workers' env steps over the time from the first one's start to the last one's end.
3. Raw MuJoCo: one MjData of scene 0, replaying the recorded targets with
   ``mj_step(nstep=substeps)`` per control step, one core.
Each hierarchy rate is given as nav steps/s and as a ratio of its 50 Hz control steps/s to
2 x the raw single-core rate (the 2-core ceiling of the physics alone). Rounds are interleaved
and medians reported, since these machines are noisy; the last line is a JSON object, with the
CPU model and the 1-minute load average at the end of the run (other processes on the cores
slow the 2-thread physics more than the 1-core reference, so a loaded machine reads low).
The networks are the shipped π_loc and ``--nav`` (the shipped nav1 by default).
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import time

import mujoco
import numpy as np
import torch
from torchrl.envs import ExplorationType, set_exploration_type

from host import cpu_model  # benchmarks/host.py, beside this script
from probe.envs.factory import EnvConfig
from probe.policies.hierarchy import build_hierarchy

LOC = "probe/checkpoints/locomotion/pi_loc.pt"
NAV = "probe/checkpoints/navigation/nav1.pt"


def hierarchy(batch: int, nav_path: str, nthread: int):
    """The navigation hierarchy of the training recipe on Hard scenes (:func:`build_hierarchy`)."""
    cfg = EnvConfig(task="navigation", num_envs=batch, nthread=nthread, difficulty=["hard"], time_limit=60.0,
                    domain_randomization=False)
    return build_hierarchy(cfg, 0, loc_checkpoint=LOC, nav_checkpoints=[nav_path])


def hierarchy_rate(batch, nav_path, steps, nthread):
    h = hierarchy(batch, nav_path, nthread)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        h.env.rollout(2, h.navigator, break_when_any_done=False)  # warm-up: first calls allocate
        t = time.perf_counter()
        h.env.rollout(steps, h.navigator, break_when_any_done=False)
    return batch * steps / (time.perf_counter() - t)


def _worker(batch, nav_path, steps, barrier, out):
    torch.set_num_threads(1)
    h = hierarchy(batch, nav_path, 1)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        h.env.rollout(2, h.navigator, break_when_any_done=False)
        barrier.wait(timeout=600)
        t0 = time.perf_counter()  # CLOCK_MONOTONIC: comparable across processes
        h.env.rollout(steps, h.navigator, break_when_any_done=False)
        out.put((batch * steps, t0, time.perf_counter()))


def processes_rate(batch, nav_path, steps, workers):
    """Nav steps/s of ``workers`` processes of ``batch / workers`` scenes each, run together."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    barrier, out = ctx.Barrier(workers), ctx.Queue()
    procs = [ctx.Process(target=_worker, args=(batch // workers, nav_path, steps, barrier, out)) for _ in range(workers)]
    for p in procs:
        p.start()
    try:
        results = [out.get(timeout=900) for _ in procs]
    except queue.Empty:
        raise SystemExit(f"benchmarks/hierarchy.py: a worker process died (exit codes "
                         f"{[p.exitcode for p in procs]})") from None
    finally:
        for p in procs:
            p.join(timeout=60)
    return sum(r[0] for r in results) / (max(r[2] for r in results) - min(r[1] for r in results))


def record(nav_path, steps):
    """Scene 0's start state and the joint targets (control steps, 12) the hierarchy sends it."""
    h = hierarchy(1, nav_path, 1)
    sim = h.probe_env.sim
    targets = []
    step = sim.step

    def recording_step(ctrl):
        targets.append(np.array(ctrl[0], dtype=np.float64))
        return step(ctrl)

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = h.env.reset()
        model = sim.models[0]
        data = mujoco.MjData(model)
        mujoco.mj_setState(model, data, sim.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        sim.step = recording_step
        h.env.rollout(steps, h.navigator, break_when_any_done=False, auto_reset=False, tensordict=td)
    return model, data, np.stack(targets), sim.substeps


def raw_rate(model, data0, ctrl, substeps):
    data = mujoco.MjData(model)
    mujoco.mj_copyData(data, model, data0)
    t = time.perf_counter()
    for c in ctrl:
        data.ctrl[:] = c
        mujoco.mj_step(model, data, nstep=substeps)
    return len(ctrl) / (time.perf_counter() - t)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--nav-steps", type=int, default=150, help="25 Hz steps per measurement")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--nav", default=NAV, help="π_nav checkpoint")
    parser.add_argument("--workers", type=int, default=2, help="processes of the multi-process row")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for path in (LOC, args.nav):
        if not os.path.exists(path):
            raise SystemExit(f"benchmarks/hierarchy.py: checkpoint {path} not found")
    model, data0, ctrl, substeps = record(args.nav, args.nav_steps)
    rounds = []
    for _ in range(args.rounds):
        raw = raw_rate(model, data0, ctrl, substeps)
        rounds.append((raw, hierarchy_rate(1, args.nav, args.nav_steps, 1),
                       hierarchy_rate(args.batch, args.nav, args.nav_steps, 2),
                       processes_rate(args.batch, args.nav, args.nav_steps, args.workers)))
    raw, one, threads, procs = (float(np.median([r[i] for r in rounds])) for i in range(4))
    # A nav step is 2 control steps; the ceiling is 2 cores of raw physics.
    r1, rt, rp = (float(np.median([2 * r[i] / (2 * r[0]) for r in rounds])) for i in (1, 2, 3))
    trained = args.nav
    print(f"Hard scenes, {args.nav_steps} nav steps of 40 ms (2 control steps of {substeps} substeps); "
          f"pi_nav {trained}; medians over {args.rounds} interleaved rounds")
    print(f"{'what':<36}{'nav steps/s':>12}{'control steps/s':>17}{'ratio to 2x raw':>17}")
    print(f"{'raw MuJoCo, 1 core':<36}{raw / 2:>12.0f}{raw:>17.0f}{0.5:>17.3f}")
    print(f"{'hierarchy B=1':<36}{one:>12.0f}{2 * one:>17.0f}{r1:>17.3f}")
    print(f"{f'hierarchy B={args.batch}, 1 process, 2 threads':<36}{threads:>12.0f}{2 * threads:>17.0f}{rt:>17.3f}")
    label = f"hierarchy B={args.batch}, {args.workers} processes"
    print(f"{label:<36}{procs:>12.0f}{2 * procs:>17.0f}{rp:>17.3f}")
    # ratio_batched: the faster of the two ways to run B scenes on the cores (the processes, on
    # these machines), as eval_benchmark_cpu runs them.
    best = max(rt, rp)
    print(json.dumps({"raw_control_steps_per_s": round(raw, 1), "nav_steps_per_s_b1": round(one, 1),
                      "nav_steps_per_s_threads": round(threads, 1), "nav_steps_per_s_processes": round(procs, 1),
                      "batch": args.batch, "workers": args.workers, "rounds": args.rounds, "ratio_b1": round(r1, 3),
                      "ratio_threads": round(rt, 3), "ratio_processes": round(rp, 3), "ratio_batched": round(best, 3),
                      "pi_nav": trained, "cpu": cpu_model(), "load_avg_1m": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
