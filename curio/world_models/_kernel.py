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
#include <stdlib.h>
#include <string.h>

/* lets gcc if-convert (and so vectorise) the float compares of the clamps; no result changes */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-trapping-math")
#endif

/* float tanh through expf (glibc's tanhf costs several expf); exact enough for float32 */
static inline float tanh_f32(float x) { return 2.0f / (1.0f + expf(-2.0f * x)) - 1.0f; }

/* A branch-free expf (Cephes' polynomial, about 1 ulp) that gcc vectorises at -O3 without
   -ffast-math: the loops of the float kernels below apply it to whole rows of gates. */
static inline float vexp_f32(float x) {
    x = x < -87.0f ? -87.0f : x;
    x = x > 88.0f ? 88.0f : x;
    float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;  /* round to nearest */
    float r = x - n * 0.693359375f;
    r = r - n * -2.12194440e-4f;
    float p = 1.9875691500E-4f;
    p = p * r + 1.3981999507E-3f;
    p = p * r + 8.3334519073E-3f;
    p = p * r + 4.1665795894E-2f;
    p = p * r + 1.6666665459E-1f;
    p = p * r + 5.0000001201E-1f;
    p = p * r * r + r + 1.0f;
    int bits = ((int)n + 127) << 23;
    float s;
    memcpy(&s, &bits, sizeof s);
    return p * s;
}

/* The float kernels run on the block of the B sequences of one model at a time (contiguous
   [B, 4H] / [B, H] rows), with every inner loop over the gate or unit index and no
   reductions in it, so that gcc vectorises them: the recurrent matvec as a sum of the
   columns of W_hh (W_hh transposed once per call), the nonlinearities as one loop each. */
void lstm_fwd_f32(long T, long M, long B, long H, long ST, long SS, const float* xp, const float* whh,
                  const float* wp, const float* h0, const float* c0, const float* keep,
                  float* gates, float* hs, float* cs, float* tcs) {
    long G = 4 * H;
    float* wt = malloc(sizeof(float) * (size_t)(M * G * H + 3 * H + 4 * H));
    if (!wt) return;
    float* zp = wt + M * G * H;  /* zero peepholes */
    float* tmp = zp + 3 * H;
    for (long q = 0; q < 3 * H; ++q) zp[q] = 0.0f;
    for (long m = 0; m < M; ++m)
        for (long j = 0; j < G; ++j)
            for (long q = 0; q < H; ++q) wt[(m * H + q) * G + j] = whh[(m * G + j) * H + q];
    for (long t = 0; t < T; ++t) {
        for (long m = 0; m < M; ++m) {
            const float* restrict W = wt + m * H * G;
            const float* restrict P = wp ? wp + m * 3 * H : zp;
            for (long b = 0; b < B; ++b) {
                long s = m * B + b, r = t * ST + s * SS;
                const float* restrict hq = t ? hs + (r - ST) * H : h0 + s * H;
                const float* restrict cq = t ? cs + (r - ST) * H : c0 + s * H;
                float k = keep ? keep[r] : 1.0f;
                const float* restrict x = xp + r * G;
                float* restrict a = gates + r * G;
                float* restrict c = cs + r * H;
                float* restrict tc = tcs + r * H;
                float* restrict h = hs + r * H;
                float* restrict cp = tmp;
                for (long j = 0; j < G; ++j) a[j] = x[j];
                for (long q = 0; q < H; ++q) {
                    float hv = hq[q] * k;
                    const float* w = W + q * G;
                    for (long j = 0; j < G; ++j) a[j] += w[j] * hv;
                }
                for (long j = 0; j < H; ++j) {
                    cp[j] = cq[j] * k;
                    a[j] = -(a[j] + P[j] * cp[j]);
                    a[H + j] = -(a[H + j] + P[H + j] * cp[j]);
                    a[2 * H + j] = -2.0f * a[2 * H + j];
                }
                for (long j = 0; j < 3 * H; ++j) a[j] = 1.0f / (1.0f + vexp_f32(a[j]));
                for (long j = 0; j < H; ++j) {
                    float g = 2.0f * a[2 * H + j] - 1.0f;
                    a[2 * H + j] = g;
                    float cn = a[H + j] * cp[j] + a[j] * g;
                    c[j] = cn;
                    a[3 * H + j] = -(a[3 * H + j] + P[2 * H + j] * cn);
                    tc[j] = -2.0f * cn;
                }
                for (long j = 0; j < H; ++j) {
                    float o = 1.0f / (1.0f + vexp_f32(a[3 * H + j]));
                    float tcn = 2.0f / (1.0f + vexp_f32(tc[j])) - 1.0f;
                    a[3 * H + j] = o; tc[j] = tcn; h[j] = o * tcn;
                }
            }
        }
    }
    free(wt);
}

void lstm_bwd_f32(long T, long M, long B, long H, long ST, long SS, const float* gates, const float* cs,
                  const float* tcs, const float* whh, const float* wp, const float* c0,
                  const float* keep, const float* dhs, const float* dcs, const float* hs, const float* h0,
                  float* da, float* dh, float* dc, float* dwhh, float* dwp) {
    long G = 4 * H;
    float* buf = malloc(sizeof(float) * (size_t)(3 * H + 3 * H + 2 * H + H + H));
    if (!buf) return;
    float* zp = buf;          /* zero peepholes */
    float* zq = zp + 3 * H;   /* scratch for the peephole gradient when not wanted */
    float* zero = zq + 3 * H; /* zero dh/dc inputs */
    float* restrict nh = zero + 2 * H;
    float* restrict cp = nh + H;
    for (long q = 0; q < 8 * H; ++q) buf[q] = 0.0f;
    for (long t = T - 1; t >= 0; --t) {
        for (long m = 0; m < M; ++m) {
            const float* restrict W = whh + m * G * H;
            const float* restrict P = wp ? wp + m * 3 * H : zp;
            float* restrict Q = dwp ? dwp + m * 3 * H : zq;
            float* restrict DW = dwhh ? dwhh + m * G * H : NULL;  /* NULL: the caller computes it */
            for (long b = 0; b < B; ++b) {
                long s = m * B + b, r = t * ST + s * SS;
                const float* restrict a = gates + r * G;
                const float* restrict tc = tcs + r * H;
                const float* restrict cn = cs + r * H;
                const float* restrict cq = t ? cs + (r - ST) * H : c0 + s * H;
                const float* restrict hq = t ? hs + (r - ST) * H : h0 + s * H;
                const float* restrict ext_h = dhs ? dhs + r * H : zero;
                const float* restrict ext_c = dcs ? dcs + r * H : zero;
                float k = keep ? keep[r] : 1.0f;
                float* restrict d = da + r * G;
                float* restrict dhv = dh + s * H;
                float* restrict dcv = dc + s * H;
                for (long j = 0; j < H; ++j) {
                    float i = a[j], f = a[H + j], g = a[2 * H + j], o = a[3 * H + j];
                    float cpj = cq[j] * k;
                    float dhj = dhv[j] + ext_h[j];
                    float dao = dhj * tc[j] * o * (1.0f - o);
                    float dcj = dcv[j] + ext_c[j] + dhj * o * (1.0f - tc[j] * tc[j]);
                    dcj += dao * P[2 * H + j];
                    float dai = dcj * g * i * (1.0f - i);
                    float daf = dcj * cpj * f * (1.0f - f);
                    float dag = dcj * i * (1.0f - g * g);
                    float dcp = dcj * f + (dai * P[j] + daf * P[H + j]);
                    d[j] = dai; d[H + j] = daf; d[2 * H + j] = dag; d[3 * H + j] = dao;
                    dcv[j] = dcp * k;
                    Q[j] += dai * cpj; Q[H + j] += daf * cpj; Q[2 * H + j] += dao * cn[j];
                    cp[j] = hq[j] * k;  /* h(t-1) as read */
                    nh[j] = 0.0f;
                }
                for (long j = 0; j < G; ++j) {
                    float dj = d[j];
                    const float* restrict w = W + j * H;
                    for (long q = 0; q < H; ++q) nh[q] += dj * w[q];
                }
                if (DW)
                    for (long j = 0; j < G; ++j) {
                        float dj = d[j];
                        float* restrict dw = DW + j * H;
                        for (long q = 0; q < H; ++q) dw[q] += dj * cp[q];
                    }
                for (long q = 0; q < H; ++q) dhv[q] = nh[q] * k;
            }
        }
    }
    free(buf);
}

#define DEFINE_LSTM(T_, SUF, EXP, TANH)                                                              \
static T_ sig_##SUF(T_ x) { return (T_)1 / ((T_)1 + EXP(-x)); }                              \
void lstm_fwd_##SUF(long T, long M, long B, long H, long ST, long SS, const T_* xp, const T_* whh,            \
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
                const T_* hq = t ? hs + ((t - 1) * ST + s * SS) * H : h0 + s * H;              \
                const T_* cq = t ? cs + ((t - 1) * ST + s * SS) * H : c0 + s * H;              \
                T_ k = keep ? keep[t * ST + s * SS] : (T_)1;                                   \
                for (long j = 0; j < H; ++j) { hp[j] = hq[j] * k; cp[j] = cq[j] * k; }       \
                const T_* x = xp + (t * ST + s * SS) * G;                                      \
                T_* a = gates + (t * ST + s * SS) * G;                                         \
                for (long j = 0; j < G; ++j) {                                               \
                    T_ acc = x[j];                                                           \
                    const T_* w = W + j * H;                                                 \
                    for (long q = 0; q < H; ++q) acc += w[q] * hp[q];                        \
                    a[j] = acc;                                                              \
                }                                                                            \
                T_* c = cs + (t * ST + s * SS) * H;                                            \
                T_* tc = tcs + (t * ST + s * SS) * H;                                          \
                T_* h = hs + (t * ST + s * SS) * H;                                            \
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
void lstm_bwd_##SUF(long T, long M, long B, long H, long ST, long SS, const T_* gates, const T_* cs,          \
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
                long s = m * B + b, r = t * ST + s * SS;                                       \
                const T_* a = gates + r * G;                                                 \
                const T_* tc = tcs + r * H;                                                  \
                const T_* cq = t ? cs + ((t - 1) * ST + s * SS) * H : c0 + s * H;              \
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
                const T_* hq = t ? hs + ((t - 1) * ST + s * SS) * H : h0 + s * H;              \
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
        getattr(lib, f"lstm_fwd_{suf}").argtypes = [L] * 6 + [P] * 10
        getattr(lib, f"lstm_bwd_{suf}").argtypes = [L] * 6 + [P] * 16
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
