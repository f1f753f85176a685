"""The one seeding utility of PROBE.

Every stochastic component receives its randomness from here: environments get a
``numpy.random.RandomState`` (dm_control's contract) or ``numpy.random.Generator``
derived from a root seed, and torch is seeded once per process. The root seed is
what recipes log and checkpoint.
"""
from __future__ import annotations

import random

import numpy as np
import torch

__all__ = ["seed_everything", "derive_seeds", "rng_state", "set_rng_state"]


def seed_everything(seed: int) -> np.random.Generator:
    """Seeds Python, NumPy's legacy global state and torch; returns a fresh ``Generator``.

    Library code never draws from the global states; seeding them only makes third-party
    code that does reproducible too.
    """
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    random.seed(int(seed))
    np.random.seed(int(seed) % 2**32)
    torch.manual_seed(int(seed))
    return np.random.default_rng(int(seed))


def derive_seeds(seed: int, n: int, stream: int = 0) -> np.ndarray:
    """``n`` independent 32-bit seeds derived from ``(seed, stream)``; shape (n,), uint32.

    Used to give each scene of a batch, each worker and each dataset split its own seed
    without overlap between streams.
    """
    ss = np.random.SeedSequence([int(seed), int(stream)])
    return ss.generate_state(n, dtype=np.uint32)


def rng_state() -> dict:
    """The process-wide RNG states, for checkpoints."""
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
    }


def set_rng_state(state: dict) -> None:
    """Restores what :func:`rng_state` returned."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
