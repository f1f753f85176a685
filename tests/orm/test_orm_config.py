"""Config validation, input normalisation and target scaling (exact inverses)."""
import math

import pytest
import torch

from probe.orm import (
    INPUT_SETS,
    InputNormalizer,
    ORMConfig,
    denormalize_targets,
    normalize_targets,
    wrap_angle,
    wrap_normalized_angle,
)


@pytest.mark.parametrize("name,dim", [("A", 12), ("B", 24), ("C", 36), ("D", 39), ("E", 15)])
def test_input_set_widths(name, dim):
    assert ORMConfig(input_set=name).in_features == dim


def test_sizes():
    paper, cpu = ORMConfig.paper(), ORMConfig.cpu()
    assert (paper.d_model, paper.n_layers, paper.n_heads) == (512, 4, 2)
    assert (cpu.d_model, cpu.n_layers) == (128, 2)
    assert ORMConfig.cpu(n_layers=4).n_layers == 4


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(input_set="F"), "input_set"),
        (dict(d_model=30, n_heads=4), "d_model"),
        (dict(context=0), "context"),
        (dict(dropout=1.0), "dropout"),
        (dict(autocast_dtype="int8"), "autocast_dtype"),
        (dict(target_size_scale=(1.0,)), "target_size_scale"),
        (dict(pose_scale=(0.25, 0.0, 1.0)), "pose_scale"),
    ],
)
def test_bad_config_names_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ORMConfig(**kwargs)


def test_config_dict_round_trip():
    cfg = ORMConfig.cpu(input_set="E", context=750)
    assert ORMConfig.from_dict(cfg.to_dict()) == cfg
    assert ORMConfig.from_dict({**cfg.to_dict(), "pose_scale": list(cfg.pose_scale)}) == cfg
    with pytest.raises(ValueError, match="bogus"):
        ORMConfig.from_dict({**cfg.to_dict(), "bogus": 1})
    assert cfg.mismatches(ORMConfig.cpu(input_set="E", context=750, dropout=0.1)) == []
    assert [m[0] for m in cfg.mismatches(ORMConfig.paper(input_set="A", context=750))] == [
        "input_set", "d_model", "n_layers", "d_ff", "decoder_hidden"]


def test_input_normalisation_hand_values():
    norm = InputNormalizer(ORMConfig(input_set="D"))
    q = torch.tensor((0.0, 0.9, -1.8) * 4) + 0.1  # q − q_default = 0.1
    qd = torch.full((12,), 20.0)  # × 0.05 = 1
    tau = torch.full((12,), 12.5)  # × 0.08 = 1
    pose = torch.tensor([4.0, -0.5, math.pi / 2])  # (x·0.25, y, yaw/π) = (1, −0.5, 0.5)
    x = norm(q, qd, tau, pose)
    expected = torch.cat([torch.full((12,), 0.1), torch.ones(24), torch.tensor([1.0, -0.5, 0.5])])
    torch.testing.assert_close(x, expected, rtol=0, atol=1e-6)


@pytest.mark.parametrize("input_set", sorted(INPUT_SETS))
def test_input_normalisation_round_trip(input_set):
    cfg = ORMConfig(input_set=input_set)
    norm = InputNormalizer(cfg)
    g = torch.Generator().manual_seed(0)
    dims = {"joint_pos": 12, "joint_vel": 12, "joint_torque": 12, "pose": 3}
    chans = [10 * torch.randn(3, 7, dims[c], generator=g) for c in cfg.channels]
    back = norm.inverse(norm(*chans))
    for a, b in zip(chans, back):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-5)


def test_normaliser_rejects_bad_channel():
    norm = InputNormalizer(ORMConfig(input_set="B"))
    with pytest.raises(ValueError, match="joint_vel"):
        norm(torch.zeros(4, 12), torch.zeros(4, 11))
    with pytest.raises(ValueError, match="2 input channels"):
        norm(torch.zeros(4, 12))


def test_target_scaling_hand_values_and_round_trip():
    pose = torch.tensor([[2.0, 0.3, math.pi], [-1.0, -0.7, -math.pi / 4]])
    size = torch.tensor([[0.34, 1.7], [0.4, 0.85]])
    pose_n, size_n = normalize_targets(pose, size)
    torch.testing.assert_close(pose_n, torch.tensor([[0.5, 0.3, 1.0], [-0.25, -0.7, -0.25]]))
    torch.testing.assert_close(size_n, torch.tensor([[0.2, 1.0], [0.4 / 1.7, 0.5]]))
    g = torch.Generator().manual_seed(1)
    pose = torch.cat([4 * torch.randn(100, 2, generator=g), math.pi * (1 - 2 * torch.rand(100, 1, generator=g))], -1)
    size = 2 * torch.rand(100, 2, generator=g)
    p2, s2 = denormalize_targets(*normalize_targets(pose, size))
    torch.testing.assert_close(p2, pose, rtol=0, atol=1e-6)
    torch.testing.assert_close(s2, size, rtol=0, atol=1e-6)


def test_wrap():
    th = torch.tensor([math.pi, -math.pi, 1.5 * math.pi, -2.5 * math.pi, 0.25, 7 * math.pi])
    torch.testing.assert_close(wrap_angle(th), torch.tensor([math.pi, math.pi, -0.5 * math.pi, -0.5 * math.pi, 0.25, math.pi]))
    torch.testing.assert_close(wrap_normalized_angle(torch.tensor([1.0, -1.0, 1.5, -1.9, 0.3])), torch.tensor([1.0, 1.0, -0.5, 0.1, 0.3]))
