"""The collection driver and the ``collect`` recipe: end to end, resume (also after SIGKILL), Ray."""
import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch

from probe.config import load_config
from probe.data.collect import CollectionSpec, CurationConfig, checkpoint_digests, collect, dataset_header
from probe.data.controllers import PolicyConfig
from probe.data.storage import DatasetError, TrajectoryDataset, read_manifest
from probe.envs.factory import EnvConfig
from probe.registry import CONFIG_DIR, Recipe

REPO = Path(__file__).resolve().parents[2]
COLLECT = Recipe("collect", configs=("collect_cpu", "collect_large"))


def _spec(out, **kw):
    base = dict(output_dir=str(out), seed=0,
                env=EnvConfig(num_envs=3, nthread=1, difficulty=["easy", "medium", "hard"], time_limit=1.5),
                policies=[PolicyConfig(id="a"), PolicyConfig(id="b", params={"lateral": 0.1}, weight=2.0)],
                n_trajectories=6, shard_size=2, workers=1, progress=False)
    base.update(kw)
    return CollectionSpec(**base)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("collect") / "ds"
    return out, collect(_spec(out))


def _check_dataset(root, n):
    m = read_manifest(root)
    assert m["totals"]["trajectories"] == n
    ds = TrajectoryDataset(root)
    episodes = ds.meta["episode"].tolist()
    assert len(ds) == n and len(set(episodes)) == n
    assert not [p for p in (Path(root) / "shards").iterdir() if p.name.startswith(".")]
    for i in range(n):
        t = ds[i]
        assert t.shape == (int(ds.meta["length"][i]),) and t["mask"].all() and torch.isfinite(t["joint_pos"]).all()
    return ds


def test_collect_end_to_end(small):
    out, summary = small
    ds = _check_dataset(out, 6)
    assert summary["collected"] == 6 and summary["resumed_from"] == 0
    h = ds.header
    assert h["policies"] == ["a", "b"] and h["difficulties"] == ["easy", "medium", "hard"] and h["n_slots"] == 3
    assert h["frame_dt"] == pytest.approx(0.04) and h["max_frames"] == 38
    assert sorted(ds.meta["policy"].tolist()).count(1) in (3, 4, 5)  # weight 2 of 3
    assert (ds.meta["length"] == 38).all()  # 1.5 s at 25 Hz: 75 steps -> 38 frames
    cur = json.loads((out / "curation.json").read_text())
    assert cur["config_hash"] == h["config_hash"] and set(cur["episodes"]) <= set(ds.meta["episode"].tolist())
    assert len(TrajectoryDataset(out, selection="curated")) == summary["report"]["n_after"]
    assert "before curation: 6 trajectories" in summary["report_text"]


def test_rerun_is_a_no_op_and_a_larger_n_extends(small, tmp_path):
    out, _ = small
    before = sorted(p.name for p in (out / "shards").iterdir())
    again = collect(_spec(out))
    assert again["collected"] == 0 and again["resumed_from"] == 6
    assert sorted(p.name for p in (out / "shards").iterdir()) == before
    more = collect(_spec(out, n_trajectories=8, env=dataclasses.replace(_spec(out).env, num_envs=2)))
    assert more["collected"] == 2
    _check_dataset(out, 8)


def test_resume_refuses_another_config(small):
    out, _ = small
    with pytest.raises(DatasetError, match="another config"):
        collect(_spec(out, seed=1))


def test_config_hash_follows_the_checkpoint_bytes(tmp_path):
    # A retrained policy saved at the same path is another data-defining config.
    ckpt = tmp_path / "nav.pt"
    ckpt.write_bytes(b"weights v1")
    spec = _spec(tmp_path / "ds", policies=[PolicyConfig(id="a"), PolicyConfig(id="n", checkpoint=str(ckpt))])
    h1 = dataset_header(spec, 3, 0.02, 10)
    # sha256(b"weights v1"), first 16 hex digits; the scripted policy "a" has no checkpoint.
    assert checkpoint_digests(spec.policies) == {"n": "13e35c44395f6cad"}
    assert h1["config"]["checkpoint_sha256"] == {"n": "13e35c44395f6cad"}
    assert dataset_header(spec, 3, 0.02, 10)["config_hash"] == h1["config_hash"]
    ckpt.write_bytes(b"weights v2")
    assert dataset_header(spec, 3, 0.02, 10)["config_hash"] != h1["config_hash"]
    ckpt.unlink()
    with pytest.raises(ValueError, match=r"policies\[n\].checkpoint: cannot read"):
        dataset_header(spec, 3, 0.02, 10)


@pytest.mark.parametrize("change, message", [
    (dict(env=EnvConfig(task="locomotion", difficulty=None)), "env.task"),
    (dict(policies=[PolicyConfig(id="a"), PolicyConfig(id="a")]), "ids must be unique"),
    (dict(difficulty_weights={"insane": 1.0}), "key 'difficulty_weights' has key 'insane', not one of 'easy'"),
    (dict(difficulty_weights={"hard": 1.0}, env=EnvConfig(difficulty=["easy"])), r"weights given for \['hard'\]"),
    (dict(policies=[PolicyConfig(weight=0.0)]), "weights"),
    (dict(record_every=0), "record_every"),
])
def test_bad_specs_are_rejected(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        collect(_spec(tmp_path / "x", **change))


DRIVER = textwrap.dedent("""
    import sys
    import probe.registry as r
    if "collect" not in r.all_recipes():  # until probe/registry.py lists it
        r.RECIPES += (r.Recipe("collect", configs=("collect_cpu", "collect_large")),)
    from probe.cli import main
    if __name__ == "__main__":
        raise SystemExit(main(["run", "collect", "--config", "collect_cpu"] + sys.argv[1:]))
""")


def _cli(tmp_path, out, *overrides):
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    args = [sys.executable, str(driver), f"output_dir={out}", "progress=false", *overrides]
    return subprocess.Popen(args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _committed(out):
    d = out / "shards"
    return sorted(p.name for p in d.iterdir() if not p.name.startswith(".")) if d.exists() else []


def test_resume_after_sigkill(tmp_path):
    out = tmp_path / "ds"
    overrides = ["n_trajectories=8", "env.time_limit=2.0", "env.num_envs=2", "shard_size=1", "workers=2"]
    proc = _cli(tmp_path, out, *overrides)
    deadline = time.time() + 120

    def stored():  # trajectories in committed shards (a shard may hold only a dropped blow-up)
        return sum(json.loads((out / "shards" / n / "shard.json").read_text())["n_trajectories"] for n in _committed(out))

    while not stored() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, proc.communicate()[0]
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    first = {n: (out / "shards" / n / "shard.json").read_text() for n in _committed(out)}
    assert 0 < sum(json.loads(r)["n_trajectories"] for r in first.values()) < 8
    time.sleep(0.5)  # the workers die with the parent (PR_SET_PDEATHSIG) or at their next step
    proc = _cli(tmp_path, out, *overrides)
    log = proc.communicate(timeout=300)[0]
    assert proc.returncode == 0, log
    assert re.search(r"collected \d+ this run \(resumed from [1-9]", log), log
    ds = _check_dataset(out, 8)
    for name, rec in first.items():  # what was committed before the kill is untouched
        assert (out / "shards" / name / "shard.json").read_text() == rec
    assert (out / "config.yaml").exists() and (out / "curation.json").exists()
    assert ds.meta["success"].dtype == torch.bool


@pytest.mark.slow  # 18 s on 2 busy cores, 34 s on busier ones (Ray's start-up): run with -m slow
def test_ray_backend_on_a_local_cluster(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    # ray_address null starts a cluster of its own: a RAY_ADDRESS in the environment (here one
    # where nothing listens) is not joined.
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:9")
    out = tmp_path / "ds"
    summary = collect(_spec(out, backend="ray", workers=2, n_trajectories=4, env=dataclasses.replace(
        _spec(out).env, num_envs=2, time_limit=1.0)))
    assert sorted(w["worker"] for w in summary["workers"]) == [0, 1]
    ds = _check_dataset(out, 4)
    assert {int(s["worker"]) for s in read_manifest(out)["shards"]} == {0, 1}
    # The same episodes as the process backend would run: the plan depends on the index only.
    assert sorted(ds.meta["episode"].tolist()) == [0, 1, 2, 3]


def test_recipe_contract_and_shipped_configs():
    module = COLLECT.load()  # Config/main/output_dir/seed contract of probe/registry.py
    for name in COLLECT.configs:
        path = CONFIG_DIR / f"{name}.yaml"
        assert path.read_text().split("\n", 1)[0] == f"# probe run collect --config {name}"
        cfg = load_config(module.Config, path)
        assert cfg.output_dir and cfg.policies and cfg.env.task == "navigation"
    assert load_config(module.Config, CONFIG_DIR / "collect_large.yaml").backend == "ray"
    assert isinstance(module.Config().curation, CurationConfig)


def test_killed_and_resumed_collection_stores_the_uninterrupted_trajectories(tmp_path, monkeypatch):
    """Same episodes, bit for bit, after a kill and a resume with another env.num_envs."""
    import probe.data.collect as collect_mod
    import probe.envs.factory as factory
    from probe.data.collect import run_worker
    from probe.envs.tasks import DomainRandomization

    # Pushes every 0.5 s on average, so the episodes are pushed several times each.
    monkeypatch.setattr(factory, "DomainRandomization", lambda **kw: DomainRandomization(push_interval_s=0.5, **kw))
    limit = {}  # worker -> trajectories it may store before it is "killed"

    def in_process(tasks, bar):  # the two workers one after the other, in this process
        out = []
        for t in tasks:
            n = [0]

            def count(k, n=n):
                n[0] += k

            out.append(run_worker(t, progress=count, should_stop=lambda n=n, w=t.worker: n[0] >= limit.get(w, 99)))
        return out

    monkeypatch.setattr(collect_mod, "_run_processes", in_process)
    env = EnvConfig(num_envs=2, nthread=1, difficulty=["hard"], time_limit=1.0)
    spec = lambda out, **kw: _spec(out, env=dataclasses.replace(env, **kw), n_trajectories=5, shard_size=1,  # noqa: E731
                                   workers=2, policies=[PolicyConfig(id="a")])
    whole = tmp_path / "whole"
    collect(spec(whole))
    cut = tmp_path / "cut"
    limit.update({0: 2, 1: 0})  # worker 0 is killed after 2 committed episodes, worker 1 at once
    with pytest.raises(RuntimeError, match="2 trajectories stored, 5 requested"):
        collect(spec(cut))
    (cut / ".manifest.json.deadbeef.tmp").write_text("{")  # what a kill mid-write leaves
    (cut / "shards" / ".tmp-w001-00000-deadbeef").mkdir()
    limit.clear()
    collect(spec(cut, num_envs=3))
    assert not list(cut.glob(".*.tmp")) and not list((cut / "shards").glob(".tmp-*"))
    a, b = TrajectoryDataset(whole), TrajectoryDataset(cut)
    ea, eb = a.meta["episode"].tolist(), b.meta["episode"].tolist()
    assert sorted(ea) == sorted(eb) == [0, 1, 2, 3, 4]
    for e in ea:
        ta, tb = a[ea.index(e)], b[eb.index(e)]
        assert ta.shape == tb.shape and (ta == tb).all(), f"episode {e} differs"
    assert a.header["config_hash"] == b.header["config_hash"]
    assert dataset_header(spec(cut, num_envs=7), 3, 0.02, 10)["config_hash"] == a.header["config_hash"]
    assert dataset_header(dataclasses.replace(spec(cut), workers=3), 3, 0.02, 10)["config_hash"] != \
        a.header["config_hash"]
