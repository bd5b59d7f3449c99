"""An optional compiled kernel for the LSTM recurrence (plain C, loaded through ctypes).

The peephole LSTM of the world model is tiny (10 cells): at batch 1 a Python
loop over time spends nearly all its time in per-operation overhead. This
module compiles (once, with the system C compiler, in about a second) a
forward and a backward loop through time written in plain C, caches the
shared library under ``$CURIO_KERNEL_CACHE`` (default
``~/.cache/curio/kernels``; compiler flags from ``$CURIO_KERNEL_CFLAGS``,
default ``-O3``), and calls it on the raw buffers of contiguous CPU
tensors. When no compiler is found, the compile fails, or
``CURIO_NO_KERNEL=1`` is set, :func:`kernel` returns ``None`` and the caller
falls back to its PyTorch loop (same results up to rounding).

The kernels compute exactly the recurrence of :func:`curio.world_models.lstm_scan`
(gate order i, f, g, o; peepholes on c(t-1) for i and f, on c(t) for o; the
state multiplied by ``keep`` before each step) and of
:func:`curio.world_models.lstm_rollout` (the free-running model, head
included). Everything that is one big
matmul (the input projection, the weight gradients) stays in PyTorch.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import torch

__all__ = ["kernel", "kernel_available"]

_SOURCE = r"""
#include <math.h>
#include <stddef.h>

/* float tanh through expf (glibc's tanhf costs several expf); exact enough for float32 */
static inline float tanh_f32(float x) { return 2.0f / (1.0f + expf(-2.0f * x)) - 1.0f; }

#define DEFINE_LSTM(T_, SUF, EXP, TANH)                                                              \
static T_ sig_##SUF(T_ x) { return (T_)1 / ((T_)1 + EXP(-x)); }                              \
void lstm_fwd_##SUF(long T, long M, long B, long H, const T_* xp, const T_* whh,            \
                    const T_* wp, const T_* h0, const T_* c0, const T_* keep,                \
                    T_* gates, T_* hs, T_* cs, T_* tcs) {                                    \
    long G = 4 * H;                                                                          \
    T_ hp[H], cp[H];                                                                         \
    for (long t = 0; t < T; ++t) {                                                           \
        for (long m = 0; m < M; ++m) {                                                       \
            const T_* W = whh + m * G * H;                                                   \
            const T_* P = wp ? wp + m * 3 * H : NULL;                                        \
            for (long b = 0; b < B; ++b) {                                                   \
                long s = m * B + b;                                                          \
                const T_* hq = t ? hs + ((t - 1) * M * B + s) * H : h0 + s * H;              \
                const T_* cq = t ? cs + ((t - 1) * M * B + s) * H : c0 + s * H;              \
                T_ k = keep ? keep[t * M * B + s] : (T_)1;                                   \
                for (long j = 0; j < H; ++j) { hp[j] = hq[j] * k; cp[j] = cq[j] * k; }       \
                const T_* x = xp + (t * M * B + s) * G;                                      \
                T_* a = gates + (t * M * B + s) * G;                                         \
                for (long j = 0; j < G; ++j) {                                               \
                    T_ acc = x[j];                                                           \
                    const T_* w = W + j * H;                                                 \
                    for (long q = 0; q < H; ++q) acc += w[q] * hp[q];                        \
                    a[j] = acc;                                                              \
                }                                                                            \
                T_* c = cs + (t * M * B + s) * H;                                            \
                T_* tc = tcs + (t * M * B + s) * H;                                          \
                T_* h = hs + (t * M * B + s) * H;                                            \
                for (long j = 0; j < H; ++j) {                                               \
                    T_ ai = a[j], af = a[H + j], ag = a[2 * H + j], ao = a[3 * H + j];       \
                    if (P) { ai += P[j] * cp[j]; af += P[H + j] * cp[j]; }                   \
                    T_ i = sig_##SUF(ai), f = sig_##SUF(af), g = TANH(ag);              \
                    T_ cn = f * cp[j] + i * g;                                               \
                    if (P) ao += P[2 * H + j] * cn;                                          \
                    T_ o = sig_##SUF(ao), tcn = TANH(cn);                                \
                    a[j] = i; a[H + j] = f; a[2 * H + j] = g; a[3 * H + j] = o;              \
                    c[j] = cn; tc[j] = tcn; h[j] = o * tcn;                                  \
                }                                                                            \
            }                                                                                \
        }                                                                                    \
    }                                                                                        \
}                                                                                            \
void lstm_bwd_##SUF(long T, long M, long B, long H, const T_* gates, const T_* cs,          \
                    const T_* tcs, const T_* whh, const T_* wp, const T_* c0,                \
                    const T_* keep, const T_* dhs, const T_* dcs, const T_* hs, const T_* h0, \
                    T_* da, T_* dh, T_* dc, T_* dwhh, T_* dwp) {                             \
    /* dh, dc: [M, B, H], dwhh [M, 4H, H], dwp [M, 3, H] (or NULL): zero on entry;          \
       on exit the gradients of h0, c0, W_hh and the peepholes */                           \
    long G = 4 * H;                                                                          \
    T_ nh[H], hp[H];                                                                         \
    for (long t = T - 1; t >= 0; --t) {                                                      \
        for (long m = 0; m < M; ++m) {                                                       \
            const T_* W = whh + m * G * H;                                                   \
            const T_* P = wp ? wp + m * 3 * H : NULL;                                        \
            for (long b = 0; b < B; ++b) {                                                   \
                long s = m * B + b, r = t * M * B + s;                                       \
                const T_* a = gates + r * G;                                                 \
                const T_* tc = tcs + r * H;                                                  \
                const T_* cq = t ? cs + ((t - 1) * M * B + s) * H : c0 + s * H;              \
                T_ k = keep ? keep[r] : (T_)1;                                               \
                T_* d = da + r * G;                                                          \
                T_* dhv = dh + s * H;                                                        \
                T_* dcv = dc + s * H;                                                        \
                for (long j = 0; j < H; ++j) {                                               \
                    T_ i = a[j], f = a[H + j], g = a[2 * H + j], o = a[3 * H + j];           \
                    T_ cp = cq[j] * k;                                                       \
                    T_ dhj = dhv[j] + (dhs ? dhs[r * H + j] : (T_)0);                        \
                    T_ dao = dhj * tc[j] * o * ((T_)1 - o);                                  \
                    T_ dcj = dcv[j] + (dcs ? dcs[r * H + j] : (T_)0)                         \
                             + dhj * o * ((T_)1 - tc[j] * tc[j]);                            \
                    if (P) dcj += dao * P[2 * H + j];                                        \
                    T_ dai = dcj * g * i * ((T_)1 - i);                                      \
                    T_ daf = dcj * cp * f * ((T_)1 - f);                                     \
                    T_ dag = dcj * i * ((T_)1 - g * g);                                      \
                    T_ dcp = dcj * f;                                                        \
                    if (P) dcp += dai * P[j] + daf * P[H + j];                               \
                    d[j] = dai; d[H + j] = daf; d[2 * H + j] = dag; d[3 * H + j] = dao;      \
                    dcv[j] = dcp * k;                                                        \
                    if (dwp) {                                                               \
                        T_* Q = dwp + m * 3 * H;                                             \
                        Q[j] += dai * cp; Q[H + j] += daf * cp;                              \
                        Q[2 * H + j] += dao * cs[r * H + j];                                 \
                    }                                                                        \
                }                                                                            \
                const T_* hq = t ? hs + ((t - 1) * M * B + s) * H : h0 + s * H;              \
                T_* DW = dwhh + m * G * H;                                                   \
                for (long q = 0; q < H; ++q) { nh[q] = 0; hp[q] = hq[q] * k; }               \
                for (long j = 0; j < G; ++j) {                                               \
                    T_ dj = d[j];                                                            \
                    const T_* w = W + j * H;                                                 \
                    T_* dw = DW + j * H;                                                     \
                    for (long q = 0; q < H; ++q) { nh[q] += dj * w[q]; dw[q] += dj * hp[q]; } \
                }                                                                            \
                for (long q = 0; q < H; ++q) dhv[q] = nh[q] * k;                             \
            }                                                                                \
        }                                                                                    \
    }                                                                                        \
}

DEFINE_LSTM(float, f32, expf, tanh_f32)
DEFINE_LSTM(double, f64, exp, tanh)
#define DEFINE_ROLLOUT(T_, SUF, EXP, TANH)                                                           \
void rollout_fwd_##SUF(long L, long M, long B, long H, long P, long residual,               \
                       const T_* xs, const T_* p0, const T_* wrec, const T_* wp,             \
                       const T_* wo, const T_* bo,                                           \
                       T_* gates, T_* hs, T_* cs, T_* tcs, T_* ps) {                         \
    long G = 4 * H, K = H + P;                                                               \
    T_ in[K];                                                                                \
    for (long t = 0; t < L; ++t) {                                                           \
        for (long m = 0; m < M; ++m) {                                                       \
            const T_* W = wrec + m * G * K;                                                  \
            const T_* Pw = wp ? wp + m * 3 * H : NULL;                                       \
            const T_* Wo = wo + m * P * H;                                                   \
            for (long b = 0; b < B; ++b) {                                                   \
                long s = m * B + b, r = t * M * B + s, r1 = r - M * B;                       \
                const T_* pin = t ? ps + r1 * P : p0 + s * P;                                \
                for (long q = 0; q < H; ++q) in[q] = t ? hs[r1 * H + q] : (T_)0;             \
                for (long q = 0; q < P; ++q) in[H + q] = pin[q];                             \
                const T_* x = xs + r * G;                                                    \
                T_* a = gates + r * G;                                                       \
                for (long j = 0; j < G; ++j) {                                               \
                    T_ acc = x[j];                                                           \
                    const T_* w = W + j * K;                                                 \
                    for (long q = 0; q < K; ++q) acc += w[q] * in[q];                        \
                    a[j] = acc;                                                              \
                }                                                                            \
                T_* h = hs + r * H;                                                          \
                for (long j = 0; j < H; ++j) {                                               \
                    T_ cp = t ? cs[r1 * H + j] : (T_)0;                                      \
                    T_ ai = a[j], af = a[H + j], ag = a[2 * H + j], ao = a[3 * H + j];       \
                    if (Pw) { ai += Pw[j] * cp; af += Pw[H + j] * cp; }                      \
                    T_ i = (T_)1 / ((T_)1 + EXP(-ai)), f = (T_)1 / ((T_)1 + EXP(-af));       \
                    T_ g = TANH(ag);                                                     \
                    T_ cn = f * cp + i * g;                                                  \
                    if (Pw) ao += Pw[2 * H + j] * cn;                                        \
                    T_ o = (T_)1 / ((T_)1 + EXP(-ao)), tcn = TANH(cn);                   \
                    a[j] = i; a[H + j] = f; a[2 * H + j] = g; a[3 * H + j] = o;              \
                    cs[r * H + j] = cn; tcs[r * H + j] = tcn; h[j] = o * tcn;                \
                }                                                                            \
                T_* pout = ps + r * P;                                                       \
                for (long j = 0; j < P; ++j) {                                               \
                    T_ acc = bo[m * P + j];                                                  \
                    for (long q = 0; q < H; ++q) acc += Wo[j * H + q] * h[q];                \
                    pout[j] = residual ? pin[j] + acc : acc;                                 \
                }                                                                            \
            }                                                                                \
        }                                                                                    \
    }                                                                                        \
}                                                                                            \
void rollout_bwd_##SUF(long L, long M, long B, long H, long P, long residual,               \
                       const T_* gates, const T_* cs, const T_* tcs, const T_* wrec,         \
                       const T_* wp, const T_* wo, const T_* dps,                            \
                       T_* da, T_* gps, T_* dh, T_* dc, T_* gc) {                            \
    /* dh, dc [M, B, H] and gc [M, B, P] zero on entry; gc ends as the gradient of p0 */    \
    long G = 4 * H, K = H + P;                                                               \
    T_ dhh[H], nx[K];                                                                        \
    for (long t = L - 1; t >= 0; --t) {                                                      \
        for (long m = 0; m < M; ++m) {                                                       \
            const T_* W = wrec + m * G * K;                                                  \
            const T_* Pw = wp ? wp + m * 3 * H : NULL;                                       \
            const T_* Wo = wo + m * P * H;                                                   \
            for (long b = 0; b < B; ++b) {                                                   \
                long s = m * B + b, r = t * M * B + s, r1 = r - M * B;                       \
                T_* gp = gps + r * P;                                                        \
                for (long j = 0; j < P; ++j) gp[j] = dps[r * P + j] + gc[s * P + j];         \
                for (long q = 0; q < H; ++q) dhh[q] = dh[s * H + q];                         \
                for (long j = 0; j < P; ++j)                                                 \
                    for (long q = 0; q < H; ++q) dhh[q] += gp[j] * Wo[j * H + q];            \
                const T_* a = gates + r * G;                                                 \
                const T_* tc = tcs + r * H;                                                  \
                T_* d = da + r * G;                                                          \
                for (long j = 0; j < H; ++j) {                                               \
                    T_ i = a[j], f = a[H + j], g = a[2 * H + j], o = a[3 * H + j];           \
                    T_ cp = t ? cs[r1 * H + j] : (T_)0;                                      \
                    T_ dhj = dhh[j];                                                         \
                    T_ dao = dhj * tc[j] * o * ((T_)1 - o);                                  \
                    T_ dcj = dc[s * H + j] + dhj * o * ((T_)1 - tc[j] * tc[j]);              \
                    if (Pw) dcj += dao * Pw[2 * H + j];                                      \
                    T_ dai = dcj * g * i * ((T_)1 - i);                                      \
                    T_ daf = dcj * cp * f * ((T_)1 - f);                                     \
                    T_ dag = dcj * i * ((T_)1 - g * g);                                      \
                    T_ dcp = dcj * f;                                                        \
                    if (Pw) dcp += dai * Pw[j] + daf * Pw[H + j];                            \
                    d[j] = dai; d[H + j] = daf; d[2 * H + j] = dag; d[3 * H + j] = dao;      \
                    dc[s * H + j] = dcp;                                                     \
                }                                                                            \
                for (long q = 0; q < K; ++q) nx[q] = 0;                                      \
                for (long j = 0; j < G; ++j) {                                               \
                    T_ dj = d[j];                                                            \
                    const T_* w = W + j * K;                                                 \
                    for (long q = 0; q < K; ++q) nx[q] += dj * w[q];                         \
                }                                                                            \
                for (long q = 0; q < H; ++q) dh[s * H + q] = nx[q];                          \
                for (long q = 0; q < P; ++q) gc[s * P + q] = nx[H + q] + (residual ? gp[q] : (T_)0); \
            }                                                                                \
        }                                                                                    \
    }                                                                                        \
}

DEFINE_ROLLOUT(float, f32, expf, tanh_f32)
DEFINE_ROLLOUT(double, f64, exp, tanh)
"""

_LOCK = threading.Lock()
_LIB: list = []  # [] not tried yet, [None] unavailable, [lib] loaded


def _cache_dir() -> Path:
    root = os.environ.get("CURIO_KERNEL_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "curio" / "kernels"


def _build() -> ctypes.CDLL | None:
    if os.environ.get("CURIO_NO_KERNEL", "") not in ("", "0"):
        return None
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return None
    flags = os.environ.get("CURIO_KERNEL_CFLAGS", "-O3").split()
    tag = hashlib.sha256((_SOURCE + " ".join(flags)).encode()).hexdigest()[:16]
    path = _cache_dir() / f"curio_lstm_{tag}.so"
    if not path.exists():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
                src = Path(tmp) / "lstm.c"
                src.write_text(_SOURCE)
                so = Path(tmp) / "lstm.so"
                subprocess.run([cc, *flags, "-shared", "-fPIC", "-std=c99", str(src), "-o", str(so), "-lm"],
                               check=True, capture_output=True, timeout=120)
                os.replace(so, path)  # atomic: concurrent builds are harmless
        except (OSError, subprocess.SubprocessError):
            return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        return None
    L, P = ctypes.c_long, ctypes.c_void_p
    for suf in ("f32", "f64"):
        getattr(lib, f"lstm_fwd_{suf}").argtypes = [L, L, L, L] + [P] * 10
        getattr(lib, f"lstm_bwd_{suf}").argtypes = [L, L, L, L] + [P] * 16
        getattr(lib, f"rollout_fwd_{suf}").argtypes = [L] * 6 + [P] * 11
        getattr(lib, f"rollout_bwd_{suf}").argtypes = [L] * 6 + [P] * 12
        for name in ("lstm_fwd", "lstm_bwd", "rollout_fwd", "rollout_bwd"):
            getattr(lib, f"{name}_{suf}").restype = None
    return lib


def kernel() -> ctypes.CDLL | None:
    """The loaded kernel library, or ``None`` where it cannot be built (the callers then use PyTorch).

    Examples:
        >>> lib = kernel()
        >>> lib is None or hasattr(lib, "lstm_fwd_f32")
        True
    """
    if not _LIB:
        with _LOCK:
            if not _LIB:
                _LIB.append(_build())
    return _LIB[0]


def kernel_available() -> bool:
    """Whether :func:`kernel` could be built and loaded here."""
    return kernel() is not None


def ptr(t: torch.Tensor | None) -> int | None:
    """The data pointer of a contiguous tensor, ``None`` for ``None``."""
    return None if t is None else t.data_ptr()
