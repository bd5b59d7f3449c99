"""A real two-node Ray cluster on this machine, for the tests (the ``ray_cluster`` fixture of conftest.py).

A head (``ray start --head`` on 127.0.0.1) and a second node (``ray start
--address``) run as subprocesses in sessions of their own, each with one CPU,
sharing a token of this test session's own (Ray 2.5x enables token
authentication by default); their workers import this checkout's curio. Every
process the cluster started is killed at the end, by its session, pass or
fail, and its temporary folder (logs, sockets, the token) removed.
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
from collections.abc import Callable
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RAY_CLI = Path(sys.executable).with_name("ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def processes() -> dict[int, tuple[int, int, str]]:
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


def kill_sessions(sessions: set[int]) -> None:
    """SIGKILL every process of these sessions (the ray start processes and all they spawned)."""
    for _ in range(10):
        victims = [pid for pid, (_, sid, _) in processes().items() if sid in sessions]
        if not victims:
            return
        for pid in victims:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.2)


def start_cluster():
    """Start the cluster, yield ``{"engine": RayEngine connected to it, "address", "node2_session", "head_session"}``
    and stop it (a generator for a fixture); skip where Ray is not installed."""
    ray = pytest.importorskip("ray")
    from curio import RayEngine

    if not RAY_CLI.exists():
        pytest.skip(f"no ray command line beside {sys.executable}")
    tmp = Path(tempfile.mkdtemp(prefix="curio-ray-", dir="/tmp"))  # short: Ray's socket paths must stay < 108 bytes
    token = tmp / "token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    port = free_port()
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
            [str(RAY_CLI), "start", "--head", f"--port={port}", f"--ray-client-server-port={free_port()}",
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
        kill_sessions({p.pid for p in procs})
        for p in procs:
            p.wait(timeout=30)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)


def kill_worker_when(session: int, ready: Callable[[], bool]) -> tuple[threading.Thread, threading.Event, list[int]]:
    """A thread that SIGKILLs the first Ray worker of ``session`` running a task (``ray::_ray_job``) once ``ready()``.

    Returns the thread (started), an event that stops it, and the list the killed pid is put in.
    """
    killed: list[int] = []
    stop = threading.Event()

    def killer() -> None:
        while not stop.is_set() and not killed:
            if ready():
                for pid, (_, sid, cmd) in processes().items():
                    if sid == session and cmd.startswith("ray::_ray_job"):
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                        break
            time.sleep(0.005)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    return thread, stop, killed
