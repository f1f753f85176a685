"""Saving and loading ORM checkpoints.

A checkpoint is one ``torch.save`` file holding ``{"format", "config", "input_set",
"in_keys", "out_keys", "state_dict", "extra"}``: the config (which fixes the input set,
sizes and normalisation) travels with the weights, so a file can neither be loaded into a
network of another shape nor fed the wrong inputs silently. Loading uses
``weights_only=True`` (no pickled code runs).
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping

import torch

from probe.checkpoint import atomic_torch_save

from .config import N_BOX, N_TARGETS, ORMConfig
from .model import HYPOTHESIS_OUT_KEYS, ORM, ORMNet
from probe.errors import UserError

__all__ = ["ORMCheckpointError", "save_orm_checkpoint", "load_orm_checkpoint", "read_orm_checkpoint", "widen_state_dict"]

FORMAT = "probe.orm/1"


class ORMCheckpointError(UserError, ValueError):
    """A checkpoint that does not match what the caller expects (names the file and the field)."""


def _keys_to_lists(keys) -> list:
    # Nested keys are tuples; store them as lists of str so weights_only loading accepts them.
    return [list(k) if isinstance(k, tuple) else k for k in keys]


def _keys_from_lists(keys) -> list:
    return [tuple(k) if isinstance(k, list) else k for k in keys]


def save_orm_checkpoint(path: str | os.PathLike, orm: ORM | ORMNet, *, extra: Mapping[str, Any] | None = None) -> Path:
    """Writes ``orm`` (weights + config + keys) to ``path`` atomically; returns the path.

    The file is written to a temporary file in the same folder and renamed over ``path``,
    so a crash never leaves a truncated checkpoint behind. ``extra``: small plain data
    (epoch, metrics, seed...) stored alongside.

    Examples:
        >>> import tempfile, os
        >>> from probe.orm import ORM, ORMConfig, save_orm_checkpoint, load_orm_checkpoint
        >>> orm = ORM(ORMConfig(input_set="C", d_model=16, n_layers=1, d_ff=32, decoder_hidden=16))
        >>> path = save_orm_checkpoint(os.path.join(tempfile.mkdtemp(), "orm.pt"), orm, extra={"epoch": 3})
        >>> load_orm_checkpoint(path, orm.config).config.input_set
        'C'
    """
    net = orm.module if isinstance(orm, ORM) else orm
    if not isinstance(net, ORMNet):
        raise ValueError(f"save_orm_checkpoint needs an ORM or ORMNet, got {type(orm).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "config": net.config.to_dict(),
        "input_set": net.config.input_set,
        "in_keys": _keys_to_lists(orm.in_keys) if isinstance(orm, ORM) else list(net.config.channels),
        "out_keys": _keys_to_lists(orm.out_keys) if isinstance(orm, ORM) else None,
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "extra": dict(extra or {}),
    }
    atomic_torch_save(str(path), payload)
    return path


def read_orm_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The raw checkpoint dict (``config`` as an :class:`ORMConfig`), validated for format."""
    path = Path(path)
    if not path.is_file():
        raise ORMCheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:
        raise ORMCheckpointError(f"{path}: not a readable ORM checkpoint ({err})") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ORMCheckpointError(f"{path}: not an ORM checkpoint (format {payload.get('format') if isinstance(payload, dict) else type(payload).__name__!r}, expected {FORMAT!r})")
    try:
        payload["config"] = ORMConfig.from_dict(payload["config"])
    except (ValueError, TypeError) as err:
        raise ORMCheckpointError(f"{path}: invalid 'config' in checkpoint: {err}") from err
    return payload


def load_orm_checkpoint(
    path: str | os.PathLike,
    config: ORMConfig | None = None,
    *,
    map_location: str | torch.device = "cpu",
    deepen: bool = False,
    widen: bool = False,
    widen_noise: float = 0.01,
    widen_seed: int = 0,
    split_hypotheses: bool = False,
    hypothesis_spread: float = 0.3,
) -> ORM:
    """Builds an :class:`ORM` from ``path``.

    Args:
        config: the config the caller expects. Every weight-defining field (input set,
            sizes, context, normalisation; not dropout/autocast) must match the file's, else
            :class:`ORMCheckpointError` names the file and the first mismatched field. The
            module is built with ``config`` (so its dropout/autocast apply). None: use the
            file's config.
        deepen: ``config.n_layers`` may exceed the file's; its blocks fill the first layers
            and the rest are appended as the identity (:meth:`ORMBlock.zero_residual_`), so
            the deeper net computes exactly what the file's did (warm-starting a larger model).
        widen: ``config.d_model`` may be an integer multiple m of the file's, and ``config.d_ff``
            and ``config.decoder_hidden`` larger than the file's (same heads, so each head grows m
            times): the wider net computes exactly what the file's did (:func:`widen_state_dict`).
            ``widen_noise`` (the std of the symmetry-breaking perturbation and of the new units'
            weights) and ``widen_seed`` (its generator's seed) only matter here.
        split_hypotheses: ``config.n_hypotheses`` may exceed the file's single hypothesis:
            every box of a slot starts as the file's box, box k > 0 shifted across the corridor
            by ``hypothesis_spread`` (m) times 1, −1, 2, −2, ... (the winner-takes-all loss only
            trains a box that wins somewhere, so identical boxes would never separate), and the
            scores start at 0. The first, unshifted box is then the estimate, and the net starts
            out computing what the file's did.
    Returns:
        the ORM (in train mode, as after construction), with the saved keys.
    """
    payload = read_orm_checkpoint(path, map_location)
    saved: ORMConfig = payload["config"]
    if payload.get("input_set") != saved.input_set:
        raise ORMCheckpointError(f"{path}: field 'input_set' = {payload.get('input_set')!r} disagrees with its config's {saved.input_set!r}")
    if (deepen or widen or split_hypotheses) and config is None:
        raise ValueError("load_orm_checkpoint(deepen=True, widen=True or split_hypotheses=True) needs the target config")
    ignored = set()
    state = payload["state_dict"]
    if split_hypotheses:
        if saved.n_hypotheses != 1:
            raise ORMCheckpointError(f"{path}: checkpoint field 'n_hypotheses' = {saved.n_hypotheses}; "
                                     "split_hypotheses starts from a single-hypothesis model")
        state = _split_decoder(path, state, config, hypothesis_spread)
        ignored.add("n_hypotheses")
    if widen:
        state = widen_state_dict(state, saved, config, noise=widen_noise,
                                 generator=torch.Generator().manual_seed(widen_seed), path=path)
        ignored.update(("d_model", "d_ff", "decoder_hidden"))
    if deepen:
        if saved.n_layers > config.n_layers:
            raise ORMCheckpointError(f"{path}: checkpoint field 'n_layers' = {saved.n_layers} exceeds the config's "
                                     f"{config.n_layers}; deepen only adds blocks")
        ignored.add("n_layers")
    diffs = [d for d in saved.mismatches(config) if d[0] not in ignored] if config is not None else []
    if diffs:
        name, have, want = diffs[0]
        more = f" (and {len(diffs) - 1} more: {[d[0] for d in diffs[1:]]})" if len(diffs) > 1 else ""
        raise ORMCheckpointError(f"{path}: checkpoint field {name!r} = {have!r} does not match the config's {want!r}{more}")
    cfg = config if config is not None else saved
    out_keys = _keys_from_lists(payload["out_keys"]) if payload.get("out_keys") else None
    if out_keys is not None and split_hypotheses:
        out_keys = out_keys + list(HYPOTHESIS_OUT_KEYS)
    orm = ORM(cfg, in_keys=_keys_from_lists(payload["in_keys"]), out_keys=out_keys)
    try:
        if deepen:
            missing, unexpected = orm.module.load_state_dict(state, strict=False)
            added = {f"blocks.{i}." for i in range(saved.n_layers, cfg.n_layers)}
            stray = [k for k in missing if not any(k.startswith(a) for a in added)]
            if stray or unexpected:
                raise RuntimeError(f"missing {stray}, unexpected {unexpected}")
            for blk in orm.module.blocks[saved.n_layers:]:
                blk.zero_residual_()
        else:
            orm.module.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise ORMCheckpointError(f"{path}: weights do not fit the config: {err}") from err
    return orm.to(map_location)


def _split_decoder(path, state: Mapping[str, torch.Tensor], config: ORMConfig, spread: float) -> dict[str, torch.Tensor]:
    """A single-hypothesis state dict with its decoder output layer widened to ``config.n_hypotheses``
    boxes per slot (see ``load_orm_checkpoint(split_hypotheses=True)``)."""
    K, N, W = config.n_hypotheses, config.n_slots, config.slot_width
    state = dict(state)
    w_old, b_old = state["decoder.2.weight"], state["decoder.2.bias"]
    if w_old.shape[0] != N * N_TARGETS:
        raise ORMCheckpointError(f"{path}: decoder output has {w_old.shape[0]} rows, expected {N * N_TARGETS} "
                                 f"({N} slots of one hypothesis)")
    w_old, b_old = w_old.view(N, N_TARGETS, -1), b_old.view(N, N_TARGETS)
    w, b = w_old.new_zeros(N, W, w_old.shape[-1]), b_old.new_zeros(N, W)
    w[:, :2], b[:, :2] = w_old[:, :2], b_old[:, :2]
    y_scale = config.target_pose_scale[1]
    for k in range(K):
        rows = slice(2 + N_BOX * k, 2 + N_BOX * (k + 1))
        w[:, rows], b[:, rows] = w_old[:, 2:], b_old[:, 2:]
        shift = ((k + 1) // 2) * (1 if k % 2 else -1) * spread  # 0, +s, −s, +2s, ...
        b[:, rows.start + 1] += shift * y_scale
    state["decoder.2.weight"], state["decoder.2.bias"] = w.flatten(0, 1), b.flatten()
    return state


def widen_state_dict(state: Mapping[str, torch.Tensor], saved: ORMConfig, config: ORMConfig, *, noise: float = 0.01,
                     generator: torch.Generator | None = None, path: str | os.PathLike = "<state dict>") -> dict[str, torch.Tensor]:
    """``saved``'s weights laid out for the wider ``config`` so that the net computes the same function.

    Function-preserving widening (after Net2WiderNet, Chen et al., ICLR 2016), for
    ``config.d_model = m · saved.d_model``, ``config.d_ff ≥ saved.d_ff`` and
    ``config.decoder_hidden ≥ saved.decoder_hidden``, same heads:

    - The residual stream is the old one repeated m times. Every writer (``embed``, ``proj``,
      ``fc2``) repeats its rows, LayerNorm gains repeat (the mean and variance of a repeated
      vector are its own), and every reader (``qkv``, ``fc1``, ``decoder.0``) takes 1/m of each
      old column per copy plus a perturbation that sums to zero over the copies: the product is
      unchanged, but the copies receive different gradients, so they do not stay copies.
    - Each head grows from hd to m·hd. Old rotary pair i moves to pair m·i, which has the same
      frequency (``rope_base^(−2i/hd)``); q is scaled by √m for SDPA's 1/√(m·hd). The new q
      rows are zero and the new k and v rows random, so the new pairs add nothing to the scores
      and the new value dims nothing to ``proj`` (their columns are zero) until trained.
    - New feed-forward and decoder hidden units have random inputs and zero outputs.

    Args:
        state: the saved net's state dict. saved, config: its config and the wider one; every
            other weight-defining field must match (the caller checks).
        noise: std of the perturbation and of the new units' random weights.
    Raises:
        ORMCheckpointError: naming ``path`` and the field, when the sizes cannot be widened.
    """
    d0, d = saved.d_model, config.d_model
    if d % d0 or config.n_heads != saved.n_heads or config.d_ff < saved.d_ff or config.decoder_hidden < saved.decoder_hidden:
        raise ORMCheckpointError(
            f"{path}: cannot widen d_model {d0} → {d}, n_heads {saved.n_heads} → {config.n_heads}, d_ff {saved.d_ff} → "
            f"{config.d_ff}, decoder_hidden {saved.decoder_hidden} → {config.decoder_hidden}: widening needs d_model a "
            "multiple of the file's, the same n_heads, and d_ff and decoder_hidden at least the file's")
    m, H, hd0, ff0, ff = d // d0, saved.n_heads, saved.head_dim, saved.d_ff, config.d_ff
    new_dec = config.decoder_hidden - saved.decoder_hidden
    g = generator if generator is not None else torch.Generator().manual_seed(0)

    def randn(*shape):
        return torch.randn(*shape, generator=g) * noise

    def read(w):  # (out, d0) reader columns → (out, d): 1/m per copy, perturbation summing to 0 over copies
        eps = randn(m, *w.shape)
        eps -= eps.mean(0)
        return torch.cat([w / m + eps[c] for c in range(m)], dim=1)

    def write(t):  # residual rows repeated m times
        return t.repeat(m, *([1] * (t.dim() - 1)))

    # Old head dims → new: pair i of head h moves to pair m·i (same rotary frequency); value dim j stays j.
    pair_dims = torch.arange(hd0).view(-1, 2) + torch.arange(hd0 // 2)[:, None] * 2 * (m - 1)
    qk_dims = torch.cat([h * hd0 * m + pair_dims.flatten() for h in range(H)])
    v_dims = torch.cat([h * hd0 * m + torch.arange(hd0) for h in range(H)])

    out = {}
    for key, t in state.items():
        name = key.split(".")
        if name[0] in ("embed", "ln_f") or (name[0] == "blocks" and name[2] in ("ln1", "ln2")):
            out[key] = write(t)
        elif key == "decoder.0.weight":
            out[key] = torch.cat([read(t), randn(new_dec, d)])
        elif key == "decoder.0.bias":
            out[key] = torch.cat([t, t.new_zeros(new_dec)])
        elif key == "decoder.2.weight":
            out[key] = torch.cat([t, t.new_zeros(t.shape[0], new_dec)], dim=1)
        elif name[0] == "blocks" and name[2] == "qkv":
            q, k, v = t.split(d0)
            if t.dim() == 2:
                q, k, v = read(q), read(k), read(v)
                new_q, new_k, new_v = t.new_zeros(d, d), randn(d, d), randn(d, d)
            else:
                new_q, new_k, new_v = t.new_zeros(d), t.new_zeros(d), t.new_zeros(d)
            new_q[qk_dims], new_k[qk_dims], new_v[v_dims] = q * math.sqrt(m), k, v
            out[key] = torch.cat([new_q, new_k, new_v])
        elif name[0] == "blocks" and name[2] == "proj":
            if t.dim() == 2:
                w = t.new_zeros(d0, d)
                w[:, v_dims] = t
                t = w
            out[key] = write(t)
        elif name[0] == "blocks" and name[2] == "fc1":
            if t.dim() == 2:
                out[key] = torch.cat([read(t), randn(ff - ff0, d)])
            else:
                out[key] = torch.cat([t, t.new_zeros(ff - ff0)])
        elif name[0] == "blocks" and name[2] == "fc2":
            if t.dim() == 2:
                t = torch.cat([t, t.new_zeros(d0, ff - ff0)], dim=1)
            out[key] = write(t)
        else:  # normalizer buffers, decoder.2.bias: independent of the width
            out[key] = t
    return out
