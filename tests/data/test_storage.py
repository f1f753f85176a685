"""Shards, manifest atomicity, the TorchRL storage/sampler and the reader, on synthetic data.

Synthetic frames carry their identity: ``pose[..., 0]`` is the episode index and ``pose[..., 1]``
the frame index, so a sampled window shows where it came from.
"""
import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from probe.data.recording import META_FIELDS, frame_spec
from probe.data.storage import (DatasetError, DatasetWriter, ShardedFrameStorage, TrajectoryDataset,
                                TrajectorySampler, read_manifest, split_by_seed)

S = 3
HEADER = {"config_hash": "abc", "n_slots": S, "policies": ["p0", "p1"], "difficulties": ["easy", "hard"],
          "modes": ["none"]}
FIXTURE = Path(__file__).parent / "fixtures" / "tiny"


def _traj(episode, length):
    f = TensorDict({}, [length])
    for key, (shape, dtype) in frame_spec(S).items():
        f.set(key, torch.zeros((length, *shape), dtype=dtype))
    f["pose"][:, 0] = episode
    f["pose"][:, 1] = torch.arange(length, dtype=torch.float32)
    meta = {k: 0 for k in META_FIELDS}
    meta.update(episode=episode, scene_seed=1000 + episode, length=length, steps=2 * length, policy=episode % 2,
                difficulty=episode % 2)
    for k in ("present", "static", "touched_any", "direct_any"):
        meta[k] = torch.zeros(S, dtype=torch.bool)
    return f, meta


def _dataset(root, lengths_per_shard, header=HEADER):
    w = DatasetWriter(root, header)
    w.open()
    e = 0
    for i, lengths in enumerate(lengths_per_shard):
        trajs = []
        for n in lengths:
            trajs.append(_traj(e, n))
            e += 1
        w.write_shard(w.next_shard_name(0), 0, trajs)
    return w


def test_shards_and_manifest(tmp_path):
    w = _dataset(tmp_path, [[5, 7], [3], [9, 2, 4]])
    m = read_manifest(tmp_path)
    assert m["totals"]["trajectories"] == 6 and m["totals"]["frames"] == 30 and m["totals"]["shards"] == 3
    assert [s["name"] for s in m["shards"]] == ["w000-00000", "w000-00001", "w000-00002"]
    assert w.done_episodes().tolist() == list(range(6))
    ds = TrajectoryDataset(tmp_path)
    assert len(ds) == 6 and len(ds.storage) == 30
    assert ds.meta["start"].tolist() == [0, 5, 12, 15, 24, 26]
    for i, n in enumerate([5, 7, 3, 9, 2, 4]):
        t = ds[i]
        assert t.shape == (n,) and t["mask"].all()
        assert (t["pose"][:, 0] == i).all() and t["pose"][:, 1].tolist() == list(range(n))


def test_dropped_only_shard_counts_blowups(tmp_path):
    w = _dataset(tmp_path, [[4]])
    _, meta = _traj(7, 3)
    w.write_shard(w.next_shard_name(1), 1, [], dropped=[meta])
    m = read_manifest(tmp_path)
    assert m["totals"]["dropped_blowups"] == 1 and m["totals"]["trajectories"] == 1
    assert 7 in w.done_episodes().tolist()
    assert len(TrajectoryDataset(tmp_path)) == 1


def test_failed_shard_write_leaves_nothing(tmp_path, monkeypatch):
    w = _dataset(tmp_path, [[4]])
    before = (tmp_path / "manifest.json").read_text()

    def boom(self, *a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(TensorDict, "memmap_", boom)
    with pytest.raises(OSError, match="disk full"):
        w.write_shard(w.next_shard_name(0), 0, [_traj(1, 3)])
    assert sorted(p.name for p in (tmp_path / "shards").iterdir()) == ["w000-00000"]
    assert (tmp_path / "manifest.json").read_text() == before


def test_killed_writer_leftovers_are_invisible_and_cleaned(tmp_path):
    w = _dataset(tmp_path, [[4]])
    # What SIGKILL during a shard write leaves: a partial temp dir (never renamed).
    tmp = tmp_path / "shards" / ".tmp-w000-00001-deadbeef"
    (tmp / "frames").mkdir(parents=True)
    (tmp / "frames" / "joint_pos.memmap").write_bytes(b"\0" * 10)
    assert w.rebuild_manifest()["totals"]["trajectories"] == 1
    assert len(TrajectoryDataset(tmp_path)) == 1
    DatasetWriter(tmp_path, HEADER).open()
    assert not tmp.exists()


def test_manifest_write_is_atomic(tmp_path, monkeypatch):
    w = _dataset(tmp_path, [[4]])
    before = (tmp_path / "manifest.json").read_text()

    def fail(src, dst):
        raise OSError("crash before rename")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError):
        w.write_shard(w.next_shard_name(0), 0, [_traj(1, 3)])
    monkeypatch.undo()
    # The old manifest is intact; the shard that did land is picked up by the next rebuild.
    assert (tmp_path / "manifest.json").read_text() == before
    assert json.loads(before)["totals"]["trajectories"] == 1
    assert not list(tmp_path.glob(".manifest.json.*.tmp"))
    assert w.rebuild_manifest()["totals"]["trajectories"] == 2


def test_inconsistencies_raise_with_the_file(tmp_path):
    w = _dataset(tmp_path, [[4]])
    with pytest.raises(DatasetError, match="another config"):
        DatasetWriter(tmp_path, dict(HEADER, config_hash="zzz")).open()
    with pytest.raises(DatasetError, match="already exists"):
        w.write_shard("w000-00000", 0, [_traj(5, 2)])
    with pytest.raises(DatasetError, match=r"w000-00001: episode 0 is already in shard w000-00000"):
        w.write_shard(w.next_shard_name(0), 0, [_traj(0, 2)])  # episode 0 again
    assert sorted(p.name for p in (tmp_path / "shards").iterdir()) == ["w000-00000"]
    # A duplicate that got onto disk anyway (say, a shard copied by hand) fails the rebuild.
    shutil.copytree(tmp_path / "shards" / "w000-00000", tmp_path / "shards" / "w009-00000")
    rec = json.loads((tmp_path / "shards" / "w009-00000" / "shard.json").read_text())
    (tmp_path / "shards" / "w009-00000" / "shard.json").write_text(json.dumps(dict(rec, name="w009-00000")))
    with pytest.raises(DatasetError, match=r"w009-00000/shard.json: episode 0 is also in shard w000-00000"):
        w.rebuild_manifest()


def test_corrupt_manifest_and_shard_are_reported(tmp_path):
    _dataset(tmp_path, [[4]])
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(DatasetError, match=r"manifest.json: dataset manifest is not valid JSON"):
        TrajectoryDataset(tmp_path)
    with pytest.raises(DatasetError, match="not found"):
        TrajectoryDataset(tmp_path / "nowhere")


def test_storage_get_pads_and_keeps_shape(tmp_path):
    _dataset(tmp_path, [[3, 2], [4]])
    st = TrajectoryDataset(tmp_path).storage
    assert isinstance(st, ShardedFrameStorage)
    idx = torch.tensor([[0, 4, -1], [5, 8, -1]])
    out = st.get(idx)
    assert out.shape == (2, 3)
    assert out["mask"].tolist() == [[True, True, False], [True, True, False]]
    assert out["pose"][..., 0].tolist() == [[0, 1, 0], [2, 2, 0]]  # crosses shards
    assert out["pose"][..., 1].tolist() == [[0, 1, 0], [0, 3, 0]]
    assert out["joint_pos"].shape == (2, 3, 12)
    with pytest.raises(IndexError):
        st.get(torch.tensor([9]))
    with pytest.raises(RuntimeError, match="read-only"):
        st.set(0, out[0])


def test_windows_never_cross_trajectories(tmp_path):
    lengths = [[3, 40, 12], [25], [7, 60, 1]]
    _dataset(tmp_path, lengths)
    ds = TrajectoryDataset(tmp_path)
    length = dict(zip(ds.meta["episode"].tolist(), ds.meta["length"].tolist()))
    rb = ds.replay_buffer(batch_size=64, slice_len=10, generator=torch.Generator().manual_seed(0))
    seen = set()
    for _ in range(20):
        b = rb.sample()
        assert b.shape == (64, 10) and b["mask"].all()
        ep, t = b["pose"][..., 0], b["pose"][..., 1]
        assert (ep == ep[:, :1]).all()  # one trajectory per window
        assert (t[:, 1:] - t[:, :-1] == 1).all()  # consecutive frames
        for e, last in zip(ep[:, 0].long().tolist(), t[:, -1].long().tolist()):
            assert last < length[e]
            seen.add(e)
    assert seen == {e for e, n in length.items() if n >= 10}  # short ones skipped (strict_length)


def test_short_trajectories_padded_when_not_strict(tmp_path):
    _dataset(tmp_path, [[3, 20]])
    ds = TrajectoryDataset(tmp_path)
    b = ds.replay_buffer(batch_size=200, slice_len=8, strict_length=False).sample()
    short = b["pose"][:, 0, 0] == 0
    assert short.any() and (~short).any()
    assert b["mask"][short].sum(1).tolist() == [3] * int(short.sum())
    assert (b["pose"][short][:, 3:] == 0).all()


def test_whole_trajectories(tmp_path):
    _dataset(tmp_path, [[5, 9], [2]])
    ds = TrajectoryDataset(tmp_path)
    b, info = ds.replay_buffer(batch_size=32).sample(return_info=True)
    n = b["mask"].sum(1)
    lengths = ds.meta["length"][info["trajectory"]]
    assert torch.equal(n, lengths) and b.shape[1] == int(lengths.max())
    assert (b["pose"][..., 1][b["mask"]] >= 0).all()
    assert torch.equal(b["pose"][:, 0, 0].long(), ds.meta["episode"][info["trajectory"]])


def test_sampler_weights_and_errors():
    s = TrajectorySampler(torch.tensor([0, 5]), torch.tensor([5, 5]), slice_len=2, weights=torch.tensor([0.0, 1.0]))
    index, info = s.sample(None, 50)
    assert (info["trajectory"] == 1).all() and (index >= 5).all()
    with pytest.raises(RuntimeError, match="no trajectory of at least 9 frames"):
        TrajectorySampler(torch.tensor([0]), torch.tensor([5]), slice_len=9).sample(None, 1)
    with pytest.raises(ValueError):
        TrajectorySampler(torch.tensor([0]), torch.tensor([5, 6]))


def test_sampler_group_by_length():
    # Lengths 1..8, 4 batches of 2 per pool: sorted neighbours pair up, so every batch holds two
    # trajectories whose lengths come from the same sorted pair, and a pool is handed out whole.
    length = torch.arange(1, 9)
    start = torch.cat([torch.zeros(1, dtype=torch.int64), length.cumsum(0)[:-1]])
    s = TrajectorySampler(start, length, group_by_length=4)
    torch.manual_seed(0)
    drawn, widths = [], []
    for _ in range(4):
        index, info = s.sample(None, 2)
        drawn.append(info["trajectory"])
        widths.append(index.shape[1])
        assert index.shape[1] == int(length[info["trajectory"]].max())
    assert not s._queue  # the pool of 4 batches is used up after 4 calls
    pool = torch.cat(drawn)
    ranked = pool[torch.argsort(length[pool], stable=True)]
    assert sorted(tuple(sorted(b.tolist())) for b in drawn) == sorted(tuple(sorted(p.tolist())) for p in ranked.view(4, 2))
    # The padded frames of the grouped batches are at most those of any other pairing of the pool.
    assert sum(widths) <= sum(int(length[p].max()) for p in pool.view(4, 2))
    with pytest.raises(ValueError, match="whole trajectories"):
        TrajectorySampler(start, length, slice_len=2, group_by_length=4)
    with pytest.raises(ValueError, match=">= 0"):
        TrajectorySampler(start, length, group_by_length=-1)


def test_sampler_state_dict_carries_the_undealt_batches():
    length = torch.arange(1, 9)
    start = torch.cat([torch.zeros(1, dtype=torch.int64), length.cumsum(0)[:-1]])
    s = TrajectorySampler(start, length, group_by_length=4)
    torch.manual_seed(0)
    s.sample(None, 2)  # draws a pool of 4 batches, hands out 1
    state = s.state_dict()
    assert state["queue"].shape == (3, 2)
    rest = [s.sample(None, 2)[1]["trajectory"] for _ in range(3)]
    fresh = TrajectorySampler(start, length, group_by_length=4)
    fresh.load_state_dict(state)
    assert all(torch.equal(fresh.sample(None, 2)[1]["trajectory"], r) for r in rest)
    assert TrajectorySampler(start, length).state_dict()["queue"].numel() == 0


def test_concat_datasets(tmp_path):
    # a: episodes 0, 1 (5 and 7 frames); b: episodes 0, 1, 2 (3, 9, 2 frames), curated view of 0 and 2.
    _dataset(tmp_path / "a", [[5, 7]])
    _dataset(tmp_path / "b", [[3], [9, 2]])
    a, b = TrajectoryDataset(tmp_path / "a"), TrajectoryDataset(tmp_path / "b", selection=[0, 2])
    ds = TrajectoryDataset.concat([a, b])
    assert len(ds) == 4 and len(ds.storage) == 12 + 14
    assert ds.meta["start"].tolist() == [0, 5, 12, 24] and ds.meta["length"].tolist() == [5, 7, 3, 2]
    assert ds.meta["source"].tolist() == [0, 0, 1, 1] and ds.roots == [tmp_path / "a", tmp_path / "b"]
    # Trajectory 3 is b's episode 2: frames carry (episode, step) in pose[:, :2].
    assert ds[3]["pose"][:, 0].tolist() == [2, 2] and ds[3]["pose"][:, 1].tolist() == [0, 1]
    batch, info = ds.replay_buffer(batch_size=16).sample(return_info=True)
    assert torch.equal(batch["mask"].sum(1), ds.meta["length"][info["trajectory"]])
    train, val = ds.split(val_fraction=0.5)
    assert len(train) + len(val) == 4 and train.roots == ds.roots
    _dataset(tmp_path / "c", [[4]], header=dict(HEADER, policies=["p0", "other"]))
    with pytest.raises(DatasetError, match="header 'policies'"):
        TrajectoryDataset.concat([a, TrajectoryDataset(tmp_path / "c")])


def test_batches_cover_every_trajectory_in_length_order(tmp_path):
    _dataset(tmp_path, [[5, 9], [2, 7, 4]])
    ds = TrajectoryDataset(tmp_path)
    batches = list(ds.batches(batch_size=2, max_len=8))
    # Lengths 5, 9, 2, 7, 4 cropped to 8 and sorted: (2, 4), (5, 7), (8).
    assert [b.shape for b in batches] == [torch.Size([2, 4]), torch.Size([2, 7]), torch.Size([1, 8])]
    assert [b["mask"].sum(1).tolist() for b in batches] == [[2, 4], [5, 7], [8]]
    assert [int(b["pose"][i, 0, 0]) for b in batches for i in range(b.shape[0])] == [2, 4, 0, 3, 1]
    with pytest.raises(ValueError, match="batch_size"):
        next(ds.batches(0))


def test_split_by_scene_seed(tmp_path):
    seeds = torch.arange(10_000)
    val = split_by_seed(seeds, 0.2, seed=0)
    assert abs(float(val.float().mean()) - 0.2) < 0.02
    assert torch.equal(val, split_by_seed(seeds, 0.2, seed=0))
    assert not torch.equal(val, split_by_seed(seeds, 0.2, seed=1))
    assert torch.equal(split_by_seed(seeds[::3], 0.2), val[::3])  # per seed, stable as the set changes
    _dataset(tmp_path, [[2] * 20])
    ds = TrajectoryDataset(tmp_path)
    train, va = ds.split(0.3, seed=0)
    a, b = set(train.meta["scene_seed"].tolist()), set(va.meta["scene_seed"].tolist())
    assert not a & b and len(a) + len(b) == 20
    assert len(va) > 0 and va[0]["mask"].all()
    with pytest.raises(ValueError):
        split_by_seed(seeds, 1.5)


def test_selection_by_episode_and_curated(tmp_path):
    _dataset(tmp_path, [[2, 3], [4]])
    ds = TrajectoryDataset(tmp_path, selection=[2, 0])
    assert ds.meta["episode"].tolist() == [2, 0] and ds[0].shape == (4,)
    assert ds.subset(torch.tensor([False, True])).meta["episode"].tolist() == [0]
    assert ds.subset([1]).meta["episode"].tolist() == [0] and ds.names("policy") == ["p0", "p1"]
    (tmp_path / "curation.json").write_text(json.dumps({"episodes": [1]}))
    assert TrajectoryDataset(tmp_path, selection="curated").meta["episode"].tolist() == [1]
    with pytest.raises(DatasetError, match="episodes \\[9\\] are not in the dataset"):
        TrajectoryDataset(tmp_path, selection=[9])


def test_fixture_written_by_the_recipe_still_reads():
    """A dataset written by ``probe run collect`` (4 trajectories): guards the on-disk format.

    Regenerate after a deliberate format change (bump storage.VERSION) with
    ``probe run collect --config collect_cpu output_dir=tests/data/fixtures/tiny n_trajectories=4
    env.time_limit=1.0 env.num_envs=2 workers=1 shard_size=2 progress=false`` and delete its
    collect_summary.json and lock files.
    """
    ds = TrajectoryDataset(FIXTURE)
    assert len(ds) == 4 and ds.header["n_slots"] == 3
    for i in range(len(ds)):
        t = ds[i]
        assert t.shape == (int(ds.meta["length"][i]),) and t["mask"].all()
        assert torch.isfinite(t["joint_pos"]).all()
    cur = TrajectoryDataset(FIXTURE, selection="curated")
    assert 0 < len(cur) <= 4
    b = ds.replay_buffer(batch_size=4, slice_len=10).sample()
    assert b["joint_torque"].shape == (4, 10, 12)
