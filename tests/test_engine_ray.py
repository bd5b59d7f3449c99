"""The Ray engine against a real two-node Ray cluster on this machine.

A head (``ray start --head`` on 127.0.0.1) and a second node (``ray start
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
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
import torch

ray = pytest.importorskip("ray")

from curio import RayEngine  # noqa: E402
from curio.envs import actions_for, collect_dataset, sample_commands  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RAY_CLI = Path(sys.executable).with_name("ray")
N, SEED, CHUNK = 10, 7, 2  # 5 tasks of 2 pushes


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes() -> dict[int, tuple[int, int, str]]:
    """pid -> (parent pid, session id, command line) of every process (from /proc)."""
    out = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            stat = Path(f"/proc/{name}/stat").read_text()
            cmd = Path(f"/proc/{name}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        out[int(name)] = (int(fields[1]), int(fields[3]), cmd)
    return out


def _kill_sessions(sessions: set[int]) -> None:
    """SIGKILL every process of these sessions (the ray start processes and all they spawned)."""
    for _ in range(10):
        victims = [pid for pid, (_, sid, _) in _processes().items() if sid in sessions]
        if not victims:
            return
        for pid in victims:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.2)


@pytest.fixture(scope="module")
def cluster():
    if not RAY_CLI.exists():
        pytest.skip(f"no ray command line beside {sys.executable}")
    tmp = Path(tempfile.mkdtemp(prefix="curio-ray-", dir="/tmp"))  # short: Ray's socket paths must stay < 108 bytes
    token = tmp / "token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    port = _free_port()
    address = f"127.0.0.1:{port}"
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}  # workers import this curio
    common = ["--node-ip-address=127.0.0.1", "--num-cpus=1", "--disable-usage-stats", f"--temp-dir={tmp}",
              "--object-store-memory=100000000", "--block"]
    log = open(tmp / "nodes.log", "ab")
    procs: list[subprocess.Popen] = []
    mp = pytest.MonkeyPatch()
    try:
        procs.append(subprocess.Popen(
            [str(RAY_CLI), "start", "--head", f"--port={port}", f"--ray-client-server-port={_free_port()}",
             "--include-dashboard=false", *common], env=env, stdout=log, stderr=log, start_new_session=True))
        mp.setenv("RAY_AUTH_TOKEN_PATH", str(token))  # the driver (this process) needs the token too
        deadline = time.monotonic() + 120
        while subprocess.run([str(RAY_CLI), "status", f"--address={address}"], env=env, capture_output=True).returncode:
            if time.monotonic() > deadline or procs[0].poll() is not None:
                pytest.fail(f"the Ray head did not start: {(tmp / 'nodes.log').read_text()[-2000:]}")
            time.sleep(0.5)
        procs.append(subprocess.Popen([str(RAY_CLI), "start", f"--address={address}", *common], env=env, stdout=log,
                                      stderr=log, start_new_session=True))
        engine = RayEngine(address, max_retries=3)
        while len([n for n in ray.nodes() if n["Alive"]]) < 2:
            if time.monotonic() > deadline or procs[1].poll() is not None:
                pytest.fail(f"the second Ray node did not join: {(tmp / 'nodes.log').read_text()[-2000:]}")
            time.sleep(0.5)
        yield {"engine": engine, "address": address, "node2_session": procs[1].pid, "head_session": procs[0].pid}
        engine.close()
    finally:
        if ray.is_initialized():
            ray.shutdown()
        mp.undo()
        _kill_sessions({p.pid for p in procs})
        for p in procs:
            p.wait(timeout=30)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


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
    session = cluster["node2_session"]
    killed: list[int] = []
    stop = threading.Event()

    def killer() -> None:
        while not stop.is_set() and not killed:
            for pid, (_, sid, cmd) in _processes().items():
                if sid == session and cmd.startswith("ray::_ray_job"):
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    break
            time.sleep(0.005)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    try:
        data = collect_dataset(N, seed=SEED, engine=cluster["engine"], chunk_size=CHUNK, progress=False)
    finally:
        stop.set()
        thread.join(5)
    assert killed, "no task ran on node 2 (nothing to kill)"
    assert killed[0] not in _processes()  # the worker is gone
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
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env,
                          cwd=tmp_path)
    assert proc.returncode == 0 and "same" in proc.stdout, proc.stderr[-3000:]
