"""SensorRealism: each component by hand (identity, quantisation, latency, torque gain/offset,
odometry drift statistics, jitter resampling) with fixed seeds."""
import math

import pytest
import torch
from tensordict import TensorDict

from probe.config import ConfigError, from_dict
from probe.data.sensors import SensorModel, SensorRealism, delay, resample_to_grid, sample_at


def _episode(B=2, T=50, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.cumsum(torch.full((B, T), 0.01), 1)  # walking +x at 0.25 m/s
    pose = torch.stack([x - x[:, :1], torch.zeros(B, T), torch.zeros(B, T)], -1)
    return TensorDict({
        "joint_pos": torch.randn(B, T, 12, generator=g), "joint_vel": torch.randn(B, T, 12, generator=g),
        "joint_torque": 5 * torch.randn(B, T, 12, generator=g), "pose": pose,
        "command": torch.ones(B, T, 3), "mask": torch.ones(B, T, dtype=torch.bool),
    }, [B, T])


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_zero_magnitudes_are_the_identity():
    td = _episode()
    out = SensorRealism(SensorModel.off(), generator=_gen())(td.clone())
    assert (out == td).all()
    single = SensorRealism(SensorModel.off())(td[0].clone())  # a [T] episode
    assert (single == td[0]).all()


def test_quantisation_step():
    td = _episode()
    step = 0.01
    out = SensorRealism(SensorModel.off(joint_pos_step=step), generator=_gen())(td.clone())
    counts = out["joint_pos"] / step
    assert torch.allclose(counts, counts.round(), atol=1e-4)  # multiples of the quantum
    assert (out["joint_pos"] - td["joint_pos"]).abs().max() <= step / 2 + 1e-6  # rounded, not floored
    assert torch.equal(out["joint_vel"], td["joint_vel"])
    # By hand: 0.014 -> 0.01, 0.016 -> 0.02, -0.026 -> -0.03.
    q = torch.tensor([0.014, 0.016, -0.026]).expand(1, 4, 3).repeat(1, 1, 4)
    td1 = TensorDict({"joint_pos": q.clone(), "joint_vel": q.clone(), "joint_torque": q.clone(),
                      "pose": torch.zeros(1, 4, 3)}, [1, 4])
    got = SensorRealism(SensorModel.off(joint_pos_step=step))(td1)["joint_pos"][0, 0, :3]
    assert got.tolist() == pytest.approx([0.01, 0.02, -0.03])


def test_latency_shifts_every_channel():
    td = _episode()
    out = SensorRealism(SensorModel.off(latency_steps=2), generator=_gen())(td.clone())
    for key in ("joint_pos", "joint_vel", "joint_torque", "pose"):
        assert torch.equal(out[key][:, 2:], td[key][:, :-2])
        assert torch.equal(out[key][:, 0], td[key][:, 0]) and torch.equal(out[key][:, 1], td[key][:, 0])
    assert torch.equal(out["command"], td["command"])
    x = torch.arange(5.0).view(1, 5, 1)
    assert delay(x, 1).flatten().tolist() == [0, 0, 1, 2, 3]


def test_torque_gain_and_offset_per_joint_and_trajectory():
    td = _episode(B=3)
    model = SensorModel.off(torque_scale=0.1, torque_offset=0.5)
    out = SensorRealism(model, generator=_gen(1))(td.clone())
    tau, est = td["joint_torque"], out["joint_torque"]
    # est = g·tau + o exactly: solve g, o from two steps, check the rest.
    g = (est[:, 1] - est[:, 0]) / (tau[:, 1] - tau[:, 0])
    o = est[:, 0] - g * tau[:, 0]
    assert torch.allclose(est, g[:, None] * tau + o[:, None], atol=1e-4)
    assert ((g - 1).abs() <= 0.1 + 1e-5).all() and not torch.allclose(g, torch.ones_like(g))
    assert not torch.allclose(g[0], g[1])  # a draw per trajectory


def test_odometry_drift_statistics():
    B, T = 4000, 50  # 2 s walking 0.49 m
    td = _episode(B=B, T=T)
    dist = float(td["pose"][0, -1, 0])
    walk = SensorRealism(SensorModel.off(odom_walk=0.02, yaw_walk=0.01), generator=_gen(2))(td.clone())
    err = walk["pose"] - td["pose"]
    assert torch.equal(err[:, 0], torch.zeros(B, 3))  # the start frame has no drift
    # Random walks: std = 0.02·√(distance) for x, y and 0.01·√(t) for yaw, zero mean.
    assert float(err[:, -1, 0].std()) == pytest.approx(0.02 * math.sqrt(dist), rel=0.05)
    assert float(err[:, -1, 1].std()) == pytest.approx(0.02 * math.sqrt(dist), rel=0.05)
    assert float(err[:, -1, 2].std()) == pytest.approx(0.01 * math.sqrt(0.04 * (T - 1)), rel=0.05)
    assert abs(float(err[:, -1, :2].mean())) < 0.003
    # Independent increments: the drift's variance grows linearly along the path.
    half = float(err[:, T // 2, 0].var()) / float(err[:, -1, 0].var())
    assert half == pytest.approx((T // 2) / (T - 1), rel=0.1)
    # Scale error: displacement × (1 + ε), ε ~ N(0, 0.02).
    scaled = SensorRealism(SensorModel.off(odom_scale=0.02), generator=_gen(3))(td.clone())
    eps = scaled["pose"][:, -1, 0] / td["pose"][:, -1, 0] - 1
    assert float(eps.std()) == pytest.approx(0.02, rel=0.05)
    assert torch.allclose(scaled["pose"][:, 1:, 0] / td["pose"][:, 1:, 0], (1 + eps)[:, None], atol=1e-4)


def test_jitter_resampling_keeps_a_linear_signal():
    B, T = 3, 40
    t = torch.arange(T, dtype=torch.float32)
    lin = (0.5 + 0.1 * t).view(1, T, 1).expand(B, T, 12).clone()
    td = TensorDict({"joint_pos": lin.clone(), "joint_vel": lin.clone(), "joint_torque": lin.clone(),
                     "pose": lin[..., :3].clone()}, [B, T])
    out = SensorRealism(SensorModel.off(jitter_s=0.015), generator=_gen(4))(td.clone())
    for key in ("joint_pos", "joint_vel", "joint_torque", "pose"):
        assert torch.allclose(out[key], td[key], atol=1e-5)
    # A curved signal is changed, by less than a chord's error over the widest gap between
    # samples (|Δ| ≤ max|x''|·h²/8, h ≤ 1 + 2·0.45 steps).
    quad = (0.01 * t ** 2).view(1, T, 1).expand(B, T, 12).clone()
    td2 = TensorDict({"joint_pos": quad.clone(), "joint_vel": quad.clone(), "joint_torque": quad.clone(),
                      "pose": quad[..., :3].clone()}, [B, T])
    out2 = SensorRealism(SensorModel.off(jitter_s=0.015), generator=_gen(4))(td2.clone())
    diff = (out2["joint_pos"] - quad).abs()
    assert 0 < float(diff.max()) <= 0.02 * 1.9 ** 2 / 8 + 1e-5
    assert float(diff[:, 0].max()) == 0 and float(diff[:, -1].max()) < 1e-5  # ends exact


def test_sample_and_resample_by_hand():
    x = torch.tensor([0.0, 1.0, 4.0, 9.0]).view(1, 4, 1)
    tau = torch.tensor([[0.0, 1.25, 1.75, 3.0]])
    assert sample_at(x, tau).flatten().tolist() == pytest.approx([0.0, 1.75, 3.25, 9.0])
    # Back to the grid: step 1 between samples at 0 and 1.25 (value 0 and 1.75): 1.4;
    # step 2 between 1.75 and 3.0 (3.25 and 9): 3.25 + 0.2·5.75 = 4.4.
    assert resample_to_grid(sample_at(x, tau), tau).flatten().tolist() == pytest.approx([0.0, 1.4, 4.4, 9.0])


def test_jitter_stays_inside_each_trajectory():
    td = _episode(B=2, T=30)
    td["mask"][1, 20:] = False
    for k in ("joint_pos", "joint_vel", "joint_torque", "pose"):
        td[k][1, 20:] = 0.0  # padding
    out = SensorRealism(SensorModel.off(jitter_s=0.015), generator=_gen(5))(td.clone())
    # The last real step is sampled exactly and never sees the padding.
    assert torch.allclose(out["pose"][1, 19], td["pose"][1, 19], atol=1e-6)
    assert torch.equal(out["pose"][1, 20:], td["pose"][1, 20:])


def test_seeded_generator_repeats_and_global_rng_draws():
    td = _episode()
    a = SensorRealism(SensorModel(), generator=_gen(7))(td.clone())
    b = SensorRealism(SensorModel(), generator=_gen(7))(td.clone())
    assert (a == b).all()
    torch.manual_seed(0)
    c = SensorRealism(SensorModel())(td.clone())
    torch.manual_seed(0)
    d = SensorRealism(SensorModel())(td.clone())
    assert (c == d).all() and not (a == c).all()
    assert torch.isfinite(a["pose"]).all()


def test_config_and_errors():
    m = from_dict(SensorModel, {"torque_noise": 0.2})
    assert m.torque_noise == 0.2 and m.joint_vel_noise == SensorModel().joint_vel_noise
    with pytest.raises(ConfigError, match="jitter_s"):
        from_dict(SensorModel, {"jitter_s": -1.0})
    with pytest.raises(ValueError, match="torque_scale"):
        SensorModel(torque_scale=1.5)
    with pytest.raises(ValueError, match=r"\[B, T\]"):
        SensorRealism()(TensorDict({}, [1, 2, 3]))
    with pytest.raises(KeyError, match="pose"):
        SensorRealism()(TensorDict({"joint_pos": torch.zeros(3, 12)}, [3]))
    assert SensorModel().scaled(2.0).torque_noise == pytest.approx(1.0)


def test_training_option_degrades_the_sampled_inputs_only(tmp_path):
    from probe.config import load_config
    from probe.data import TrajectoryDataset
    from probe.orm.training import Config, train_transform

    cfg = load_config(Config, None, ["sensor_realism={}", "mirror_prob=0.5"])
    assert cfg.sensor_realism == SensorModel()
    assert load_config(Config, None, ["sensor_realism.torque_noise=0.2"]).sensor_realism.torque_noise == 0.2
    assert load_config(Config, None, []).sensor_realism is None
    with pytest.raises(ConfigError, match="sensor_realism.latency_steps"):
        load_config(Config, None, ["sensor_realism.latency_steps=-1"])
    parts = train_transform(cfg)
    assert [type(t).__name__ for t in parts] == ["MirrorCorridor", "SensorRealism"]
    ds = TrajectoryDataset("tests/data/fixtures/tiny")
    torch.manual_seed(1)
    plain = ds.replay_buffer(batch_size=4).sample()
    torch.manual_seed(1)
    real = ds.replay_buffer(batch_size=4, transform=train_transform(Config(sensor_realism=SensorModel()))).sample()
    m = plain["mask"]
    for key in ("joint_pos", "joint_vel", "joint_torque", "pose"):
        assert not torch.allclose(real[key][m], plain[key][m])
        assert torch.isfinite(real[key]).all()
    assert torch.equal(real["obstacles", "pose"], plain["obstacles", "pose"])  # labels stay clean
    assert torch.equal(real["mask"], plain["mask"])


def test_prob_degrades_that_share_of_trajectories_and_leaves_the_rest_clean():
    B, T = 64, 6
    gen_td = torch.Generator().manual_seed(0)
    td = TensorDict({k: torch.randn(B, T, d, generator=gen_td) for k, d in
                     (("joint_pos", 12), ("joint_vel", 12), ("joint_torque", 12), ("pose", 3))}, [B, T])
    out = SensorRealism(prob=0.25, generator=torch.Generator().manual_seed(3))(td.clone())
    changed = ~(out["joint_torque"] == td["joint_torque"]).all(-1).all(-1)  # (B,)
    for key in ("joint_pos", "joint_vel", "pose"):  # a trajectory is degraded in every channel or in none
        assert torch.equal(~(out[key] == td[key]).all(-1).all(-1), changed)
    assert 0 < int(changed.sum()) < B // 2  # 25 % of 64, binomial: 16 ± 3.5
    # The same generator seed with prob=1 degrades those trajectories identically: prob is drawn last.
    full = SensorRealism(generator=torch.Generator().manual_seed(3))(td.clone())
    assert torch.equal(out["joint_torque"][changed], full["joint_torque"][changed])
    assert torch.equal(SensorRealism(prob=0.0)(td.clone())["pose"], td["pose"])
    with pytest.raises(ValueError, match="prob"):
        SensorRealism(prob=1.5)
