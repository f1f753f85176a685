"""Navigation controllers for collection: the contract, a registry, and a per-scene mixture.

A *navigation controller* is the whole hierarchy π_nav ∘ π_loc as one callable ``td -> td`` on
the 50 Hz :class:`~probe.envs.ProbeEnv`: any ``TensorDictModuleBase`` that reads the env's
TensorDict (batch [B]) and writes

* ``"command"`` (B, 3) float32, (vx, vy, yaw rate) in [-0.4, 0.4] (m/s, rad/s), body frame;
* ``"action"`` (B, 12) float32, the low-level joint action the env plays.

Besides the env's keys (``probe/envs/torchrl_env.py``) the recorder provides

* ``"is_init"`` (B, 1) bool: True on the first step of an episode (TorchRL's ``InitTracker``
  convention) — reset any history there;
* ``"episode_seed"`` (B,) int64: the episode's seed, for controllers that randomise per episode;
* ``"policy_index"`` (B,) int64: which controller of a :class:`ControllerMixture` runs the scene.

A controller keeps its state (histories, timers) in the TensorDict under its own keys, not in
Python attributes: the recorder carries root keys from step to step (``step_mdp``), and a
:class:`ControllerMixture` runs each controller on the sub-batch of its scenes only.

Controllers are named by a :class:`PolicyConfig`: ``controller`` is a registered name
(``"scripted"``, the stand-in in :mod:`probe.data.scripted`) or an import path
``"package.module:factory"``, so that trained π_nav checkpoints plug in without an edit here.
A factory has the signature ``factory(checkpoint: str | None, env: ProbeEnv, **params)``.
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["PolicyConfig", "ControllerMixture", "register_controller", "registered_controllers",
           "make_controller", "REQUIRED_OUT_KEYS"]

REQUIRED_OUT_KEYS = ("command", "action")

_REGISTRY: dict[str, Callable[..., TensorDictModuleBase]] = {}


@dataclass
class PolicyConfig:
    """One navigation policy of a collection run.

    ``id`` names it in the dataset's metadata (unique per run); ``controller`` is a registry name
    or ``"module:factory"``; ``checkpoint`` a path the factory loads (None for scripted ones);
    ``weight`` its share of the episodes (normalised over the policies); ``params`` keyword
    arguments of the factory.
    """

    id: str = "scripted"
    controller: str = "scripted"
    checkpoint: str | None = None
    weight: float = 1.0
    params: dict[str, Any] = field(default_factory=dict)


def register_controller(name: str):
    """Decorator registering ``factory(checkpoint, env, **params) -> TensorDictModuleBase``."""

    def deco(factory):
        if name in _REGISTRY and _REGISTRY[name] is not factory:
            raise ValueError(f"controller '{name}' is already registered")
        _REGISTRY[name] = factory
        return factory

    return deco


def registered_controllers() -> list[str]:
    return sorted(_REGISTRY)


def _resolve(name: str, where: str) -> Callable[..., TensorDictModuleBase]:
    if name in _REGISTRY:
        return _REGISTRY[name]
    if ":" in name:
        module, _, attr = name.partition(":")
        try:
            obj = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"{where}: cannot import controller factory '{name}': {e}") from None
        if not callable(obj):
            raise ValueError(f"{where}: '{name}' is not callable")
        return obj
    raise ValueError(f"{where}: unknown controller '{name}'; registered: {registered_controllers()} "
                     f"(or give 'package.module:factory')")


def make_controller(policy: PolicyConfig, env, where: str = "policies") -> TensorDictModuleBase:
    """Builds the controller of ``policy`` for ``env`` and checks it writes command and action."""
    factory = _resolve(policy.controller, f"{where}[{policy.id}].controller")
    try:
        module = factory(policy.checkpoint, env, **policy.params)
    except TypeError as e:
        raise ValueError(f"{where}[{policy.id}]: bad params {sorted(policy.params)} for controller "
                         f"'{policy.controller}': {e}") from None
    if not isinstance(module, TensorDictModuleBase):
        raise TypeError(f"{where}[{policy.id}]: controller '{policy.controller}' returned "
                        f"{type(module).__name__}, expected a TensorDictModuleBase")
    out = set(module.out_keys)
    missing = [k for k in REQUIRED_OUT_KEYS if k not in out]
    if missing:
        raise ValueError(f"{where}[{policy.id}]: controller '{policy.controller}' does not write {missing} "
                         f"(out_keys {sorted(map(str, module.out_keys))})")
    return module


class ControllerMixture(TensorDictModuleBase):
    """Runs controller ``p`` on the scenes whose ``"policy_index"`` (B,) is ``p``.

    Each controller sees only its sub-batch ``td[rows]`` and its ``out_keys`` are scattered back,
    so stateful controllers must keep their state in the TensorDict (see the module docstring).

    >>> import torch
    >>> from tensordict import TensorDict
    >>> from tensordict.nn import TensorDictModule
    >>> const = lambda v: TensorDictModule(lambda p: (torch.full((p.shape[0], 3), v), torch.full((p.shape[0], 12), v)),
    ...                                    in_keys=["pose"], out_keys=["command", "action"])
    >>> mix = ControllerMixture([const(0.1), const(-0.1)])
    >>> td = TensorDict({"pose": torch.zeros(3, 3), "policy_index": torch.tensor([0, 1, 0])}, [3])
    >>> mix(td)["command"][:, 0]
    tensor([ 0.1000, -0.1000,  0.1000])
    """

    def __init__(self, controllers: Sequence[TensorDictModuleBase], index_key="policy_index"):
        super().__init__()
        if not controllers:
            raise ValueError("ControllerMixture needs at least one controller")
        self.controllers = torch.nn.ModuleList(controllers)
        self.index_key = index_key
        ins, outs = [index_key], []
        for c in controllers:
            ins += [k for k in c.in_keys if k not in ins]
            outs += [k for k in c.out_keys if k not in outs]
        self.in_keys, self.out_keys = ins, outs

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if len(self.controllers) == 1:
            return self.controllers[0](td)
        index = td.get(self.index_key).reshape(-1)
        for p, ctrl in enumerate(self.controllers):
            rows = (index == p).nonzero().squeeze(-1)
            if rows.numel() == 0:
                continue
            # Only what the controller reads (its in_keys, and its state: its out_keys) is indexed;
            # indexing the env's whole TensorDict cost more than the controllers' networks.
            sub = ctrl(td.select(*ctrl.in_keys, *ctrl.out_keys, strict=False)[rows])
            for key in ctrl.out_keys:
                value = sub.get(key)
                if key not in td.keys(include_nested=True):
                    td.set(key, torch.zeros((td.shape[0], *value.shape[1:]), dtype=value.dtype))
                td.get(key)[rows] = value
        return td


@register_controller("scripted")
def _scripted(checkpoint: str | None, env, **params) -> TensorDictModuleBase:
    """The stand-in controller of :mod:`probe.data.scripted`; params are ``ScriptedNavParams`` fields."""
    from probe.data.scripted import ScriptedNavParams, make_scripted_controller
    from probe.policies.gait import TrotParams

    if checkpoint is not None:
        raise TypeError(f"the scripted controller takes no checkpoint, got {checkpoint!r}")
    names = {f.name for f in dataclasses.fields(ScriptedNavParams)}
    unknown = sorted(set(params) - names)
    if unknown:
        raise TypeError(f"unknown ScriptedNavParams field(s) {unknown}; known: {sorted(names)}")
    # YAML gives lists where the dataclass has tuples.
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    return make_scripted_controller(ScriptedNavParams(**params),
                                    TrotParams(action_scale=float(getattr(env, "action_scale", 0.25))))
