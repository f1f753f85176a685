"""Checkpoints: atomic writes, and loads that say what does not match.

A checkpoint is a dict saved with ``torch.save``: ``{"kind": str, "format": int, "config": dict,
"state": {...}, "meta": {...}}``. ``kind`` names what it holds (``"locomotion"``, ``"orm"``, ...),
``config`` the architecture it was built with; :func:`load_checkpoint` compares both against what
the caller expects and raises :class:`CheckpointError` naming the file and the field.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
from typing import Any

import torch
from probe.errors import UserError

__all__ = ["CheckpointError", "file_sha256", "save_checkpoint", "load_checkpoint", "atomic_write_bytes", "atomic_torch_save",
           "atomic_write_json"]

FORMAT = 1


class CheckpointError(UserError, ValueError):
    """A missing, corrupt or mismatched checkpoint."""


def file_sha256(path: str | os.PathLike) -> str:
    """First 16 hex digits of the SHA-256 of a file's bytes: names a checkpoint by content in manifests."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()[:16]


def _atomic_replace(path: str, write) -> None:
    directory = os.path.dirname(os.path.abspath(path)) or "."
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=os.path.basename(path), dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; a checkpoint is meant to be shared
        os.replace(tmp, path)  # atomic on POSIX: readers see the old file or the new one
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str, data: bytes) -> None:
    """Writes ``data`` to ``path`` through a temporary file and a rename."""
    _atomic_replace(path, lambda f: f.write(data))


def atomic_torch_save(path: str, obj) -> None:
    """``torch.save`` through a temporary file and a rename."""
    _atomic_replace(path, lambda f: torch.save(obj, f))


def atomic_write_json(path: str, data, **kwargs) -> None:
    """JSON (``indent=2`` by default) through a temporary file and a rename."""
    import json

    kwargs.setdefault("indent", 2)
    atomic_write_bytes(path, json.dumps(data, **kwargs).encode())


def save_checkpoint(path: str, kind: str, config: dict, state: dict, meta: dict | None = None) -> None:
    """Saves a checkpoint atomically: a crash or kill mid-write leaves the previous file intact."""
    atomic_torch_save(path, {"kind": kind, "format": FORMAT, "config": config, "state": state, "meta": meta or {}})


def load_checkpoint(path: str, kind: str, config: dict | None = None, keys=None) -> dict[str, Any]:
    """Loads and checks a checkpoint.

    Args:
        path: the file.
        kind: the expected ``kind``.
        config: if given, every key in ``keys`` (all of ``config`` by default) must equal the
            checkpoint's value.

    Raises:
        CheckpointError: missing file, unreadable file, wrong kind or format, mismatched config.
    """
    if not os.path.isfile(path):
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means a corrupt file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict) or "kind" not in payload or "state" not in payload:
        raise CheckpointError(f"{path}: not a PROBE checkpoint (no 'kind'/'state')")
    if payload["kind"] != kind:
        raise CheckpointError(f"{path}: holds a '{payload['kind']}' checkpoint, expected '{kind}'")
    if payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {payload.get('format')}, this PROBE reads {FORMAT}")
    if config is not None:
        saved = payload.get("config", {})
        for key in keys or config:
            if key not in saved:
                raise CheckpointError(f"{path}: checkpoint config has no '{key}'")
            if saved[key] != config[key]:
                raise CheckpointError(f"{path}: config '{key}' is {saved[key]!r} in the checkpoint, {config[key]!r} expected")
    return payload
