"""Running test code in a fresh interpreter, so that a crash (a signal) fails the test instead of killing the run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

REFUSES = '''
def refuses(fn, *words, exc=ValueError):
    """fn() must raise exc with every one of words in its message; returns the exception."""
    try:
        fn()
    except exc as e:
        msg = str(e)
        assert all(w in msg for w in words), (words, msg)
        return e
    raise AssertionError(f"no {exc.__name__} (expected one naming {words})")
'''
"""The ``refuses`` helper of the snippets, as source to put in front of them."""


def run_python(code: str, env: dict | None = None, timeout: int = 240) -> str:
    """Runs ``code`` with ``python -c`` from the repository root; fails on any non-zero exit (a signal included).

    Returns its stdout.
    """
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})},
        capture_output=True, text=True, timeout=timeout, check=False,
    )
    assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}"
    return proc.stdout
