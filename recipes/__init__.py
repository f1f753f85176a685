"""PROBE recipes: runnable entry points (``probe run RECIPE``) and their shipped configs.

The registry (the ``RECIPES`` tuple to edit) lives in :mod:`recipes._registry`; read it through
:func:`all_recipes` and friends. This package imports no recipe module.
"""
from recipes._registry import (
    CONFIG_DIR,
    Recipe,
    all_configs,
    all_recipes,
    find_config,
    get_recipe,
)

__all__ = [
    "CONFIG_DIR",
    "Recipe",
    "all_configs",
    "all_recipes",
    "find_config",
    "get_recipe",
]
