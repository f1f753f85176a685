"""Parallel, resumable collection of a trajectory dataset (worker processes or Ray tasks).

Work is split by episode index: worker ``w`` of ``W`` runs episodes ``w, w + W, w + 2W, ...``
(skipping those already committed), each fully defined by :class:`~probe.data.recording.EpisodePlan`,
and stops at its quota of stored trajectories. Each worker owns its env (``env.nthread`` C
threads, 1 by default), its seed (``derive_seeds(seed, W, STREAM_WORKERS)[w]``) and its shards
(``w<w>-<seq>``), so workers never coordinate except through the manifest lock.

Resume: the shard directories on disk are the truth. A restarted run removes unfinished temp
shards, rebuilds the manifest, collects the episode indices already committed (stored or
dropped as blow-ups) and hands every worker the remaining quota; episodes that were running
when the run died are simply run again (same index, same scene seed). Nothing partial is ever
visible because shards appear by rename. Every random draw of episode ``e`` (scene, physics,
pushes, the scripted controller's choices) is keyed by its scene seed, and worker ``w`` stores
the first ``n // W + (w < n % W)`` episodes of its progression that did not blow up, so a
resumed run stores the same episodes (scenes, policies, randomness) as an uninterrupted one,
whatever ``env.num_envs`` it resumes with. Bit for bit only with the same batch: a trained
policy's matrix products round by the shape of the batch its scenes step in, which is set by
``env.num_envs`` (and by a worker's remaining quota, when that is smaller), and 60 s of contact
grow the rounding into another trajectory of the same scene. A run into an existing directory
must have the same ``config_hash`` (the data-defining config: seed, env physics, policies with
the SHA-256 of their checkpoint files, difficulty weights, record_every, workers — not
n_trajectories, env.num_envs, env.nthread or shard size). Hashing the checkpoints' bytes, not only their paths, is what stops a resumed run
from appending episodes of a retrained policy to a dataset collected with the old one.
"""
from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import math
import os
import queue as queue_mod
import signal
import subprocess
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Literal, Sequence

import numpy as np
import torch

from probe.checkpoint import atomic_write_json, file_sha256
from probe.config import constrained, from_dict, to_dict
from probe.data.controllers import ControllerMixture, PolicyConfig, make_controller
from probe.data.curation import CONTACT_MODES, STREAM_CURATION, balance, curation_report, format_report
from probe.data.recording import STREAM_PLAN, STREAM_SCENES, EpisodePlan, TrajectoryRecorder
from probe.data.storage import CURATION, STREAM_SPLIT, DatasetError, DatasetWriter, TrajectoryDataset
from probe.envs.factory import EnvConfig, build_env
from probe.envs.scenes import DIFFICULTIES
from probe.errors import UserError
from probe.seeding import derive_seeds, rng_state, seed_everything, set_rng_state

__all__ = ["CurationConfig", "CollectionSpec", "WorkerTask", "checkpoint_digests", "dataset_header", "run_worker", "collect",
           "curate", "die_with_parent", "STREAM_WORKERS"]

STREAM_WORKERS = 22
# Equal weights over the modes a Hard corridor produces; "other" (label artefacts) is pruned.
DEFAULT_TARGETS = {"none": 1.0, "direct_movable": 1.0, "direct_static": 1.0, "multi_static": 1.0,
                   "movable_indirect_static": 1.0, "movable_direct_static": 1.0, "other": 0.0}


@dataclass
class CurationConfig:
    """Pruning by contact-mode frequency: ``targets`` {mode: weight} (normalised; absent = 0)."""

    enabled: bool = True
    targets: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_TARGETS))


@dataclass
class CollectionSpec:
    """What a collection run needs; the ``collect`` recipe's config maps onto it one to one."""

    output_dir: str = "outputs/collect"
    seed: int = 0
    env: EnvConfig = field(default_factory=lambda: EnvConfig(num_envs=8, nthread=1,
                                                             difficulty=["easy", "medium", "hard"]))
    difficulty_weights: dict[str, float] = constrained(default_factory=dict, choices=DIFFICULTIES, ge=0)
    policies: list[PolicyConfig] = field(default_factory=lambda: [PolicyConfig()])
    n_trajectories: int = constrained(64, ge=1)
    record_every: int = constrained(2, ge=1)
    shard_size: int = constrained(64, ge=1)
    workers: int = constrained(2, ge=1)
    backend: Literal["processes", "ray"] = "processes"
    ray_address: str | None = None
    curation: CurationConfig = field(default_factory=CurationConfig)
    progress: bool = True
    max_blowup_fraction: float = constrained(0.5, ge=0, le=1)


def _check(spec: CollectionSpec) -> None:
    # A spec built in code gets the ranges and choices a config file gets (probe.config.constrained).
    from_dict(CollectionSpec, to_dict(spec), source="collection spec")
    env = spec.env
    if env.task != "navigation":
        raise ValueError(f"env.task: collection runs the navigation task, got '{env.task}'")
    if not env.difficulty:
        raise ValueError("env.difficulty: list at least one difficulty")
    unknown = sorted(set(spec.difficulty_weights) - set(env.difficulty))
    if unknown:
        raise ValueError(f"difficulty_weights: weights given for {unknown}, which env.difficulty {env.difficulty} "
                         f"does not sample; add them to env.difficulty or drop their weights")
    ids = [p.id for p in spec.policies]
    if not ids:
        raise ValueError("policies: list at least one policy")
    if len(set(ids)) != len(ids):
        raise ValueError(f"policies: ids must be unique, got {ids}")
    for name, value, lo in (("n_trajectories", spec.n_trajectories, 0), ("record_every", spec.record_every, 1),
                            ("shard_size", spec.shard_size, 1), ("workers", spec.workers, 1),
                            ("env.num_envs", env.num_envs, 1), ("env.nthread", env.nthread, 1)):
        if value < lo:
            raise ValueError(f"{name} must be >= {lo}, got {value}")
    if any(not (p.weight >= 0 and math.isfinite(p.weight)) for p in spec.policies) or \
            sum(p.weight for p in spec.policies) <= 0:
        raise ValueError(f"policies: weights must be >= 0 with a positive sum, got {[p.weight for p in spec.policies]}")


def _difficulty_weights(spec: CollectionSpec) -> dict[str, float]:
    if not spec.difficulty_weights:
        return {d: 1.0 for d in spec.env.difficulty}
    return {d: float(spec.difficulty_weights.get(d, 0.0)) for d in spec.env.difficulty}


def checkpoint_digests(policies: Sequence[PolicyConfig]) -> dict[str, str]:
    """{policy id: first 16 hex digits of the SHA-256 of its checkpoint file} (scripted ones omitted)."""
    out = {}
    for p in policies:
        if p.checkpoint is None:
            continue
        try:
            out[p.id] = file_sha256(p.checkpoint)
        except OSError as e:
            raise ValueError(f"policies[{p.id}].checkpoint: cannot read {p.checkpoint} ({e.strerror})") from None
    return out


def dataset_header(spec: CollectionSpec, n_slots: int, dt: float, max_frames: int) -> dict:
    """Manifest header: names, schema facts, seeds and the hash of the data-defining config."""
    env = {k: v for k, v in to_dict(spec.env).items() if k not in ("num_envs", "nthread")}
    defining = {"seed": spec.seed, "env": env, "difficulty_weights": _difficulty_weights(spec),
                "policies": to_dict(spec.policies), "checkpoint_sha256": checkpoint_digests(spec.policies),
                "record_every": spec.record_every,
                # Which episodes a worker stores depends on W; "streams" names the seeding scheme
                # (per-episode streams), so a dataset drawn with the older batch-wide pushes refuses to resume.
                "workers": spec.workers, "streams": "per-episode"}
    digest = hashlib.sha256(json.dumps(defining, sort_keys=True).encode()).hexdigest()[:16]
    return {
        "config_hash": digest, "config": defining, "seed": spec.seed,
        # How every seed of the run follows from `seed` (probe.seeding.derive_seeds streams): scene
        # seeds are in each shard's metadata; worker w of W seeds its env with workers[W][w].
        "seed_streams": {"scenes": STREAM_SCENES, "plan": STREAM_PLAN, "workers": STREAM_WORKERS,
                         "curation": STREAM_CURATION, "split": STREAM_SPLIT},
        "n_slots": n_slots,
        "record_every": spec.record_every, "frame_dt": dt * spec.record_every, "max_frames": max_frames,
        "difficulties": list(spec.env.difficulty), "policies": [p.id for p in spec.policies],
        "modes": list(CONTACT_MODES),
    }


@dataclass
class WorkerTask:
    """One worker's share of a run (picklable: it crosses process / Ray boundaries)."""

    spec: dict  # to_dict(CollectionSpec)
    header: dict
    worker: int
    n_workers: int
    quota: int
    done_episodes: list[int]  # committed episode indices of this worker's progression


def _spec(d: dict) -> CollectionSpec:
    return from_dict(CollectionSpec, d, source="collection spec")


def run_worker(task: WorkerTask, progress: Callable[[int], None] | None = None,
               should_stop: Callable[[], bool] | None = None) -> dict:
    """Collects ``task.quota`` trajectories into shards; returns counts."""
    spec = _spec(task.spec)
    w, n_w = task.worker, task.n_workers
    # steps: control steps of the stored episodes; scene_steps: of all scenes, idle ones included
    stats = {"worker": w, "stored": 0, "dropped": 0, "shards": 0, "steps": 0, "scene_steps": 0}
    if task.quota <= 0:
        return stats
    # Run in the caller's process when there is one worker: leave its threads and RNGs as found.
    threads, rng = torch.get_num_threads(), rng_state()
    try:
        return _run_worker(task, spec, stats, progress, should_stop)
    finally:
        torch.set_num_threads(threads)
        set_rng_state(rng)


def _run_worker(task, spec, stats, progress, should_stop) -> dict:
    w, n_w = task.worker, task.n_workers
    wseed = int(derive_seeds(spec.seed, n_w, stream=STREAM_WORKERS)[w])
    # Seeds the global RNGs for third-party code that draws from them (say, a stochastic policy).
    seed_everything(wseed)
    # One intra-op thread: the physics has its own threads, and torch's tiny ops only lose from
    # OpenMP synchronisation (100x slower gathers were measured on a loaded 2-core box).
    torch.set_num_threads(1)
    env_cfg = dataclasses.replace(spec.env, num_envs=min(spec.env.num_envs, task.quota))
    env = build_env(env_cfg, wseed)
    controller = ControllerMixture([make_controller(p, env) for p in spec.policies])
    plan = EpisodePlan(spec.seed, _difficulty_weights(spec), {p.id: p.weight for p in spec.policies})
    recorder = TrajectoryRecorder(env, controller, spec.env.difficulty, spec.record_every)
    writer = DatasetWriter(Path(spec.output_dir), task.header)
    done = set(int(e) for e in task.done_episodes if int(e) % n_w == w)
    pending: list = []
    dropped: list = []
    state = {"k": 0, "in_flight": 0}
    max_dropped = max(10, int(spec.max_blowup_fraction * task.quota))

    def next_episode():
        if stats["stored"] + state["in_flight"] >= task.quota:
            return None
        while True:
            e = w + state["k"] * n_w
            state["k"] += 1
            if e not in done:
                break
        state["in_flight"] += 1
        return plan.spec(e)

    def flush():
        writer.write_shard(writer.next_shard_name(w), w, pending, dropped)
        stats["shards"] += 1
        pending.clear()
        dropped.clear()

    def on_trajectory(frames, meta):
        state["in_flight"] -= 1
        stats["stored"] += 1
        stats["steps"] += meta["steps"]
        pending.append((frames, meta))
        if progress is not None:
            progress(1)
        if len(pending) >= spec.shard_size:
            flush()

    def on_dropped(meta):
        state["in_flight"] -= 1
        stats["dropped"] += 1
        dropped.append(meta)
        if stats["dropped"] > max_dropped:
            raise RuntimeError(f"worker {w}: {stats['dropped']} physics blow-ups for {stats['stored']} stored "
                               f"trajectories (max_blowup_fraction {spec.max_blowup_fraction}); check env physics")

    try:
        recorder.run(next_episode, on_trajectory, on_dropped, should_stop)
    finally:
        stats["scene_steps"] = recorder.batch_steps * env.num_envs
    if should_stop is not None and should_stop():
        # Orphaned: a resumed run may already own these episodes; writing them could duplicate.
        return stats
    if pending or dropped:
        flush()
    return stats


# ---------------------------------------------------------------------------------- backends
def die_with_parent() -> None:
    """Linux: SIGKILL this worker when the process that started it dies (even by SIGKILL), so a
    killed run leaves no orphan still writing shards when it is resumed."""
    with contextlib.suppress(Exception):
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _worker_main() -> int:
    """``python -m probe.data.collect``: one worker process; task JSON on stdin, messages on stdout.

    A fresh interpreter (not multiprocessing's spawn) so that the worker never re-imports the
    caller's ``__main__`` script. Messages are JSON lines on the original stdout; anything else
    the libraries print goes to stderr.
    """
    die_with_parent()
    parent = os.getppid()
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    task = WorkerTask(**json.load(sys.stdin))

    def send(kind, payload):
        proto.write(json.dumps({"kind": kind, "worker": task.worker, "payload": payload}) + "\n")

    try:
        # Where prctl is unavailable: re-parenting means the parent died; stop without writing more.
        stats = run_worker(task, progress=lambda n: send("progress", n), should_stop=lambda: os.getppid() != parent)
        send("done", stats)
        return 0
    except UserError as e:  # a full disk, a bad checkpoint: one line for the user, no traceback
        send("user_error", str(e))
        return 1
    except BaseException:  # noqa: BLE001 - everything goes back to the parent
        send("error", traceback.format_exc())
        return 1


def _run_processes(tasks: Sequence[WorkerTask], bar) -> list[dict]:
    if len(tasks) == 1:  # no process to start for one worker
        return [run_worker(tasks[0], progress=bar.update)]
    msgs: queue_mod.Queue = queue_mod.Queue()
    procs = []

    def pump(proc, worker):
        for line in proc.stdout:
            try:
                msgs.put(json.loads(line))
            except json.JSONDecodeError:
                continue
        msgs.put({"kind": "exit", "worker": worker, "payload": proc.wait()})

    try:
        for t in tasks:
            proc = subprocess.Popen([sys.executable, "-m", "probe.data.collect"], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, text=True)
            procs.append(proc)
            proc.stdin.write(json.dumps(dataclasses.asdict(t)))
            proc.stdin.close()
            threading.Thread(target=pump, args=(proc, t.worker), daemon=True).start()
        results: dict[int, dict] = {}
        while len(results) < len(tasks):
            m = msgs.get()
            kind, w, payload = m["kind"], m["worker"], m["payload"]
            if kind == "progress":
                bar.update(payload)
            elif kind == "done":
                results[w] = payload
            elif kind == "user_error":
                raise DatasetError(f"collection worker {w}: {payload}")
            elif kind == "error":
                raise RuntimeError(f"collection worker {w} failed:\n{payload}")
            elif kind == "exit" and w not in results:
                raise _worker_died(w, payload, tasks[0])
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=10)
    return [results[t.worker] for t in tasks]


def _worker_died(w: int, code: int, task: WorkerTask) -> Exception:
    """The error for a worker that exited without a message; a signal is named."""
    if code is not None and code < 0:
        name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else f"signal {-code}"
        if -code == signal.SIGBUS:
            out = task.spec["output_dir"]
            with contextlib.suppress(OSError):
                import shutil

                out += f" ({shutil.disk_usage(out).free / 2**20:.1f} MiB free)"
            return DatasetError(f"collection worker {w} was killed by SIGBUS: a memory-mapped write into {out} "
                                f"failed (the disk is full or was removed)")
        return RuntimeError(f"collection worker {w} was killed by {name} before finishing")
    return RuntimeError(f"collection worker {w} exited with code {code} before finishing")


def _ray_main(task: WorkerTask, q, cwd: str) -> dict:
    """One Ray task, run in the driver's working directory ``cwd``: relative paths (output_dir,
    checkpoints, controller params) then mean on every node what they mean to the driver, as they
    do for worker processes. A node started by ``ray start`` runs its tasks in its own directory.
    The stats name the node that ran the task."""
    import ray

    node = ray.get_runtime_context().get_node_id()
    here = os.getcwd()
    try:
        os.chdir(cwd)
    except OSError as e:
        raise UserError(f"Ray node {node}: cannot enter the driver's working directory {cwd} ({e.strerror}); "
                        f"every node must see it, and output_dir, at the same path") from None
    try:
        return run_worker(task, progress=q.put) | {"node": node}
    finally:
        os.chdir(here)


def _run_ray(tasks: Sequence[WorkerTask], bar, address: str | None) -> list[dict]:
    try:
        import ray
        from ray.util.queue import Queue
    except ImportError:
        raise RuntimeError("backend 'ray' needs Ray: pip install 'ray[default]'") from None
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            # "local": a new cluster of these tasks' CPUs, as documented for ray_address null.
            # Without it Ray joins whatever RAY_ADDRESS or the last `ray start` on this machine names.
            ray.init(address="local", num_cpus=len(tasks), include_dashboard=False, log_to_driver=False)
        started = True
    try:
        # The queue actor must not hold a CPU, or it would keep a worker task from being scheduled.
        q = Queue(actor_options={"num_cpus": 0})
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_main)
        refs = [remote.remote(t, q, os.getcwd()) for t in tasks]
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, timeout=0.5)
            ray.get(ready)  # a failed worker ends the run now, not when the others finish
            while not q.empty():
                bar.update(q.get())
        while not q.empty():
            bar.update(q.get())
        return ray.get(refs)
    finally:
        if started:  # a joined cluster keeps running: shutdown() only disconnects this driver
            ray.shutdown()


class _NoBar:
    def update(self, n=1):
        pass

    def close(self):
        pass


@contextlib.contextmanager
def _run_lock(root: Path):
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".collect.lock", "a") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(f"{root}: another collection is writing into this directory") from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


# ---------------------------------------------------------------------------------- driver
def curate(root: str | os.PathLike, cfg: CurationConfig, seed: int) -> dict:
    """Balances the stored trajectories, writes ``curation.json`` and returns the report."""
    ds = TrajectoryDataset(root)
    meta = ds.meta
    modes = meta.get("mode").numpy() if len(ds) else np.zeros(0, np.int64)
    if cfg.enabled:
        kept, used = balance(modes, cfg.targets, seed)
    else:
        kept, used = np.arange(len(ds)), {}
    diff = meta.get("difficulty").numpy() if len(ds) else modes
    pol = meta.get("policy").numpy() if len(ds) else modes
    report = curation_report(modes, diff, pol, kept, ds.names("difficulty"), ds.names("policy"), used,
                             cfg.targets if cfg.enabled else {}, ds.manifest["totals"]["dropped_blowups"])
    episodes = meta.get("episode")[torch.as_tensor(kept, dtype=torch.int64)].tolist() if len(ds) else []
    atomic_write_json(Path(root) / CURATION, {"episodes": episodes, "report": report,
                                              "config_hash": ds.header["config_hash"]}, what="curation", indent=1)
    return report


def collect(spec: CollectionSpec) -> dict:
    """Runs (or resumes) a collection into ``spec.output_dir``, then curates; returns a summary."""
    _check(spec)
    root = Path(spec.output_dir)
    probe_env = build_env(dataclasses.replace(spec.env, num_envs=1, nthread=1), spec.seed)
    max_frames = TrajectoryRecorder(probe_env, None, spec.env.difficulty, spec.record_every).max_frames
    header = dataset_header(spec, probe_env.n_slots, probe_env.dt, max_frames)
    del probe_env
    with _run_lock(root):
        writer = DatasetWriter(root, header)
        manifest = writer.open()
        stored = manifest["totals"]["trajectories"]
        done = writer.done_episodes().tolist()
        n_w, n = spec.workers, spec.n_trajectories
        # Worker w's share is fixed by (n, W), not by what is left: a resumed run then stores the
        # same episodes as an uninterrupted one.
        stored_by = np.bincount([e % n_w for r in writer.shard_records() for e in r["episodes"]], minlength=n_w)
        quotas = [max(0, n // n_w + (w < n % n_w) - int(stored_by[w])) for w in range(n_w)]
        tasks = [WorkerTask(to_dict(spec), header, w, n_w, q, [e for e in done if e % n_w == w])
                 for w, q in enumerate(quotas) if q > 0]
        t0 = time.time()
        results: list[dict] = []
        if tasks:
            if spec.progress:
                from tqdm import tqdm

                bar = tqdm(total=spec.n_trajectories, initial=stored, unit="traj", desc="collect", file=sys.stderr)
            else:
                bar = _NoBar()
            try:
                if spec.backend == "ray":
                    results = _run_ray(tasks, bar, spec.ray_address)
                else:
                    results = _run_processes(tasks, bar)
            finally:
                bar.close()
        elapsed = time.time() - t0
        manifest = writer.rebuild_manifest()
        totals = manifest["totals"]
        if totals["trajectories"] < spec.n_trajectories:
            raise RuntimeError(f"{root}: {totals['trajectories']} trajectories stored, "
                               f"{spec.n_trajectories} requested")
        report = curate(root, spec.curation, spec.seed)
    return {"manifest": manifest, "workers": results, "elapsed_s": elapsed, "resumed_from": stored,
            "collected": sum(r["stored"] for r in results), "report": report,
            "report_text": format_report(report)}


if __name__ == "__main__":
    raise SystemExit(_worker_main())
