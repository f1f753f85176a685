"""``probe view`` without a display: one line saying so, then frames rendered offscreen."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from probe.viewer import has_display


def test_has_display(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert not has_display()
    monkeypatch.setenv("WAYLAND_DISPLAY", "wayland-0")
    assert has_display()


def test_view_without_display_renders_frames(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    env["PROBE_CHECKPOINT_DIR"] = str(tmp_path / "no-checkpoints")  # -> the scripted trot
    out = tmp_path / "frames"
    r = subprocess.run([sys.executable, "-m", "probe.cli", "view", "--frames", "3", "--every", "1",
                        "--output-dir", str(out), "--difficulty", "medium", "--seed", "2"],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert "Traceback" not in r.stderr, r.stderr
    first = r.stdout.splitlines()[0] if r.stdout else ""
    assert "no display" in first and "3 frames" in first and "scripted trot" in first, r.stdout
    if r.returncode == 0:
        frames = sorted(out.glob("frame_*.png"))
        assert [p.name for p in frames] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
        from PIL import Image

        import numpy as np

        img = Image.open(frames[-1])
        assert img.size == (480, 360)
        assert np.unique(np.asarray(img.convert("L"))).size > 10  # a picture, not a blank buffer
    else:
        # A machine without an offscreen OpenGL (no OSMesa, no EGL): one clear line, not a crash.
        err = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(err) == 1 and "libosmesa6" in err[0], r.stderr
        pytest.skip("no offscreen OpenGL on this machine (install libosmesa6 to render)")
