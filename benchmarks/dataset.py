"""Dataset layer throughput: collection rate (worker processes and Ray), disk use, sampling rate.

    python benchmarks/dataset.py [--trajectories 256] [--workers 2] [--num-envs 128] [--time-limit 60]

1. Collects the same ``--trajectories`` episodes (same seed, so the same scenes and policies) with
   the three shipped π_nav policies over π_loc (``--policies shipped``, the default when they are
   in the checkout) or the scripted stand-in (``--policies scripted``), once with worker processes
   and once as Ray tasks on a local cluster, into temp dirs; reports trajectories/hour and control steps/s of the collection phase
   (worker start-up included, the driver's imports not), and the steady-state rate: the measured
   one divided by the share of scene-steps that belonged to a stored episode (a short run's
   scenes idle at its end, waiting for the longest episode; a large run's never do).
   Beside it, raw MuJoCo on the same scenes: each of the first ``--raw-episodes`` stored
   trajectories is rebuilt from its scene seed and stepped with ``mj_step`` alone, one core,
   its recorded joint positions as the targets. The physics limit of the cores is then
   ``workers x raw control steps/s x 3600 / control steps per stored trajectory`` and
   ``ratio_to_physics_limit`` the steady-state rate over it.
2. Bytes per trajectory on disk (file sizes, and allocated blocks) and per 25 Hz frame.
3. Windows/s and whole trajectories/s sampled from the on-disk replay buffer (one torch thread);
   with ``--dataset DIR`` also disk use and sampling of an existing (e.g. the full CPU) dataset.
The last line is a JSON object with every number.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import torch

from probe.data.collect import CollectionSpec, CurationConfig, collect
from probe.data.controllers import PolicyConfig
from probe.data.storage import TrajectoryDataset
from probe.envs.factory import EnvConfig


# Run from the repository root: the π_nav factory finds π_loc at its default relative path.
NAV_CHECKPOINTS = [Path("probe/checkpoints/navigation") / f"nav{k}.pt" for k in (1, 2, 3)]


def policies(kind: str) -> list[PolicyConfig]:
    if kind == "scripted":
        return [PolicyConfig(id="scripted", controller="scripted")]
    return [PolicyConfig(id=c.stem, controller="probe.policies.controller:make_hierarchy_controller",
                         checkpoint=str(c)) for c in NAV_CHECKPOINTS]


def run(backend: str, root: Path, args) -> dict:
    spec = CollectionSpec(policies=policies(args.policies),
        output_dir=str(root), seed=0,
        env=EnvConfig(num_envs=args.num_envs, nthread=1, difficulty=["easy", "medium", "hard"],
                      time_limit=args.time_limit),
        n_trajectories=args.trajectories, shard_size=max(1, args.trajectories // (2 * args.workers)),
        workers=args.workers, backend=backend, progress=False, curation=CurationConfig(enabled=False))
    t0 = time.time()
    summary = collect(spec)
    wall = time.time() - t0
    ds = TrajectoryDataset(root)
    steps = int(ds.meta["steps"].sum())
    el = summary["elapsed_s"]
    # Scenes idle once their worker has no episode left (the tail of a short run); at the scale of a
    # real dataset they never are, so the steady-state rate divides by the busy share.
    busy = steps / max(1, sum(w["scene_steps"] for w in summary["workers"]))
    return {"trajectories_per_hour": len(ds) / el * 3600, "busy_share": busy,
            "steady_trajectories_per_hour": len(ds) / el * 3600 / busy, "control_steps_per_s": steps / el,
            "collect_s": el, "wall_s": wall, "steps": steps, "frames": int(ds.meta["length"].sum()),
            "success_rate": float(ds.meta["success"].float().mean())}


def raw_physics(root: Path, args, episodes: int) -> float:
    """Control steps/s of ``mj_step`` alone (one core) over stored trajectories' own scenes.

    Each trajectory's episode is rebuilt from its scene seed and difficulty
    (:func:`probe.data.recording.episode_from_seed`) into one ``MjData``, and stepped
    ``substeps`` at a time with the recorded joint positions of the next frame as the targets,
    so the robot walks into the same boxes as the policies did."""
    import mujoco
    import numpy as np

    from probe.data.recording import episode_from_seed
    from probe.envs.factory import build_env

    ds = TrajectoryDataset(root)
    env = build_env(EnvConfig(num_envs=1, nthread=1, difficulty=["easy", "medium", "hard"],
                              time_limit=args.time_limit), 0)
    sim, names = env.sim, ds.names("difficulty")
    steps, seconds = 0, 0.0
    for i in range(min(episodes, len(ds))):
        meta = ds.meta[i]
        sim.set_episode(0, episode_from_seed(env.task, int(meta["scene_seed"]), names[int(meta["difficulty"])]))
        model, data = sim.models[0], mujoco.MjData(sim.models[0])
        mujoco.mj_setState(model, data, sim.state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        targets = ds[i].get("joint_pos").numpy().astype(np.float64)
        targets = np.repeat(targets, CollectionSpec().record_every, 0)[: int(meta["steps"])]
        t0 = time.perf_counter()
        for q in targets:
            data.ctrl[:] = q
            mujoco.mj_step(model, data, nstep=sim.substeps)
        seconds += time.perf_counter() - t0
        steps += len(targets)
    return steps / seconds


def disk(root: Path, n: int, frames: int) -> dict:
    files = [p for p in (root / "shards").rglob("*") if p.is_file()]
    size = sum(p.stat().st_size for p in files)
    blocks = sum(p.stat().st_blocks * 512 for p in files)
    return {"bytes_per_trajectory": size / n, "disk_bytes_per_trajectory": blocks / n, "bytes_per_frame": size / frames}


def sampling(root: Path, batch: int, window: int, seconds: float = 3.0) -> dict:
    # A data-loading process gathers with one intra-op thread: on a busy 2-core machine, two OpenMP
    # threads made these small gathers ~100x slower.
    torch.set_num_threads(1)
    ds = TrajectoryDataset(root)
    out = {}
    for name, slice_len in (("windows_per_s", window), ("trajectories_per_s", None)):
        rb = ds.replay_buffer(batch_size=batch, slice_len=slice_len, strict_length=False,
                              generator=torch.Generator().manual_seed(0))
        rb.sample()  # opens the shards' memmaps
        n, t0 = 0, time.time()
        while time.time() - t0 < seconds:
            rb.sample()
            n += batch
        out[name] = n / (time.time() - t0)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trajectories", type=int, default=256)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--num-envs", type=int, default=128, help="scenes per worker (collect_cpu's 128)")
    p.add_argument("--raw-episodes", type=int, default=16, help="stored trajectories replayed by raw MuJoCo")
    p.add_argument("--time-limit", type=float, default=60.0)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--window", type=int, default=64)
    p.add_argument("--skip-ray", action="store_true")
    p.add_argument("--dataset", type=Path, default=None,
                   help="also measure disk use and sampling on this existing dataset (e.g. data/collect_cpu)")
    p.add_argument("--policies", choices=("shipped", "scripted"),
                   default="shipped" if all(c.exists() for c in NAV_CHECKPOINTS) else "scripted")
    args = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="probe_dataset_bench_"))
    result = {"cpus": os.cpu_count(), "policies": args.policies, "trajectories": args.trajectories, "workers": args.workers,
              "num_envs": args.num_envs, "time_limit_s": args.time_limit}
    try:
        backends = ["processes"] + ([] if args.skip_ray else ["ray"])
        for backend in backends:
            r = run(backend, tmp / backend, args)
            result[backend] = r
            print(f"{backend:>9}: {r['trajectories_per_hour']:.0f} trajectories/h measured, "
                  f"{r['steady_trajectories_per_hour']:.0f} steady-state (scenes busy {r['busy_share']:.0%}); "
                  f"{r['control_steps_per_s']:.0f} control steps/s ({r['steps']} steps, {r['collect_s']:.1f} s "
                  f"collecting, {r['wall_s']:.1f} s with the driver; success {r['success_rate']:.0%})")
        proc = result["processes"]
        raw = raw_physics(tmp / "processes", args, args.raw_episodes)
        per_traj = proc["steps"] / args.trajectories
        limit = args.workers * raw * 3600 / per_traj
        result.update(raw_control_steps_per_s=raw, physics_limit_trajectories_per_h=limit,
                      trajectories_per_h=proc["steady_trajectories_per_hour"],
                      ratio_to_physics_limit=proc["steady_trajectories_per_hour"] / limit)
        print(f"      raw: {raw:.0f} control steps/s of MuJoCo alone on one core, same scenes; "
              f"{per_traj:.0f} control steps per trajectory: the {args.workers} cores' limit is "
              f"{limit:.0f} trajectories/h, collection reaches {result['ratio_to_physics_limit']:.3f} of it")
        d = disk(tmp / "processes", args.trajectories, result["processes"]["frames"])
        result.update(d)
        print(f"     disk: {d['bytes_per_trajectory'] / 1024:.1f} KiB per trajectory "
              f"({d['disk_bytes_per_trajectory'] / 1024:.1f} KiB allocated), {d['bytes_per_frame']:.0f} B per frame")
        s = sampling(tmp / "processes", args.batch, args.window)
        result.update(s)
        result["window"], result["batch"] = args.window, args.batch
        print(f" sampling: {s['windows_per_s']:.0f} windows/s of {args.window} frames, "
              f"{s['trajectories_per_s']:.0f} whole trajectories/s (batch {args.batch})")
        if args.dataset is not None:
            big = TrajectoryDataset(args.dataset)
            d = disk(args.dataset, len(big), int(big.meta["length"].sum()))
            d.update(sampling(args.dataset, args.batch, args.window), trajectories=len(big))
            result["dataset"] = {"path": str(args.dataset), **d}
            print(f"  {args.dataset}: {len(big)} trajectories, {d['bytes_per_trajectory'] / 1024:.1f} KiB each "
                  f"({d['bytes_per_frame']:.0f} B per frame); {d['windows_per_s']:.0f} windows/s, "
                  f"{d['trajectories_per_s']:.0f} whole trajectories/s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    from host import cpu_model  # benchmarks/host.py, beside this script

    result.update(cpu=cpu_model(), load_avg_1m=round(os.getloadavg()[0], 2))
    print(json.dumps(result))


if __name__ == "__main__":
    main()
