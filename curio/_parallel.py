"""Worker processes for curio's parallel work (dataset collection, the curiosity loops).

Workers start by ``forkserver`` (or ``spawn``), never plain ``fork``: a process
that has run torch can deadlock its forked children. They ignore Ctrl-C; the
parent stops them at once when it is interrupted, so that an interrupted run
neither hangs nor leaves workers running.

Workers also die with the process that started them, however it dies
(SIGKILL included). With ``forkserver`` a worker's parent is the fork server,
which itself lives as long as any worker does, so a worker watches the
process that made the pool: a thread blocks on a pidfd of it (Linux), which
becomes readable the moment it exits, and ends the worker; elsewhere the
thread checks every 0.2 s. A worker whose parent is that process (``spawn``)
also asks the kernel for SIGKILL on its exit (``prctl(PR_SET_PDEATHSIG)``).
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import multiprocessing
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from curio._checks import is_int

__all__ = ["process_context", "imap_unordered", "die_with_parent"]

_PR_SET_PDEATHSIG = 1
_WATCH_SECONDS = 0.2


def process_context() -> multiprocessing.context.BaseContext:
    """``forkserver`` where it exists, else ``spawn``."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _gone(pid: int) -> bool:
    """Whether process ``pid`` has exited (a zombie counts as exited)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except (OSError, IndexError):
        return False


def die_with_parent(owner: int | None = None) -> None:
    """End this process as soon as process ``owner`` (default: the parent) exits, however it exits.

    Call it first thing in a worker. Linux: a thread waits on a pidfd of
    ``owner`` (no CPU while it waits) and, where ``owner`` is the parent, the
    kernel is also asked for SIGKILL on its exit. Elsewhere the thread checks
    every 0.2 s. An ``owner`` already gone ends the process at once.
    """
    owner = os.getppid() if owner is None else int(owner)
    if owner == os.getppid() and sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    pidfd = None
    if hasattr(os, "pidfd_open"):
        try:
            pidfd = os.pidfd_open(owner)
        except OSError:
            pidfd = None
    if _gone(owner):
        os._exit(1)

    def watch() -> None:
        if pidfd is not None:
            select.select([pidfd], [], [])
            os._exit(1)
        while not _gone(owner):
            time.sleep(_WATCH_SECONDS)
        os._exit(1)

    threading.Thread(target=watch, name="curio-owner-watchdog", daemon=True).start()


def _init(owner: int, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    die_with_parent(owner)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if initializer is not None:
        initializer(*initargs)


def imap_unordered(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    workers: int,
    *,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
) -> Iterator[tuple[int, Any]]:
    """Yield ``(index, fn(items[index]))`` as the worker processes finish them.

    ``initializer(*initargs)`` runs first thing in each worker process. With
    ``workers <= 1`` the items run in this process, and the initializer is not
    run: it sets up a worker (e.g. its thread count), not the caller.

    Examples:
        >>> sorted(imap_unordered(abs, [-1, -2], workers=1))
        [(0, 1), (1, 2)]
    """
    if not is_int(workers):
        raise TypeError(f"workers must be an int, got {workers!r}")
    if workers <= 1:  # in this process: the initializer sets up a worker process, so it is not run here
        for i, item in enumerate(items):
            yield i, fn(item)
        return
    pool = None
    before = set(multiprocessing.active_children())
    try:
        pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=process_context(), initializer=_init, initargs=(os.getpid(), initializer, initargs)
        )
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for fut in concurrent.futures.as_completed(futures):
            yield futures[fut], fut.result()
    except BaseException:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
            # The pool's workers are the children this process started since; stop them now.
            for proc in set(multiprocessing.active_children()) - before:
                proc.terminate()
        raise
    pool.shutdown()
