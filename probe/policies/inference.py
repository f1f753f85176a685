"""Forward passes of frozen networks without ``nn.Module``'s per-call machinery.

A deployed π_loc runs 7 linear layers and 5 ELUs at every 50 Hz step. At B = 1 calling them as
modules (``__call__``, hook checks, ``Sequential``'s loop) cost about as much as their arithmetic;
:class:`FrozenMLP` calls the same ATen ops on the same tensors, so the outputs are the same bits.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["FrozenMLP"]


class FrozenMLP:
    """``mlp(x)`` for an ``nn.Sequential`` of ``nn.Linear`` and ``nn.ELU`` layers (a torchrl ``MLP``),
    as direct ``F.linear`` / ``F.elu`` calls. The layers' parameters are read at every call, so
    in-place updates (an optimiser step, ``load_state_dict``) are seen; module hooks are not run.

    Raises:
        TypeError: ``mlp`` holds another kind of layer.
    """

    def __init__(self, mlp: nn.Sequential):
        self._layers = []
        for layer in mlp:
            if type(layer) not in (nn.Linear, nn.ELU):
                raise TypeError(f"FrozenMLP: {type(layer).__name__} layers are not supported (Linear, ELU)")
            self._layers.append(layer)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self._layers:
            if type(layer) is nn.Linear:
                x = F.linear(x, layer.weight, layer.bias)
            else:
                x = F.elu(x, layer.alpha, layer.inplace)
        return x
