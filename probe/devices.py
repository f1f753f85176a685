"""Where a training recipe's networks run: the ``device`` config key.

The training recipes (``train_locomotion``, ``train_navigation``, ``train_orm``) take
``device: cpu`` (the default) or ``device: cuda``. With ``cuda`` the networks, their losses, the
optimiser state and the training batches live on the GPU; the MuJoCo scenes always step on the
CPU. ``cuda`` is the current CUDA device; ``CUDA_VISIBLE_DEVICES`` picks which GPU that is.

A config naming ``cuda`` is valid everywhere (``probe validate`` checks the spelling only); it is
refused when it runs, before anything else, on a machine without CUDA: :func:`resolve_device`
raises :class:`DeviceError`, one line naming the key, to which ``probe run`` adds where the key
was set (the config file or the command line). Checkpoints hold CPU tensors (:func:`to_cpu`), so
that a run saved on a GPU loads on a laptop and resumes on either.

This module imports torch only inside its functions (the CLI imports it).
"""
from __future__ import annotations

from typing import Any

from probe.config import ConfigError

__all__ = ["DEVICES", "DeviceError", "resolve_device", "to_cpu", "cuda_rng_state", "set_cuda_rng_state"]

DEVICES = ("cpu", "cuda")
"""The values of a ``device`` key (``probe.config.constrained(..., choices=DEVICES)``)."""


class DeviceError(ConfigError):
    """A config's device that this machine lacks. ``key`` is the config key that names it."""

    def __init__(self, key: str, message: str):
        super().__init__(message)
        self.key = key


def resolve_device(name: str, key: str = "device"):
    """The ``torch.device`` that config key ``key`` = ``name`` names, with its index (``cuda:0``).

    Raises:
        DeviceError: ``name`` is ``cuda`` and torch finds no CUDA device here.
    """
    import torch

    if name not in DEVICES:
        raise DeviceError(key, f"key '{key}' must be one of {', '.join(map(repr, DEVICES))}, got {name!r}")
    if name == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        why = ("a CPU-only build" if torch.version.cuda is None
               else f"built for CUDA {torch.version.cuda}, but no GPU is visible or its driver is missing")
        raise DeviceError(key, f"key '{key}' is '{name}', but torch finds no CUDA device here (torch "
                               f"{torch.__version__}: {why}); set {key}=cpu to run on the CPU")
    return torch.device("cuda", torch.cuda.current_device())


def to_cpu(obj: Any) -> Any:
    """``obj`` (a state dict, an optimiser state, nested dicts, lists and tuples of them) with every
    tensor on the CPU, for a checkpoint that loads anywhere. An ``obj`` already all on the CPU is
    returned itself; otherwise containers are copied (a state dict keeps its ``_metadata``) and a
    tensor that appears several times (shared weights) is copied once."""
    import torch

    def off_cpu(x) -> bool:
        if torch.is_tensor(x):
            return x.device.type != "cpu"
        if isinstance(x, dict):
            return any(off_cpu(v) for v in x.values())
        if isinstance(x, (list, tuple)):
            return any(off_cpu(v) for v in x)
        return False

    if not off_cpu(obj):
        return obj
    seen: dict[int, Any] = {}

    def move(x):
        if torch.is_tensor(x):
            if x.device.type == "cpu":
                return x
            if id(x) not in seen:
                seen[id(x)] = x.detach().cpu()
            return seen[id(x)]
        if isinstance(x, dict):
            out = type(x)((k, move(v)) for k, v in x.items())
            if hasattr(x, "_metadata"):  # nn.Module.state_dict's versions, read by load_state_dict
                out._metadata = x._metadata
            return out
        if isinstance(x, list):
            return [move(v) for v in x]
        if isinstance(x, tuple):
            return type(x)(*map(move, x)) if hasattr(x, "_fields") else tuple(move(v) for v in x)
        return x

    return move(obj)


def cuda_rng_state(device) -> dict:
    """``{"cuda": state}`` of ``device``'s CUDA generator (sampling and dropout draw from it there), or
    ``{}`` on the CPU, whose generator :func:`probe.seeding.rng_state` covers."""
    import torch

    return {"cuda": torch.cuda.get_rng_state(device)} if device.type == "cuda" else {}


def set_cuda_rng_state(device, state: dict) -> None:
    """Restores :func:`cuda_rng_state`'s ``state`` on ``device``; a state saved on another kind of
    device (a run resumed on the CPU, or on a GPU after a CPU run) is left alone."""
    import torch

    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)
