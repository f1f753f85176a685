"""probe.devices: the ``device`` key's values, the refusal where CUDA is missing, CPU checkpoints."""
from __future__ import annotations

import pytest
import torch

from probe.config import ConfigError
from probe.devices import DEVICES, DeviceError, cuda_rng_state, resolve_device, set_cuda_rng_state, to_cpu

no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA: nothing is refused")


def test_cpu_resolves_to_the_cpu():
    assert DEVICES == ("cpu", "cuda")
    assert resolve_device("cpu") == torch.device("cpu")


@no_cuda
def test_cuda_without_cuda_is_refused_in_one_line_naming_the_key():
    with pytest.raises(DeviceError) as e:
        resolve_device("cuda")
    assert isinstance(e.value, ConfigError) and e.value.key == "device"
    msg = str(e.value)
    assert msg.startswith("key 'device' is 'cuda', but torch finds no CUDA device here") and "\n" not in msg
    assert msg.endswith("set device=cpu to run on the CPU")
    with pytest.raises(DeviceError, match=r"^key 'trainer.device' is 'cuda'.*set trainer.device=cpu") as e:
        resolve_device("cuda", key="trainer.device")
    assert e.value.key == "trainer.device"


def test_an_unknown_device_is_refused():
    with pytest.raises(DeviceError, match=r"key 'device' must be one of 'cpu', 'cuda', got 'gpu'"):
        resolve_device("gpu")


def test_cpu_state_is_returned_as_it_is():
    net = torch.nn.Linear(2, 2)
    sd = net.state_dict()
    state = {"policy": sd, "optim": torch.optim.Adam(net.parameters()).state_dict(), "rng": [torch.zeros(3), 1]}
    assert to_cpu(state) is state and to_cpu(sd) is sd
    assert to_cpu(3) == 3


def test_no_cuda_rng_state_on_the_cpu():
    assert cuda_rng_state(torch.device("cpu")) == {}
    set_cuda_rng_state(torch.device("cpu"), {"cuda": torch.zeros(8, dtype=torch.uint8)})  # a GPU run's: ignored

