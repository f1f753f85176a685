"""Strict config loading, overrides and saving (probe.config)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Optional

import pytest

from probe import config as pc
from probe.config import (
    ConfigError,
    ConfigFileNotFoundError,
    from_dict,
    launch_recipe,
    load_config,
    load_yaml,
    parse_override,
    save_config,
    to_dict,
    to_yaml,
)


@dataclass
class Env:
    batch_size: int = 4
    dt: float = 0.02
    mode: Literal["fast", "slow"] = "fast"
    sizes: tuple[int, ...] = (1, 2)
    pair: tuple[float, float] = (0.0, 1.0)


@dataclass
class Optim:
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)


@dataclass
class Cfg:
    output_dir: str = "out"
    seed: int = 0
    name: str = "run"
    verbose: bool = False
    # A factory default differing from Env's own: a partial `env:` section must keep it.
    env: Env = field(default_factory=lambda: Env(batch_size=8))
    optim: Optional[Optim] = None
    tags: list[str] = field(default_factory=list)
    weights: dict[str, float] = field(default_factory=dict)
    ckpt: Optional[str] = None
    path: Path = Path("data")
    extra: Any = None


@dataclass
class Checked:
    low: float = 0.0
    high: float = 1.0

    def __post_init__(self):
        if self.low > self.high:
            raise ValueError(f"low {self.low} > high {self.high}")


@dataclass
class WithChecked:
    band: Checked = field(default_factory=Checked)


@dataclass
class Required:
    output_dir: str
    seed: int = 0


@pytest.fixture
def write(tmp_path, monkeypatch):
    """Writes a YAML file in a temp cwd (so errors show the short relative name)."""
    monkeypatch.chdir(tmp_path)

    def _write(text: str, name: str = "x.yaml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return _write


def error_of(fn, *args, **kwargs) -> str:
    with pytest.raises(ConfigError) as info:
        fn(*args, **kwargs)
    return str(info.value)


# ----------------------------------------------------------------------------- loading


def test_loads_nested_yaml(write):
    p = write(
        "output_dir: runs/a\nseed: 3\nname: hello\nverbose: true\n"
        "env:\n  dt: 1\n  mode: slow\n  sizes: [3, 4, 5]\n"
        "optim:\n  lr: 1e-4\n  betas: [0.5, 0.9]\n"
        "tags: [a, b]\nweights: {x: 2}\npath: /tmp/p\nextra: {anything: [1]}\n"
    )
    cfg = load_config(Cfg, p)
    assert cfg == Cfg(
        output_dir="runs/a",
        seed=3,
        name="hello",
        verbose=True,
        env=Env(batch_size=8, dt=1.0, mode="slow", sizes=(3, 4, 5)),
        optim=Optim(lr=1e-4, betas=(0.5, 0.9)),
        tags=["a", "b"],
        weights={"x": 2.0},
        path=Path("/tmp/p"),
        extra={"anything": [1]},
    )
    assert type(cfg.env.dt) is float and type(cfg.weights["x"]) is float  # int accepted as float
    assert isinstance(cfg.env.sizes, tuple) and isinstance(cfg.path, Path)


def test_partial_section_keeps_parent_default(write):
    cfg = load_config(Cfg, write("env:\n  dt: 0.5\n"))
    assert cfg.env == Env(batch_size=8, dt=0.5)


def test_empty_file_and_no_file_give_defaults(write):
    assert load_config(Cfg, write("# only a comment\n")) == Cfg()
    assert load_config(Cfg) == Cfg()


def test_yaml12_scalars(write):
    # PyYAML's YAML 1.1 rules would make these a bool, a string, an int 5400 and a date.
    cfg = load_config(Cfg, write("name: off\noptim: {lr: 1e-3}\ntags: ['1:30', 2024-01-01, '007', yes]\n"))
    assert cfg.name == "off" and cfg.optim.lr == 0.001
    assert cfg.tags == ["1:30", "2024-01-01", "007", "yes"]


def test_unknown_key_names_path_file_and_suggestion(write):
    p = write("seed: 1\nenv:\n  batchsize: 3\n")
    assert error_of(load_config, Cfg, p) == (
        "x.yaml: unknown key 'env.batchsize' (did you mean 'env.batch_size'?)"
    )


def test_unknown_key_without_close_match(write):
    assert error_of(load_config, Cfg, write("zzzz: 1\n")) == "x.yaml: unknown key 'zzzz'"


def test_unknown_key_inside_optional_section(write):
    assert error_of(load_config, Cfg, write("optim: {lrr: 1}\n")) == (
        "x.yaml: unknown key 'optim.lrr' (did you mean 'optim.lr'?)"
    )


@pytest.mark.parametrize(
    "text, message",
    [
        ("seed: abc", "key 'seed': expected int, got str 'abc'"),
        ("seed: true", "key 'seed': expected int, got bool True"),  # bool is not int
        ("seed: 2.0", "key 'seed': expected int, got float 2.0 (write 2)"),
        ("verbose: 1", "key 'verbose': expected bool, got int 1"),
        ("name: null", "key 'name': expected str, got null"),
        ("name: true", "key 'name': expected str, got bool True (quote it to make it a string)"),
        ("env: {dt: fast}", "key 'env.dt': expected float, got str 'fast'"),
        ("env: {mode: medium}", "key 'env.mode': expected one of 'fast', 'slow', got str 'medium'"),
        ("env: {sizes: [1, x]}", "key 'env.sizes.1': expected int, got str 'x'"),
        ("env: {sizes: 3}", "key 'env.sizes': expected tuple[int, ...], got int 3"),
        ("env: {pair: [1, 2, 3]}", "key 'env.pair': expected tuple[float, float] (2 items), got 3 items"),
        ("env: 3", "key 'env': expected mapping (Env), got int 3"),
        ("optim: 3", "key 'optim': expected mapping (Optim) or null, got int 3"),
        ("tags: a", "key 'tags': expected list[str], got str 'a'"),
        ("weights: {x: a}", "key 'weights.x': expected float, got str 'a'"),
        ("ckpt: 3", "key 'ckpt': expected str or null, got int 3"),
    ],
)
def test_wrong_type(write, text, message):
    assert error_of(load_config, Cfg, write(text + "\n")) == f"x.yaml: {message}"


def test_optional_section_null_and_given(write):
    assert load_config(Cfg, write("optim: null\n")).optim is None
    assert load_config(Cfg, write("optim: {lr: 0.1}\n")).optim == Optim(lr=0.1)


def test_missing_required_key(write):
    assert error_of(load_config, Required, write("seed: 1\n")).startswith(
        "x.yaml: missing required key 'output_dir'"
    )
    assert load_config(Required, write("seed: 1\n"), ["output_dir=o"]) == Required("o", 1)


def test_a_section_that_rejects_its_values_names_file_and_key(write):
    msg = error_of(load_config, WithChecked, write("band:\n  low: 2.0\n"))
    assert msg == "x.yaml: section 'band': low 2.0 > high 1.0"


def test_missing_file(write):
    with pytest.raises(ConfigFileNotFoundError) as info:
        load_config(Cfg, "nope.yaml")
    assert str(info.value) == "config file not found: nope.yaml"
    assert isinstance(info.value, FileNotFoundError)  # callers may catch either type


@pytest.mark.parametrize(
    "text, message",
    [
        ("seed: 1\nenv: [1, 2\nname: x\n", "x.yaml:3:5: invalid YAML: expected ',' or ']', but got ':'"),
        ("seed: 1\nenv:\n  batch_size: 2\n   dt: 3\n", "x.yaml:4:6: invalid YAML: mapping values are not allowed here"),
        ("seed: 1\nseed: 2\n", "x.yaml:2:1: invalid YAML: duplicate key 'seed'"),
    ],
)
def test_yaml_errors_name_the_line(write, text, message):
    assert error_of(load_config, Cfg, write(text)).startswith(message)


def test_top_level_must_be_mapping(write):
    assert error_of(load_yaml, write("- 1\n- 2\n")) == (
        "x.yaml: top level must be a mapping of keys, got list [1, 2]"
    )


def test_from_dict_and_programmer_errors():
    assert from_dict(Cfg, {"seed": 4}).seed == 4
    assert error_of(from_dict, Cfg, {"sed": 4}, source="here") == (
        "here: unknown key 'sed' (did you mean 'seed'?)"
    )
    with pytest.raises(TypeError):
        from_dict(dict, {})

    @dataclass
    class Odd:
        z: complex = 1j

    with pytest.raises(TypeError, match="unsupported annotation"):
        from_dict(Odd, {"z": 1})


# ----------------------------------------------------------------------------- overrides


@pytest.mark.parametrize(
    "text, key, value",
    [
        ("a.b=3", ("a", "b"), 3),
        ("x=[1,2]", ("x",), [1, 2]),
        ("flag=true", ("flag",), True),
        ("flag=off", ("flag",), "off"),  # not a bool: YAML 1.2 scalars
        ("lr=1e-3", ("lr",), 0.001),
        ("name=hello world", ("name",), "hello world"),
        ("name='3'", ("name",), "3"),
        ("name=a=b", ("name",), "a=b"),
        ("name=", ("name",), ""),
        ("x=null", ("x",), None),
        ("m={a: 1}", ("m",), {"a": 1}),
        ("x=[1,2", ("x",), "[1,2"),  # unparsable YAML stays text
    ],
)
def test_parse_override(text, key, value):
    k, v, _ = parse_override(text)
    assert (k, v) == (key, value) and type(v) is type(value)


@pytest.mark.parametrize("text", ["novalue", "=3", ".a=1", "a..b=1", "a.=1", "-x=1"])
def test_parse_override_rejects_malformed(text):
    assert error_of(parse_override, text) == (
        f"command line: override '{text}' must look like key.sub=value"
    )


def test_overrides_apply_over_file(write):
    p = write("seed: 1\nenv:\n  dt: 0.5\n")
    cfg = load_config(
        Cfg,
        p,
        ["env.batch_size=3", "env.sizes=[4,5]", "verbose=true", "name=hello", "tags=[a, b]",
         "optim.lr=0.1", "weights.w=2", "seed=7"],
    )
    assert cfg.env == Env(batch_size=3, dt=0.5, sizes=(4, 5))
    assert (cfg.verbose, cfg.name, cfg.tags, cfg.seed) == (True, "hello", ["a", "b"], 7)
    assert cfg.optim == Optim(lr=0.1)  # an override creates an Optional section
    assert cfg.weights == {"w": 2.0}


def test_override_of_section_with_mapping_merges(write):
    cfg = load_config(Cfg, write("env:\n  dt: 0.5\n"), ["env={batch_size: 5}"])
    assert cfg.env == Env(batch_size=5, dt=0.5)


def test_override_of_dict_field_with_mapping_replaces_it(write):
    # A dict field is a value, not a section: a mapping replaces the file's, a dotted key edits one entry.
    p = write("weights:\n  a: 1.0\n  b: 2.0\n")
    assert load_config(Cfg, p, ["weights={c: 3}"]).weights == {"c": 3.0}
    assert load_config(Cfg, p, ["weights.c=3"]).weights == {"a": 1.0, "b": 2.0, "c": 3.0}


def test_override_strings_need_no_quotes():
    # A str key gets the raw text when YAML would read something else.
    cfg = load_config(Cfg, None, ["name=2024", "ckpt=1.5", "output_dir=true"])
    assert (cfg.name, cfg.ckpt, cfg.output_dir) == ("2024", "1.5", "true")
    assert load_config(Cfg, None, ["ckpt=null"]).ckpt is None


@pytest.mark.parametrize(
    "override, message",
    [
        ("env.batchsize=3", "unknown key 'env.batchsize' (did you mean 'env.batch_size'?)"),
        ("env={batchsize: 3}", "unknown key 'env.batchsize' (did you mean 'env.batch_size'?)"),
        ("sed=3", "unknown key 'sed' (did you mean 'seed'?)"),
        ("env.batch_size=abc", "key 'env.batch_size': expected int, got str 'abc'"),
        ("seed=true", "key 'seed': expected int, got bool True"),
        ("env.mode=medium", "key 'env.mode': expected one of 'fast', 'slow', got str 'medium'"),
        ("env.sizes=[1, x]", "key 'env.sizes.1': expected int, got str 'x'"),
        ("seed.x=1", "key 'seed' is int, it has no sub-key 'x'"),
    ],
)
def test_override_errors_blame_command_line(write, override, message):
    assert error_of(load_config, Cfg, write("seed: 1\n"), [override]) == f"command line: {message}"


def test_file_errors_still_blame_file_with_overrides(write):
    msg = error_of(load_config, Cfg, write("seed: x\n"), ["name=a"])
    assert msg == "x.yaml: key 'seed': expected int, got str 'x'"


# ----------------------------------------------------------------------------- saving


def test_to_dict_is_plain_and_round_trips():
    cfg = Cfg(env=Env(sizes=(7,)), optim=Optim(), path=Path("/a"), tags=["1e-3", "yes", "007"])
    d = to_dict(cfg)
    assert d["env"]["sizes"] == [7] and d["optim"]["betas"] == [0.9, 0.999] and d["path"] == "/a"
    assert from_dict(Cfg, d) == cfg


def test_save_config_writes_header_and_round_trips(tmp_path):
    cfg = Cfg(name="off", tags=["1e-3", "2024-01-01", "1:30", "yes"], optim=Optim(lr=1e-5))
    out = save_config(cfg, tmp_path / "config.yaml", header="probe run dummy --config x\nsecond")
    text = out.read_text()
    assert text.startswith("# probe run dummy --config x\n# second\noutput_dir: out\n")
    assert load_config(Cfg, out) == cfg  # strings that look like numbers/bools/dates stay strings
    assert launch_recipe(out) == "dummy"
    assert sorted(os.listdir(tmp_path)) == ["config.yaml"]  # no temp file left behind
    ref = tmp_path / "ref"
    ref.write_text("")
    assert out.stat().st_mode == ref.stat().st_mode  # the usual umask mode, not mkstemp's 0600


def test_save_config_is_atomic_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "config.yaml"
    target.write_text("old\n")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(pc.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        save_config(Cfg(), target)
    assert target.read_text() == "old\n" and os.listdir(tmp_path) == ["config.yaml"]


def test_to_yaml_without_header():
    assert to_yaml(Required("o")) == "output_dir: o\nseed: 0\n"


def test_launch_recipe(write):
    assert launch_recipe(write("# probe run rollout --config rollout_cpu\nseed: 1\n")) == "rollout"
    assert launch_recipe(write("#probe  run  train_orm\n")) == "train_orm"
    assert launch_recipe(write("seed: 1\n# probe run rollout\n")) is None  # line 1 only
    with pytest.raises(ConfigFileNotFoundError):
        launch_recipe("missing.yaml")
