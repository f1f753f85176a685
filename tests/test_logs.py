"""The proprioceptive log format: readers, the checks and their messages, resampling."""
from __future__ import annotations

import math

import numpy as np
import pytest

from probe.envs.go1 import JOINT_NAMES
from probe.logs import (LOG_COLUMNS, LogError, ProprioLog, joint_columns, read_log, resample, to_start_frame,
                        write_log)

Q0 = np.tile([0.0, 0.9, -1.8], 4)


def _log(rate=100.0, seconds=2.0, yaw=None) -> ProprioLog:
    t = np.arange(int(round(seconds * rate))) / rate + 10.0  # any time origin
    n = t.size
    q = Q0 + 0.2 * np.sin(2 * np.pi * 2 * t)[:, None] * np.linspace(0.1, 1, 12)
    dq = np.gradient(q, t, axis=0)
    tau = 3.0 * np.cos(2 * np.pi * 3 * t)[:, None] + np.arange(12)
    yaw = np.linspace(0, 0.5, n) if yaw is None else yaw
    pose = np.stack([0.3 * (t - t[0]), 0.05 * np.sin(t), yaw], -1)
    return ProprioLog(t, q, dq, tau, pose)


def _columns(log: ProprioLog) -> dict:
    return {k: v.copy() for k, v in log.columns().items()}


def _write_csv(path, cols: dict, comment: str | None = None) -> None:
    with open(path, "w") as f:
        if comment:
            f.write(comment + "\n")
        f.write(",".join(cols) + "\n")
        for row in zip(*cols.values()):
            f.write(",".join(repr(float(v)) for v in row) + "\n")


def test_column_names_follow_probe_joint_order():
    assert LOG_COLUMNS[0] == "t" and LOG_COLUMNS[-3:] == ("x", "y", "yaw")
    assert joint_columns("q")[0] == f"q_{JOINT_NAMES[0]}" == "q_FR_hip_joint"
    assert joint_columns("tau")[-1] == "tau_RL_calf_joint"
    assert len(LOG_COLUMNS) == 1 + 36 + 3


@pytest.mark.parametrize("ext", ["csv", "npz", "parquet"])
def test_round_trip_all_formats(tmp_path, ext):
    if ext == "parquet":
        pytest.importorskip("pyarrow")
    log = _log()
    path = write_log(tmp_path / f"log.{ext}", log, rate_hz=100)
    back = read_log(path)
    for k in ("t", "joint_pos", "joint_vel", "joint_torque", "pose"):
        np.testing.assert_array_equal(getattr(back, k), getattr(log, k))
    assert back.stated_rate == 100.0
    assert back.rate == pytest.approx(100.0)


def test_csv_comments_state_rate_and_extra_columns_are_ignored(tmp_path):
    cols = _columns(_log())
    cols["battery_v"] = np.full(cols["t"].shape, 24.0)
    _write_csv(tmp_path / "a.csv", cols, comment="# recorded on go1-03\n# rate_hz: 100")
    assert read_log(tmp_path / "a.csv").stated_rate == 100.0


def test_npz_accepts_grouped_joint_arrays(tmp_path):
    log = _log()
    np.savez(tmp_path / "g.npz", t=log.t, q=log.joint_pos, dq=log.joint_vel, tau=log.joint_torque,
             x=log.pose[:, 0], y=log.pose[:, 1], yaw=log.pose[:, 2], rate_hz=100.0)
    back = read_log(tmp_path / "g.npz")
    np.testing.assert_array_equal(back.joint_vel, log.joint_vel)
    assert back.stated_rate == 100.0


def _error(tmp_path, cols, *, rate=None, comment=None) -> str:
    path = tmp_path / "bad.csv"
    _write_csv(path, cols, comment)
    with pytest.raises(LogError) as e:
        read_log(path, rate=rate)
    msg = str(e.value)
    assert "\n" not in msg and "bad.csv" in msg
    return msg


def test_missing_column_is_named_with_a_rename_hint(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cols = _columns(_log())
    cols["q_FR_hip"] = cols.pop("q_FR_hip_joint")
    msg = _error(tmp_path, cols)
    assert "missing column(s) q_FR_hip_joint" in msg and "q_FR_hip" in msg


def test_nan_and_inf_are_located(tmp_path):
    cols = _columns(_log())
    cols["dq_RL_thigh_joint"][17] = np.nan
    msg = _error(tmp_path, cols)
    assert "'dq_RL_thigh_joint' has NaN at sample 17" in msg
    cols = _columns(_log())
    cols["x"][3] = np.inf
    assert "'x' has an infinite value at sample 3" in _error(tmp_path, cols)


def test_time_must_increase(tmp_path):
    cols = _columns(_log())
    cols["t"][50] = cols["t"][49]
    assert "t is not strictly increasing at sample 50" in _error(tmp_path, cols)


def test_rate_far_from_stated_one(tmp_path):
    cols = _columns(_log(rate=100.0))
    assert "far from the stated 500 Hz" in _error(tmp_path, cols, rate=500.0)
    assert "far from the stated 50 Hz" in _error(tmp_path, cols, comment="# rate_hz: 50")


def test_rate_below_the_model_rate_and_milliseconds(tmp_path):
    assert "below the model's 25 Hz" in _error(tmp_path, _columns(_log(rate=10.0, seconds=4.0)))
    cols = _columns(_log(rate=100.0))
    cols["t"] = cols["t"] * 1000.0  # t in ms
    assert "milliseconds" in _error(tmp_path, cols)


def test_gap_in_time(tmp_path):
    cols = _columns(_log(rate=100.0))
    cols["t"][120:] += 0.5
    assert "gap of 0.51 s" in _error(tmp_path, cols)


def test_joint_angles_in_degrees_get_a_hint(tmp_path):
    cols = _columns(_log())
    for c in joint_columns("q"):
        cols[c] = np.degrees(cols[c])
    msg = _error(tmp_path, cols)
    assert "outside the Go1's range" in msg and "degrees?" in msg


def test_joint_angle_out_of_range_in_radians(tmp_path):
    cols = _columns(_log())
    cols["q_FL_calf_joint"][5] = -0.2  # knee nearly straight: beyond the Go1's -0.888 stop
    msg = _error(tmp_path, cols)
    assert "'q_FL_calf_joint' = -0.2 at sample 5" in msg and "degrees" not in msg


@pytest.mark.parametrize("content, expected", [
    (b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", "not a UTF-8 text CSV file"),
    (b"", "empty CSV file"),
    (b"t,x\n0.0,abc\n", "'abc' is not a number"),
])
def test_unreadable_csv(tmp_path, content, expected):
    path = tmp_path / "log.csv"
    path.write_bytes(content)
    with pytest.raises(LogError, match=expected):
        read_log(path)


def test_unreadable_files(tmp_path):
    (tmp_path / "corrupt.npz").write_bytes(b"PK\x03\x04 not really a zip")
    (tmp_path / "corrupt.parquet").write_bytes(b"PAR1 nope")
    with pytest.raises(LogError, match="not a readable NPZ file"):
        read_log(tmp_path / "corrupt.npz")
    with pytest.raises(LogError, match="no such log file"):
        read_log(tmp_path / "missing.csv")
    with pytest.raises(LogError, match="is a directory"):
        read_log(tmp_path)
    (tmp_path / "log.txt").write_text("t\n")
    with pytest.raises(LogError, match="unknown log format '.txt'"):
        read_log(tmp_path / "log.txt")
    pytest.importorskip("pyarrow")
    with pytest.raises(LogError, match="not a readable Parquet file"):
        read_log(tmp_path / "corrupt.parquet")


def test_resample_hits_grid_samples_exactly_and_interpolates_between():
    log = _log(rate=100.0, seconds=2.0)
    out = resample(log, 25.0)
    assert out.t.shape == (50,)
    np.testing.assert_allclose(np.diff(out.t), 0.04, atol=1e-12)
    # Every 4th sample of a 100 Hz log lies on the 25 Hz grid.
    np.testing.assert_allclose(out.joint_pos, log.joint_pos[::4], atol=1e-12)
    half = resample(log, 200.0)  # halfway between samples: the mean of the neighbours
    np.testing.assert_allclose(half.joint_torque[1], 0.5 * (log.joint_torque[0] + log.joint_torque[1]), atol=1e-9)


def test_resample_unwraps_yaw():
    # Turning left through +pi: the wrapped yaw jumps from ~pi to ~-pi between samples.
    t = np.arange(4) * 0.08
    raw = np.array([3.0, 3.1, 3.2, 3.3])
    wrapped = (raw + np.pi) % (2 * np.pi) - np.pi
    log = ProprioLog(t, np.tile(Q0, (4, 1)), np.zeros((4, 12)), np.zeros((4, 12)),
                     np.stack([np.zeros(4), np.zeros(4), wrapped], -1))
    out = resample(log, 25.0)
    expected = (np.interp(out.t, t, raw) + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(np.cos(out.pose[:, 2] - expected), 1.0, atol=1e-12)
    assert np.all(np.abs(out.pose[:, 2]) > 2.9)  # never interpolated through 0
    assert np.all(out.pose[:, 2] <= np.pi) and np.all(out.pose[:, 2] > -np.pi)


def test_to_start_frame():
    pose = np.array([[1.0, 2.0, math.pi / 2], [1.0, 3.0, math.pi / 2], [0.0, 2.0, math.pi]])
    out = to_start_frame(pose)
    np.testing.assert_allclose(out, [[0, 0, 0], [1, 0, 0], [0, 1, math.pi / 2]], atol=1e-12)
    zero = np.array([[0.0, 0.0, 0.0], [0.3, 0.1, 0.2]])
    np.testing.assert_array_equal(to_start_frame(zero), zero)
