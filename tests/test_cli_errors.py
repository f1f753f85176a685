"""Bad input to the ``probe`` CLI, in a subprocess: one clear line, a non-zero exit, no traceback."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest


def probe(*args, cwd, env=None, timeout=300):
    e = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "probe.cli", *map(str, args)], cwd=cwd, env=e,
                          capture_output=True, text=True, timeout=timeout)


def check_error(r, *needles):
    """Exit status 2, no traceback, and the last stderr line is the ``probe ...: error:`` line."""
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    last = lines[-1]
    assert "error:" in last, r.stderr
    # argparse puts its usage line before the error; `probe run` announces where it wrote the resolved
    # config before the recipe starts; otherwise our own errors are the only line.
    lines = [l for l in lines if not l.startswith("probe: running recipe")]
    assert len(lines) == 1 or lines[0].startswith("usage:"), r.stderr
    for n in needles:
        assert n in last, (n, last)


@pytest.fixture
def good_log(tmp_path):
    """A valid 2 s, 100 Hz log (standing still)."""
    from probe.logs import ProprioLog, write_log

    t = np.arange(200) / 100.0
    q = np.tile([0.0, 0.9, -1.8], (200, 4))
    return write_log(tmp_path / "stand.csv", ProprioLog(t, q, np.zeros((200, 12)), np.zeros((200, 12)),
                                                         np.zeros((200, 3))))


def test_unknown_flag(tmp_path):
    check_error(probe("ls", "--colour", cwd=tmp_path), "unrecognized arguments: --colour")
    check_error(probe("reconstruct", "x.csv", "--chekpoint", "a.pt", cwd=tmp_path), "unrecognized arguments")
    check_error(probe("view", "--difficulty", "extreme", cwd=tmp_path), "invalid choice: 'extreme'")
    check_error(probe("demo", "--seed", "-3", cwd=tmp_path), "must be non-negative")


def test_unknown_recipe_and_config(tmp_path):
    check_error(probe("run", "trian_locomotion", cwd=tmp_path), "unknown recipe 'trian_locomotion'",
                "did you mean 'train_locomotion'")
    check_error(probe("validate", "rollout_gpu", cwd=tmp_path), "unknown config 'rollout_gpu'")


def test_config_that_does_not_validate(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("# probe run rollout --config bad.yaml\nstepz: 10\n")
    check_error(probe("validate", cfg, cwd=tmp_path), "stepz")


def test_missing_and_corrupt_orm_checkpoint(tmp_path, good_log):
    check_error(probe("reconstruct", good_log, "--checkpoint", tmp_path / "nope.pt", cwd=tmp_path),
                "ORM checkpoint not found: nope.pt")
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"\x80\x04 definitely not a torch file")
    check_error(probe("reconstruct", good_log, "--checkpoint", bad, cwd=tmp_path), "corrupt.pt",
                "not a readable ORM checkpoint")


def test_missing_demo_checkpoints(tmp_path):
    # The default checkpoint folder, moved by the environment variable (an empty folder here).
    check_error(probe("demo", "--no-progress", cwd=tmp_path, env={"PROBE_CHECKPOINT_DIR": str(tmp_path)}),
                "missing checkpoints:", "locomotion/pi_loc.pt", "orm/orm.pt")


def test_unreadable_logs(tmp_path):
    (tmp_path / "binary.csv").write_bytes(bytes(range(256)))
    check_error(probe("reconstruct", "binary.csv", cwd=tmp_path), "binary.csv: not a UTF-8 text CSV file")
    check_error(probe("reconstruct", "absent.parquet", cwd=tmp_path), "absent.parquet: no such log file")


def test_recipe_with_missing_checkpoint(tmp_path):
    check_error(probe("run", "eval_navigation", "loc_checkpoint=" + str(tmp_path / "none.pt"),
                      "output_dir=" + str(tmp_path / "out"), cwd=tmp_path), "none.pt")


def _has_cuda() -> bool:
    import torch

    return torch.cuda.is_available()


@pytest.mark.skipif(_has_cuda(), reason="this machine has CUDA: the GPU configs would run")
@pytest.mark.parametrize("recipe, config", [("train_orm", "train_orm_paper"),
                                            ("train_locomotion", "train_locomotion_large"),
                                            ("train_navigation", "train_navigation_large_1")])
def test_a_gpu_config_without_cuda_stops_before_it_runs(tmp_path, recipe, config):
    out = tmp_path / "out"
    r = probe("run", recipe, "--config", config, f"output_dir={out}", cwd=tmp_path)
    check_error(r, f"{config}.yaml: key 'device' is 'cuda', but torch finds no CUDA device here",
                "set device=cpu to run on the CPU")
    assert not out.exists()  # refused before it wrote anything: the resolved config is taken back too
    assert "valid config" in probe("validate", config, cwd=tmp_path).stdout  # valid anywhere; refused at run time


@pytest.mark.skipif(_has_cuda(), reason="this machine has CUDA: the run would start")
def test_device_cuda_on_the_command_line_is_blamed_on_it(tmp_path):
    r = probe("run", "train_orm", "--config", "train_orm_cpu", "device=cuda", f"output_dir={tmp_path / 'out'}",
              cwd=tmp_path)
    check_error(r, "command line: key 'device' is 'cuda'")
    check_error(probe("validate", "train_orm_cpu", "device=gpu", cwd=tmp_path),
                "command line: key 'device' must be one of 'cpu', 'cuda', got 'gpu'")


HEAVY = ("torch", "mujoco", "torchrl", "dm_control")
_TIMED = """
import sys, time
t0 = time.perf_counter()
from probe.cli import main
rc = main(sys.argv[1:])
print(f"{time.perf_counter() - t0:.3f}", ",".join(m for m in HEAVY if m in sys.modules) or "-")
sys.exit(rc)
"""


@pytest.fixture(scope="module")
def schema_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("schema-cache")


def _timed(tmp_path, cache, *args):
    e = {**os.environ, "PROBE_CACHE_DIR": str(cache)}
    r = subprocess.run([sys.executable, "-c", f"HEAVY = {HEAVY!r}\n" + _TIMED, *args], cwd=tmp_path, env=e,
                       capture_output=True, text=True, timeout=300)
    seconds, heavy = r.stdout.split()
    return r, float(seconds), heavy


@pytest.mark.parametrize("args, needle", [
    (("validate", "collect_cpu", "env.num_envs=-4"), "command line: key 'env.num_envs' must be >= 1, got -4"),
    (("run", "rollout", "--config", "rollout_cpu", "steps=-5"), "command line: key 'steps' must be >= 1, got -5"),
    (("run", "collect", "--config", "collect_cpu", "env.difficulty=[impossible]", "output_dir=never"),
     "key 'env.difficulty' must be one of 'easy', 'medium', 'hard', got 'impossible'"),
])
def test_bad_values_are_refused_before_the_heavy_imports(tmp_path, schema_cache, args, needle):
    r, _, _ = _timed(tmp_path, schema_cache, *args)  # a recipe's first check imports it, caching its schema
    check_error(r, needle)
    r, seconds, heavy = _timed(tmp_path, schema_cache, *args)
    check_error(r, needle)
    assert heavy == "-", f"imported {heavy} before refusing"
    assert seconds < 1.0, f"{seconds:.2f} s to refuse a bad value"
    assert not (tmp_path / "never").exists()
