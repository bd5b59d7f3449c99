"""The Ray engine against a real two-node Ray cluster on this machine.

The session's cluster (tests/_ray_cluster.py): a head (``ray start --head`` on 127.0.0.1) and a second node (``ray start
--address``) run as subprocesses, each with one CPU, sharing a token of this
test's own (Ray 2.5x enables token authentication by default). The tests run
``collect_dataset`` through the cluster, check that it equals the in-process
run bit for bit with every push there, kill the worker process of node 2 in
the middle of a task and check that Ray's retry still gives the same,
complete result. Every process the cluster started is killed at the end, by
its id, pass or fail. Skipped where Ray is not installed.
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
import sys
import tempfile

import pytest
import torch

ray = pytest.importorskip("ray")

from _ray_cluster import REPO, kill_worker_when, processes  # noqa: E402

from curio.envs import actions_for, collect_dataset, sample_commands  # noqa: E402

N, SEED, CHUNK = 40, 7, 8  # 5 tasks of 8 pushes: long enough (>= 0.2 s) for the killer to see one run on node 2


@pytest.fixture(scope="module")
def cluster(ray_cluster):
    return ray_cluster


@pytest.fixture(scope="module")
def local_run():
    return collect_dataset(N, seed=SEED, num_workers=1, progress=False)


def _assert_identical(a, b) -> None:
    assert a.batch_size == b.batch_size
    keys = sorted(a.keys(True, True), key=str)
    assert keys == sorted(b.keys(True, True), key=str)
    for key in keys:
        assert a.get(key).dtype == b.get(key).dtype and torch.equal(a.get(key), b.get(key)), key


def _assert_every_push(data) -> None:
    """Each of the N commands, once, in order."""
    assert torch.equal(data["action"][:, 0], actions_for(*sample_commands(N, seed=SEED)))


def test_collect_dataset_on_two_nodes_equals_the_local_run(cluster, local_run):
    engine = cluster["engine"]
    assert engine.workers == 2 and len([n for n in ray.nodes() if n["Alive"]]) == 2
    data = collect_dataset(N, seed=SEED, engine=engine, chunk_size=CHUNK, progress=False)
    _assert_identical(local_run, data)
    _assert_every_push(data)


def test_a_worker_killed_mid_task_costs_no_push(cluster, local_run):
    """SIGKILL node 2's worker while it runs a task: Ray reruns the task, the result is whole and the same."""
    thread, stop, killed = kill_worker_when(cluster["node2_session"], lambda: True)
    try:
        data = collect_dataset(N, seed=SEED, engine=cluster["engine"], chunk_size=CHUNK, progress=False)
    finally:
        stop.set()
        thread.join(60)  # it stops within a few ms once told; only a hang waits this long
    assert not thread.is_alive(), "the killer thread did not stop"
    if thread.error is not None:  # a watcher that died must not read as "nothing to kill"
        raise thread.error
    assert killed, "no task ran on node 2 (nothing to kill)"
    assert killed[0] not in processes()  # the worker is gone
    _assert_identical(local_run, data)
    _assert_every_push(data)


@pytest.mark.slow
def test_ray_engine_without_an_address_starts_and_stops_a_local_instance(tmp_path):
    """In a fresh process (a driver connects to one cluster at a time): start, collect, equal, stopped."""
    token = tmp_path / "token"
    token.write_text(secrets.token_hex(32))
    code = (
        "import torch, ray\n"
        "from curio import RayEngine\n"
        "from curio.envs import collect_dataset\n"
        "with RayEngine(num_cpus=2) as engine:\n"
        "    assert engine.workers == 2\n"
        "    data = collect_dataset(4, seed=3, engine=engine, chunk_size=1, progress=False)\n"
        "assert not ray.is_initialized()\n"
        "ref = collect_dataset(4, seed=3, num_workers=1, progress=False)\n"
        "assert all(torch.equal(ref.get(k), data.get(k)) for k in ref.keys(True, True))\n"
        "print('same')\n"
    )
    ray_tmp = tempfile.mkdtemp(prefix="curio-ray-", dir="/tmp")  # Ray's files, not /tmp/ray (short: sockets < 108 bytes)
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0", "RAY_TMPDIR": ray_tmp,
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    try:
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env,
                              cwd=tmp_path)
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert proc.returncode == 0 and "same" in proc.stdout, proc.stderr[-3000:]


def test_an_address_of_another_cluster_is_refused_while_connected(cluster):
    from curio import RayEngine

    port = cluster["address"].rsplit(":", 1)[1]
    again = RayEngine(f"localhost:{port}")  # the same head by another name: the open connection is used
    assert again.workers == cluster["engine"].workers
    with pytest.raises(ValueError, match=r"address='127\.0\.0\.1:1': this process is already connected to the Ray cluster"):
        RayEngine("127.0.0.1:1")
    assert ray.is_initialized()  # the refusal left the connection open


@pytest.mark.parametrize(("address", "error", "match"), [
    ("notahost:1", ConnectionError, r"address='notahost:1': no Ray head answers there \(gaierror"),
    ("127.0.0.1:1", ConnectionError, r"address='127\.0\.0\.1:1': no Ray head answers there \(ConnectionRefusedError"),
    ("nonsense", ValueError, r"address must be 'HOST:PORT', 'ray://HOST:PORT', 'auto' or None, got 'nonsense'"),
])
def test_an_address_where_no_head_answers_is_refused_at_once(address, error, match):
    # in a fresh interpreter (here another test's connection may be open): Ray itself would retry for minutes
    code = (f"from curio import RayEngine\ntry:\n    RayEngine({address!r})\nexcept {error.__name__} as e:\n    print(e)\n"
            f"else:\n    raise SystemExit('accepted')\nimport ray\nassert not ray.is_initialized()")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    import re

    assert re.search(match, proc.stdout), proc.stdout
