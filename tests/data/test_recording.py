"""Episode plan, scene seeds and the trajectory recorder on a real (short) ProbeEnv."""
import numpy as np
import pytest
import torch

from probe.data.controllers import ControllerMixture, PolicyConfig, make_controller
from probe.data.curation import CONTACT_MODES
from probe.data.recording import (META_FIELDS, EpisodePlan, TrajectoryRecorder, episode_from_seed, frame_spec,
                                  pinned_difficulty, scene_seeds)
from probe.envs.factory import EnvConfig, build_env
from probe.envs.labels import contact_windows

DIFFS = ["easy", "medium", "hard"]


def _env(num_envs=2, time_limit=1.2, seed=0):
    return build_env(EnvConfig(num_envs=num_envs, nthread=1, difficulty=DIFFS, time_limit=time_limit), seed)


def _record(env, plan, episodes, record_every=2, policies=(PolicyConfig(),)):
    ctrl = ControllerMixture([make_controller(p, env) for p in policies])
    rec = TrajectoryRecorder(env, ctrl, DIFFS, record_every)
    queue = list(episodes)
    got, dropped = [], []
    rec.run(lambda: plan.spec(queue.pop(0)) if queue else None, lambda f, m: got.append((f, m)), dropped.append)
    return rec, got, dropped


def test_scene_seeds_unique_and_reproducible():
    e = np.arange(200_000)
    s = scene_seeds(0, e)
    assert len(np.unique(s)) == len(e)
    assert np.array_equal(s, scene_seeds(0, e)) and not np.array_equal(s, scene_seeds(1, e))
    assert s.min() >= 0 and s.max() < 2 ** 32
    with pytest.raises(ValueError):
        scene_seeds(0, [-1])


def test_plan_follows_the_weights_on_any_worker_progression():
    plan = EpisodePlan(3, {"easy": 1, "medium": 2, "hard": 1}, {"a": 1, "b": 1, "c": 2})
    _, d, p = plan.assign(np.arange(4000))
    assert np.abs(np.bincount(d, minlength=3) - [1000, 2000, 1000]).max() <= 4
    assert np.abs(np.bincount(p, minlength=3) - [1000, 1000, 2000]).max() <= 4
    _, d, _ = plan.assign(1 + 3 * np.arange(1000))  # worker 1 of 3
    assert np.abs(np.bincount(d, minlength=3) - [250, 500, 250]).max() <= 4
    _, d, p = plan.assign(np.arange(4000))
    joint = np.bincount(d * 3 + p, minlength=9).reshape(3, 3) / 4000
    assert np.allclose(joint, np.outer([0.25, 0.5, 0.25], [0.25, 0.25, 0.5]), atol=0.02)  # independent choices
    sp = plan.spec(7)
    assert (sp.episode, sp.scene_seed) == (7, int(scene_seeds(3, [7])[0]))
    with pytest.raises(ValueError, match="difficulties weights"):
        EpisodePlan(0, {"easy": 0}, {"a": 1})


def test_pinned_difficulty_restores_and_checks():
    env = _env(1)
    task = env.task
    with pinned_difficulty(task, "medium"):
        assert task.difficulties == ("medium",)
        assert task.sample_episode(np.random.RandomState(0)).scene.difficulty == "medium"
    assert task.difficulties == tuple(DIFFS)
    with pytest.raises(ValueError, match="not among"):
        with pinned_difficulty(task, "insane"):
            pass


def test_recorder_frames_labels_and_metadata():
    env = _env(2, time_limit=1.2)
    plan = EpisodePlan(0, dict.fromkeys(DIFFS, 1.0), {"scripted": 1.0})
    rec, got, dropped = _record(env, plan, range(3))
    assert not dropped and sorted(m["episode"] for _, m in got) == [0, 1, 2]
    assert rec.max_frames == 30  # 60 control steps at record_every = 2
    spec = frame_spec(env.n_slots)
    for frames, meta in got:
        assert set(META_FIELDS) <= set(meta)
        sp = plan.spec(meta["episode"])
        assert (meta["scene_seed"], meta["difficulty"], meta["policy"]) == (sp.scene_seed, sp.difficulty, sp.policy)
        assert meta["steps"] == 60 and meta["length"] == 30 and meta["timeout"] and not meta["success"]
        assert frames.shape == (30,)
        for key, (shape, dtype) in spec.items():
            assert frames[key].shape == (30, *shape) and frames[key].dtype == dtype, key
        # Frame 0 is the reset observation: the robot at the origin, nothing touched yet.
        assert frames["pose"][0].abs().max() < 0.05
        assert not frames["obstacles", "touched"][0].any()
        touched = frames["obstacles", "touched"]
        assert torch.equal(frames["obstacles", "contact"], contact_windows(touched))
        assert not (frames["obstacles", "direct"] & ~touched).any()
        assert torch.equal(meta["touched_any"], touched.any(0))
        assert CONTACT_MODES[meta["mode"]] in CONTACT_MODES
        # The scene is the one the seed and difficulty rebuild.
        ep = episode_from_seed(env.task, meta["scene_seed"], DIFFS[meta["difficulty"]])
        assert ep.scene.difficulty == DIFFS[meta["difficulty"]]
        assert torch.equal(meta["present"], torch.as_tensor(ep.scene.present))
        w_l = torch.as_tensor(np.stack([ep.scene.w, ep.scene.l], -1), dtype=torch.float32)
        assert torch.allclose(frames["obstacles", "size"][0], w_l)


def test_record_every_subsamples_the_same_run():
    plan = EpisodePlan(0, dict.fromkeys(DIFFS, 1.0), {"scripted": 1.0})
    _, every1, _ = _record(_env(2, time_limit=0.6), plan, range(2), record_every=1)
    _, every2, _ = _record(_env(2, time_limit=0.6), plan, range(2), record_every=2)
    a = {m["episode"]: f for f, m in every1}
    b = {m["episode"]: f for f, m in every2}
    for e in a:
        assert b[e].shape[0] == (a[e].shape[0] + 1) // 2
        for key in ("joint_pos", "joint_torque", "pose", "command", ("obstacles", "touched")):
            assert torch.equal(a[e][key][::2], b[e][key]), key
        # direct at 25 Hz is the OR of the 50 Hz flags of the steps since the previous frame:
        # frame j (step 2j) covers steps 2j - 1 and 2j.
        d1, d2 = a[e]["obstacles", "direct"], b[e]["obstacles", "direct"]
        n = d2.shape[0]
        assert torch.equal(d2[1:], d1[1:2 * n - 1:2] | d1[2:2 * n:2]) and not d2[0].any()


def test_blown_up_episodes_are_dropped():
    env = _env(2, time_limit=0.4)
    real_step = env.sim.step
    calls = {"n": 0}

    def step(ctrl):
        blown = real_step(ctrl)
        calls["n"] += 1
        if calls["n"] == 5:
            blown[0] = True  # scene 0 diverges on its 5th step
        return blown

    env.sim.step = step
    plan = EpisodePlan(0, dict.fromkeys(DIFFS, 1.0), {"scripted": 1.0})
    _, got, dropped = _record(env, plan, range(3))
    assert [m["episode"] for m in dropped] == [0] and dropped[0]["blowup"] and dropped[0]["steps"] == 5
    assert sorted(m["episode"] for _, m in got) == [1, 2]
    assert all(not m["blowup"] for _, m in got)


def test_recorder_checks_its_inputs():
    env = _env(1)
    with pytest.raises(ValueError, match="record_every"):
        TrajectoryRecorder(env, None, DIFFS, 0)
    with pytest.raises(ValueError, match="not"):
        TrajectoryRecorder(env, None, ["insane"], 2)


def test_controller_sees_the_episode_keys():
    env = _env(2, time_limit=0.2)
    inner = make_controller(PolicyConfig(), env)
    starts = []

    def spy(td):
        init = td["is_init"].reshape(-1)
        for b in init.nonzero().squeeze(-1).tolist():
            starts.append((int(td["episode_seed"][b]), int(td["policy_index"][b])))
        return inner(td)

    plan = EpisodePlan(0, dict.fromkeys(DIFFS, 1.0), {"a": 1.0, "b": 1.0})
    rec = TrajectoryRecorder(env, spy, DIFFS, 2)
    queue = list(range(5))
    got = []
    rec.run(lambda: plan.spec(queue.pop(0)) if queue else None, lambda f, m: got.append(m))
    expected = {(plan.spec(e).scene_seed, plan.spec(e).policy) for e in range(5)}
    assert expected <= set(starts)  # idle scenes may restart too, with recording off
    assert sorted(m["episode"] for m in got) == list(range(5))
    assert {m["policy"] for m in got} == {0, 1}
