import numpy as np
import pytest

from probe.envs.scenes import SceneConfig, SceneError, sample_scene


@pytest.mark.parametrize("difficulty,n", [("easy", 1), ("medium", 2), ("hard", 3)])
def test_box_count_and_layout(difficulty, n):
    rs = np.random.RandomState(3)
    cfg = SceneConfig()
    for _ in range(100):
        s = sample_scene(difficulty, rs, cfg)
        assert s.present.sum() == n
        assert np.all(s.yaw == 0)
        p = s.present
        assert np.all(s.x[p] - s.w[p] / 2 >= cfg.start_clearance)
        assert np.all(s.x[p] + s.w[p] / 2 <= cfg.goal_x - cfg.goal_clearance)  # nothing in the goal region
        assert np.all(np.abs(s.y[p]) + s.l[p] / 2 <= cfg.half_width + 1e-9)  # inside the walls
        boxes = np.flatnonzero(p)
        for i in boxes:
            for j in boxes[boxes > i]:
                sep_x = abs(s.x[i] - s.x[j]) >= (s.w[i] + s.w[j]) / 2
                sep_y = abs(s.y[i] - s.y[j]) >= (s.l[i] + s.l[j]) / 2
                assert sep_x or sep_y
        if n > 1:
            assert p[0] and not s.static[0]  # the movable box leads
            assert np.all(s.x[boxes[1:]] > s.x[0])  # static boxes behind it
        assert np.all((s.mass[p] >= 0.5) & (s.mass[p] <= 1.5))
        assert np.all((s.friction[p] >= 0.5) & (s.friction[p] <= 1.2))


def test_easy_has_both_kinds():
    rs = np.random.RandomState(0)
    kinds = {bool(sample_scene("easy", rs).static[sample_scene("easy", rs).present][0]) for _ in range(40)}
    assert kinds == {True, False}


def test_same_random_state_same_scene():
    a = sample_scene("hard", np.random.RandomState(11))
    b = sample_scene("hard", np.random.RandomState(11))
    assert np.array_equal(a.pose_size(), b.pose_size()) and np.array_equal(a.mass, b.mass)


def test_errors_name_the_problem():
    with pytest.raises(SceneError, match="unknown difficulty 'extreme'"):
        sample_scene("extreme", np.random.RandomState(0))
    with pytest.raises(SceneError, match="could not place"):
        sample_scene("hard", np.random.RandomState(0), SceneConfig(half_width=0.5, min_passage=0.6, max_tries=20))
    with pytest.raises(SceneError, match="needs 1 movable and 2 static"):
        sample_scene("hard", np.random.RandomState(0), n_movable=1, n_static=1)
    with pytest.raises(SceneError, match="SceneConfig.mass"):
        SceneConfig(mass=(2.0, 1.0))


def test_empty_corridor_for_sanity_checks():
    s = sample_scene("empty", np.random.RandomState(0))
    assert not s.present.any() and s.n_slots == 3
