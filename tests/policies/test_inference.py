import pytest
import torch
from torch import nn
from torchrl.modules import MLP

from probe.policies.inference import FrozenMLP


def test_frozen_mlp_equals_the_module_bit_for_bit_and_sees_weight_updates():
    torch.manual_seed(0)
    mlp = MLP(in_features=7, out_features=3, num_cells=[16, 8], activation_class=nn.ELU)
    x = torch.randn(5, 7)
    frozen = FrozenMLP(mlp)
    assert torch.equal(frozen(x), mlp(x))
    with torch.no_grad():
        mlp[0].weight.mul_(2.0)  # in place, as an optimiser step or load_state_dict
    assert torch.equal(frozen(x), mlp(x))


def test_frozen_mlp_refuses_other_layers():
    with pytest.raises(TypeError, match="Tanh"):
        FrozenMLP(nn.Sequential(nn.Linear(2, 2), nn.Tanh()))
