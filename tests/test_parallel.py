"""Worker processes die with the process that started them, by any signal, and with an abandoned pool (run in subprocesses)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

_MAIN = textwrap.dedent("""
    import os, time, pathlib, sys
    sys.path.insert(0, {repo!r})
    from curio._parallel import imap_unordered
    def sleeper(i):
        pathlib.Path({d!r}, str(os.getpid())).write_text('x')
        time.sleep(120)
    if __name__ == '__main__':
        list(imap_unordered(sleeper, [0, 1], 2))
""")


_ABANDON = textwrap.dedent("""
    import os, time, pathlib, sys
    sys.path.insert(0, {repo!r})
    from curio._parallel import imap_unordered
    def job(i):
        if i == 1:  # the long one: still running when the caller gives up
            pathlib.Path({d!r}, str(os.getpid())).write_text('x')
            time.sleep(120)
        return i
    if __name__ == '__main__':
        it = imap_unordered(job, [0, 1], 2)
        assert next(it) == (0, 0)
        while not [f for f in pathlib.Path({d!r}).iterdir() if f.name.isdigit()]:
            time.sleep(0.05)
        it.close()  # the caller stops iterating (an exception, a break): the pool must stop its workers
        pathlib.Path({d!r}, 'closed').write_text('x')
        time.sleep(120)  # and this process lives on
""")

# Generous: only a worker that does not die at all (it sleeps 120 s) fails the tests; they measure no time.
_LIVENESS_S = 60.0


def _alive(pid: int) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False


def _wait_for(predicate, what: str, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + _LIVENESS_S
    while not predicate():
        assert proc is None or proc.poll() is None, f"the script exited before {what}"
        assert time.monotonic() < deadline, f"no {what} after {_LIVENESS_S} s"
        time.sleep(0.05)


def _pids(folder: Path) -> list[int]:
    return [int(f.name) for f in folder.iterdir() if f.name.isdigit()]


def _outlive(workers: list[int]) -> list[int]:
    """Waits (at most _LIVENESS_S) for the workers to end; kills and returns those that did not."""
    deadline = time.monotonic() + _LIVENESS_S
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.02)
    left = [w for w in workers if _alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    return left


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGSEGV])
def test_killing_the_parent_ends_its_workers(tmp_path, sig):
    (tmp_path / "main.py").write_text(_MAIN.format(repo=str(REPO), d=str(tmp_path)))
    parent = subprocess.Popen([sys.executable, str(tmp_path / "main.py")], stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: len(_pids(tmp_path)) >= 2, "start of both workers", parent)
    finally:
        workers = _pids(tmp_path)
        os.kill(parent.pid, sig)
        parent.wait()
    left = _outlive(workers)
    assert not left, f"workers {left} outlived their parent (they sleep 120 s)"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_an_abandoned_pool_stops_its_running_workers(tmp_path):
    (tmp_path / "main.py").write_text(_ABANDON.format(repo=str(REPO), d=str(tmp_path)))
    main = subprocess.Popen([sys.executable, str(tmp_path / "main.py")], stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: (tmp_path / "closed").exists(), "close of the iterator", main)
        workers = _pids(tmp_path)
        assert len(workers) == 1
        left = _outlive(workers)
        assert main.poll() is None  # the workers ended with the pool, not with their owner
    finally:
        main.kill()
        _, err = main.communicate()
    assert not left, f"worker {left} kept running after its pool was abandoned; stderr: {err[-2000:]}"
