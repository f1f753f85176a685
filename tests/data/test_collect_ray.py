"""``collect_large`` on a multi-node Ray cluster started with the ``ray`` CLI, as on real machines.

Two nodes of one CPU each on this machine (``ray start --head``, then ``ray start --address``),
started from a directory other than the driver's, joined by ``probe run collect --config
collect_large ray_address=...`` with a tiny budget and the scripted controller. Ray turns the
loopback address into the machine's own IP, so nothing leaves the machine. The fixture stops
exactly the processes of its own ``ray start`` sessions (``ray stop --force`` would kill every
Ray process on the machine, other users' clusters included).
"""
from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")  # the optional extra `ray`; CI does not install it

from probe.config import load_config  # noqa: E402
from probe.data.collect import collect  # noqa: E402
from probe.data.storage import TrajectoryDataset, read_manifest  # noqa: E402
from probe.registry import CONFIG_DIR, get_recipe  # noqa: E402

pytestmark = pytest.mark.slow  # about a minute on 2 busy cores (two Ray nodes start): run with -m slow

RAY = shutil.which("ray", path=os.path.dirname(sys.executable)) or shutil.which("ray")
# 2 workers x 2 trajectories of 1 s (50 control steps, 25 frames at record_every 2), one shard each.
TINY = ["seed=0", "output_dir=ds", "n_trajectories=4", "workers=2", "shard_size=2", "env.num_envs=2",
        "env.time_limit=1.0", "progress=false", "policies=[{id: a}, {id: b, params: {lateral: 0.1}, weight: 2.0}]"]
NODES = textwrap.dedent("""
    import json, sys, time
    import ray
    ray.init(address=sys.argv[1], log_to_driver=False)
    deadline = time.monotonic() + 60
    while len(alive := [n for n in ray.nodes() if n["Alive"]]) < int(sys.argv[2]) and time.monotonic() < deadline:
        time.sleep(0.2)
    print(json.dumps({n["NodeID"]: n["Resources"].get("CPU", 0) for n in alive}))
""")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(args, timeout, **kw) -> str:
    """Runs ``args`` to completion within ``timeout`` s (killed past it); returns stdout + stderr."""
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)
    try:
        out = proc.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        proc.kill()
        out = proc.communicate()[0]
        raise AssertionError(f"{args[:3]} ran past {timeout} s:\n{out[-3000:]}") from None
    assert proc.returncode == 0, f"{args[:3]} exited with {proc.returncode}:\n{out[-3000:]}"
    return out


def _session_pids(sessions) -> list[int]:
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            with contextlib.suppress(OSError):
                if os.getsid(int(d)) in sessions:
                    pids.append(int(d))
    return pids


def _stop(sessions) -> None:
    """SIGKILLs every process of the given sessions (each ``ray start`` ran as a session leader,
    and the node's daemons and Ray workers inherit its session) until none is left."""
    deadline = time.monotonic() + 30
    while (pids := _session_pids(sessions)) and time.monotonic() < deadline:
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.1)


@pytest.fixture(scope="module")
def cluster():
    """A head and one worker node, one CPU each; yields (address, env with the cluster's token)."""
    if RAY is None:
        pytest.skip("the ray CLI is not on PATH")
    # Short: Ray's unix socket paths under it must fit in 107 bytes. Its own temp dir also keeps
    # the cluster out of /tmp/ray, where a bare ray.init() elsewhere would look for one to join.
    temp = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
    # Ray's token authentication: every node and the driver get the same token.
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"} | {
        "RAY_AUTH_TOKEN": secrets.token_hex(32), "RAY_USAGE_STATS_ENABLED": "0"}
    port = _free_port()
    address = f"127.0.0.1:{port}"
    sessions: list[int] = []

    def ray_start(*args):
        proc = subprocess.Popen([RAY, "start", *args, "--num-cpus=1", f"--object-store-memory={100 * 2**20}",
                                 "--disable-usage-stats"], cwd=temp, env=env, start_new_session=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        sessions.append(proc.pid)  # its session id: the node's processes are stopped by it
        try:
            out = proc.communicate(timeout=120)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            raise AssertionError(f"ray start {args[0]} ran past 120 s:\n{proc.communicate()[0][-3000:]}") from None
        assert proc.returncode == 0, f"ray start {args[0]} exited with {proc.returncode}:\n{out[-3000:]}"

    try:
        # Fixed ports of their own (client server 10001, dashboard 8265 by default) would collide
        # with another cluster on the machine.
        ray_start("--head", "--node-ip-address=127.0.0.1", f"--port={port}", "--include-dashboard=false",
                  f"--ray-client-server-port={_free_port()}", f"--dashboard-port={_free_port()}", f"--temp-dir={temp}")
        ray_start(f"--address={address}")
        yield address, env
    finally:
        _stop(sessions)
        shutil.rmtree(temp, ignore_errors=True)


def _nodes(address, env, n) -> dict[str, float]:
    """{node id: CPUs} of the alive nodes, once there are ``n`` (or after 60 s)."""
    return json.loads(_run([sys.executable, "-c", NODES, address, str(n)], 120, env=env).strip().splitlines()[-1])


@pytest.fixture(scope="module")
def ray_run(cluster, tmp_path_factory):
    """The ``collect_large`` recipe on the cluster, run from another directory than the nodes'."""
    address, env = cluster
    nodes = _nodes(address, env, 2)
    root = tmp_path_factory.mktemp("ray_run")
    log = _run([sys.executable, "-m", "probe.cli", "run", "collect", "--config", "collect_large",
                f"ray_address={address}", *TINY], 300, cwd=root, env=env)
    return root / "ds", nodes, log


def test_collect_large_runs_on_every_node(ray_run):
    out, nodes, log = ray_run
    assert sorted(nodes.values()) == [1.0, 1.0], nodes  # the head and the worker node, one CPU each
    summary = json.loads((out / "collect_summary.json").read_text())
    workers = sorted(summary["workers"], key=lambda w: w["worker"])
    assert [(w["worker"], w["stored"], w["shards"]) for w in workers] == [(0, 2, 1), (1, 2, 1)], log
    # One CPU a node and one a task: the two workers ran at once, one on each node.
    assert sorted(w["node"] for w in workers) == sorted(nodes)
    m = read_manifest(out)
    assert m["totals"]["trajectories"] == 4 and m["totals"]["frames"] == 4 * 25
    assert sorted(s["name"] for s in m["shards"]) == ["w000-00000", "w001-00000"]
    assert not [p for p in (out / "shards").iterdir() if p.name.startswith(".")]
    ds = TrajectoryDataset(out)
    assert sorted(ds.meta["episode"].tolist()) == [0, 1, 2, 3] and (ds.meta["length"] == 25).all()
    assert all(ds[i]["mask"].all() for i in range(4))
    assert (out / "curation.json").exists() and (out / "config.yaml").exists()


def test_ray_cluster_stores_what_worker_processes_store(ray_run, tmp_path, monkeypatch):
    out, _, _ = ray_run
    monkeypatch.chdir(tmp_path)  # the same relative output_dir, in another directory
    module = get_recipe("collect").load()
    spec = load_config(module.Config, CONFIG_DIR / "collect_large.yaml",
                       [*TINY, "backend=processes", "ray_address=null"])
    collect(spec)
    a, b = TrajectoryDataset(out), TrajectoryDataset(tmp_path / "ds")
    assert a.header["config_hash"] == b.header["config_hash"]  # backend and address are not data-defining
    ea, eb = a.meta["episode"].tolist(), b.meta["episode"].tolist()
    assert sorted(ea) == sorted(eb) == [0, 1, 2, 3]
    for e in ea:
        i, j = ea.index(e), eb.index(e)
        ta, tb = a[i], b[j]
        assert ta.shape == tb.shape and (ta == tb).all(), f"episode {e}: trajectories differ"
        for key in a.meta.keys():
            assert (a.meta[key][i] == b.meta[key][j]).all(), f"episode {e}: meta {key} differs"
    cur = [json.loads((d / "curation.json").read_text())["episodes"] for d in (out, tmp_path / "ds")]
    assert cur[0] == cur[1]
