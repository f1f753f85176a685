"""The benchmark: scoring by hand, seed keys, controllers, and short end-to-end runs of the
eval_benchmark and ablation recipes (scripted controller, untrained tiny ORMs, no training)."""
import dataclasses
import json
from pathlib import Path
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from probe.config import load_config
from probe.envs.labels import contact_windows
from probe.eval.benchmark import (
    EVAL_SCENE_TAG,
    BenchmarkConfig,
    evaluate,
    orm_estimator,
    true_part_estimator,
    scene_key,
    score_saved_episodes,
    write_result,
)
from probe.eval.scoring import score_episode
from probe.orm.reconstructor import DeployError, DeployOverrides, DeploySettings, Reconstructor
from probe.policies.controller import ForwardCommand, RoundRobinNavigator
from probe.eval.figures import EpisodeRecord
from probe.eval.tables import TABLE_KEYS
from probe.orm import ORM, ORMConfig, save_orm_checkpoint
from recipes import ablation, eval_benchmark


@pytest.fixture(autouse=True)
def _one_thread():
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(prev)


def _tiny_orm(path, input_set="D", n_slots=3):
    torch.manual_seed(0)
    cfg = ORMConfig(input_set=input_set, d_model=16, n_layers=1, n_heads=2, d_ff=32, decoder_hidden=16,
                    n_slots=n_slots, context=64)
    return str(save_orm_checkpoint(path, ORM(cfg)))


# ----------------------------------------------------------------------------- scoring by hand
def _scene():
    """T = 10 frames, 3 boxes: box 2 (static) touched at frames 2-5, box 0 (movable) at 4-7,
    box 1 (static) never. Windows: box 2 [2, 7], box 0 [4, 7]; t_final = 7; slot order (2, 0, 1)."""
    T, S = 10, 3
    touched = np.zeros((T, S), dtype=bool)
    touched[2:6, 2] = True
    touched[4:8, 0] = True
    true = np.zeros((T, S, 5))
    true[:, 0] = [1.0, 0.0, 0.0, 0.4, 1.0]
    true[:, 1] = [2.0, 0.5, 0.0, 0.4, 0.6]
    true[:, 2] = [1.5, -0.5, 0.0, 0.4, 0.6]
    return touched, true, np.ones(S, dtype=bool), np.array([False, True, True])


def test_score_episode_maps_slots_by_first_contact():
    touched, true, present, static = _scene()
    T = touched.shape[0]
    boxes = np.zeros((T, 2, 5))
    boxes[:, 0] = true[:, 2]                                    # slot 0 = box 2, exact
    boxes[:, 1] = true[:, 0] + np.array([0.1, 0, 0, 0, 0])      # slot 1 = box 0, 0.1 m off in x
    logit = np.tile([5.0, -5.0], (T, 1))                        # static, movable: both right
    recs, info = score_episode("Hard", touched, true, present, static, {"orm": (boxes, logit)})
    assert info["perm"].tolist() == [2, 0, 1]
    by_obstacle = {r["obstacle"]: r for r in recs["orm"]}
    assert set(by_obstacle) == {0, 2}                            # box 1 was never touched
    # Box 2: exact. Static boxes are numbered by x: box 2 (x 1.5) is "Static 1", box 1 "Static 2".
    assert by_obstacle[2]["type"] == "Static 1" and by_obstacle[2]["iou"] == pytest.approx(1.0)
    # Box 0: 0.4 × 1 boxes 0.1 m apart: overlap 0.3 × 1, union 0.5, IoU 0.6; x error 0.1.
    r0 = by_obstacle[0]
    assert r0["type"] == "Movable" and r0["iou"] == pytest.approx(0.6) and r0["x"] == pytest.approx(0.1)
    assert r0["t_first"] == 4 and r0["t_final"] == 7 and by_obstacle[2]["t_first"] == 2
    assert all(r["static_correct"] for r in recs["orm"])
    assert info["unassigned"] == {"orm": 0}


def test_obstacles_beyond_an_estimators_slots_are_unassigned():
    touched, true, present, static = _scene()
    T = touched.shape[0]
    one = (np.tile(true[:1, 2], (T, 1))[:, None], np.full((T, 1), -1.0))  # one slot, calls static wrong
    recs, info = score_episode("Hard", touched, true, present, static, {"one": one})
    assert [r["obstacle"] for r in recs["one"]] == [2]
    assert info["unassigned"] == {"one": 1}
    assert recs["one"][0]["static_correct"] is False
    with pytest.raises(ValueError, match=r"predictions\['bad'\]"):
        score_episode("Hard", touched, true, present, static, {"bad": (np.zeros((T, 2, 4)), np.zeros((T, 2)))})


def test_saved_episodes_rescore_like_the_run_and_take_offline_estimators(tmp_path):
    touched, true, present, static = _scene()
    T = touched.shape[0]
    boxes = np.zeros((T, 2, 5))
    boxes[:, 0] = true[:, 2]
    boxes[:, 1] = true[:, 0]                                   # both exact
    logit = np.tile([5.0, -5.0], (T, 1))
    window = contact_windows(touched)
    rec = EpisodeRecord(difficulty="hard", scene=scene_key(3000, "hard", 7), dt=0.04, robot_pose=np.zeros((T, 3)),
                        true_boxes=true, present=present, static=static, window=window, perm=np.array([2, 0, 1]),
                        predictions={"orm": {"boxes": boxes, "contact_logit": np.zeros((T, 2)), "static_logit": logit}})
    path = rec.save(tmp_path / "hard_0007.npz")

    def shifted(r):  # the saved answer 0.2 m further along x
        return r.predictions["orm"]["boxes"] + np.array([0.2, 0, 0, 0, 0]), r.predictions["orm"]["static_logit"]

    out = score_saved_episodes([path], {"shifted": shifted})
    direct, _ = score_episode("Hard", touched, true, present, static, {"orm": (boxes, logit)})
    assert out["orm"] == [dict(r, scene=7, difficulty="hard") for r in direct["orm"]]  # windows give the touches' records
    # 0.4 m deep boxes 0.2 m apart along x: overlap 0.2 × l, union 0.6 × l, IoU 1/3; x error 0.2.
    assert [r["iou"] for r in out["shifted"]] == pytest.approx([1 / 3, 1 / 3])
    assert [r["x"] for r in out["shifted"]] == pytest.approx([0.2, 0.2])
    with pytest.raises(ValueError, match=r"hard_0007.npz: extra estimators \['orm'\]"):
        score_saved_episodes([path], {"orm": shifted})


def test_true_parts_take_the_truth_of_each_slots_obstacle(tmp_path):
    touched, true, present, static = _scene()
    T = touched.shape[0]
    boxes = np.zeros((T, 2, 5))
    boxes[:, 0] = true[:, 2] + [0.2, 0.0, 0.0, 0.0, 0.0]      # slot 0 is box 2, 0.2 m off along x
    boxes[:, 1] = true[:, 0] + [0.2, 0.0, 0.0, 0.0, 0.0]      # slot 1 is box 0
    rec = EpisodeRecord(difficulty="hard", scene=scene_key(3000, "hard", 3), dt=0.04, robot_pose=np.zeros((T, 3)),
                        true_boxes=true, present=present, static=static, window=contact_windows(touched),
                        perm=np.array([2, 0, 1]),
                        predictions={"orm": {"boxes": boxes, "contact_logit": np.zeros((T, 2)),
                                             "static_logit": np.zeros((T, 2))}})
    path = rec.save(tmp_path / "hard_0003.npz")
    out = score_saved_episodes([path], {"true_x": true_part_estimator(["x"]), "true_y": true_part_estimator(["y"])})
    assert [r["iou"] for r in out["orm"]] == pytest.approx([1 / 3, 1 / 3])
    assert [r["iou"] for r in out["true_x"]] == pytest.approx([1.0, 1.0])  # the only error was in x
    assert [r["iou"] for r in out["true_y"]] == pytest.approx([1 / 3, 1 / 3])
    with pytest.raises(ValueError, match="subset of"):
        true_part_estimator(["z"])
    with pytest.raises(ValueError, match="no predictions of 'baseline'"):
        true_part_estimator(["x"], base="baseline")(EpisodeRecord.load(path))


# ----------------------------------------------------------------------------- seeds, controllers
def test_scene_keys_are_per_difficulty_and_index():
    assert scene_key(3000, "medium", 7) == [EVAL_SCENE_TAG, 3000, 1, 7]
    keys = {tuple(scene_key(3000, d, i)) for d in ("easy", "medium", "hard") for i in range(50)}
    assert len(keys) == 150
    # The 4-word key seeds MT19937 by init_by_array: not the state any integer seed gives.
    a = np.random.RandomState(scene_key(0, "easy", 0)).randint(2**31, size=4)
    assert not any(np.array_equal(a, np.random.RandomState(k).randint(2**31, size=4))
                   for k in (0, EVAL_SCENE_TAG, 1, 2))
    with pytest.raises(ValueError, match="difficulty"):
        scene_key(0, "extreme", 0)
    with pytest.raises(ValueError, match="index"):
        scene_key(0, "easy", -1)


def test_forward_command_holds_the_heading():
    td = TensorDict({"pose": torch.tensor([[0.0, 0.0, 0.2], [0.0, 0.0, -1.0]])}, [2])
    cmd = ForwardCommand(speed=0.3, yaw_gain=1.5, yaw_sign=-1.0)(td)["command"]
    # ω = yaw_sign · gain · (−yaw): 0.3 for yaw 0.2; −1.5 clipped to −0.4 for yaw −1.
    torch.testing.assert_close(cmd, torch.tensor([[0.3, 0.0, 0.3], [0.3, 0.0, -0.4]]))


def test_round_robin_picks_each_scenes_policy():
    actors = [TensorDictModule(lambda h, v=v: torch.full((h.shape[0], 3), v), in_keys=["nav_history"],
                               out_keys=["command"]) for v in (0.1, 0.2, 0.3)]
    nav = RoundRobinNavigator(actors)
    td = TensorDict({"nav_history": torch.zeros(4, 8), "policy_index": torch.tensor([2, 0, 1, 0])}, [4])
    assert nav(td)["command"][:, 0].tolist() == pytest.approx([0.3, 0.1, 0.2, 0.1])


# ----------------------------------------------------------------------------- end to end
def test_evaluate_with_refills_and_write_result(tmp_path):
    orm = _tiny_orm(tmp_path / "orm.pt")
    # 3 scenes on 2 envs: the third starts in whichever env finishes first (partial reset).
    cfg = BenchmarkConfig(controller="scripted", orm_checkpoint=orm, difficulties=["medium"], n=3, num_envs=2,
                          time_limit=2.0, keep_episodes=1, seed=11)
    res = evaluate(cfg, episode_dir=tmp_path / "episodes", log=None)
    assert res.estimators == ["orm", "baseline"]
    assert sorted(s["scene"] for s in res.scenes) == [0, 1, 2]
    assert all(1 <= s["frames"] <= 50 for s in res.scenes)  # 2 s at 25 Hz
    metrics = write_result(res, tmp_path / "out")
    assert [tuple(r) for r in metrics["table"]] == [TABLE_KEYS] * 7
    assert "baseline_table" in metrics and metrics["episodes"]["medium"]["scenes"] == 3
    assert metrics["timing"]["per_difficulty"]["medium"]["scenes"] == 3
    for name in ("metrics.json", "table.md", "table.csv", "table_orm.md", "table_baseline.csv", "records.jsonl",
                 "scenes.jsonl"):
        assert (tmp_path / "out" / name).is_file(), name
    json.loads((tmp_path / "out" / "metrics.json").read_text())  # strict JSON (no NaN)
    (ep,) = res.episodes
    rec = EpisodeRecord.load(ep)
    assert rec.scene == scene_key(11, "medium", 0)
    assert rec.qpos.shape[0] == rec.n_frames == res.scenes[[s["scene"] for s in res.scenes].index(0)]["frames"]
    assert set(rec.predictions) == {"orm", "baseline"}
    assert rec.predictions["orm"]["boxes"].shape == (rec.n_frames, 3, 5)
    assert np.isfinite(rec.predictions["orm"]["boxes"]).all()


def test_workers_split_the_scenes_and_merge_them_in_scene_order(tmp_path):
    from probe.eval.benchmark import _BenchmarkScenes

    # Worker 1 of 3 runs scenes 1, 4, 7 of n = 8.
    shard = _BenchmarkScenes(BenchmarkConfig(n=8), "easy", _SpecTask(), 1, shard=(1, 3))
    assert [shard().tag for _ in range(3)] + [shard()] == [1, 4, 7, None]
    orm = _tiny_orm(tmp_path / "orm.pt")
    cfg = BenchmarkConfig(controller="scripted", orm_checkpoint=orm, difficulties=["easy"], n=5, num_envs=4,
                          workers=2, time_limit=1.0, keep_episodes=5, seed=11)
    res = evaluate(cfg, episode_dir=tmp_path / "episodes", log=None)
    assert [s["scene"] for s in res.scenes] == [0, 1, 2, 3, 4]
    timing = res.timing["easy"]
    assert timing["workers"] == 2 and timing["num_envs"] == 4
    # Each worker steps B = 2 envs (scenes 0, 2, 4 and 1, 3): an env step is a batch step times 2,
    # and ms per env step is each worker's wall time over its own env steps.
    assert timing["env_steps"] == 2 * timing["nav_steps"]
    assert timing["ms_per_env_step"] == pytest.approx(1e3 * timing["wall_s"] * 2 / timing["env_steps"])
    for name in res.estimators:
        scenes = [r["scene"] for r in res.records[name]]
        assert scenes == sorted(scenes)
    assert [Path(p).name for p in res.episodes] == [f"easy_{i:04d}.npz" for i in range(5)]


def test_a_scenes_rollout_does_not_depend_on_its_env(tmp_path):
    from probe.eval.benchmark import EVAL_SCENE_TAG, _BenchmarkScenes
    from probe.seeding import mix

    scene = _BenchmarkScenes(BenchmarkConfig(n=8, seed=7), "hard", _SpecTask(), 1, shard=(5, 8))()
    assert scene.seed == int(mix(EVAL_SCENE_TAG, 7, 2, 5))  # hard is difficulty 2
    # Scripted (no network rounding), pushes on: 3 scenes alone in one env or side by side.
    base = dict(controller="scripted", orm_checkpoint="", difficulties=["easy"], n=3, time_limit=6.0, seed=2)
    one = evaluate(BenchmarkConfig(num_envs=1, **base), log=None)
    three = evaluate(BenchmarkConfig(num_envs=3, **base), log=None)
    key = lambda r: r["scene"]  # noqa: E731
    assert sorted(one.scenes, key=key) == sorted(three.scenes, key=key)
    assert sorted(one.records["baseline"], key=key) == sorted(three.records["baseline"], key=key)


class _SpecTask:
    def sample_episode(self, random_state):
        return None


class _EndsEnvZeroEarly:
    """Proxy of the benchmark env that ends env 0's episode after ``at`` steps, once: the next
    scene then starts in env 0 while env 1 runs on (a partial reset mid-batch)."""

    def __init__(self, env, at):
        self.env, self.at, self.n = env, at, 0

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, td):
        out = self.env.step(td)
        self.n += 1
        if self.n == self.at:
            for key in ("done", "truncated"):  # the env's outputs may be inference tensors: write copies
                flag = out["next", key].clone()
                flag[0] = True
                out["next", key] = flag
        return out


def test_streams_reset_per_scene_mid_batch(tmp_path, monkeypatch):
    """Recorded estimates of every scene equal the estimators run offline on that scene's own
    inputs from its first frame, also for the scene started in env 0 while env 1 kept running."""
    import probe.eval.benchmark as bm
    from probe.eval.baseline import BaselineConfig, run_baseline
    from probe.orm import load_orm_checkpoint

    build = bm.benchmark_hierarchy

    def patched(cfg, difficulty, num_envs):
        h = build(cfg, difficulty, num_envs)
        return dataclasses.replace(h, env=_EndsEnvZeroEarly(h.env, at=12))

    monkeypatch.setattr(bm, "benchmark_hierarchy", patched)
    orm_path = _tiny_orm(tmp_path / "orm.pt")
    cfg = BenchmarkConfig(controller="scripted", orm_checkpoint=orm_path, difficulties=["easy"], n=3, num_envs=2,
                          time_limit=1.2, keep_episodes=3, seed=5)
    res = evaluate(cfg, episode_dir=tmp_path / "episodes", log=None)
    frames = {s["scene"]: s["frames"] for s in res.scenes}
    assert frames == {0: 12, 1: 30, 2: 30}  # scene 2 ran in env 0 from global step 12 to 42
    orm = load_orm_checkpoint(orm_path).eval()
    for path in res.episodes:
        rec = EpisodeRecord.load(path)
        x = {k: torch.from_numpy(v)[None] for k, v in rec.inputs.items()}
        with torch.no_grad():
            full = orm(TensorDict({k: x[k] for k in orm.config.channels}, [1, rec.n_frames]))
        torch.testing.assert_close(torch.from_numpy(rec.predictions["orm"]["boxes"][..., :3]), full["orm", "pose"][0],
                                   atol=1e-4, rtol=1e-4)
        base = run_baseline(x["pose"], x["command"], BaselineConfig(n_slots=3))
        torch.testing.assert_close(torch.from_numpy(rec.predictions["baseline"]["boxes"][..., :3]), base["pose"][0])


def test_evaluate_rejects_nothing_to_do():
    with pytest.raises(ValueError, match="nothing to evaluate"):
        evaluate(BenchmarkConfig(orm_checkpoint="", baseline=False), log=None)
    with pytest.raises(ValueError, match="difficulties"):
        evaluate(BenchmarkConfig(orm_checkpoint="", difficulties=["extreme"]), log=None)


def test_eval_benchmark_recipe_writes_tables_and_figures(tmp_path, capsys):
    cfg = eval_benchmark.Config(output_dir=str(tmp_path / "run"), controller="scripted", orm_checkpoint="",
                                difficulties=["easy"], n=2, num_envs=2, time_limit=1.2, keep_episodes=1,
                                animations=1, animation_stride=10)
    eval_benchmark.main(cfg)
    out = tmp_path / "run"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["estimator"] == "baseline" and len(metrics["table"]) == 7
    assert metrics["seeds"]["seed"] == cfg.seed and metrics["config"]["n"] == 2
    assert (out / "figures" / "easy_0000_baseline.png").is_file()
    assert (out / "figures" / "easy_0000_baseline.gif").is_file()
    assert "Non-learned baseline" in capsys.readouterr().out


def test_compare_orms_score_on_the_same_rollouts(tmp_path):
    # The same weights under two names, on one set of rollouts: identical records, one table each.
    ckpt = _tiny_orm(tmp_path / "tiny.pt")
    cfg = eval_benchmark.Config(output_dir=str(tmp_path / "run"), controller="scripted", orm_checkpoint=ckpt,
                                compare_orms={"again": ckpt}, baseline=False, difficulties=["medium"], n=2,
                                num_envs=2, time_limit=4.0, keep_episodes=0, figures=False)
    eval_benchmark.main(cfg)
    out = tmp_path / "run"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["estimator"] == "orm" and list(metrics["estimators"]) == ["orm", "again"]
    records = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    by_name = {k: [{f: v for f, v in r.items() if f != "estimator"} for r in records if r["estimator"] == k]
               for k in ("orm", "again")}
    assert by_name["orm"] and by_name["orm"] == by_name["again"]
    assert (out / "table_again.md").is_file()
    # The same answers paired obstacle by obstacle: every difference is exactly zero.
    paired = {(r["category"], r["type"]): r for r in metrics["paired"]["again"]}
    scored = [r for r in paired.values() if r["n"]]
    assert scored and sum(r["n"] for r in scored) == len(by_name["orm"])
    assert all(r["iou"] == 0.0 for r in scored)
    assert "## ORM − again, paired" in (out / "table.md").read_text()
    # Mirror averaging (a deploy setting, overridden for every ORM) changes the answers but not the
    # rollouts: the same obstacles are scored.
    mirrored = eval_benchmark.Config(**{**dataclasses.asdict(cfg), "output_dir": str(tmp_path / "mir"),
                                        "orm_deploy": DeployOverrides(mirror_average=True)})
    eval_benchmark.main(mirrored)
    rec_all = [json.loads(line) for line in (tmp_path / "mir" / "records.jsonl").read_text().splitlines()]
    rec_m = [r for r in rec_all if r["estimator"] == "orm"]
    assert [r["y"] for r in rec_all if r["estimator"] == "again"] == [r["y"] for r in rec_m]
    assert [(r["obstacle"], r["t_final"]) for r in rec_m] == [(r["obstacle"], r["t_final"]) for r in by_name["orm"]]
    assert [r["y"] for r in rec_m] != [r["y"] for r in by_name["orm"]]
    with pytest.raises(DeployError, match="smooth_half_life_s must be a number of seconds >= 0"):
        eval_benchmark.main(dataclasses.replace(cfg, orm_deploy=DeployOverrides(smooth_half_life_s=-1.0)))
    with pytest.raises(ValueError, match="compare_orms: the name 'orm'"):
        eval_benchmark.main(dataclasses.replace(cfg, compare_orms={"orm": ckpt}))


def test_orm_run_once_per_episode_answers_as_the_stream(tmp_path):
    """orm_online: false runs the ORM over each finished episode instead of step by step: the same
    rollouts, and the same answers to float32 rounding (mirror-averaged and filtered), saved alike."""
    ckpt = _tiny_orm(tmp_path / "tiny.pt")
    cfg = eval_benchmark.Config(output_dir=str(tmp_path / "online"), controller="scripted", orm_checkpoint=ckpt,
                                difficulties=["medium"], n=2, num_envs=2, time_limit=4.0, keep_episodes=2,
                                figures=False, orm_deploy=DeployOverrides(mirror_average=True, smooth_half_life_s=0.5))
    eval_benchmark.main(cfg)
    eval_benchmark.main(dataclasses.replace(cfg, output_dir=str(tmp_path / "episodes"), orm_online=False))

    def records(run, name):
        lines = (tmp_path / run / "records.jsonl").read_text().splitlines()
        return [r for r in map(json.loads, lines) if r["estimator"] == name]

    online, offline = records("online", "orm"), records("episodes", "orm")
    assert online and [(r["scene"], r["obstacle"], r["t_final"]) for r in offline] == [
        (r["scene"], r["obstacle"], r["t_final"]) for r in online]
    for a, b in zip(online, offline):
        assert [b[m] for m in ("iou", "x", "y", "theta", "shape")] == pytest.approx(
            [a[m] for m in ("iou", "x", "y", "theta", "shape")], abs=1e-4)
        assert b["static_pred"] == a["static_pred"]
    assert records("episodes", "baseline") == records("online", "baseline")
    kept = sorted((tmp_path / "online" / "episodes").glob("*.npz"))
    assert len(kept) == 2
    for path in kept:
        a, b = EpisodeRecord.load(path), EpisodeRecord.load(tmp_path / "episodes" / "episodes" / path.name)
        for key in ("boxes", "contact_logit", "static_logit"):
            np.testing.assert_allclose(b.predictions["orm"][key], a.predictions["orm"][key], atol=1e-4)
    timing = json.loads((tmp_path / "episodes" / "metrics.json").read_text())["timing"]["per_difficulty"]["medium"]
    assert timing["orm_precision"] == {"orm": "fp32, whole episodes"}


def test_rescoring_saved_rollouts_gives_the_runs_table_without_simulating(tmp_path, monkeypatch):
    import probe.eval.benchmark as bm

    ckpt = _tiny_orm(tmp_path / "tiny.pt")
    cfg = eval_benchmark.Config(output_dir=str(tmp_path / "run"), controller="scripted", orm_checkpoint=ckpt,
                                difficulties=["medium"], n=2, num_envs=2, time_limit=4.0, keep_episodes=2,
                                figures=False, orm_deploy=DeployOverrides(mirror_average=True, smooth_half_life_s=0.5))
    eval_benchmark.main(cfg)

    def no_simulation(*args):
        raise AssertionError("rescoring simulated a scene")

    monkeypatch.setattr(bm, "_run_difficulty", no_simulation)
    again = dataclasses.replace(cfg, output_dir=str(tmp_path / "again"), rollouts_from=cfg.output_dir,
                                compare_orms={"twin": ckpt})
    eval_benchmark.main(again)

    def records(run):
        lines = (tmp_path / run / "records.jsonl").read_text().splitlines()
        return [json.loads(line) for line in lines]

    def by(recs, name):
        return [r for r in recs if r["estimator"] == name]

    ran, rescored = records("run"), records("again")
    assert by(ran, "orm")  # the scripted trot touches the Medium boxes within 4 s
    assert by(rescored, "baseline") == by(ran, "baseline")  # the run's own saved answer
    key = lambda r: (r["scene"], r["obstacle"], r["t_final"], r["policy"])  # noqa: E731
    assert [key(r) for r in by(rescored, "orm")] == [key(r) for r in by(ran, "orm")]
    # The offline forward is the online stream's (mirror-averaged, filtered), to float32 rounding.
    for r_ran, r_new in zip(by(ran, "orm"), by(rescored, "orm")):
        assert r_new["iou"] == pytest.approx(r_ran["iou"], abs=1e-4)
        assert [r_new[m] for m in ("x", "y", "theta", "shape")] == pytest.approx(
            [r_ran[m] for m in ("x", "y", "theta", "shape")], abs=1e-4)
    assert [dict(r, estimator="orm") for r in by(rescored, "twin")] == by(rescored, "orm")
    first, second = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("run", "again"))
    assert second["episodes"] == first["episodes"]
    assert second["timing"]["per_difficulty"]["medium"]["rescored_from"] == cfg.output_dir
    assert list(second["estimators"]) == ["orm", "twin", "baseline"]

    with pytest.raises(ValueError, match=r"run/metrics.json: config.seed is 3000 there and 3001 here"):
        eval_benchmark.main(dataclasses.replace(again, seed=3001))
    with pytest.raises(ValueError, match=r"the run has no \['hard'\] scenes"):
        eval_benchmark.main(dataclasses.replace(again, difficulties=["medium", "hard"]))
    with pytest.raises(ValueError, match="is this run's output_dir"):
        eval_benchmark.main(dataclasses.replace(again, output_dir=cfg.output_dir))
    (tmp_path / "run" / "episodes" / "medium_0001.npz").unlink()
    with pytest.raises(ValueError, match=r"lacks 1 of their episodes .* keep_episodes >= n"):
        eval_benchmark.main(again)


def test_rescoring_refuses_a_run_of_other_policies(tmp_path):
    import probe.eval.benchmark as bm

    cfg = BenchmarkConfig(orm_checkpoint="", difficulties=["easy"], n=1)  # the shipped π_loc and π_nav
    run = tmp_path / "run"
    (run / "partial").mkdir(parents=True)
    (run / "metrics.json").write_text(json.dumps({"config": dataclasses.asdict(cfg)}))
    (run / "scenes.jsonl").write_text("")
    fingerprint = bm.run_fingerprint(cfg, {})
    (run / "partial" / "easy.json").write_text(json.dumps({"fingerprint": fingerprint}))
    with pytest.raises(ValueError, match="holds 0 easy scenes"):  # the policies pass; the scenes are missing
        bm.rescore(cfg, None, run, log=None)
    fingerprint["sha256"]["nav2"] = "0" * 64  # as if nav3.pt had been trained again since
    (run / "partial" / "easy.json").write_text(json.dumps({"fingerprint": fingerprint}))
    with pytest.raises(ValueError, match=r"partial/easy.json: the run's nav2 checkpoint is not .*nav3.pt by content"):
        bm.rescore(cfg, None, run, log=None)


def test_a_killed_run_resumes_at_its_first_unfinished_difficulty(tmp_path, monkeypatch):
    import probe.eval.benchmark as bm

    ckpt = _tiny_orm(tmp_path / "tiny.pt")
    cfg = eval_benchmark.Config(output_dir=str(tmp_path / "run"), controller="scripted", orm_checkpoint=ckpt,
                                difficulties=["easy", "medium"], n=2, num_envs=2, time_limit=1.2, keep_episodes=0,
                                figures=False)
    eval_benchmark.main(cfg)
    out = tmp_path / "run"
    first = json.loads((out / "metrics.json").read_text())
    records = (out / "records.jsonl").read_text()
    assert sorted(p.name for p in (out / "partial").iterdir()) == ["easy.json", "medium.json"]
    (out / "partial" / "medium.json").unlink()  # as if killed during medium

    ran = []
    run = bm._run_difficulty
    monkeypatch.setattr(bm, "_run_difficulty", lambda c, d, *a: (ran.append(d), run(c, d, *a)))
    eval_benchmark.main(dataclasses.replace(cfg, resume=True))
    assert ran == ["medium"]
    again = json.loads((out / "metrics.json").read_text())
    assert again["table"] == first["table"] and again["baseline_table"] == first["baseline_table"]
    assert (out / "records.jsonl").read_text() == records
    # Another scene seed is another benchmark: nothing is taken from the files.
    ran.clear()
    eval_benchmark.main(dataclasses.replace(cfg, resume=True, seed=cfg.seed + 1))
    assert ran == ["easy", "medium"]
    # Without resume the files are cleared first and everything runs.
    ran.clear()
    eval_benchmark.main(cfg)
    assert ran == ["easy", "medium"]


@pytest.mark.parametrize("name", ["eval_benchmark_cpu", "eval_benchmark_scripted"])
def test_shipped_eval_benchmark_configs_load(name):
    from probe.registry import CONFIG_DIR

    path = CONFIG_DIR / f"{name}.yaml"
    assert path.read_text().startswith(f"# probe run eval_benchmark --config {name}")
    load_config(eval_benchmark.Config, path)


# ----------------------------------------------------------------------------- ablation
def test_ablation_train_config_sets_the_input_set_and_slots():
    cfg = ablation.Config(output_dir="out/abl", seed=5, n_slots=2)
    t = ablation.train_config(cfg, "E")
    assert (t.orm.input_set, t.orm.n_slots, t.seed, t.output_dir) == ("E", 2, 5, "out/abl/train_E")
    assert t.orm.d_model == cfg.train.orm.d_model and t.epochs == cfg.train.epochs


def test_ablation_iou_by_type_pools_categories():
    records = [{"type": "Movable", "iou": 0.2}, {"type": "Movable", "iou": 0.4},
               {"type": "Static", "iou": 0.5}, {"type": "Static 2", "iou": 0.7}, {"type": "Static 1", "iou": None}]
    out = ablation.iou_by_type(records)
    assert out["Movable"]["mean"] == pytest.approx(0.3) and out["Movable"]["n"] == 2
    # t(0.975, 1) = 12.706; s = 0.1414: half-width 12.706 · 0.1414 / √2 = 1.2706.
    assert out["Movable"]["ci"] == pytest.approx(12.7062 * 0.1, rel=1e-4)
    assert out["Static"]["mean"] == pytest.approx(0.6) and out["Static"]["n"] == 2
    assert math.isnan(ablation.iou_by_type([])["Static"]["mean"])


def test_ablation_recipe_on_existing_checkpoints(tmp_path):
    out = tmp_path / "abl"
    for s in ("A", "E"):
        _tiny_orm(out / f"train_{s}" / "orm.pt", input_set=s, n_slots=2)
    cfg = ablation.Config(output_dir=str(out), input_sets=["A", "E"], skip_training=True,
                          eval=BenchmarkConfig(controller="scripted", orm_checkpoint="", difficulties=["easy"], n=2,
                                               num_envs=2, time_limit=1.0, keep_episodes=0))
    ablation.main(cfg)
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["iou"]) == {"A", "E"} and set(metrics["iou"]["A"]) == {"Movable", "Static"}
    assert set(metrics["tables"]) == {"A", "E"} and metrics["estimator"] == "orm_A"
    assert (out / "ablation_iou.png").is_file() and (out / "table_orm_E.md").is_file()
    with pytest.raises(FileNotFoundError, match="train_B"):
        ablation.main(ablation.Config(output_dir=str(out), input_sets=["B"], skip_training=True, eval=cfg.eval))


def test_shipped_ablation_config_loads():
    from probe.registry import CONFIG_DIR

    path = CONFIG_DIR / "ablation_cpu.yaml"
    assert path.read_text().startswith("# probe run ablation --config ablation_cpu")
    cfg = load_config(ablation.Config, path)
    assert cfg.n_slots == 2 and cfg.input_sets == ["A", "B", "C", "D", "E"]


@pytest.mark.parametrize("mirror, half_life_s", [(False, 0.0), (True, 0.0), (True, 0.12)])
def test_orm_estimator_answers_as_the_online_stream(mirror, half_life_s):
    from probe.orm import MirrorAveragedStream, SmoothedStream, StreamingORM

    torch.manual_seed(0)
    orm = ORM(ORMConfig(d_model=16, n_layers=2, n_heads=2, d_ff=32, decoder_hidden=16, n_slots=2, context=32)).eval()
    T = 12
    g = torch.Generator().manual_seed(1)
    inputs = {c: torch.randn(T, d, generator=g).numpy() for c, d in
              (("joint_pos", 12), ("joint_vel", 12), ("joint_torque", 12), ("pose", 3))}
    touched, true, present, static = _scene()
    rec = EpisodeRecord(difficulty="hard", scene=scene_key(3000, "hard", 7), dt=0.04, robot_pose=np.zeros((T, 3)),
                        true_boxes=np.zeros((T, 3, 5)), present=present, static=static,
                        window=np.zeros((T, 3), dtype=bool), perm=np.array([0, 1, 2]), predictions={}, inputs=inputs)
    reconstructor = Reconstructor(orm, DeploySettings(mirror_average=mirror, smooth_half_life_s=half_life_s))
    boxes, static_logit, contact_logit = orm_estimator(reconstructor)(rec)
    # The same estimator assembled by hand from the streaming parts, step by step.
    stream = MirrorAveragedStream(orm, 1, reset_key=None) if mirror else StreamingORM(orm, 1, reset_key=None)
    if half_life_s:
        stream = SmoothedStream(stream, half_life_s * 25.0, reset_key=None)  # 25 Hz steps
    for t in range(T):
        _, s, pose, size = stream.step(*(torch.as_tensor(inputs[c][t:t + 1]) for c in orm.config.channels))[:4]
    assert boxes.shape == (T, 2, 5) and static_logit.shape == contact_logit.shape == (T, 2)
    assert np.allclose(boxes[-1], torch.cat([pose, size], -1)[0].numpy(), atol=1e-5)
    assert np.allclose(static_logit[-1], s[0].numpy(), atol=1e-5)
    del rec.inputs["joint_torque"]
    with pytest.raises(ValueError, match=r"no input\(s\) \['joint_torque'\]"):
        orm_estimator(reconstructor)(rec)
