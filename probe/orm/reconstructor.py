"""The deployed ORM: one object that is what "the ORM" means wherever it runs.

A :class:`Reconstructor` is a trained :class:`~probe.orm.ORMNet` together with its
:class:`DeploySettings`: whether each history is also read reflected about the corridor's centre
line and the two answers averaged (:mod:`probe.orm.mirror_average`), the half-life of the causal
filter on the box estimate (:mod:`probe.orm.smoothing`), the streaming precision and the
contact threshold. The settings are stored with the checkpoint (``"deploy"`` in the manifest
that ``train_orm``'s ``ship_dir`` writes beside ``orm.pt``), so Table I, ``probe demo``,
``probe reconstruct``, ``train_orm``'s validation and a user's own script run the same estimator;
any setting can be overridden by name.

Two ways to run it, which give the same answer (the ORM only observes, and is causal):

* :meth:`Reconstructor.stream` — online, one 25 Hz step at a time for ``B`` streams (a robot, the
  batched benchmark), with a key/value cache (:class:`~probe.orm.StreamingORM`);
* :meth:`Reconstructor.episode` — a whole recorded episode (or a padded batch of them) at once.

>>> import torch
>>> from probe.orm import ORM, ORMConfig
>>> from probe.orm.reconstructor import DeploySettings, Reconstructor
>>> orm = ORM(ORMConfig(input_set="E", d_model=32, n_layers=2, d_ff=64, decoder_hidden=32, context=64))
>>> rec = Reconstructor(orm, DeploySettings(mirror_average=True, smooth_half_life_s=0.2))
>>> x = {"joint_torque": torch.randn(30, 12), "pose": torch.randn(30, 3)}
>>> whole = rec.episode(x)                       # (T, N) logits, (T, N, 5) boxes
>>> stream = rec.stream(1)
>>> steps = [stream.step(x["joint_torque"][t:t + 1], x["pose"][t:t + 1]) for t in range(30)]
>>> bool((steps[-1].boxes[0] - whole.boxes[-1]).abs().max() < 1e-4)
True
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Mapping, NamedTuple

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase

from probe.config import constrained
from probe.errors import UserError
from probe.robot import mirror_joint_map

from .mirror_average import MirrorAveragedStream, combine_looks
from .model import ORM, ORMNet
from .smoothing import SmoothedStream, smooth_boxes
from .streaming import _PRECISIONS, StreamingORM

__all__ = ["DeployOverrides", "DeploySettings", "Estimate", "Reconstructor", "RATE_HZ", "deploy_settings_of"]

#: The ORM's step rate (Hz): the dataset records every second 50 Hz control step.
RATE_HZ = 25.0
_JOINT_CHANNELS = ("joint_pos", "joint_vel", "joint_torque")


class DeployError(UserError, ValueError):
    """Bad deploy settings (a manifest's ``deploy`` section or an override); one line."""


@dataclass(frozen=True)
class DeploySettings:
    """How a trained ORM is run once deployed.

    Attributes:
        mirror_average: also read each history reflected about y = 0 and average the two answers
            (exactly equivariant; twice the ORM's cost).
        smooth_half_life_s: half-life (s) of the causal exponential filter on each slot's box,
            restarted when the slot's contact logit first turns positive; 0: none.
        precision: streaming precision, ``"fp32"`` (exact), ``"bf16"``, ``"int8"`` or ``"auto"``
            (the fastest of fp32, int8 and bf16 on this CPU, timed). :meth:`Reconstructor.episode` is fp32.
        contact_threshold: P(contact) at or above which a slot counts as touching an obstacle.
    """

    mirror_average: bool = False
    smooth_half_life_s: float = 0.0
    precision: str = "fp32"
    contact_threshold: float = 0.5

    def __post_init__(self) -> None:
        if not isinstance(self.mirror_average, bool):
            raise DeployError(f"deploy.mirror_average must be true or false, got {self.mirror_average!r}")
        h = self.smooth_half_life_s
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h) or h < 0:
            raise DeployError(f"deploy.smooth_half_life_s must be a number of seconds >= 0, got {h!r}")
        if self.precision not in _PRECISIONS:
            raise DeployError(f"deploy.precision must be one of {list(_PRECISIONS)}, got {self.precision!r}")
        c = self.contact_threshold
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not 0.0 < c < 1.0:
            raise DeployError(f"deploy.contact_threshold must lie in (0, 1), got {c!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, source: str = "deploy settings") -> "DeploySettings":
        """Settings from plain data (a manifest's ``deploy``); unknown keys are refused, naming ``source``."""
        data = dict(data or {})
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise DeployError(f"{source}: unknown deploy setting(s) {unknown}; known: {sorted(names)}")
        try:
            return cls(**data)
        except DeployError as e:
            raise DeployError(f"{source}: {e}") from None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **overrides) -> "DeploySettings":
        """A copy with the named settings changed (None values are ignored)."""
        overrides = {k: v for k, v in overrides.items() if v is not None}
        return DeploySettings.from_dict({**self.to_dict(), **overrides}, "deploy override")


@dataclass
class DeployOverrides:
    """Config section overriding deploy settings by name (None: keep the checkpoint's)."""

    mirror_average: bool | None = None
    smooth_half_life_s: float | None = constrained(None, ge=0.0)
    precision: Literal["fp32", "bf16", "int8", "auto"] | None = None
    contact_threshold: float | None = constrained(None, gt=0.0, lt=1.0)

    def as_overrides(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


class Estimate(NamedTuple):
    """What the reconstructor says, per step and slot (slot k = the k-th obstacle touched).

    ``contact_logit``, ``static_logit``: (..., N); ``boxes``: (..., N, 5) = x, y (m), θ (rad),
    w, l (m) in the episode's start frame. For an episode the leading dims are (T,) or (B, T).
    """

    contact_logit: torch.Tensor
    static_logit: torch.Tensor
    boxes: torch.Tensor

    def numpy(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.contact_logit.numpy(), self.static_logit.numpy(), self.boxes.numpy()


def _manifest_path(checkpoint: Path) -> Path | None:
    """The manifest describing ``checkpoint``: ``<stem>.manifest.json`` or ``manifest.json`` beside it."""
    for p in (checkpoint.with_name(f"{checkpoint.stem}.manifest.json"), checkpoint.with_name("manifest.json")):
        if p.is_file():
            return p
    return None


def deploy_settings_of(checkpoint: str | os.PathLike, extra: Mapping[str, Any] | None = None) -> DeploySettings:
    """The deploy settings stored for ``checkpoint``: its manifest's ``deploy`` section, else the
    checkpoint's own ``extra["deploy"]``, else the defaults (the plain model)."""
    path = Path(checkpoint)
    manifest = _manifest_path(path)
    if manifest is not None:
        try:
            doc = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise DeployError(f"{manifest}: not a readable manifest ({e})") from None
        if isinstance(doc, dict) and "deploy" in doc:
            return DeploySettings.from_dict(doc["deploy"], f"{manifest}: deploy")
    if extra and "deploy" in extra:
        return DeploySettings.from_dict(extra["deploy"], f"{path}: extra.deploy")
    return DeploySettings()


class Reconstructor:
    """A trained ORM with its deploy settings (module docstring).

    Args:
        orm: an :class:`~probe.orm.ORM` or :class:`~probe.orm.ORMNet` (run in eval mode).
        settings: how it is run; default the plain model.
        source: where it came from (shown in messages and reports).
    """

    def __init__(self, orm: ORM | ORMNet, settings: DeploySettings | None = None, *, source: str | None = None):
        net = orm.module if isinstance(orm, ORM) else orm
        if not isinstance(net, ORMNet):
            raise TypeError(f"Reconstructor needs an ORM or ORMNet, got {type(orm).__name__}")
        self.net = net.eval()
        self.settings = settings or DeploySettings()
        self.source = source
        index, sign = mirror_joint_map()
        self._joint_index, self._joint_sign = torch.as_tensor(index), torch.as_tensor(sign)

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike | None = None, **overrides) -> "Reconstructor":
        """The ORM of ``path`` (default: the shipped ``orm/orm.pt`` under
        :func:`probe.checkpoint.checkpoint_dir`) with the deploy settings stored for it
        (:func:`deploy_settings_of`), each overridable by name, e.g.
        ``Reconstructor.from_checkpoint(p, mirror_average=False)``."""
        from probe.checkpoint import checkpoint_dir

        from .checkpoint import load_orm_checkpoint, read_orm_checkpoint

        path = Path(path) if path is not None else checkpoint_dir() / "orm" / "orm.pt"
        extra = read_orm_checkpoint(path).get("extra") or {}
        settings = deploy_settings_of(path, extra).replace(**overrides)
        return cls(load_orm_checkpoint(path), settings, source=str(path))

    def with_settings(self, **overrides) -> "Reconstructor":
        """The same network under other settings (shares the weights)."""
        return Reconstructor(self.net, self.settings.replace(**overrides), source=self.source)

    # ------------------------------------------------------------------ facts
    @property
    def config(self):
        return self.net.config

    @property
    def channels(self) -> tuple[str, ...]:
        """Input channel names, in the order :meth:`stream`'s ``step`` takes them."""
        return tuple(self.net.config.channels)

    @property
    def n_slots(self) -> int:
        return int(self.net.config.n_slots)

    @property
    def half_life_steps(self) -> float:
        return self.settings.smooth_half_life_s * RATE_HZ

    def describe(self) -> dict[str, Any]:
        """Plain data for reports: the source and the settings."""
        return {"checkpoint": self.source, **self.settings.to_dict()}

    # ------------------------------------------------------------------ online
    def stream(self, batch_size: int = 1, *, reset_key=None, precision: str | None = None) -> "ReconstructorStream":
        """An online estimator for ``batch_size`` independent streams (see :class:`ReconstructorStream`).

        ``precision`` overrides the deploy setting for this stream only."""
        return ReconstructorStream(self, batch_size, reset_key=reset_key,
                                   precision=precision or self.settings.precision)

    # ------------------------------------------------------------------ offline
    def _reflect(self, name: str, x: torch.Tensor) -> torch.Tensor:
        if name in _JOINT_CHANNELS:
            return x[..., self._joint_index.to(x.device)] * self._joint_sign.to(x)
        return x * torch.tensor([1.0, -1.0, -1.0], dtype=x.dtype, device=x.device)  # pose (x, y, yaw)

    @torch.no_grad()
    def episode(self, inputs: Mapping[str, Any]) -> Estimate:
        """The answer at every step of whole episodes.

        Args:
            inputs: channel name → (T, d) or (B, T, d) array or tensor in physical units (rad,
                rad/s, Nm; pose x, y in m and yaw in rad in the episode's start frame); a
                TensorDict of batch [B, T] works too. Padding after an episode's end does not
                change its answers (causal).
        Returns:
            :class:`Estimate` with leading dims (T,) or (B, T), float32.
        """
        xs = []
        for c in self.channels:
            v = inputs[c]
            xs.append(v.float() if torch.is_tensor(v) else torch.as_tensor(np.asarray(v), dtype=torch.float32))
        single = xs[0].dim() == 2
        if single:
            xs = [x[None] for x in xs]
        B, T = xs[0].shape[:2]
        if T <= self.config.context:
            # One causal forward; both looks of the mirror average in one batch.
            if self.settings.mirror_average:
                raw = self.net(*(torch.cat([x, self._reflect(c, x)]) for c, x in zip(self.channels, xs)))
                out = combine_looks([o[:B] for o in raw], [o[B:] for o in raw], self.config)
            else:
                out = self.net(*xs)
            contact, static, pose, size = out[:4]
            boxes = smooth_boxes(torch.cat([pose, size], -1), contact, self.half_life_steps)
        else:
            # Longer than the context: prefill the first window, stream the rest (memory bounded
            # by the context instead of T², the same answer as the banded causal forward).
            stream = ReconstructorStream(self, B, precision="fp32")
            C = self.config.context
            head = stream.prefill(*(x[:, :C] for x in xs))
            tail = [stream.step(*(x[:, t] for x in xs)) for t in range(C, T)]
            contact, static, boxes = (torch.cat([h, torch.stack([s[i] for s in tail], 1)], 1)
                                      for i, h in enumerate(head))
        est = Estimate(contact, static, boxes)
        return Estimate(*(e[0] for e in est)) if single else est


class ReconstructorStream(TensorDictModuleBase):
    """A :class:`Reconstructor` online, for ``batch_size`` streams, one 25 Hz step per call.

    ``step(*channels)``: one (B, d_c) tensor per channel of ``reconstructor.channels`` →
    :class:`Estimate` with batch (B,). ``reset(mask)`` starts new episodes in every stream (None)
    or where ``mask`` (B,) is True. ``forward(td)``: the TensorDict form (batch [B]; the streams
    flagged at ``reset_key`` reset first), writing ``("orm", "contact_logit")``,
    ``("orm", "static_logit")`` and ``("orm", "boxes")``.
    """

    def __init__(self, reconstructor: Reconstructor, batch_size: int, *, reset_key=None, precision: str = "fp32"):
        super().__init__()
        s = reconstructor.settings
        if s.mirror_average:
            inner = MirrorAveragedStream(reconstructor.net, batch_size, precision=precision, reset_key=None)
        else:
            inner = StreamingORM(reconstructor.net, batch_size=batch_size, precision=precision, reset_key=None)
        if s.smooth_half_life_s > 0:
            inner = SmoothedStream(inner, reconstructor.half_life_steps, reset_key=None)
        self.inner = inner
        self.batch_size = batch_size
        self.in_keys = list(reconstructor.channels)
        self.out_keys = [("orm", "contact_logit"), ("orm", "static_logit"), ("orm", "boxes")]
        self.reset_key = reset_key

    @property
    def precision(self) -> str:
        """The resolved streaming precision."""
        return self.inner.precision

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self.inner.reset(mask)

    def step(self, *channels: torch.Tensor) -> Estimate:
        contact, static, pose, size = self.inner.step(*channels)[:4]
        return Estimate(contact, static, torch.cat([pose, size], -1))

    @property
    def n_slots(self) -> int:
        return int(self.inner.config.n_slots)

    def observe(self, frame) -> Estimate:
        """One step from a TensorDict ``frame`` of batch [B] holding the input channels (the rollout
        runner's estimator protocol, :class:`probe.eval.rollout.StreamEstimator`)."""
        return self.step(*(frame.get(k) for k in self.in_keys))

    def prefill(self, *channels: torch.Tensor) -> Estimate:
        """A whole history (B, T, d_c) at once, right after a full :meth:`reset`; outputs (B, T, ...)."""
        contact, static, pose, size = self.inner.prefill(*channels)[:4]
        return Estimate(contact, static, torch.cat([pose, size], -1))

    def forward(self, tensordict):
        if self.reset_key is not None:
            flag = tensordict.get(self.reset_key, None)
            if flag is not None:
                self.reset(flag)
        for key, value in zip(self.out_keys, self.step(*(tensordict.get(k) for k in self.in_keys))):
            tensordict.set(key, value)
        return tensordict
