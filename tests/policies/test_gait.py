"""The scripted trot's joint offsets (probe.policies.gait)."""
import torch

from probe.policies.gait import TrotParams, _offsets, _SIDE, trot_offsets


def _clock(sin, cos):
    return torch.tensor([list(sin) + list(cos)])


def test_offsets_by_hand():
    # Legs FR, FL, RR, RL at phases with (sin, cos) = (0, 1), (-1, 0), (0.6, 0.8), (-0.6, -0.8);
    # command vx 0.2 m/s, vy 0.1 m/s, yaw rate 0.5 rad/s; default TrotParams (action scale 0.25,
    # hip scale 0.5). Right legs: amp = 0.6·0.2 − 0.35·0.5 + 0.05 = −0.005; left legs: 0.345.
    clock = _clock((0.0, -1.0, 0.6, -0.6), (1.0, 0.0, 0.8, -0.8))
    out = trot_offsets(clock, torch.tensor([[0.2, 0.1, 0.5]]))
    expected = torch.tensor([[0.4, 0.02, 0.0,  # FR: hip 0.05·1 / 0.5, thigh 0.005, knee 0 (stance)
                              0.0, 0.0, -2.4,  # FL: mid-swing, knee −0.6
                              0.32, 0.016, 0.0,  # RR: hip 0.05·0.8 / 0.5, thigh 0.004
                              -0.32, 1.104, -1.44]])  # RL: thigh 0.276, knee −0.36
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-6)


def test_the_cpu_path_is_the_torch_ops_bit_for_bit():
    g = torch.Generator().manual_seed(0)
    for dtype in (torch.float32, torch.float64):
        clock = torch.randn(2, 64, 8, generator=g, dtype=dtype)
        command = 0.4 * torch.randn(2, 64, 3, generator=g, dtype=dtype)
        clock[0, 0, :4], clock[0, 1, :4], clock[0, 2, :4] = 0.0, -0.0, float("nan")  # signed zeros, NaN
        reference = _offsets(clock, command, TrotParams(), torch.from_numpy(_SIDE).to(clock), torch)
        out = trot_offsets(clock, command)
        bits = torch.int32 if dtype == torch.float32 else torch.int64
        assert out.dtype == dtype and out.shape == (2, 64, 12)
        assert torch.equal(out.view(bits), reference.view(bits))


def test_no_gradient_flows_through_the_offsets():
    clock = torch.randn(3, 8, requires_grad=True)
    assert not trot_offsets(clock, torch.zeros(3, 3)).requires_grad
