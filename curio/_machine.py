"""What a run's numbers depend on beyond its settings: the machine, its vector extensions and the libraries.

The same settings and seeds give the same numbers on one machine, but not on
every machine: the vector width of the CPU (AVX2 or AVX-512), its make (the
kernels that torch's libraries pick) and the compiled LSTM kernel's flags change
the rounding, and early-stopped training sends a rounding difference to another
minimum. :func:`machine_info` describes the machine, and :func:`record_machine`
appends that description to a run folder's ``machine.json`` each time a run
starts or resumes there, so that two runs' numbers can be told apart by where
they were made.
"""

from __future__ import annotations

import datetime
import json
import logging
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

from curio._io import atomic_write_text, json_safe

__all__ = ["machine_info", "record_machine", "MACHINE_FILE"]

log = logging.getLogger(__name__)

MACHINE_FILE = "machine.json"
"""The file of a run folder that lists the machines that started or resumed the run."""

_ISA = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_vnni", "avx512_bf16", "avx512_fp16",
        "amx_tile")
_PACKAGES = ("torch", "numpy", "torchrl", "tensordict", "mujoco", "dm-control")
# environment variables that change the numbers without changing a setting (results.md, "AVX2 and AVX-512")
_NUMERIC_ENV = ("ATEN_CPU_CAPABILITY", "NPY_DISABLE_CPU_FEATURES", "CURIO_KERNEL_CFLAGS", "CURIO_NO_KERNEL",
                "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _cpu() -> tuple[str, list[str]]:
    """(the CPU's model name, the vector extensions of :data:`_ISA` it has); from /proc/cpuinfo where there is one."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine(), []

    def field(name: str) -> str:
        return next((x.split(":", 1)[1].strip() for x in lines if x.split(":", 1)[0].strip() == name), "")

    model = field("model name") or platform.machine()
    ident = [f"{k} {field(k)}" for k in ("vendor_id", "cpu family", "model") if field(k)]
    flags = set(field("flags").split())
    return (f"{model} ({', '.join(ident)})" if ident else model), [f for f in _ISA if f in flags]


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine_info() -> dict[str, Any]:
    """A JSON-ready description of this machine and of the libraries the numbers depend on.

    Returns:
        ``{"cpu", "isa" (the vector extensions present, e.g. avx2, avx512f), "cores", "platform", "python",
        "torch_cpu_capability" (the kernels torch runs: DEFAULT, AVX2 or AVX512), "cuda" (torch's CUDA
        version or None), "packages" ({name: version}), "curio", "native_kernel" ({"available", "lanes",
        "flags"}), "environment" (the variables set here that change numbers)}``.

    Examples:
        >>> info = machine_info()
        >>> info["torch_cpu_capability"] in ("DEFAULT", "AVX2", "AVX512", "ZVECTOR", "VSX", "NO AVX")
        True
        >>> info["native_kernel"]["lanes"] in (0, 8, 16)
        True
    """
    import torch

    import curio
    from curio.world_models import _native

    model, isa = _cpu()
    available, reason = _native.kernel_status()
    kernel: dict[str, Any] = {"available": available, "lanes": _native.lane_count(), "flags": _native.kernel_flags()}
    if not available:
        kernel["reason"] = reason
    return {
        "cpu": model,
        "isa": isa,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cuda": torch.version.cuda,
        "packages": {p: _version(p) for p in _PACKAGES},
        "curio": curio.__version__,
        "native_kernel": kernel,
        "environment": {k: os.environ[k] for k in _NUMERIC_ENV if k in os.environ},
    }


_MAX_RECORDS_BYTES = 2**22  # 4 MiB: thousands of records; a larger machine.json is not a list curio wrote


def _read_records(path: Path) -> list[dict[str, Any]]:
    """The records of an existing ``machine.json``, or ``[]`` (logged) where it is not a list of records curio wrote:
    not a regular file (a folder, a device, a link to one), too large, unreadable, not JSON, nested too deep."""
    try:
        if not path.exists() and not path.is_symlink():
            return []
        if not path.is_file() or path.stat().st_size > _MAX_RECORDS_BYTES:
            log.warning("%s is not a regular file of at most %d bytes; it is replaced by this machine's record",
                        path, _MAX_RECORDS_BYTES)
            return []
        records = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as err:
        log.warning("%s is unreadable (%s); it is replaced by this machine's record", path, type(err).__name__)
        return []
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        log.warning("%s is not a list of machine records; it is replaced by this machine's record", path)
        return []
    return records


def record_machine(folder: str | os.PathLike, *, resumed: bool) -> Path | None:
    """Write this machine (:func:`machine_info`, with the time and whether the run was resumed) to
    ``folder/machine.json``, atomically: a fresh run starts the list, a resumed one appends to it.

    A ``machine.json`` that is not a list of records (corrupt, too large, not a regular file, or from elsewhere)
    is not read: it is logged and replaced by a list that starts here. A record that cannot be written (a folder
    in the file's place, a folder that is not writable) is logged and skipped. Either way it never stops the run.

    Args:
        folder: the run folder.
        resumed: whether this start continues a run begun earlier (append) or starts it (replace).

    Returns:
        The path of ``machine.json``, or ``None`` where it could not be written.

    Raises:
        ValueError: ``resumed`` is not a bool.
    """
    if not isinstance(resumed, bool):
        raise ValueError(f"resumed must be a bool, got {resumed!r}")
    path = Path(folder) / MACHINE_FILE
    records = _read_records(path) if resumed else []
    stamp = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    records.append({"started": stamp, "resumed": resumed, **machine_info()})
    if path.is_dir() and not path.is_symlink():
        log.warning("%s is a folder; this machine's record is not written", path)
        return None
    try:
        return atomic_write_text(path, json.dumps(json_safe(records), indent=1))
    except OSError as err:
        log.warning("this machine's record could not be written to %s (%s)", path, err)
        return None
