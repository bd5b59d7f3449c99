"""The native backend's compiled kernel: building it, finding it, and calling it with checked arguments.

The C source is ``_lstm_kernel.c`` next to this file. It is compiled only by
:func:`build_kernel` (run by ``python -m curio.world_models.build_kernel``),
never inside a forward pass, with ``-Wall -Wextra -Werror``. The library lives
in a cache folder (``$CURIO_KERNEL_CACHE``, default ``~/.cache/curio/kernels``)
under a name keyed by the source and the CPU; a manifest next to it records the
compiler and its version, the flags, and the library's SHA-256. :func:`load_kernel`
loads the library only when the manifest matches this source and this CPU and the
file's checksum is intact; :func:`build_kernel` rebuilds whenever any of source,
flags, compiler version or CPU changed, or the library is missing or corrupt.

The cache holds code this process runs: whoever can write the cache folder can
run code as its user. It is trusted only when only its owner can change it:
the library and its manifest must be plain files (not links) owned by this user
(or root) that no group or other user can write, and the folder and every
folder above it must not be writable by others (unless, like ``/tmp``, it has
the sticky bit, so that others cannot replace what is in it). A cache that
fails this is refused with the reason (:func:`kernel_status`); the checksum in
the manifest only finds corruption, not a deliberate change, since whoever can
change the library can change the manifest too.

Every call into C goes through one of the ``*_call`` functions below: each
checks every tensor it passes (device CPU, one dtype for all, contiguity or
the strides the kernel reads, exact shapes) and raises a ``ValueError`` naming
the argument before any pointer reaches C. With ``fake=True`` (the fake kernels of
:mod:`curio.world_models._ops`, on fake or meta tensors) they run the same checks
and return without calling C.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import logging
import os
import platform
import shutil
import stat
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import Sequence

import torch

__all__ = [
    "KernelBuildError",
    "build_kernel",
    "kernel_cache_dir",
    "kernel_flags",
    "kernel_status",
    "lane_count",
    "load_kernel",
]

log = logging.getLogger("curio.world_models")

SOURCE = Path(__file__).with_name("_lstm_kernel.c")
# -ffp-contract=fast: ISO C mode would otherwise keep every a * b + c as two operations (no FMA);
# -Wno-psabi: the vector helpers are static inline, their ABI never crosses a call boundary
FIXED_FLAGS = ("-shared", "-fPIC", "-std=c99", "-D_POSIX_C_SOURCE=200809L", "-ffp-contract=fast", "-pthread")
WARNING_FLAGS = ("-Wall", "-Wextra", "-Werror", "-Wno-psabi")
DEFAULT_FLAG_SETS: tuple[tuple[str, ...], ...] = (("-O3", "-march=native"), ("-O3",))


class KernelBuildError(RuntimeError):
    """The kernel could not be compiled (no compiler, or the compiler failed; the message has its output)."""


def kernel_cache_dir() -> Path:
    """The folder of the compiled library: ``$CURIO_KERNEL_CACHE`` or ``~/.cache/curio/kernels``."""
    root = os.environ.get("CURIO_KERNEL_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "curio" / "kernels"


def _machine_id() -> str:
    """What a ``-march=native`` build depends on: the CPU's model and feature flags."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return "\n".join(next((x for x in lines if x.startswith(k)), "") for k in ("model name", "flags"))
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _slot(cache: Path | None = None) -> tuple[Path, Path]:
    """``(library, manifest)`` paths for this source on this CPU."""
    key = _sha256(SOURCE.read_bytes() + b"\0" + _machine_id().encode())[:16]
    root = cache or kernel_cache_dir()
    return root / f"curio_lstm_{key}.so", root / f"curio_lstm_{key}.json"


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def _compiler_version(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30, check=False)
        return out.stdout.splitlines()[0] if out.stdout else out.stderr.strip()
    except (OSError, subprocess.SubprocessError) as err:
        return f"unknown ({err})"


def _read_manifest(manifest: Path) -> dict | None:
    try:
        data = json.loads(manifest.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _untrusted_folder(folder: Path) -> str:
    """Why code in ``folder`` cannot be trusted (a folder on its path that others can write), or ``""``."""
    folder = folder.resolve()
    for f in (folder, *folder.parents):
        try:
            st = os.stat(f)
        except FileNotFoundError:
            continue
        if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and not st.st_mode & stat.S_ISVTX:
            return (f"the kernel cache {str(folder)!r} is not trusted: {str(f)!r} can be written by other users "
                    f"(mode {stat.S_IMODE(st.st_mode):o}), who could replace the compiled library with their code; "
                    "make it writable by its owner only (chmod go-w) or set CURIO_KERNEL_CACHE to a private folder")
    return ""


def _untrusted_file(path: Path) -> str:
    """Why the cached ``path`` cannot be trusted (a link, another owner, writable by others), or ``""``."""
    st = os.lstat(path)
    if not stat.S_ISREG(st.st_mode):
        return f"the cached {str(path)!r} is not trusted: it is not a plain file (a link?)"
    if st.st_uid not in (os.geteuid(), 0):
        return f"the cached {str(path)!r} is not trusted: it belongs to user {st.st_uid}, not to this user or root"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return (f"the cached {str(path)!r} is not trusted: other users can write it (mode {stat.S_IMODE(st.st_mode):o}); "
                "rebuild it (`python -m curio.world_models.build_kernel --force`) or chmod go-w it")
    return ""


def _check_slot(library: Path, manifest: Path) -> tuple[dict | None, str]:
    """The manifest of a usable cached library, or ``(None, why not)``."""
    if not manifest.is_file() or not library.is_file():
        return None, "it is not built (run `python -m curio.world_models.build_kernel`)"
    why = _untrusted_folder(library.parent) or _untrusted_file(library) or _untrusted_file(manifest)
    if why:
        return None, why
    data = _read_manifest(manifest)
    if data is None:
        return None, f"its manifest {str(manifest)!r} is corrupt (rebuild: `python -m curio.world_models.build_kernel`)"
    if data.get("source_sha256") != _sha256(SOURCE.read_bytes()) or data.get("machine") != _machine_id():
        return None, "the cached library is stale (rebuild: `python -m curio.world_models.build_kernel`)"
    try:
        digest = _sha256(library.read_bytes())
    except OSError as err:
        return None, f"the cached library cannot be read ({err})"
    if digest != data.get("library_sha256"):
        return None, f"the cached library {str(library)!r} is corrupt (rebuild: `python -m curio.world_models.build_kernel`)"
    return data, ""


def build_kernel(
    flags: Sequence[str] | None = None,
    *,
    force: bool = False,
    cache: str | os.PathLike | None = None,
    compiler: str | None = None,
) -> Path:
    """Compiles the kernel into the cache unless an intact build of the same source, flags, compiler and CPU is there.

    Args:
        flags: optimisation flags (default: ``-O3 -march=native``, then ``-O3``
            where the compiler refuses that; ``$CURIO_KERNEL_CFLAGS`` overrides the
            default). ``-Wall -Wextra -Werror`` are always added.
        force: rebuild even when the cached build is current.
        cache: the cache folder (default :func:`kernel_cache_dir`).
        compiler: the C compiler (default ``$CC``, else ``cc``, ``gcc`` or ``clang``).

    Returns:
        the path of the library.

    Raises:
        KernelBuildError: no compiler was found, or every flag set failed (the
            message holds the compiler's output).
    """
    cc = compiler or _compiler()
    if cc is None:
        raise KernelBuildError("no C compiler found (set $CC, or install cc/gcc/clang)")
    if flags is not None:
        flag_sets = [tuple(flags)]
    elif os.environ.get("CURIO_KERNEL_CFLAGS") is not None:
        flag_sets = [tuple(os.environ["CURIO_KERNEL_CFLAGS"].split())]
    else:
        flag_sets = list(DEFAULT_FLAG_SETS)
    library, manifest = _slot(Path(cache) if cache is not None else None)
    version = _compiler_version(cc)
    current, _ = _check_slot(library, manifest)
    if (
        current is not None
        and not force
        and current.get("compiler") == cc
        and current.get("compiler_version") == version
        and tuple(current.get("flags", ())) in [(*f, *WARNING_FLAGS, *FIXED_FLAGS) for f in flag_sets]
    ):
        return library
    errors = []
    library.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    why = _untrusted_folder(library.parent)
    if why:
        raise KernelBuildError(why)
    for fl in flag_sets:
        full = (*fl, *WARNING_FLAGS, *FIXED_FLAGS)
        with tempfile.TemporaryDirectory(dir=library.parent, prefix=".build-") as tmp:
            so = Path(tmp) / "lib.so"
            try:
                proc = subprocess.run(
                    [cc, *full, str(SOURCE), "-o", str(so), "-lm"], capture_output=True, text=True, timeout=300, check=False
                )
            except (OSError, subprocess.SubprocessError) as err:
                errors.append(f"{' '.join(fl)}: {err}")
                continue
            if proc.returncode != 0:
                errors.append(f"{' '.join(fl)}: {proc.stderr.strip()[-2000:]}")
                continue
            data = {
                "source_sha256": _sha256(SOURCE.read_bytes()),
                "machine": _machine_id(),
                "compiler": cc,
                "compiler_version": version,
                "flags": list(full),
                "library_sha256": _sha256(so.read_bytes()),
            }
            mtmp = Path(tmp) / "manifest.json"
            mtmp.write_text(json.dumps(data, indent=1))
            os.chmod(so, 0o755)  # whatever the umask: only the owner may change code that will run
            os.chmod(mtmp, 0o644)
            # the library first, then the manifest that vouches for it: a kill in between leaves a
            # manifest that does not match, which load_kernel refuses and the next build replaces
            os.replace(so, library)
            os.replace(mtmp, manifest)
        with _LOCK:
            _STATE.clear()
        return library
    raise KernelBuildError(f"compiling {SOURCE.name} with {cc} failed:\n" + "\n".join(errors))


_LOCK = threading.Lock()
_STATE: dict[str, object] = {}  # "lib": ctypes.CDLL | None, "reason": str


def _bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    L, P, I = ctypes.c_long, ctypes.c_void_p, ctypes.c_int
    lib.lane_count.argtypes, lib.lane_count.restype = [], L
    lib.lane_fwd_mt.argtypes = [L] * 11 + [P, L, L, L] + [P] * 16 + [P, L, L, L, P]
    lib.lane_bwd_mt.argtypes = [L] * 11 + [P] * 23 + [L, P, P]
    for suf in ("f32", "f64"):
        getattr(lib, f"lstm_fwd_{suf}").argtypes = [L] * 6 + [P] * 10
        getattr(lib, f"lstm_bwd_{suf}").argtypes = [L] * 6 + [P] * 16
        getattr(lib, f"rollout_fwd_{suf}").argtypes = [L] * 6 + [P] * 11
        getattr(lib, f"rollout_bwd_{suf}").argtypes = [L] * 6 + [P] * 12
        getattr(lib, f"seq_fwd_{suf}").argtypes = [L] * 6 + [P] * 17
        getattr(lib, f"seq_bwd_{suf}").argtypes = [L] * 6 + [P] * 24
    names = ("lstm_fwd", "lstm_bwd", "rollout_fwd", "rollout_bwd", "seq_fwd", "seq_bwd")
    for name in ("lane_fwd_mt", "lane_bwd_mt", *(f"{n}_{s}" for n in names for s in ("f32", "f64"))):
        getattr(lib, name).restype = I
    return lib


def _load() -> tuple[ctypes.CDLL | None, str, dict | None]:
    """``(library, why not, its manifest)``: the library and the manifest that vouched for it, or ``None``s."""
    if os.environ.get("CURIO_NO_KERNEL", "") not in ("", "0"):
        return None, "CURIO_NO_KERNEL is set", None
    try:
        library, manifest = _slot()
    except OSError as err:
        return None, f"its source {SOURCE.name} cannot be read ({err})", None
    data, why = _check_slot(library, manifest)
    if data is None:
        return None, why, None
    try:
        return _bind(ctypes.CDLL(str(library))), "", data
    except (OSError, AttributeError) as err:
        return (None, f"the cached library {str(library)!r} does not load ({err}; rebuild: "
                "`python -m curio.world_models.build_kernel`)", None)


def load_kernel() -> ctypes.CDLL | None:
    """The loaded kernel library, or ``None`` where it is not built or not usable (:func:`kernel_status` says why).

    Never compiles. The first call that finds no kernel logs one warning.

    Examples:
        >>> lib = load_kernel()
        >>> lib is None or lib.lane_count() in (8, 16)
        True
    """
    if "lib" not in _STATE:
        with _LOCK:
            if "lib" not in _STATE:
                lib, why, data = _load()
                _STATE["reason"] = why
                _STATE["flags"] = data.get("flags") if data is not None else None
                _STATE["lanes"] = int(lib.lane_count()) if lib is not None else 0
                _STATE["lib"] = lib
                if lib is None:
                    log.warning("curio.world_models: the native LSTM kernel is unavailable (%s); the 'auto' backend runs PyTorch", why)
    return _STATE["lib"]  # type: ignore[return-value]


def kernel_status() -> tuple[bool, str]:
    """``(available, reason)``: whether the native kernel is loaded here, and if not, why."""
    lib = load_kernel()
    return lib is not None, "" if lib is not None else str(_STATE.get("reason", ""))


def lane_count() -> int:
    """Sequences per SIMD lane group of the float32 kernels (16 with AVX-512, else 8); 0 without a kernel.

    Read from the library once, when it loads (a plain int after that: no call into C).
    """
    if "lib" not in _STATE:
        load_kernel()
    return int(_STATE.get("lanes", 0))  # type: ignore[call-overload]


def kernel_flags() -> list[str] | None:
    """The compiler flags the loaded kernel was built with, from the manifest that vouched for it when it loaded
    (``None`` without a kernel). No file is read again.
    """
    if "lib" not in _STATE:
        load_kernel()
    flags = _STATE.get("flags")
    return list(flags) if isinstance(flags, (list, tuple)) else None


# ---------------------------------------------------------------------------- checked calls
def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


_CPU = torch.device("cpu")


def _check(name: str, t: torch.Tensor | None, shape: tuple[int, ...], dtype: torch.dtype, *, optional: bool = False,
           contiguous: bool = True, last_contiguous: bool = False, fake: bool = False) -> None:
    """Raises a ``ValueError`` naming ``name`` unless ``t`` is a CPU tensor of ``dtype`` and exactly ``shape``.

    ``fake``: ``t`` only describes a tensor (a fake tensor while ``torch.compile``
    traces, or a meta tensor) and never reaches C; every check but the plain-tensor
    one applies, a meta device counting as the CPU.
    """
    if t is None:
        if optional:
            return
        raise ValueError(f"native kernel: {name} is required")
    # the common case in one expression; the details only when it fails
    if not fake and (
        type(t) in (torch.Tensor, torch.nn.Parameter)
        and t.device == _CPU
        and t.dtype == dtype
        and t.shape == shape
        and (t.is_contiguous() if contiguous else (not last_contiguous or (t.stride(-1) == 1 and min(t.stride()) >= 0)))
        and not t.is_neg()
        and t.layout == torch.strided
    ):
        return
    if not isinstance(t, torch.Tensor):
        raise ValueError(f"native kernel: {name} must be a torch.Tensor, got {type(t).__name__}")
    if t.device.type != "cpu" and not (fake and t.device.type == "meta"):
        raise ValueError(f"native kernel: {name} must be on the CPU, got device {t.device}")
    if t.dtype != dtype:
        raise ValueError(f"native kernel: {name} must be {dtype} like the other inputs, got {t.dtype}")
    if tuple(t.shape) != tuple(shape):
        raise ValueError(f"native kernel: {name} must have shape {tuple(shape)}, got {tuple(t.shape)}")
    if contiguous and not t.is_contiguous():
        raise ValueError(f"native kernel: {name} must be contiguous, got strides {t.stride()}")
    if last_contiguous and (t.stride(-1) != 1 or any(s < 0 for s in t.stride())):
        raise ValueError(f"native kernel: {name} must have a contiguous last dimension, got strides {t.stride()}")
    if fake and not t.is_neg() and t.layout == torch.strided:
        return
    raise ValueError(f"native kernel: {name} must be a plain strided tensor (no subclass, negative or sparse view)")


def _need() -> ctypes.CDLL:
    lib = load_kernel()
    if lib is None:
        raise RuntimeError(f"the native backend is unavailable: {kernel_status()[1]}")
    return lib


def _status(rc: int, what: str) -> None:
    if rc != 0:
        raise MemoryError(f"native kernel: {what} could not allocate its scratch memory")


def lane_forward_call(parts: int, dims: tuple[int, ...], x, w_ih, bias, w_hh, w_p, w_o, b_o, h0, c0, p0, keep,
                      work, hs, cs, ys, hN, cN, target, err, *, fake: bool = False) -> None:
    """``lane_fwd_mt`` after checking every argument against ``dims = (T, M, B, I, H, P, feedback, residual)``."""
    T, M, B, I, H, P, feedback, residual = dims
    f = torch.float32
    lanes = lane_count() or _need().lane_count()  # no kernel: _need raises
    Ix = I - P if feedback else I
    _check("x", x, (M, B, T, Ix), f, contiguous=False, last_contiguous=True, fake=fake)
    _check("weight_ih", w_ih, (M, 4 * H, I), f, fake=fake)
    _check("bias", bias, (M, 4 * H), f, fake=fake)
    _check("weight_hh", w_hh, (M, 4 * H, H), f, fake=fake)
    _check("weight_peephole", w_p, (M, 3, H), f, optional=True, fake=fake)
    _check("head weight", w_o, (M, P, H), f, optional=not P, fake=fake)
    _check("head bias", b_o, (M, P), f, optional=not P, fake=fake)
    _check("h0", h0, (M, B, H), f, fake=fake)
    _check("c0", c0, (M, B, H), f, fake=fake)
    if feedback and not P:
        raise ValueError("native kernel: free running needs a readout")
    _check("p0", p0, (M, B, P), f, optional=not feedback, fake=fake)
    if not feedback and p0 is not None:
        raise ValueError("native kernel: p0 is only taken when free running")
    _check("keep", keep, (M, B, T, 1), f, optional=True, fake=fake)
    C = -(-B // lanes)
    _check("work", work, (M, C, T, I + 6 * H, lanes), f, fake=fake)
    if not fake and work.data_ptr() % 64:
        raise ValueError("native kernel: work must be 64-byte aligned")
    if P:
        _check("ys", ys, (M, B, T, P), f, fake=fake)
    else:
        _check("hs", hs, (M, B, T, H), f, fake=fake)
        _check("cs", cs, (M, B, T, H), f, fake=fake)
    _check("hN", hN, (M, B, H), f, fake=fake)
    _check("cN", cN, (M, B, H), f, fake=fake)
    tg = (0, 0, 0, 0)
    if target is not None:
        if not P:
            raise ValueError("native kernel: a target needs a readout")
        _check("target", target, (M, B, T, P), f, contiguous=False, last_contiguous=True, fake=fake)
        _check("err", err, (M, B), f, fake=fake)
        tg = (0 if fake else target.data_ptr(), *target.stride()[:3])
    if fake:
        return
    sxm, sxb, sxt = x.stride()[:3]
    rc = _need().lane_fwd_mt(
        parts, T, M, B, I, H, P, feedback, residual, 1, T, x.data_ptr(), sxm, sxb, sxt,
        *map(_ptr, (w_ih, bias, w_hh, w_p, w_o, b_o, h0, c0, p0, keep, work, hs, cs, ys, hN, cN)), *tg, _ptr(err),
    )
    _status(rc, "the layer's forward pass")


def lane_backward_call(parts: int, dims: tuple[int, ...], work, w_ih, w_hh, w_p, w_o, c0, keep, d_hs, d_cs, d_ys,
                       d_hN, d_cN, dx, d_w_ih, d_bias, d_w_hh, d_peep, d_w_o, d_b_o, dh0, dc0, d_p0, room,
                       ydiff, d_err, *, fake: bool = False) -> None:
    """``lane_bwd_mt`` after checking every argument against ``dims``."""
    T, M, B, I, H, P, feedback, residual = dims
    f = torch.float32
    lanes = lane_count() or _need().lane_count()  # no kernel: _need raises
    Ix = I - P if feedback else I
    C = -(-B // lanes)
    _check("work", work, (M, C, T, I + 6 * H, lanes), f, fake=fake)
    _check("weight_ih", w_ih, (M, 4 * H, I), f, fake=fake)
    _check("weight_hh", w_hh, (M, 4 * H, H), f, fake=fake)
    _check("weight_peephole", w_p, (M, 3, H), f, optional=True, fake=fake)
    _check("head weight", w_o, (M, P, H), f, optional=not P, fake=fake)
    _check("c0", c0, (M, B, H), f, fake=fake)
    _check("keep", keep, (M, B, T, 1), f, optional=True, fake=fake)
    _check("grad hs", d_hs, (M, B, T, H), f, optional=True, fake=fake)
    _check("grad cs", d_cs, (M, B, T, H), f, optional=True, fake=fake)
    _check("grad ys", d_ys, (M, B, T, P), f, optional=True, fake=fake)
    _check("grad hN", d_hN, (M, B, H), f, optional=True, fake=fake)
    _check("grad cN", d_cN, (M, B, H), f, optional=True, fake=fake)
    _check("grad x", dx, (M, B, T, Ix), f, optional=True, fake=fake)
    _check("grad weight_ih", d_w_ih, (M, 4 * H, I), f, optional=True, fake=fake)
    _check("grad bias", d_bias, (M, 4 * H), f, optional=True, fake=fake)
    _check("grad weight_hh", d_w_hh, (M, 4 * H, H), f, optional=True, fake=fake)
    _check("grad weight_peephole", d_peep, (M, 3, H), f, optional=True, fake=fake)
    if d_peep is not None and w_p is None:
        raise ValueError("native kernel: grad weight_peephole without weight_peephole")
    if P == 0 and any(t is not None for t in (d_ys, d_w_o, d_b_o, ydiff, d_err)):
        raise ValueError("native kernel: readout gradients without a readout")
    _check("grad head weight", d_w_o, (M, P, H), f, optional=True, fake=fake)
    _check("grad head bias", d_b_o, (M, P), f, optional=True, fake=fake)
    _check("grad h0", dh0, (M, B, H), f, fake=fake)
    _check("grad c0", dc0, (M, B, H), f, fake=fake)
    _check("grad p0", d_p0, (M, B, P), f, optional=True, fake=fake)
    if d_p0 is not None and not feedback:
        raise ValueError("native kernel: grad p0 is only given when free running")
    n = max(1, min(parts, M))
    _check("room", room, (n, T, 5 * H + P, lanes), f, fake=fake)
    if not fake and room.data_ptr() % 64:
        raise ValueError("native kernel: room must be 64-byte aligned")
    if (ydiff is None) != (d_err is None):
        raise ValueError("native kernel: ydiff and grad err go together")
    _check("ydiff", ydiff, (M, B, T, P), f, optional=True, fake=fake)
    _check("grad err", d_err, (M, B), f, optional=True, fake=fake)
    if fake:
        return
    rc = _need().lane_bwd_mt(
        n, T, M, B, I, H, P, feedback, residual, 1, T,
        *map(_ptr, (work, w_ih, w_hh, w_p, w_o, c0, keep, d_hs, d_cs, d_ys, d_hN, d_cN,
                    dx, d_w_ih, d_bias, d_w_hh, d_peep, d_w_o, d_b_o, dh0, dc0, d_p0, room)),
        T * (5 * H + P), _ptr(ydiff), _ptr(d_err),
    )
    _status(rc, "the layer's backward pass")


def _seq_dtype(dtype: torch.dtype) -> None:
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"native kernel: the per-sequence kernels take float32 or float64, got {dtype}")


def _seq_fn(name: str, dtype: torch.dtype):
    _seq_dtype(dtype)
    return getattr(_need(), f"{name}_{'f32' if dtype == torch.float32 else 'f64'}")


def scan_forward_call(dims: tuple[int, int, int, int], xp, w_hh, w_p, h0, c0, keep, gates, hs, cs, tcs, *,
                      fake: bool = False) -> None:
    """``lstm_fwd_*`` (batch-major ``[M, B, T, .]`` buffers) after checking every argument."""
    T, M, B, H = dims
    d = xp.dtype
    _check("xp", xp, (M, B, T, 4 * H), d, fake=fake)
    _check("weight_hh", w_hh, (M, 4 * H, H), d, fake=fake)
    _check("weight_peephole", w_p, (M, 3, H), d, optional=True, fake=fake)
    _check("h0", h0, (M, B, H), d, fake=fake)
    _check("c0", c0, (M, B, H), d, fake=fake)
    _check("keep", keep, (M, B, T, 1), d, optional=True, fake=fake)
    for name, t, w in (("gates", gates, 4 * H), ("hs", hs, H), ("cs", cs, H), ("tcs", tcs, H)):
        _check(name, t, (M, B, T, w), d, fake=fake)
    _seq_dtype(d)
    if fake:
        return
    _status(_seq_fn("lstm_fwd", d)(T, M, B, H, 1, T, *map(_ptr, (xp, w_hh, w_p, h0, c0, keep, gates, hs, cs, tcs))), "the scan")


def scan_backward_call(dims: tuple[int, int, int, int], gates, cs, tcs, w_hh, w_p, c0, keep, d_hs, d_cs, hs, h0,
                       da, dh, dc, d_w_hh, d_peep, *, fake: bool = False) -> None:
    """``lstm_bwd_*`` after checking every argument (``dh, dc, d_w_hh, d_peep`` zero on entry)."""
    T, M, B, H = dims
    d = gates.dtype
    _check("gates", gates, (M, B, T, 4 * H), d, fake=fake)
    for name, t in (("cs", cs), ("tcs", tcs), ("hs", hs)):
        _check(name, t, (M, B, T, H), d, fake=fake)
    _check("weight_hh", w_hh, (M, 4 * H, H), d, fake=fake)
    _check("weight_peephole", w_p, (M, 3, H), d, optional=True, fake=fake)
    _check("c0", c0, (M, B, H), d, fake=fake)
    _check("h0", h0, (M, B, H), d, fake=fake)
    _check("keep", keep, (M, B, T, 1), d, optional=True, fake=fake)
    _check("grad hs", d_hs, (M, B, T, H), d, optional=True, fake=fake)
    _check("grad cs", d_cs, (M, B, T, H), d, optional=True, fake=fake)
    _check("grad gates", da, (M, B, T, 4 * H), d, fake=fake)
    _check("grad h0", dh, (M, B, H), d, fake=fake)
    _check("grad c0", dc, (M, B, H), d, fake=fake)
    _check("grad weight_hh", d_w_hh, (M, 4 * H, H), d, fake=fake)
    _check("grad weight_peephole", d_peep, (M, 3, H), d, optional=w_p is None, fake=fake)
    if w_p is None and d_peep is not None:
        raise ValueError("native kernel: grad weight_peephole without weight_peephole")
    _seq_dtype(d)
    if fake:
        return
    rc = _seq_fn("lstm_bwd", d)(
        T, M, B, H, 1, T, *map(_ptr, (gates, cs, tcs, w_hh, w_p, c0, keep, d_hs, d_cs, hs, h0, da, dh, dc, d_w_hh, d_peep))
    )
    _status(rc, "the scan's backward pass")


def rollout_forward_call(dims: tuple[int, ...], residual: bool, xs, p0, w_rec, w_p, w_o, b_o, gates, hs, cs, tcs, ps, *,
                         fake: bool = False) -> None:
    """``rollout_fwd_*`` (time-major ``[L, M, B, .]`` buffers) after checking every argument."""
    L, M, B, H, P = dims
    d = xs.dtype
    _check("xs", xs, (L, M, B, 4 * H), d, fake=fake)
    _check("p0", p0, (M, B, P), d, fake=fake)
    _check("weight_rec", w_rec, (M, 4 * H, H + P), d, fake=fake)
    _check("weight_peephole", w_p, (M, 3, H), d, optional=True, fake=fake)
    _check("head weight", w_o, (M, P, H), d, fake=fake)
    _check("head bias", b_o, (M, P), d, fake=fake)
    _check("gates", gates, (L, M, B, 4 * H), d, fake=fake)
    for name, t in (("hs", hs), ("cs", cs), ("tcs", tcs)):
        _check(name, t, (L, M, B, H), d, fake=fake)
    _check("ps", ps, (L, M, B, P), d, fake=fake)
    _seq_dtype(d)
    if fake:
        return
    rc = _seq_fn("rollout_fwd", d)(L, M, B, H, P, int(residual), *map(_ptr, (xs, p0, w_rec, w_p, w_o, b_o, gates, hs, cs, tcs, ps)))
    _status(rc, "the rollout")


def rollout_backward_call(dims: tuple[int, ...], residual: bool, gates, cs, tcs, w_rec, w_p, w_o, d_ps, da, gps, dh, dc, d_p0, *,
                          fake: bool = False) -> None:
    """``rollout_bwd_*`` after checking every argument (``dh, dc, d_p0`` zero on entry)."""
    L, M, B, H, P = dims
    d = gates.dtype
    _check("gates", gates, (L, M, B, 4 * H), d, fake=fake)
    _check("cs", cs, (L, M, B, H), d, fake=fake)
    _check("tcs", tcs, (L, M, B, H), d, fake=fake)
    _check("weight_rec", w_rec, (M, 4 * H, H + P), d, fake=fake)
    _check("weight_peephole", w_p, (M, 3, H), d, optional=True, fake=fake)
    _check("head weight", w_o, (M, P, H), d, fake=fake)
    _check("grad ps", d_ps, (L, M, B, P), d, fake=fake)
    _check("grad gates", da, (L, M, B, 4 * H), d, fake=fake)
    _check("gps", gps, (L, M, B, P), d, fake=fake)
    _check("grad h", dh, (M, B, H), d, fake=fake)
    _check("grad c", dc, (M, B, H), d, fake=fake)
    _check("grad p0", d_p0, (M, B, P), d, fake=fake)
    _seq_dtype(d)
    if fake:
        return
    rc = _seq_fn("rollout_bwd", d)(L, M, B, H, P, int(residual), *map(_ptr, (gates, cs, tcs, w_rec, w_p, w_o, d_ps, da, gps, dh, dc, d_p0)))
    _status(rc, "the rollout's backward pass")


def _lead(M: int, w_ih) -> tuple[int, ...]:
    """The leading dims of the weights: ``(M,)``, or none for a single model's 2-D ones."""
    return () if M == 1 and isinstance(w_ih, torch.Tensor) and w_ih.dim() == 2 else (M,)


def _check_seq_inputs(dims: tuple[int, ...], x, w_ih, w_hh, w_p, h0, c0, keep, w_o, fake: bool) -> tuple[int, ...]:
    """Checks the inputs both per-sequence layer calls take (in ``x``'s dtype, float32 or float64; T >= 1); returns the weights' leading dims."""
    T, M, B, I, H, P = dims
    d, lead = x.dtype, _lead(M, w_ih)
    _check("x", x, (M, B, T, I), d, fake=fake)
    _check("weight_ih", w_ih, (*lead, 4 * H, I), d, fake=fake)
    _check("weight_hh", w_hh, (*lead, 4 * H, H), d, fake=fake)
    _check("weight_peephole", w_p, (*lead, 3, H), d, optional=True, fake=fake)
    _check("h0", h0, (M, B, H), d, fake=fake)
    _check("c0", c0, (M, B, H), d, fake=fake)
    _check("keep", keep, (M, B, T, 1), d, optional=True, fake=fake)
    _check("head weight", w_o, (*lead, P, H), d, fake=fake)
    _seq_dtype(d)
    if T < 1:
        raise ValueError(f"native kernel: the per-sequence layer needs at least one step, got T={T}")
    return lead


def seq_forward_call(dims: tuple[int, ...], x, w_ih, bias, w_hh, w_p, h0, c0, keep, w_o, b_o, *,
                     fake: bool = False) -> tuple[torch.Tensor, ...]:
    """``seq_fwd_*``: projection, scan and readout of batch-major ``x`` ``[M, B, T, I]``: ``(ys, hN, cN, hs, cs, gates, tcs)``.

    Every input is checked first; the outputs are allocated here. The weights
    carry a leading ``[M]``, or for a single model (``M = 1``) may not; ``ys``,
    ``hN`` and ``cN`` then have no leading ``[M]`` either (the same memory).
    """
    T, M, B, I, H, P = dims
    d = x.dtype
    lead = _check_seq_inputs(dims, x, w_ih, w_hh, w_p, h0, c0, keep, w_o, fake)
    _check("bias", bias, (*lead, 4 * H), d, fake=fake)
    _check("head bias", b_o, (*lead, P), d, fake=fake)
    gates, hs, cs, tcs = x.new_empty(M, B, T, 4 * H), x.new_empty(M, B, T, H), x.new_empty(M, B, T, H), x.new_empty(M, B, T, H)
    rows = (*lead, B)
    ys, hN, cN = x.new_empty(*rows, T, P), x.new_empty(*rows, H), x.new_empty(*rows, H)
    if not fake:
        ptrs = map(_ptr, (x, w_ih, bias, w_hh, w_p, h0, c0, keep, w_o, b_o, gates, hs, cs, tcs, ys, hN, cN))
        _status(_seq_fn("seq_fwd", d)(T, M, B, I, H, P, *ptrs), "the per-sequence layer")
    return ys, hN, cN, hs, cs, gates, tcs


def seq_backward_call(dims: tuple[int, ...], x, w_ih, w_hh, w_p, h0, c0, keep, w_o, gates, hs, cs, tcs, d_ys, d_hN, d_cN,
                      need_dx: bool, *, fake: bool = False) -> tuple[torch.Tensor | None, ...]:
    """``seq_bwd_*``: ``(dx, d_weight_ih, d_bias, d_weight_hh, d_peephole, dh0, dc0, d_head_weight, d_head_bias)``.

    The gradients of :func:`seq_forward_call`'s inputs from those of its outputs
    (``d_ys``, ``d_hN``, ``d_cN``; each may be None: no gradient). Every input is
    checked first; the gradients are allocated here, in the shapes of their
    tensors (``dx`` only with ``need_dx``, ``d_peephole`` only with peepholes).
    """
    T, M, B, I, H, P = dims
    d = x.dtype
    lead = _check_seq_inputs(dims, x, w_ih, w_hh, w_p, h0, c0, keep, w_o, fake)
    _check("gates", gates, (M, B, T, 4 * H), d, fake=fake)
    for name, t in (("hs", hs), ("cs", cs), ("tcs", tcs)):
        _check(name, t, (M, B, T, H), d, fake=fake)
    rows = (*lead, B)
    _check("grad ys", d_ys, (*rows, T, P), d, optional=True, fake=fake)
    _check("grad hN", d_hN, (*rows, H), d, optional=True, fake=fake)
    _check("grad cN", d_cN, (*rows, H), d, optional=True, fake=fake)
    dx = x.new_empty(M, B, T, I) if need_dx else None
    d_w_ih, d_bias, d_w_hh = x.new_empty(*lead, 4 * H, I), x.new_empty(*lead, 4 * H), x.new_empty(*lead, 4 * H, H)
    d_peep = x.new_empty(*lead, 3, H) if w_p is not None else None
    dh0, dc0, d_w_o, d_b_o = x.new_empty(M, B, H), x.new_empty(M, B, H), x.new_empty(*lead, P, H), x.new_empty(*lead, P)
    if not fake:
        ptrs = map(_ptr, (x, w_ih, w_hh, w_p, h0, c0, keep, w_o, gates, hs, cs, tcs, d_ys, d_hN, d_cN, dx, d_w_ih, d_bias, d_w_hh,
                          d_peep, dh0, dc0, d_w_o, d_b_o))
        _status(_seq_fn("seq_bwd", d)(T, M, B, I, H, P, *ptrs), "the per-sequence layer's backward pass")
    return dx, d_w_ih, d_bias, d_w_hh, d_peep, dh0, dc0, d_w_o, d_b_o
