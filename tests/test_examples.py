"""The scripts in examples/ run, at small sizes, from outside the package."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]


def test_pillar_corridor_collects_labelled_trajectories(tmp_path):
    out = tmp_path / "pillars.pt"
    # Run from a temp folder: the example must only need the installed package.
    r = subprocess.run([sys.executable, str(REPO / "examples" / "pillar_corridor.py"), "--num-envs", "2",
                        "--seconds", "2", "--seed", "3", "--output", str(out)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "scene 1:" in r.stdout and "saved (2, 51) frames" in r.stdout
    frames = torch.load(out, weights_only=False)
    assert tuple(frames.batch_size) == (2, 51)
    for key in ("joint_pos", "joint_vel", "joint_torque", "pose", ("obstacles", "contact"), "mask"):
        assert key in frames.keys(include_nested=True), key
    ob = frames["obstacles"]
    static = ob["static"][:, 0]
    # The pillars' labels are their bounding squares: w == l, within the sampled diameters.
    size = ob["size"][:, 0][static & ob["present"][:, 0]]
    assert torch.equal(size[:, 0], size[:, 1]) and bool(((size >= 0.2) & (size <= 0.35)).all())
    assert bool(frames["mask"][:, 0].all())
