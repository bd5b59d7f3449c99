"""A real two-node Ray cluster on this machine, for the tests (the ``ray_cluster`` fixture of conftest.py).

A head (``ray start --head`` on 127.0.0.1) and a second node (``ray start
--address``) run as subprocesses in sessions of their own, each with one CPU,
sharing a token of this test session's own (Ray 2.5x enables token
authentication by default); their workers import this checkout's curio and
log curio's INFO records to their ``worker-*.err`` files (:func:`worker_logging`,
read back by :func:`worker_log_lines`). A test may kill the whole second node
(:func:`kill_sessions` of ``node2_session``) and start a new one
(``add_node()``). Every process the cluster started is killed at the end, by
its session, pass or fail; the teardown then checks that none is left, and
removes the cluster's temporary folder (logs, sockets, the token).
"""

from __future__ import annotations

import contextlib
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
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RAY_CLI = Path(sys.executable).with_name("ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def processes() -> dict[int, tuple[int, int, str]]:
    """pid -> (parent pid, session id, command line) of every process (from /proc), zombies (dead, not yet
    reaped by their parent) left out."""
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
        if fields[0] == "Z":
            continue
        out[int(name)] = (int(fields[1]), int(fields[3]), cmd)
    return out


def signal_sessions(sessions: set[int], sig: int) -> dict[int, str]:
    """Sends ``sig`` to every process of these sessions; returns their ``{pid: command line}``."""
    victims = {pid: cmd for pid, (_, sid, cmd) in processes().items() if sid in sessions}
    for pid in victims:
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass
    return victims


def kill_sessions(sessions: set[int]) -> list[tuple[int, str]]:
    """SIGKILL every process of these sessions (the ray start processes and all they spawned).

    Returns the ``(pid, command line)`` of every process killed; raises if one of them outlives 50 rounds.
    """
    killed: dict[int, str] = {}
    for _ in range(50):
        victims = signal_sessions(sessions, signal.SIGKILL)
        if not victims:
            return sorted(killed.items())
        for pid, cmd in victims.items():  # the first command line seen: a dying process's reads empty
            killed.setdefault(pid, cmd)
        time.sleep(0.1)
    raise RuntimeError(f"processes of sessions {sorted(sessions)} outlived SIGKILL: {victims}")


@contextlib.contextmanager
def frozen(sessions: set[int]) -> Iterator[None]:
    """Every process of these sessions stopped (SIGSTOP) for the block, continued after: a node frozen so,
    its process titles (what a worker runs) cannot change between a look and a kill."""
    signal_sessions(sessions, signal.SIGSTOP)
    try:
        yield
    finally:
        signal_sessions(sessions, signal.SIGCONT)


def _pid() -> int:
    return os.getpid()


def worker_logging() -> None:
    """The workers' setup hook: curio's INFO records to the worker's stderr (its ``worker-*.err`` log file)."""
    import logging

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("curio-log pid=%(process)d %(message)s"))
    logger = logging.getLogger("curio")
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)


def worker_log_lines(temp_dir: str | os.PathLike) -> list[str]:
    """Every line :func:`worker_logging` wrote in the workers' log files of the cluster at ``temp_dir``."""
    lines = []
    for path in sorted({p.resolve() for p in Path(temp_dir).glob("session_*/logs/worker-*.err")}):  # not session_latest
        lines += [line for line in path.read_text(errors="replace").splitlines() if line.startswith("curio-log ")]
    return lines


def leftovers(temp_dir: str | os.PathLike, sessions: set[int]) -> dict[int, str]:
    """The processes still running of these sessions or with ``temp_dir`` in their command line."""
    return {pid: cmd for pid, (_, sid, cmd) in processes().items() if sid in sessions or str(temp_dir) in cmd}


def start_cluster():
    """Start the cluster, yield a dict and stop it (a generator for a fixture); skip where Ray is not installed.

    The dict: ``engine`` (a RayEngine connected to the cluster), ``address``, ``temp_dir``, ``head_session``,
    ``node2_session`` (the session of the second node's ``ray start``: every process of that node) and
    ``add_node`` (starts a new second node, waits until two nodes are alive and returns the new node's session;
    it also updates ``node2_session``).
    """
    ray = pytest.importorskip("ray")
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    from curio import RayEngine

    if not RAY_CLI.exists():
        pytest.skip(f"no ray command line beside {sys.executable}")
    tmp = Path(tempfile.mkdtemp(prefix="curio-ray-", dir="/tmp"))  # short: Ray's socket paths must stay < 108 bytes
    token = tmp / "token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    port = free_port()
    address = f"127.0.0.1:{port}"
    env = {**os.environ, "RAY_AUTH_TOKEN_PATH": str(token), "RAY_USAGE_STATS_ENABLED": "0",  # workers import this
           "PYTHONPATH": os.pathsep.join([str(REPO), str(REPO / "tests"), os.environ.get("PYTHONPATH", "")])}  # curio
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
        engine = RayEngine(address, max_retries=3, runtime_env={"worker_process_setup_hook": worker_logging})
        info = {"engine": engine, "address": address, "temp_dir": str(tmp), "head_session": procs[0].pid}

        def add_node() -> int:
            """Start a (new) second node; return its session once it and the head are the cluster's live nodes."""
            known = {n["NodeID"] for n in ray.nodes()}
            procs.append(subprocess.Popen([str(RAY_CLI), "start", f"--address={address}", *common], env=env,
                                          stdout=log, stderr=log, start_new_session=True))
            deadline = time.monotonic() + 120
            while not ((alive := {n["NodeID"] for n in ray.nodes() if n["Alive"]}) - known and len(alive) == 2):
                if time.monotonic() > deadline or procs[-1].poll() is not None:
                    pytest.fail(f"the second Ray node did not join: {(tmp / 'nodes.log').read_text()[-2000:]}")
                time.sleep(0.5)
            # A worker of this driver's job on the new node, as a node that joined before the driver connected has:
            # without it the node's first task waits for a worker to start, and short jobs all run on the head.
            (node,) = alive - known
            pid = ray.get(ray.remote(_pid).options(
                scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote(), timeout=120)
            assert processes()[pid][1] == procs[-1].pid, "the warm-up task did not run on the new node"
            info["node2_session"] = procs[-1].pid
            return procs[-1].pid

        info["add_node"] = add_node
        add_node()
        yield info
        engine.close()
    finally:
        if ray.is_initialized():
            ray.shutdown()
        mp.undo()
        try:
            kill_sessions({p.pid for p in procs})
            for p in procs:
                p.wait(timeout=30)
        finally:
            log.close()
            left = leftovers(tmp, {p.pid for p in procs})
            shutil.rmtree(tmp, ignore_errors=True)
        assert not left, f"Ray processes outlived the cluster: {left}"


def kill_worker_when(session: int, ready: Callable[[], bool]) -> tuple[threading.Thread, threading.Event, list[int]]:
    """A thread that SIGKILLs the first Ray worker of ``session`` running a task (``ray::_ray_job``) once ``ready()``.

    The session is stopped (SIGSTOP) while the worker is looked for and killed, and continued after.

    Returns the thread (started), an event that stops it, and the list the killed pid is put in. An exception
    raised in the thread (by ``ready()``, say) ends it and is kept as ``thread.error``.
    """
    killed: list[int] = []
    stop = threading.Event()

    def killer() -> None:
        try:
            while not stop.is_set() and not killed:
                if ready():
                    with frozen({session}):  # the worker seen running a task still runs it when killed
                        for pid, (_, sid, cmd) in processes().items():
                            if sid == session and cmd.startswith("ray::_ray_job"):
                                os.kill(pid, signal.SIGKILL)
                                killed.append(pid)
                                break
                time.sleep(0.005)
        except BaseException as e:  # kept for the test to raise: a dead watcher must not read as "nothing to kill"
            thread.error = e

    thread = threading.Thread(target=killer, daemon=True)
    thread.error = None
    thread.start()
    return thread, stop, killed
