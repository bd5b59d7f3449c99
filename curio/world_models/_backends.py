"""Which backend runs the peephole LSTM, and how many threads the native kernel uses.

Backends:

- ``"torch"``: plain PyTorch (:mod:`curio.world_models._reference`): every
  device and dtype, autograd, ``torch.func``, ``torch.compile``. Its
  whole-sequence pass has a hand-written backward through time
  (differentiable once; gradients of gradients through ``torch.func``).
- ``"native"``: the compiled CPU kernel (:mod:`curio.world_models._native`),
  float32 and float64 CPU tensors; raises where it is not built. Registered as
  torch operators (:mod:`curio.world_models._ops`), so it also runs under
  ``torch.compile`` (``fullgraph=True``) and gives shapes on meta tensors; not
  under ``torch.func`` transforms.
- ``"auto"`` (the default): ``"native"`` for float32 CPU tensors (under
  ``torch.compile`` too) where the kernel is built and no ``torch.func``
  transform is involved, else ``"torch"``.

Without peepholes, a single model's whole-sequence pass runs ``torch.lstm``
(cuDNN / MKL-DNN) on every backend.
"""

from __future__ import annotations

import os
from typing import Literal

import torch
from torch._subclasses.fake_tensor import FakeTensor

from curio._checks import is_int
from . import _native

__all__ = ["BACKENDS", "Backend", "available_backends", "kernel_threads", "resolve_backend", "set_kernel_threads"]

Backend = Literal["auto", "torch", "native"]
BACKENDS: tuple[str, ...] = ("auto", "torch", "native")


def available_backends() -> dict[str, str]:
    """The backends this machine can run, each with a line saying why or why not.

    Returns:
        ``{"torch": "available", "native": "available" | "unavailable: <reason>"}``.
        An available native backend runs eagerly, under ``torch.compile`` and on
        meta tensors (shapes only), on CPU float32/float64 tensors.

    Examples:
        >>> sorted(available_backends())
        ['native', 'torch']
        >>> available_backends()["torch"]
        'available'
    """
    ok, why = _native.kernel_status()
    return {"torch": "available", "native": "available" if ok else f"unavailable: {why}"}


def check_backend(backend: object, where: str) -> str:
    """``backend`` if it is one of :data:`BACKENDS`, else a ``ValueError`` naming ``where``."""
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ValueError(f"{where}: backend must be one of {list(BACKENDS)}, got {backend!r}")
    return backend


_PLAIN_TYPES = (torch.Tensor, torch.nn.Parameter)


def _plain(t: torch.Tensor) -> bool:
    """Whether ``t`` is a plain tensor or a fake one (what ``torch.compile`` traces with): no other subclass, no functorch wrapper."""
    return type(t) in _PLAIN_TYPES or isinstance(t, FakeTensor)


def _on_cpu(t: torch.Tensor) -> bool:
    """Whether ``t`` is a plain CPU tensor, or a fake one standing for a CPU tensor (what ``torch.compile`` traces with)."""
    if type(t) in _PLAIN_TYPES:
        return t.is_cpu  # (t.device.type costs several times as much)
    return isinstance(t, FakeTensor) and t.device.type == "cpu"


def resolve_backend(backend: str, tensors: list[torch.Tensor | None], where: str) -> str:
    """``"torch"`` or ``"native"`` for a call on ``tensors``; raises where ``"native"`` is asked for and cannot run.

    ``"auto"`` gives ``"native"`` where every tensor is a float32 CPU tensor (a
    fake one while ``torch.compile`` traces included) and the kernel is built,
    outside ``torch.func`` transforms. ``"native"`` also runs on meta tensors
    (the operators' fake kernels give the shapes) and under ``torch.compile``,
    and refuses CUDA tensors, other dtypes, mixed dtypes and ``torch.func``
    transforms (the operators have no ``vmap`` rule).

    Examples:
        >>> x = torch.zeros(2, 3)
        >>> resolve_backend("torch", [x], "f")
        'torch'
        >>> resolve_backend("auto", [x.double()], "f")  # the kernels of "auto" are float32 only
        'torch'
        >>> resolve_backend("auto", [x], "f") == ("native" if _native.kernel_status()[0] else "torch")
        True
    """
    if backend == "torch":
        return "torch"
    live = [t for t in tensors if t is not None]
    transformed = torch._C._are_functorch_transforms_active()
    dt = live[0].dtype if live else None
    kernel_runs = bool(
        not transformed and live and _native.lane_count() > 0 and (dt is torch.float32 or (dt is torch.float64 and backend == "native"))
        and all(t.dtype is dt and _on_cpu(t) for t in live)
    )
    if backend == "auto":
        return "native" if kernel_runs else "torch"
    if kernel_runs:  # else say why not
        return "native"
    ok, why = _native.kernel_status()
    if not ok:
        raise RuntimeError(f"{where}: the native backend is unavailable here: {why}")
    for t in live:
        if t.device.type not in ("cpu", "meta"):
            raise ValueError(f"{where}: the native backend runs on the CPU only, got a tensor on {t.device} (use backend='torch')")
        if t.dtype not in (torch.float32, torch.float64):
            raise ValueError(f"{where}: the native backend takes float32 or float64, got {t.dtype} (use backend='torch')")
        if transformed or not _plain(t):
            raise ValueError(
                f"{where}: the native backend cannot run under torch.func transforms (vmap, grad, ...) or on tensor "
                "subclasses other than fake tensors (use backend='torch')"
            )
    dtypes = {t.dtype for t in live}
    if len(dtypes) > 1:
        raise ValueError(f"{where}: every tensor must have the same dtype for the native backend, got {sorted(map(str, dtypes))}")
    return "native"


_KERNEL_THREADS: list[int | None] = [None]


def set_kernel_threads(n: int | None) -> None:
    """Sets how many threads the native kernel splits the models of a stack over.

    ``None`` (the default) uses the cores this process may run on (at most
    8, never more than the stack has models). Each model's numbers do not
    depend on it. torch's own thread count is not touched.

    Examples:
        >>> set_kernel_threads(2); kernel_threads()
        2
        >>> set_kernel_threads(None); kernel_threads() >= 1
        True
    """
    if n is not None and (not is_int(n) or n < 1):
        raise ValueError(f"set_kernel_threads: n must be a positive int or None, got {n!r}")
    _KERNEL_THREADS[0] = n


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def kernel_threads() -> int:
    """The threads the native kernel uses now (see :func:`set_kernel_threads`)."""
    n = _KERNEL_THREADS[0]
    return max(1, min(8, _cores())) if n is None else n
