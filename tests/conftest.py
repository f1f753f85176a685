# Import probe first: it picks MuJoCo's OpenGL backend before dm_control is imported.
import probe  # noqa: F401
import pytest
import torch


def _tensors(x, prefix=""):
    if torch.is_tensor(x):
        yield prefix, x
    elif isinstance(x, dict):
        for k, v in x.items():
            yield from _tensors(v, f"{prefix}/{k}")
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            yield from _tensors(v, f"{prefix}/{i}")


@pytest.fixture
def checkpoint_tensors():
    """``f(state)`` → (path, tensor) of every tensor in a checkpoint's nested dicts and lists."""
    return _tensors
