"""Worker processes die with the process that started them, by any signal (run in subprocesses)."""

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


def _alive(pid: int) -> bool:
    try:
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGSEGV])
def test_killing_the_parent_ends_its_workers_within_a_second(tmp_path, sig):
    (tmp_path / "main.py").write_text(_MAIN.format(repo=str(REPO), d=str(tmp_path)))
    parent = subprocess.Popen([sys.executable, str(tmp_path / "main.py")], stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while len([f for f in tmp_path.iterdir() if f.name.isdigit()]) < 2:
        assert time.time() < deadline and parent.poll() is None, "the workers did not start"
        time.sleep(0.05)
    workers = [int(f.name) for f in tmp_path.iterdir() if f.name.isdigit()]
    os.kill(parent.pid, sig)
    parent.wait()
    killed_at = time.time()
    while any(_alive(w) for w in workers) and time.time() - killed_at < 1.0:
        time.sleep(0.02)
    left = [w for w in workers if _alive(w)]
    for w in left:
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their parent by a second"


def test_pool_workers_are_stopped_through_public_apis_only():
    source = (REPO / "curio" / "_parallel.py").read_text()
    assert "_processes" not in source
