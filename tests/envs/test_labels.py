import numpy as np
import torch
from tensordict import TensorDict

from probe.envs.labels import LabelConfig, TouchTracker, contact_windows, window_bounds


def test_touch_tracker_thresholds_and_memory():
    # dt 0.1 s, memory 0.3 s = 3 steps; one env, two slots.
    tr = TouchTracker(1, 2, dt=0.1, config=LabelConfig(force_threshold=1.0, speed_threshold=0.25, memory_s=0.3))
    zero_f, zero_bb = np.zeros((1, 2, 3)), np.zeros((1, 2, 2, 3))
    xy = np.zeros((1, 2, 2))
    present, static = np.ones((1, 2), bool), np.array([[False, True]])
    f = zero_f.copy()
    f[0, 0] = [0.6, 0.6, 5.0]  # planar 0.85 N: below 1 N whatever the vertical part
    assert not tr.update(f, zero_bb, xy, xy, xy, present, static).any()
    f[0, 0] = [0.8, 0.8, 0.0]  # planar 1.13 N
    assert tr.update(f, zero_bb, xy, xy, xy, present, static).tolist() == [[True, False]]
    # Remembered for 3 steps after the last raw touch, then forgotten.
    seq = [tr.update(zero_f, zero_bb, xy, xy, xy, present, static)[0, 0] for _ in range(4)]
    assert seq == [True, True, False, False]
    # Indirect: a box-box force marks both boxes of the pair.
    bb = zero_bb.copy()
    bb[0, 0, 1] = bb[0, 1, 0] = [2.0, 0.0, 0.0]
    assert tr.update(zero_f, bb, xy, xy, xy, present, static).tolist() == [[True, True]]
    # Motion: 0.03 m in 0.1 s = 0.3 m/s > 0.25 m/s.
    moved = xy.copy()
    moved[0, 0, 0] = 0.03
    tr2 = TouchTracker(1, 2, dt=0.1, config=LabelConfig(memory_s=0.1))
    assert tr2.update(zero_f, zero_bb, moved, xy, xy, present, static).tolist() == [[True, False]]
    # Absent slots are never touched.
    assert not tr2.update(f, bb, xy, xy, xy, np.zeros((1, 2), bool), static).any()


def test_contact_windows_hand_computed():
    touched = np.zeros((8, 2), bool)
    touched[2:4, 0] = True  # obstacle 0 touched at steps 2-3
    touched[5, 1] = True  # obstacle 1 at step 5
    t_first, t_final = window_bounds(touched)
    assert t_first.tolist() == [2, 5] and int(t_final) == 5
    win = contact_windows(touched)
    assert win[:, 0].tolist() == [False, False, True, True, True, True, False, False]
    assert win[:, 1].tolist() == [False] * 5 + [True] + [False] * 2
    # Batched and torch in, torch out; an untouched trajectory has no window.
    batch = torch.from_numpy(np.stack([touched, np.zeros_like(touched)]))
    w = contact_windows(batch)
    assert isinstance(w, torch.Tensor) and w[0].numpy().tolist() == win.tolist() and not w[1].any()
    tf, tl = window_bounds(batch)
    assert tf.tolist() == [[2, 5], [-1, -1]] and tl.tolist() == [5, -1]


def test_scripted_push_of_movable_box_into_static_box():
    """A movable box driven along +x into a static box: the movable box's window opens when it
    starts moving, the static box's when the boxes meet, and both close at the last contact."""
    from probe.envs import DomainRandomization, make_env
    from probe.envs.scenes import Scene
    from probe.envs.tasks import Episode

    env = make_env("navigation", num_envs=1, difficulty="medium", seed=0, nthread=1,
                   dr=DomainRandomization(enabled=False))
    env.reset()
    n = env.n_slots
    scene = Scene(
        difficulty="medium", present=np.array([True, True, False]), static=np.array([False, True, True]),
        x=np.array([1.0, 1.8, -6.0]), y=np.array([0.5, 0.5, 3.0]), yaw=np.zeros(n), w=np.full(n, 0.4),
        l=np.full(n, 0.6), h=np.full(n, 0.4), mass=np.array([1.0, 1.0, 1.0]), friction=np.full(n, 0.2))
    env.set_episode(0, Episode(scene=scene))
    td = TensorDict(batch_size=[1])
    touched, box_x = [], []
    action = torch.zeros(1, 12)
    for step in range(170):
        if 10 <= step < 90:
            env.sim.set_box_velocity(0, 0, [0.6, 0.0])  # drive for 1.6 s: 0.4 m of gap, then press
        td["action"] = action
        td = env.step(td)["next"]
        touched.append(td["obstacles", "touched"][0].clone())
        box_x.append(float(td["obstacles", "pose"][0, 0, 0]))
    touched = torch.stack(touched)
    t_first, t_final = window_bounds(touched)
    win = contact_windows(touched)
    # Movable: first touch when the drive starts (step 10); static: when the 0.4 m gap is closed.
    assert t_first[0] == 10
    assert 30 < t_first[1] < 90
    # The faces meet when the movable box's centre reaches x = 1.4 (low friction: the driven box
    # slides instead of tipping over its front edge).
    assert 1.37 < box_x[t_first[1]] < 1.41 and max(box_x) < 1.41
    assert not touched[:, 2].any() and t_first[2] == -1  # the absent slot
    # Both windows close at the same last contact, within the 0.8 s memory after the drive ends.
    assert 90 <= t_final < 90 + 40 + 5
    assert win[t_first[0]:t_final + 1, 0].all() and win[t_first[1]:t_final + 1, 1].all()
    assert not win[t_final + 1:].any()
