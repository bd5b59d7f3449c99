"""Worker processes for curio's parallel work (dataset collection, the curiosity loops).

Workers start by ``forkserver`` (or ``spawn``), never plain ``fork``: a process
that has run torch can deadlock its forked children. They ignore Ctrl-C; the
parent stops them at once when it is interrupted, so that an interrupted run
neither hangs nor leaves workers running.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import signal
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["process_context", "imap_unordered"]


def process_context() -> multiprocessing.context.BaseContext:
    """``forkserver`` where it exists, else ``spawn``."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _init(initializer: Callable[..., None] | None, initargs: tuple) -> None:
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

    Examples:
        >>> sorted(imap_unordered(abs, [-1, -2], workers=1))
        [(0, 1), (1, 2)]
    """
    if workers <= 1:
        if initializer is not None:
            initializer(*initargs)
        for i, item in enumerate(items):
            yield i, fn(item)
        return
    pool = None
    try:
        pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=process_context(), initializer=_init, initargs=(initializer, initargs)
        )
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for fut in concurrent.futures.as_completed(futures):
            yield futures[fut], fut.result()
    except BaseException:
        if pool is not None:
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
