"""Reused scratch buffers of the native kernel (the state its backward pass reads)."""

from __future__ import annotations

import math
import os
import threading

import torch

__all__ = ["SCRATCH", "aligned_empty"]


def aligned_empty(like: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """An empty tensor whose data start on a 64-byte boundary (the lane kernels load whole vectors)."""
    n = math.prod(shape)
    flat = like.new_empty(n + 16)
    off = (-flat.data_ptr() % 64) // flat.element_size()
    return flat[off : off + n].view(shape)


_use_count = getattr(torch._C, "_storage_Use_Count", None)


class _ScratchPool:
    """Reuses the lane kernel's large scratch buffers once nothing refers to them any more.

    A training step allocates megabytes for the state the backward pass reads
    (``work``: 4.5 MB for 10 models of a batch of 16) and frees them when the
    graph goes; the allocator hands such blocks back to the system, and the
    next step would pay for fresh pages (docs/world_model.md). A buffer here is handed out again only when its storage has
    no user but the pool (``torch._C._storage_Use_Count``; without it, nothing
    is pooled), so a graph that is kept (``retain_graph``, or two graphs alive
    at once) keeps its own. At most ``max_bytes`` stay pooled; the least
    recently used free buffers go first.
    """

    def __init__(self, max_bytes: int = 256 << 20):
        self.max_bytes = max_bytes
        self._buffers: list[torch.Tensor] = []  # flat, most recently used last
        self._lock = threading.Lock()

    @staticmethod
    def _free(buf: torch.Tensor) -> bool:
        # the pool's tensor and the storage object made for asking are the only users
        return _use_count(buf.untyped_storage()._cdata) <= 2

    def empty(self, like: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
        """As :func:`aligned_empty`, from a free pooled buffer of the same size where there is one."""
        n = math.prod(shape) + 16
        if _use_count is None or like.device.type != "cpu":
            return aligned_empty(like, shape)
        with self._lock:
            found = next(
                (i for i in range(len(self._buffers) - 1, -1, -1)
                 if self._buffers[i].numel() == n and self._buffers[i].dtype == like.dtype and self._free(self._buffers[i])),
                None,
            )
            if found is None:
                buf = like.new_empty(n)
                self._buffers.append(buf)
                self._trim()
            else:
                buf = self._buffers.pop(found)
                self._buffers.append(buf)
        off = (-buf.data_ptr() % 64) // buf.element_size()
        return buf[off : off + n - 16].view(shape)

    def _trim(self) -> None:
        size = [b.numel() * b.element_size() for b in self._buffers]
        total = sum(size)
        keep = [True] * len(self._buffers)
        for i, b in enumerate(self._buffers):  # the least recently used free ones first
            if total <= self.max_bytes:
                break
            if self._free(b):
                keep[i] = False
                total -= size[i]
        for i in range(len(self._buffers)):  # then those in use (their graphs still free them)
            if total <= self.max_bytes:
                break
            if keep[i]:
                keep[i] = False
                total -= size[i]
        self._buffers = [b for b, k in zip(self._buffers, keep) if k]

    def clear(self) -> None:
        """Drops every pooled buffer."""
        with self._lock:
            self._buffers.clear()


SCRATCH = _ScratchPool()
if hasattr(os, "register_at_fork"):  # a child must not inherit a lock another thread held
    os.register_at_fork(after_in_child=lambda: setattr(SCRATCH, "_lock", threading.Lock()))
