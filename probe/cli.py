"""The ``probe`` command line.

Each subcommand is a pair of functions: ``add_<name>(subparsers)`` declares its arguments
and ``cmd_<name>(args) -> int`` runs it. To add one, write both and append ``add_<name>`` to
``SUBCOMMANDS``. A subcommand that takes ``key.sub=value`` overrides sets
``accepts_overrides=True`` and finds them in ``args.overrides``.

User mistakes (unknown recipe or config, bad config, missing file) end in one line
``probe: error: ...`` on stderr and exit status 2; recipes raise :class:`ConfigError` for
their own user-facing checks and get the same treatment. Anything else is a bug and keeps
its traceback.

Importing this module must stay cheap: recipe modules (torch, MuJoCo) load only when a
command needs one, by name through :mod:`probe.registry`. ``probe run`` and ``probe validate``
check the config against the recipe's cached schema first (no torch, well under a second), then
against the real ``Config`` once the recipe is imported.

``probe run`` writes ``output_dir/config.yaml`` (atomically) just before the recipe starts, and
takes it back if the recipe refuses to start (a :class:`UserError` before it wrote anything); a
``device`` the machine lacks (:class:`~probe.devices.DeviceError`) is reported with where the key
was set, the config file or the command line. A
folder whose ``config.yaml`` holds another config is refused unless ``resume=true`` or
``overwrite=true`` is given (recipes without such keys take them as the CLI's own).
"""
from __future__ import annotations

import argparse
import dataclasses
import difflib
import os
import re
import shlex
import sys
import warnings
from pathlib import Path
from typing import Callable, Sequence

from probe import registry
from probe.config import (
    ConfigError,
    ConfigFileNotFoundError,
    launch_recipe,
    load_config,
    load_yaml,
    parse_override,
    parse_yaml,
    save_config,
    to_yaml,
)
from probe.devices import DeviceError
from probe.errors import UserError

__all__ = ["main", "build_parser", "SUBCOMMANDS"]

PROG = "probe"
EXIT_USAGE = 2  # argparse's own status for usage errors; ours match it


def _error(msg: str) -> None:
    # Keep it one line even if a recipe put newlines in its message.
    print(f"{PROG}: error: {' '.join(str(msg).splitlines())}", file=sys.stderr)


def _is_path_like(spec: str) -> bool:
    return "/" in spec or "\\" in spec or spec.endswith((".yaml", ".yml"))


def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _unknown_config(spec: str, choices: Sequence[str], scope: str) -> ConfigError:
    close = difflib.get_close_matches(spec, list(choices), n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return ConfigError(
        f"unknown config '{spec}'{scope}{hint}; `probe ls` lists shipped configs, "
        "or pass a path to a .yaml file"
    )


def _config_for_recipe(recipe: registry.Recipe, spec: str) -> Path:
    """Resolves ``--config`` for ``probe run``: a shipped name of ``recipe`` or a file path."""
    if not _is_path_like(spec):
        if spec in recipe.configs:
            return recipe.config_path(spec)
        other = registry.find_config(spec)
        if other is not None:
            raise ConfigError(
                f"config '{spec}' belongs to recipe '{other[0].name}', not '{recipe.name}'"
            )
        if not Path(spec).is_file():
            raise _unknown_config(spec, recipe.configs, f" for recipe '{recipe.name}'")
    return Path(spec)


def _config_any(spec: str, recipe_name: str | None) -> tuple[registry.Recipe, Path]:
    """Resolves a config name or path to (recipe, path) for ``probe validate``.

    A shipped name knows its recipe from the registry; a file names it on line 1
    (``# probe run RECIPE ...``); an explicit ``--recipe`` wins over both.
    """
    found = None if _is_path_like(spec) else registry.find_config(spec)
    if found is not None:
        recipe, path = found
        if recipe_name is None:
            stated = launch_recipe(path)
            if stated is not None and stated != recipe.name:
                raise ConfigError(
                    f"{_shown(path)}: line 1 launches recipe '{stated}' but the registry "
                    f"lists this config under '{recipe.name}'"
                )
            return recipe, path
        return registry.get_recipe(recipe_name), path
    path = Path(spec)
    if not path.is_file():
        if _is_path_like(spec):
            raise ConfigFileNotFoundError(f"config file not found: {spec}")
        raise _unknown_config(spec, [c for _, c in registry.all_configs()], "")
    name = recipe_name or launch_recipe(path)
    if name is None:
        raise ConfigError(
            f"{_shown(path)}: cannot tell which recipe this config is for; start it with "
            "'# probe run RECIPE --config ...' or pass --recipe RECIPE"
        )
    return registry.get_recipe(name), path


# ----------------------------------------------------------------------------- ls


def add_ls(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ls", help="list recipes and their shipped configs")
    p.set_defaults(handler=cmd_ls)


def cmd_ls(args: argparse.Namespace) -> int:
    rows = [("RECIPE", "CONFIG", "DESCRIPTION")]
    for r in registry.all_recipes().values():
        configs = r.configs or ("-",)
        for i, c in enumerate(configs):
            # Name and description once per recipe, like a grouped table.
            rows.append((r.name if i == 0 else "", c, r.summary if i == 0 else ""))
    if len(rows) == 1:
        print("no recipes registered (see probe/registry.py)")
        return 0
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    for a, b, c in rows:
        print(f"{a:<{w0}}  {b:<{w1}}  {c}".rstrip())
    return 0


# ----------------------------------------------------------------------------- run


def add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run a recipe",
        usage=f"{PROG} run RECIPE [--config NAME_OR_PATH] [key.sub=value ...]",
        description="Load the config (or the recipe's defaults), apply key.sub=value overrides, "
        "create output_dir, save the resolved config there as config.yaml, then run the recipe.",
    )
    p.add_argument("recipe", metavar="RECIPE", help="recipe name (see `probe ls`)")
    p.add_argument(
        "--config", metavar="NAME_OR_PATH", help="shipped config name or a path to a YAML file"
    )
    p.set_defaults(handler=cmd_run, accepts_overrides=True)


_RUN_FLAGS = ("resume", "overwrite")


def _run_flags(cls: type, overrides: Sequence[str]) -> tuple[list[str], dict[str, bool]]:
    """Splits ``resume=``/``overwrite=`` off the overrides where ``cls`` has no such key (the CLI's
    own flags then); returns the remaining overrides and the flags' values."""
    names = {f.name for f in dataclasses.fields(cls)}
    kept, flags = [], {}
    for text in overrides:
        key = text.split("=", 1)[0]
        if key in _RUN_FLAGS and key not in names:
            _, value, _ = parse_override(text)
            if not isinstance(value, bool):
                raise ConfigError(f"command line: key '{key}': expected bool, got {value!r}")
            flags[key] = value
        else:
            kept.append(text)
    return kept, flags


def _load(cls: type, recipe: registry.Recipe, path: Path | None, overrides: Sequence[str]):
    """(config, CLI-level flags) for ``cls``: resume/overwrite come from the config where it has them."""
    kept, flags = _run_flags(cls, overrides)
    cfg = load_config(cls, path, kept, defaults_name=f"recipe '{recipe.name}' defaults")
    if cfg.seed < 0:  # every recipe has a seed (the registry's contract); numpy takes none below 0
        where = "command line" if any(t.startswith("seed=") for t in kept) else (_shown(path) if path else "defaults")
        raise ConfigError(f"{where}: key 'seed' must be >= 0, got {cfg.seed}")
    for key in _RUN_FLAGS:
        if hasattr(cfg, key):
            flags[key] = bool(getattr(cfg, key))
    return cfg, flags


def _precheck(recipe: registry.Recipe, path: Path | None, overrides: Sequence[str]):
    """Checks the config against the cached schema before the recipe (and torch) is imported;
    returns (config, flags) of the stand-in class, or None when there is no fresh cache."""
    cls = recipe.config_schema_class()
    return None if cls is None else _load(cls, recipe, path, overrides)


def _comparable(cfg) -> dict:
    """The config as its config.yaml reads back, less the keys that only say how to start."""
    data = parse_yaml(to_yaml(cfg))
    for key in _RUN_FLAGS:
        data.pop(key, None)
    return data


def _differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for key in list(old) + [k for k in new if k not in old]:
        a, b = old.get(key, "<unset>"), new.get(key, "<unset>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return out


def _check_output_dir(cfg, flags: dict[str, bool]) -> None:
    """Refuses to run into a folder whose config.yaml holds another config (unless told to)."""
    saved = Path(cfg.output_dir) / "config.yaml"
    if flags.get("resume") or flags.get("overwrite") or not saved.is_file():
        return
    try:
        old = load_yaml(saved)
    except ConfigError:
        old = {}
    for key in _RUN_FLAGS:
        old.pop(key, None)
    diff = _differences(old, _comparable(cfg))
    if diff:
        more = f" and {len(diff) - 2} more" if len(diff) > 2 else ""
        raise ConfigError(
            f"{_shown(Path(cfg.output_dir))} holds the results of another config ({'; '.join(diff[:2])}{more}, "
            f"see {_shown(saved)}); pass resume=true to continue it, overwrite=true to write into it anyway, "
            "or choose another output_dir"
        )


def _key_source(key: str, recipe: registry.Recipe, path: Path | None, overrides: Sequence[str]) -> str:
    """Where config key ``key`` (``a.b``) got its value: the command line if an override set it or a
    section above it, else the config file (or the recipe's defaults)."""
    parts = key.split(".")
    for text in overrides:
        set_at = text.split("=", 1)[0].split(".")
        if set_at == parts[:len(set_at)]:
            return "command line"
    return _shown(path) if path is not None else f"recipe '{recipe.name}' defaults"


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for p in folder.rglob("*") if folder.is_dir() else ():
        if p.is_file() and p.name != "config.yaml":
            st = p.stat()
            out[str(p)] = (st.st_mtime_ns, st.st_size)
    return out


def cmd_run(args: argparse.Namespace) -> int:
    recipe = registry.get_recipe(args.recipe)
    path = _config_for_recipe(recipe, args.config) if args.config else None
    pre = _precheck(recipe, path, args.overrides)
    if pre is not None:
        _check_output_dir(*pre)
    module = recipe.load()
    cfg, flags = _load(module.Config, recipe, path, args.overrides)
    _check_output_dir(cfg, flags)
    from probe.checkpoint import disk_errors, remove_stale_temps

    out = Path(cfg.output_dir)
    created = not out.exists()
    with disk_errors("output_dir", out):
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            if e.errno in (None, 0):
                raise ConfigError(f"cannot create output_dir '{out}': {e.strerror or e}") from None
            raise
    remove_stale_temps(out)  # an interrupted run's half-written files
    saved = out / "config.yaml"
    previous = saved.read_bytes() if saved.is_file() else None
    invoked = [PROG, "run", recipe.name]
    if args.config:
        invoked += ["--config", args.config]
    invoked += list(args.overrides)
    header = (
        f"probe run {recipe.name} --config {shlex.quote(str(saved))}\n"
        f"resolved config, written by: {shlex.join(invoked)}"
    )
    before = _snapshot(out)
    save_config(cfg, saved, header=header)
    print(f"{PROG}: running recipe '{recipe.name}'; resolved config: {saved}", file=sys.stderr)
    try:
        module.main(cfg)
    except UserError as e:
        # Refused before it wrote anything: leave the folder as it was.
        if _snapshot(out) == before:
            _restore(saved, previous, out if created else None)
        if isinstance(e, DeviceError):  # a device this machine lacks: name where the key was set
            raise ConfigError(f"{_key_source(e.key, recipe, path, args.overrides)}: {e}") from None
        raise
    return 0


def _restore(saved: Path, previous: bytes | None, created: Path | None) -> None:
    from probe.checkpoint import atomic_write

    try:
        if previous is not None:
            atomic_write(saved, previous, what="the previous config")
        else:
            saved.unlink(missing_ok=True)
            if created is not None:
                for d in sorted((p for p in created.rglob("*") if p.is_dir()), reverse=True):
                    if not any(d.iterdir()):
                        d.rmdir()
                if not any(created.iterdir()):
                    created.rmdir()
    except OSError:
        pass  # the original error is the one to report


# ----------------------------------------------------------------------------- validate


def add_validate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate",
        help="check a config against its recipe",
        usage=f"{PROG} validate CONFIG [--recipe RECIPE] [key.sub=value ...]",
        description="Check a shipped config (by name) or a YAML file against its recipe's Config. "
        "A file's recipe is read from its first line, '# probe run RECIPE ...', "
        "unless --recipe is given.",
    )
    p.add_argument("config", metavar="CONFIG", help="shipped config name or path to a YAML file")
    p.add_argument("--recipe", metavar="RECIPE", help="validate against this recipe")
    p.set_defaults(handler=cmd_validate, accepts_overrides=True)


def cmd_validate(args: argparse.Namespace) -> int:
    recipe, path = _config_any(args.config, args.recipe)
    _precheck(recipe, path, args.overrides)  # fails fast on ranges, choices, keys and types
    module = recipe.load()
    _load(module.Config, recipe, path, args.overrides)
    print(f"{_shown(path)}: valid config for recipe '{recipe.name}'")
    return 0


# ----------------------------------------------------------------------------- cp

_CONFIG_ARG_RX = re.compile(r"(--config\s+)\S+")


def add_cp(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "cp",
        help="copy a shipped config to edit it",
        description="Copy a shipped config to DEST (a file, or a directory to copy into). "
        "The launch command on line 1 is updated to point at the copy.",
    )
    p.add_argument("config", metavar="CONFIG", help="shipped config name (see `probe ls`)")
    p.add_argument("dest", metavar="DEST", help="destination file or directory")
    p.add_argument("-f", "--force", action="store_true", help="overwrite DEST if it exists")
    p.set_defaults(handler=cmd_cp)


def cmd_cp(args: argparse.Namespace) -> int:
    found = registry.find_config(args.config)
    if found is None:
        raise _unknown_config(args.config, [c for _, c in registry.all_configs()], "")
    _, src = found
    if not src.is_file():
        raise ConfigFileNotFoundError(f"shipped config '{args.config}' is missing: {_shown(src)}")
    dest = Path(args.dest)
    if dest.is_dir():
        dest = dest / src.name
    if dest.exists() and not args.force:
        raise ConfigError(f"'{dest}' already exists (use --force to overwrite)")
    if not dest.parent.is_dir():
        raise ConfigFileNotFoundError(f"directory '{dest.parent}' does not exist")
    first, sep, rest = src.read_text(encoding="utf-8").partition("\n")
    if launch_recipe(src) is not None:
        # The copy is launched with --config pointing at itself, so say that on line 1.
        first = _CONFIG_ARG_RX.sub(lambda m: m.group(1) + shlex.quote(str(dest)), first, count=1)
    try:
        dest.write_text(first + sep + rest, encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot write '{dest}': {e.strerror or e}") from None
    print(f"copied {args.config} -> {dest}")
    return 0


# ----------------------------------------------------------------------------- reconstruct, view, demo
# Their modules load torch and MuJoCo, so they are imported inside the handlers. Their own
# user-facing errors (LogError, ReconstructError, DemoError, ViewerError) become ConfigError,
# the CLI's one-line "probe: error: ..." exit.

_CHECKPOINT_DIR_HELP = ("folder holding locomotion/pi_loc.pt, navigation/nav1.pt, orm/orm.pt "
                        "(default: $PROBE_CHECKPOINT_DIR, else probe/checkpoints)")


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got '{text}'") from None


def _positive_float(text: str) -> float:
    v = _float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return v


def _nonnegative_float(text: str) -> float:
    v = _float(text)
    if not 0 <= v < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got '{text}'") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got '{text}'") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be non-negative, got {text}")
    return v


_DIFFICULTIES = ("easy", "medium", "hard")
# The demo's default scene (probe.demo.DEFAULT_SEED; kept here so that the CLI stays light): a Hard
# scene where π_nav pushes the movable box, meets a static one and reaches the goal.
DEMO_SEED = 12
_DEPLOY_HELP = ("override a deploy setting of the ORM checkpoint (repeatable): mirror_average=true|false, "
                "smooth_half_life_s=S, precision=fp32|bf16|int8|auto, contact_threshold=P; default: the "
                "checkpoint's own, the estimator Table I reports")
_DEPLOY_TYPES = {"mirror_average": "bool", "smooth_half_life_s": "float", "precision": "str",
                 "contact_threshold": "float"}


def _deploy_override(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of a deploy setting (probe.orm.reconstructor.DeploySettings), typed."""
    key, sep, value = text.partition("=")
    if not sep or key not in _DEPLOY_TYPES:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE with KEY one of {', '.join(_DEPLOY_TYPES)}, got '{text}'")
    kind = _DEPLOY_TYPES[key]
    if kind == "bool":
        if value.lower() not in ("true", "false"):
            raise argparse.ArgumentTypeError(f"{key}: expected true or false, got '{value}'")
        return key, value.lower() == "true"
    if kind == "float":
        return key, _float(value)
    return key, value


def add_reconstruct(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reconstruct",
        help="run the ORM on a recorded Go1 log (CSV, NPZ or Parquet)",
        description="Read a proprioceptive log (columns t, q_/dq_/tau_<joint> for the 12 joints, x, y, yaw; "
        "see probe/logs.py), check it, resample it to 25 Hz, run the ORM over it and write "
        "estimates.csv, estimates.json and reconstruction.png.",
    )
    p.add_argument("log", metavar="LOG", help="the log file (.csv, .npz, .parquet)")
    p.add_argument("--checkpoint", metavar="PATH",
                   help="ORM checkpoint (default: orm/orm.pt under $PROBE_CHECKPOINT_DIR or probe/checkpoints)")
    p.add_argument("--output-dir", metavar="DIR", help="where to write (default: LOG's folder/<name>-reconstruction)")
    p.add_argument("--rate", metavar="HZ", type=_positive_float,
                   help="the rate the log was recorded at; checked against its time stamps")
    p.add_argument("--deploy", metavar="KEY=VALUE", action="append", type=_deploy_override, default=[],
                   help=_DEPLOY_HELP)
    p.add_argument("--max-gap", metavar="S", type=_nonnegative_float, default=None,
                   help="longest stretch (s) between valid samples that is interpolated over: missing rows, NaN "
                   "values (default 0.1); longer gaps are refused")
    p.set_defaults(handler=cmd_reconstruct)


def cmd_reconstruct(args: argparse.Namespace) -> int:
    from probe.logs import LogError
    from probe.reconstruct import ReconstructError, reconstruct_log, shown_path

    try:
        res = reconstruct_log(args.log, checkpoint=args.checkpoint, output_dir=args.output_dir, rate=args.rate,
                              deploy=dict(args.deploy), max_gap=args.max_gap)
    except (LogError, ReconstructError) as e:
        raise ConfigError(str(e)) from None
    log = res.log
    print(f"{args.log}: {len(log)} steps at 25 Hz ({log.duration:.1f} s)")
    for line in res.notes + res.summary():
        print(f"  {line}")
    print("wrote " + ", ".join(shown_path(f) for f in res.files))
    return 0


def add_view(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view",
        help="watch a scene with a controller (MuJoCo viewer, or frames offscreen)",
        description="Open MuJoCo's interactive viewer on a sampled scene with pi_nav over pi_loc running "
        "(the scripted trot when their checkpoints are missing). Without a display, render --frames "
        "images offscreen into --output-dir instead.",
    )
    p.add_argument("--difficulty", choices=_DIFFICULTIES, default="hard")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--frames", type=_positive_int, default=60, help="offscreen: images to render (default 60)")
    p.add_argument("--every", type=_positive_int, default=2, help="offscreen: 25 Hz steps between images")
    p.add_argument("--output-dir", metavar="DIR", default="probe-view", help="offscreen: image folder")
    p.add_argument("--offscreen", action="store_true", help="render frames even when a display exists")
    p.add_argument("--checkpoint-dir", metavar="DIR", help=_CHECKPOINT_DIR_HELP)
    p.set_defaults(handler=cmd_view)


def cmd_view(args: argparse.Namespace) -> int:
    from probe.viewer import ViewerError, run_view

    try:
        run_view(difficulty=args.difficulty, seed=args.seed, frames=args.frames, every=args.every,
                 output_dir=args.output_dir, checkpoint_dir=args.checkpoint_dir, offscreen=args.offscreen)
    except ViewerError as e:
        raise ConfigError(str(e)) from None
    return 0


def add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="one corridor: pi_nav over pi_loc with the ORM online, scored",
        description="Sample a scene, let the trained pi_nav drive pi_loc through it with the streaming ORM "
        "estimating the boxes online, print per-obstacle IoU and errors, and write the reconstruction "
        "figure, an animation and the estimates to --output-dir.",
    )
    p.add_argument("--seed", type=_seed, default=DEMO_SEED)
    p.add_argument("--difficulty", choices=_DIFFICULTIES, default="hard")
    p.add_argument("--output-dir", metavar="DIR", default="probe-demo")
    p.add_argument("--max-seconds", metavar="S", type=_positive_float, default=None,
                   help="advanced: end the episode after S s instead of T_max = 60 s")
    p.add_argument("--checkpoint-dir", metavar="DIR", help="advanced: " + _CHECKPOINT_DIR_HELP)
    p.add_argument("--no-animation", action="store_true", help="skip animation.gif")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--deploy", metavar="KEY=VALUE", action="append", type=_deploy_override, default=[],
                   help=_DEPLOY_HELP)
    p.set_defaults(handler=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    from probe.demo import DemoError, run_demo
    from probe.reconstruct import ReconstructError

    try:
        run_demo(seed=args.seed, difficulty=args.difficulty, output_dir=args.output_dir,
                 checkpoint_dir=args.checkpoint_dir, max_seconds=args.max_seconds,
                 progress=not args.no_progress, animation=not args.no_animation, deploy=dict(args.deploy))
    except (DemoError, ReconstructError) as e:
        raise ConfigError(str(e)) from None
    return 0


# ----------------------------------------------------------------------------- entry point

SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    add_ls,
    add_run,
    add_validate,
    add_cp,
    add_reconstruct,
    add_view,
    add_demo,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="PROBE: run recipes and manage their configs.",
        epilog="`probe COMMAND -h` shows a command's options.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in SUBCOMMANDS:
        add(sub)
    # Remember each subparser so a stray argument is reported with that command's usage.
    for name, p in sub.choices.items():
        p.set_defaults(_parser=p)
    return parser


def _hide_torchrl_internal_deprecations() -> None:
    """torchrl 0.15 warns at import about its own internal weight-updater classes: nothing a user can
    act on. torchrl installs its own warning filters on import, so the message is dropped at display."""
    show = warnings.showwarning

    def showwarning(message, category, *args, **kwargs):
        if issubclass(category, DeprecationWarning) and "WeightUpdater" in str(message):
            return
        show(message, category, *args, **kwargs)

    warnings.showwarning = showwarning


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the CLI on ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    _hide_torchrl_internal_deprecations()
    parser = build_parser()
    # parse_known_args, not a nargs="*" positional: it lets overrides sit before or after
    # --config, which argparse's positional matching cannot.
    args, extras = parser.parse_known_args(argv)
    overrides = [a for a in extras if "=" in a and not a.startswith("-")]
    stray = [a for a in extras if a not in overrides]
    if overrides and not getattr(args, "accepts_overrides", False):
        stray = extras
    if stray:
        args._parser.error(f"unrecognized arguments: {' '.join(stray)}")  # exits 2
    args.overrides = overrides
    try:
        return int(args.handler(args) or 0)
    except UserError as e:  # configs, checkpoints, datasets, logs, scenes: one line, no traceback
        _error(str(e))
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
