
import numpy as np
import pytest
from dm_control import composer, mjcf

from probe.envs.go1 import DEFAULT_MJCF, JOINT_NAMES, JOINT_RANGES, TORQUE_LIMITS, Go1, PDGains
from probe.envs.tasks import DomainRandomization, Locomotion


def _physics(walker):
    return mjcf.Physics.from_mjcf_model(walker.mjcf_model)


def test_total_mass_matches_published_go1():
    physics = _physics(Go1())
    # 5.204 + 4 x (0.68 + 1.009 + 0.195862) = 12.743 kg (Menagerie figures).
    assert physics.model.body_mass.sum() == pytest.approx(12.743448, abs=1e-5)


def test_leg_segment_lengths():
    physics = _physics(Go1())
    m = physics.model
    for leg in ("FR", "FL", "RR", "RL"):
        calf = m.body(f"{leg}_calf")
        thigh = m.body(f"{leg}_thigh")
        assert np.allclose(calf.pos, [0, 0, -0.213])  # thigh length
        assert abs(thigh.pos[1]) == pytest.approx(0.08)  # hip offset
        foot = m.geom(f"{leg}_foot")
        assert np.allclose(foot.pos, [0, 0, -0.213])  # calf length
        assert foot.size[0] == pytest.approx(0.02)


def test_joint_ranges_and_torque_limits():
    walker = Go1()
    physics = _physics(walker)
    for name, (lo, hi) in zip(JOINT_NAMES, JOINT_RANGES):
        assert np.allclose(physics.model.joint(name).range, [lo, hi])
    limits = np.array([physics.model.actuator(a.full_identifier).forcerange[1] for a in walker.actuators])
    assert np.allclose(limits, TORQUE_LIMITS)
    assert TORQUE_LIMITS[2] == 35.55 and TORQUE_LIMITS[0] == 23.7


def test_pd_gains_are_written():
    walker = Go1(gains=PDGains(kp=20.0, kd=0.7))
    physics = _physics(walker)
    act = physics.model.actuator(walker.actuators[0].full_identifier)
    assert act.gainprm[0] == 20.0 and act.biasprm[1] == -20.0 and act.biasprm[2] == pytest.approx(-0.7)


def test_home_pose_stands_for_ten_seconds():
    task = Locomotion(dr=DomainRandomization(enabled=False))
    env = composer.Environment(task, random_state=np.random.RandomState(0), recompile_mjcf_every_episode=False)
    env.reset()
    home = np.zeros(12)  # the task's actions are joint targets; the walker sits at its home pose
    from probe.envs.go1 import DEFAULT_JOINT_POS

    for _ in range(int(10.0 / task.control_timestep) - 1):
        env.step(DEFAULT_JOINT_POS + home)
    read = task.read(env.physics)
    assert read["base_pos"][0, 2] > 0.18  # standing, not collapsed
    assert read["gravity"][0, 2] < -0.99  # upright
    assert np.abs(read["pose"][0, :2]).max() < 0.15  # stayed in place


def test_other_mjcf_by_path_and_clear_errors(tmp_path):
    text = open(DEFAULT_MJCF).read()
    ok = tmp_path / "go1_copy.xml"
    ok.write_text(text)
    assert len(Go1(mjcf_path=str(ok)).actuators) == 12
    bad = tmp_path / "go1_renamed.xml"
    bad.write_text(text.replace('name="FR_calf_joint"', 'name="FR_knee"').replace('joint="FR_calf_joint"', 'joint="FR_knee"'))
    with pytest.raises(ValueError, match=r"go1_renamed.xml: the Go1 needs joint 'FR_calf_joint'"):
        Go1(mjcf_path=str(bad))
    motor = tmp_path / "go1_motor.xml"
    motor.write_text(text.replace('<position class="knee" name="RL_calf" joint="RL_calf_joint"/>',
                                  '<motor name="RL_calf" joint="RL_calf_joint"/>'))
    with pytest.raises(ValueError, match="must be <position>"):
        Go1(mjcf_path=str(motor))
    with pytest.raises(FileNotFoundError, match="nowhere.xml"):
        Go1(mjcf_path=str(tmp_path / "nowhere.xml"))


def test_menagerie_style_model_with_own_freejoint_and_keyframe(tmp_path):
    text = open(DEFAULT_MJCF).read()
    text = text.replace("</mujoco>", '<keyframe><key name="home" qpos="' + " ".join(["0"] * 19) + '"/></keyframe></mujoco>')
    path = tmp_path / "with_free.xml"
    path.write_text(text)
    physics = _physics(Go1(mjcf_path=str(path)))
    assert physics.model.nq == 12  # the model's own free joint and keyframe are dropped
