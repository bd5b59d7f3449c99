"""Training's torch intra-op threads: one for the duration of a small model's step, the caller's count restored after.

The world model's training step is many small operations (a stack of ten
paper-sized models holds 13 000 parameters). Where torch runs on several
intra-op threads, a few of them (Adam's ``exp_avg_sq.sqrt()``: ATen's
vectorised unary ops go parallel above 2048 elements) open an OpenMP parallel
region for a few microseconds of work; each region waits for torch's other
threads, whose cores the native kernel's own threads are using
(docs/world_model.md measures it). :func:`single_intraop_thread` runs the step
on one torch thread and restores the count afterwards.

It changes nothing a caller can see. Arithmetic does not depend on torch's
thread count for tensors this small (every op runs as one chunk), so the
results are bit for bit those of the caller's setting (tested). With the OpenMP
backend (torch's CPU wheels on Linux, macOS and Windows) ``torch.set_num_threads``
sets the calling thread's OpenMP thread count only (and the default a thread
takes when it first uses torch): other Python threads that already use torch
keep theirs while a step runs (tested). With any other parallel backend the
count is process-wide, and nothing is changed.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterable, Iterator

import torch

__all__ = ["SMALL_MODEL_ELEMENTS", "single_intraop_thread"]

SMALL_MODEL_ELEMENTS = 1 << 20
"""Parameters (all members of a stack together) up to which a CPU step runs on one torch thread."""


@functools.cache
def _thread_local_counts() -> bool:
    """Whether ``torch.set_num_threads`` acts per thread here (the OpenMP backend)."""
    try:
        return "ATen parallel backend: OpenMP" in torch.__config__.parallel_info()
    except Exception:  # noqa: BLE001 - an unknown build: leave the threads alone
        return False


@contextlib.contextmanager
def single_intraop_thread(parameters: Iterable[torch.Tensor]) -> Iterator[None]:
    """Runs the block on one torch intra-op thread if ``parameters`` are a small CPU model; restores the count after.

    Nothing changes (the block runs as it is) where the parameters live on
    another device, hold more than :data:`SMALL_MODEL_ELEMENTS` elements, torch
    already runs on one thread, or torch's parallel backend is not OpenMP.

    Examples:
        >>> n = torch.get_num_threads()
        >>> with single_intraop_thread(torch.nn.Linear(3, 2).parameters()):
        ...     inside = torch.get_num_threads()
        >>> inside, torch.get_num_threads() == n
        (1, True)
    """
    n = torch.get_num_threads()
    if n == 1 or not _thread_local_counts():
        yield
        return
    total = 0
    for p in parameters:
        if p.device.type != "cpu":
            yield
            return
        total += p.numel()
    if total > SMALL_MODEL_ELEMENTS:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)
