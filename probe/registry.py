"""The recipe registry: which recipes exist and which configs ship with each.

Recipes are thin scripts in ``recipes/``, imported by name only when one runs: the library
imports no recipe. To add a recipe, write ``recipes/<name>.py`` (a ``Config`` dataclass with ``output_dir: str``
and ``seed: int`` fields, and ``main(cfg: Config) -> None``), put its configs in
``recipes/configs/<config>.yaml`` (line 1: ``# probe run <name> --config <config>``), and add
one line to ``RECIPES`` below.

Entries are plain data so that ``probe ls`` and ``probe --help`` never import a recipe (and
with it torch or MuJoCo); a recipe module is imported only by :meth:`Recipe.load`.

Checking a config before anything heavy is imported: the first :meth:`Recipe.load` of a recipe
writes its ``Config``'s schema (:func:`probe.config.schema_of`) with the SHA-256 of every source
file it came from to a cache (``$PROBE_CACHE_DIR``, else ``$XDG_CACHE_HOME/probe``, else
``~/.cache/probe``); :meth:`Recipe.config_schema_class` rebuilds the class from it in
milliseconds while those files are unchanged, and returns None otherwise.
"""
from __future__ import annotations

import dataclasses
import difflib
import hashlib
import importlib
import importlib.util
import json
import keyword
import os
import sys
import typing
from pathlib import Path
from types import ModuleType

from probe.config import ConfigError, class_from_schema, schema_of

__all__ = [
    "CONFIG_DIR",
    "cache_dir",
    "RECIPES",
    "Recipe",
    "all_recipes",
    "get_recipe",
    "find_config",
    "all_configs",
]

CONFIG_DIR = Path(__file__).resolve().parent.parent / "recipes" / "configs"
SCHEMA_VERSION = 1


def cache_dir() -> Path:
    """Where config schemas are cached (see the module docstring)."""
    if os.environ.get("PROBE_CACHE_DIR"):
        return Path(os.environ["PROBE_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "probe"


def _sha(path: str) -> str | None:
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError:
        return None


@dataclasses.dataclass(frozen=True)
class Recipe:
    """One registry entry.

    ``configs`` are config names (file stems in ``CONFIG_DIR``); they must be unique across
    all recipes so that ``probe validate NAME`` knows the recipe. ``module`` defaults to
    ``recipes.<name>``.
    """

    name: str
    configs: tuple[str, ...] = ()
    summary: str = ""
    module: str = ""

    def __post_init__(self):
        # Frozen, so normalise through object.__setattr__; a list of configs is a common slip.
        object.__setattr__(self, "configs", tuple(self.configs))
        if not self.module:
            object.__setattr__(self, "module", f"recipes.{self.name}")

    def _schema_file(self) -> Path:
        spec = importlib.util.find_spec(self.module.split(".")[0])
        where = spec.origin if spec is not None and spec.origin else self.module
        tag = hashlib.sha256(f"{where}|{self.module}".encode()).hexdigest()[:12]
        return cache_dir() / f"config-schema-{self.name}-{tag}.json"

    def config_schema_class(self):
        """A light stand-in for the recipe's ``Config`` rebuilt from the schema cache, or None.

        None when the recipe was never loaded here or a source file of its config changed since;
        it imports nothing heavy either way. The stand-in has the same keys, types, defaults and
        declared checks, not the real class's ``__post_init__``.
        """
        module = sys.modules.get(self.module)
        if module is not None:  # already imported: the real thing costs nothing
            return getattr(module, "Config", None)
        try:
            cached = json.loads(self._schema_file().read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if cached.get("version") != SCHEMA_VERSION or cached.get("module") != self.module:
            return None
        if any(_sha(p) != h for p, h in cached.get("sources", {}).items()):
            return None
        try:
            return class_from_schema(cached["schema"])
        except Exception:  # noqa: BLE001 - a cache written by another version: ignore it
            return None

    def _write_schema(self, module: ModuleType) -> None:
        """Caches ``module.Config``'s schema with the hashes of the files it was built from."""
        schema = schema_of(module.Config)
        names = {module.__name__} | {name.split(":")[0] for name in schema["classes"]}
        # A config class inherits fields from its bases' modules (eval_benchmark's Config from
        # probe.eval.benchmark): an edit there must invalidate the cache too.
        for name in schema["classes"]:
            mod, _, qual = name.partition(":")
            cls = sys.modules.get(mod)
            for part in qual.split("."):
                cls = getattr(cls, part, None)
            names |= {base.__module__ for base in getattr(cls, "__mro__", ()) if base.__module__ != "builtins"}
        sources = {}
        for name in sorted(names):
            f = getattr(sys.modules.get(name), "__file__", None)
            if f:
                sources[os.path.abspath(f)] = _sha(f)
        data = {"version": SCHEMA_VERSION, "module": self.module, "sources": sources, "schema": schema}
        try:
            from probe.checkpoint import atomic_write

            text = json.dumps(data, sort_keys=True)
            path = self._schema_file()
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                atomic_write(path, text, what="the config schema cache")
        except (OSError, TypeError, ValueError):  # a read-only home: checks just stay slower
            pass

    def config_path(self, config: str) -> Path:
        """Path of shipped config ``config`` (whether or not it exists)."""
        return CONFIG_DIR / f"{config}.yaml"

    def load(self) -> ModuleType:
        """Imports the recipe module and checks it honours the recipe contract."""
        try:
            module = importlib.import_module(self.module)
        except ModuleNotFoundError as e:
            if e.name != self.module:  # a dependency is missing: that message is the clear one
                raise
            raise ModuleNotFoundError(
                f"recipe '{self.name}' is registered but its module '{self.module}' does not exist",
                name=self.module,
            ) from None
        cfg_cls = getattr(module, "Config", None)
        if not (isinstance(cfg_cls, type) and dataclasses.is_dataclass(cfg_cls)):
            raise TypeError(f"recipe '{self.name}' ({self.module}): Config must be a dataclass")
        if not callable(getattr(module, "main", None)):
            raise TypeError(f"recipe '{self.name}' ({self.module}): missing main(cfg)")
        hints = typing.get_type_hints(cfg_cls)
        for key, tp in (("output_dir", str), ("seed", int)):
            if hints.get(key) is not tp:
                raise TypeError(
                    f"recipe '{self.name}' ({self.module}): Config needs a field "
                    f"'{key}: {tp.__name__}'"
                )
        self._write_schema(module)
        return module


# Keep sorted roughly in pipeline order; `probe ls` shows them in this order.
RECIPES: tuple[Recipe, ...] = (
    Recipe("rollout", configs=("rollout_cpu",), summary="roll out sampled scenes with a controller and report"),
    Recipe("train_locomotion", configs=("train_locomotion_cpu", "train_locomotion_large"),
           summary="PPO for the locomotion policy pi_loc (resumable)"),
    Recipe("eval_locomotion", configs=("eval_locomotion_cpu",),
           summary="tracking, fall and push-fall rates of pi_loc or the scripted trot"),
    Recipe("train_navigation", configs=("train_navigation_cpu_1", "train_navigation_cpu_2", "train_navigation_cpu_3",
                                         "train_navigation_cpu_oracle", "train_navigation_large_1"),
           summary="PPO for a navigation policy pi_nav over the frozen pi_loc (resumable)"),
    Recipe("collect", configs=("collect_cpu", "collect_large"),
           summary="collect, store and curate the ORM trajectory dataset (resumable; processes or Ray)"),
    Recipe("train_orm", configs=("train_orm_cpu", "train_orm_paper"),
           summary="train the ORM on the curated trajectory dataset (resumable)"),
    Recipe("eval_benchmark", configs=("eval_benchmark_cpu", "eval_benchmark_scripted"),
           summary="Table I and detection: the deployed ORM and a non-learned baseline on fresh scenes"),
    Recipe("ablation", configs=("ablation_cpu",),
           summary="ORM input-set ablation (sets A-E, N_max = 2): train, evaluate, bar plot"),
    Recipe("eval_navigation", configs=("eval_navigation_cpu",),
           summary="success, interaction and left/right habits of the pi_nav policies"),
    Recipe("pipeline", configs=("pipeline_cpu", "pipeline_tiny"),
           summary="rebuild every shipped checkpoint from nothing, stage by stage (skips what matches; resumable)"),
)


def all_recipes() -> dict[str, Recipe]:
    """Name -> entry, after checking the registry is consistent (programmer errors raise)."""
    by_name: dict[str, Recipe] = {}
    owner: dict[str, str] = {}
    for r in RECIPES:
        if not r.name.isidentifier() or keyword.iskeyword(r.name):
            raise ValueError(f"recipe name {r.name!r} must be a valid Python identifier")
        if r.name in by_name:
            raise ValueError(f"recipe '{r.name}' is registered twice")
        for c in r.configs:
            if c in owner:
                raise ValueError(f"config '{c}' is listed by recipes '{owner[c]}' and '{r.name}'")
            owner[c] = r.name
        by_name[r.name] = r
    return by_name


def get_recipe(name: str) -> Recipe:
    """The entry for ``name``; a :class:`ConfigError` with a suggestion if there is none."""
    known = all_recipes()
    if name in known:
        return known[name]
    close = difflib.get_close_matches(name, list(known), n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    raise ConfigError(f"unknown recipe '{name}'{hint}; `probe ls` lists the recipes")


def find_config(name: str) -> tuple[Recipe, Path] | None:
    """The recipe owning shipped config ``name`` and its path, or None if none lists it."""
    for r in all_recipes().values():
        if name in r.configs:
            return r, r.config_path(name)
    return None


def all_configs() -> list[tuple[Recipe, str]]:
    """Every (recipe, config name) pair in the registry, in registry order."""
    return [(r, c) for r in all_recipes().values() for c in r.configs]
