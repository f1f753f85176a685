"""probe.registry: the config schema cache follows every file a recipe's Config comes from."""
import json
import sys
import textwrap

from probe.registry import Recipe


def test_schema_cache_is_invalidated_by_an_edit_of_an_inherited_configs_module(tmp_path, monkeypatch):
    pkg = tmp_path / "cachepkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "base.py").write_text(textwrap.dedent("""
        from dataclasses import dataclass

        @dataclass
        class BaseConfig:
            n: int = 1
    """))
    (pkg / "recipe.py").write_text(textwrap.dedent("""
        from dataclasses import dataclass
        from cachepkg.base import BaseConfig

        @dataclass
        class Config(BaseConfig):
            output_dir: str = "out"
            seed: int = 0
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PROBE_CACHE_DIR", str(tmp_path / "cache"))
    recipe = Recipe("cached", module="cachepkg.recipe")
    import cachepkg.recipe

    recipe._write_schema(cachepkg.recipe)
    (cache,) = (tmp_path / "cache").glob("config-schema-cached-*.json")
    assert str(pkg / "base.py") in json.loads(cache.read_text())["sources"]
    for name in ("cachepkg.recipe", "cachepkg.base", "cachepkg"):
        monkeypatch.delitem(sys.modules, name)
    assert {f.name for f in __import__("dataclasses").fields(recipe.config_schema_class())} == {"n", "output_dir", "seed"}
    # A field added to the base class: the cached schema no longer describes Config.
    (pkg / "base.py").write_text((pkg / "base.py").read_text() + "    workers: int = 1\n")
    assert recipe.config_schema_class() is None
