/* The compiled kernel of curio's peephole LSTM (curio.world_models, the "native" backend).

   Built by `python -m curio.world_models.build_kernel` with -Wall -Wextra -Werror and loaded
   through ctypes; every pointer and size it gets has been checked by
   curio/world_models/_native.py. Every entry point returns 0, or -1 where it could not
   allocate its scratch memory (no buffer on the stack is sized by the model).

   All compute exactly the recurrence of curio.world_models.lstm_scan (gate order i, f, g, o;
   peepholes on c(t-1) for i and f, on c(t) for o; the state multiplied by `keep` before each
   step). */
#include <math.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

/* lets gcc if-convert the float compares of the portable clamps; no result changes */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-trapping-math")
#endif

/* float tanh through expf (glibc's tanhf costs several expf); exact enough for float32 */
static inline float tanh_f32(float x) { return 2.0f / (1.0f + expf(-2.0f * x)) - 1.0f; }

/* ---- float32: the whole layer, LANES sequences of one model per SIMD lane group ----
   GCC/Clang vector extensions: LANES floats per vector (one AVX-512 register, or one AVX2 one).
   A group's state lives in "lane layout" ([unit][lane]), so that every operation of the
   recurrence is one vector operation over LANES sequences with no tails, and each matvec
   broadcasts one weight per FMA. The input projection is done here too (no [.., 4H]
   buffer goes through memory), and the backward pass sums the weight and bias gradients
   itself. Models m0 <= m < m1 only: callers may split the models across threads (each
   model's result is the same whichever thread runs it). An optional linear readout
   (the world model's head) is fused in as well. */
#if defined(__AVX512F__)
#define LANES 16
#else
#define LANES 8
#endif
long lane_count(void) { return LANES; }
typedef float vf __attribute__((vector_size(4 * LANES)));
typedef int vi __attribute__((vector_size(4 * LANES)));

static inline vf vsplat(float x) { vf v = {0}; return v + x; }
/* n vectors of heap scratch (64-byte aligned), or NULL */
static vf* vf_alloc(long n) {
    void* p = NULL;
    if (n < 1) n = 1;
    if (posix_memalign(&p, 64, (size_t)n * sizeof(vf)) != 0) return NULL;
    return (vf*)p;
}
#if defined(__AVX512F__) || defined(__AVX__)
#include <immintrin.h>
#endif
/* x clamped to [lo, hi]; NaN stays NaN (max/min return their second operand on NaN) */
static inline vf vclamp(vf x, float lo, float hi) {
#if defined(__AVX512F__)
    return (vf)_mm512_min_ps(_mm512_set1_ps(hi), _mm512_max_ps(_mm512_set1_ps(lo), (__m512)x));
#elif defined(__AVX__)
    return (vf)_mm256_min_ps(_mm256_set1_ps(hi), _mm256_max_ps(_mm256_set1_ps(lo), (__m256)x));
#else
    vi m = x < lo;  /* false for NaN: a NaN stays NaN */
    x = (vf)(((vi)vsplat(lo) & m) | ((vi)x & ~m));
    m = x > hi;
    return (vf)(((vi)vsplat(hi) & m) | ((vi)x & ~m));
#endif
}
/* Lane l <-> p[l * stride] for l < nb (lanes past nb read as 0, never written): the
   hardware gather / scatter where there is one and the offsets fit its 32-bit indices
   (scalar copies into a vector's lanes go through memory and stall the loads after them) */
typedef struct {
    long stride, nb, hw;
#if defined(__AVX512F__)
    __m512i idx; __mmask16 k;
#elif defined(__AVX2__)
    __m256i idx, k;
#endif
} lanesel;
static inline lanesel lanes_of(long stride, long nb) {
    lanesel g;
    g.stride = stride; g.nb = nb;
    g.hw = stride >= 0 && stride * (LANES - 1) < 2147483647L;
#if defined(__AVX512F__)
    g.idx = _mm512_mullo_epi32(_mm512_set1_epi32((int)stride), _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15));
    g.k = (__mmask16)(nb >= 16 ? 0xFFFF : (1u << nb) - 1);
#elif defined(__AVX2__)
    g.idx = _mm256_mullo_epi32(_mm256_set1_epi32((int)stride), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    g.k = _mm256_cmpgt_epi32(_mm256_set1_epi32((int)nb), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
#else
    g.hw = 0;
#endif
    return g;
}
static inline vf vgather(const float* p, const lanesel* g) {
#if defined(__AVX512F__)
    if (g->hw) return (vf)_mm512_mask_i32gather_ps(_mm512_setzero_ps(), g->k, g->idx, p, 4);
#elif defined(__AVX2__)
    if (g->hw) return (vf)_mm256_mask_i32gather_ps(_mm256_setzero_ps(), p, g->idx, _mm256_castsi256_ps(g->k), 4);
#endif
    vf v = {0};
    for (long l = 0; l < g->nb; ++l) v[l] = p[l * g->stride];
    return v;
}
static inline void vscatter(float* p, const lanesel* g, vf v) {
#if defined(__AVX512F__)
    if (g->hw) { _mm512_mask_i32scatter_ps(p, g->k, g->idx, (__m512)v, 4); return; }
#endif
    for (long l = 0; l < g->nb; ++l) p[l * g->stride] = v[l];
}

/* A branch-free expf (Cephes' polynomial, about 1 ulp), lane-wise */
static inline vf vexp(vf x) {
    x = vclamp(x, -87.0f, 88.0f);
    vf n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;  /* round to nearest */
    vf r = x - n * 0.693359375f;
    r = r - n * -2.12194440e-4f;
    vf p = vsplat(1.9875691500E-4f);
    p = p * r + 1.3981999507E-3f;
    p = p * r + 8.3334519073E-3f;
    p = p * r + 4.1665795894E-2f;
    p = p * r + 1.6666665459E-1f;
    p = p * r + 5.0000001201E-1f;
    p = p * r * r + r + 1.0f;
    vi bits = (__builtin_convertvector(n, vi) + 127) << 23;
    return p * (vf)bits;
}
static inline vf vsig(vf x) { return 1.0f / (1.0f + vexp(-x)); }
static inline vf vtanh(vf x) { return 2.0f / (1.0f + vexp(-2.0f * x)) - 1.0f; }

/* out[j] += sum_q W[j * ld + q] v[q] for j < n, q < m: eight independent FMA chains, one
   broadcast weight each */
static inline void matvec(long n, long m, const float* W, long ld, const vf* v, vf* out) {
    long j = 0;
    for (; j + 8 <= n; j += 8) {
        vf s[8];
        for (int u = 0; u < 8; ++u) s[u] = out[j + u];
        for (long q = 0; q < m; ++q) {
            vf x = v[q];
            for (int u = 0; u < 8; ++u) s[u] += W[(j + u) * ld + q] * x;
        }
        for (int u = 0; u < 8; ++u) out[j + u] = s[u];
    }
    for (; j < n; ++j) {  /* the rest: four chains over q */
        vf s0 = out[j], s1 = {0}, s2 = {0}, s3 = {0};
        const float* w = W + j * ld;
        long q = 0;
        for (; q + 4 <= m; q += 4) { s0 += w[q] * v[q]; s1 += w[q + 1] * v[q + 1]; s2 += w[q + 2] * v[q + 2]; s3 += w[q + 3] * v[q + 3]; }
        for (; q < m; ++q) s0 += w[q] * v[q];
        out[j] = (s0 + s1) + (s2 + s3);
    }
}

/* out[q] = sum_j W[j * ld + q] d[j] for q < m, j < n (the transposed product) */
static inline void matvec_t(long n, long m, const float* W, long ld, const vf* d, vf* out) {
    long q = 0;
    for (; q + 8 <= m; q += 8) {
        vf s[8] = {0};
        for (long j = 0; j < n; ++j) {
            vf x = d[j];
            for (int u = 0; u < 8; ++u) s[u] += W[j * ld + q + u] * x;
        }
        for (int u = 0; u < 8; ++u) out[q + u] = s[u];
    }
    for (; q < m; ++q) {  /* the rest: four chains over j */
        vf s0 = {0}, s1 = {0}, s2 = {0}, s3 = {0};
        const float* w = W + q;
        long j = 0;
        for (; j + 4 <= n; j += 4) {
            s0 += w[j * ld] * d[j]; s1 += w[(j + 1) * ld] * d[j + 1];
            s2 += w[(j + 2) * ld] * d[j + 2]; s3 += w[(j + 3) * ld] * d[j + 3];
        }
        for (; j < n; ++j) s0 += w[j * ld] * d[j];
        out[q] = (s0 + s1) + (s2 + s3);
    }
}

/* group-step block of `work` (K = I + H vectors of inputs, then 5H): the inputs as read
   [x; h(t-1) * keep], gates i, f, g, o after their nonlinearities, c. tanh(c) and h are
   recomputed in the backward pass instead (79 vectors a block, not 99: a stack's blocks
   outgrow the L2 cache, and the smaller they are the less of them does). */
#define BLOCK(I, H) ((I) + (H) + 5 * (H))

/* Asks for the cache lines l0 <= l < l1 of the block at p ahead of their use. The backward
   pass reads `work` block by block down from its end; a stack's `work` outgrows the L2 cache
   (4.5 MB for 10 models of a batch of 16), and without this it waits on each block's loads.
   Only a hint: no result depends on it. */
static inline void prefetch_lines(const char* p, long l0, long l1) {
    for (long l = l0; l < l1; ++l) __builtin_prefetch(p + 64 * l, 0, 3);
}

/* Rows r = t * ST + s * SS of sequence s = m * B + b (keep, hs, cs, ys and their gradients);
   x row (m, b, t) at x + m * sxm + b * sxb + t * sxt (features contiguous).
   hs, cs [rows, H] are written where not NULL; with a readout (wo [M, P, H], bo [M, P]) the
   predictions ys [rows, P] = wo h + bo (+ the pose input, the last P inputs, where `residual`);
   hN, cN [M, B, H]
   get the state after the last step. Free running (`feedback`, needs the readout): x holds
   only the first I - P features of each step; the last P inputs of step t are the
   prediction of step t - 1 (p0 [M, B, P] at t = 0). With targets `tg` (row (m, b, t) at
   tg + m * stm + b * stb + t * stt, P contiguous; needs the readout) ys gets the differences
   prediction - target instead, and err [M, B] each sequence's sum of their squares. */
static int lane_fwd(long T, long B, long I, long H, long P, long feedback, long residual, long ST, long SS,
              long m0, long m1, const float* x, long sxm, long sxb, long sxt, const float* wih, const float* bias,
              const float* whh, const float* wp, const float* wo, const float* bo,
              const float* h0, const float* c0, const float* p0, const float* keep,
              vf* work, float* hs, float* cs, float* ys, float* hN, float* cN,
              const float* tg, long stm, long stb, long stt, float* err) {
    long G = 4 * H, K = I + H, C = (B + LANES - 1) / LANES, NB = BLOCK(I, H), Ix = feedback ? I - P : I;
    long P1 = P > 0 ? P : 1;
    vf* scratch = vf_alloc(2 * H + 2 * P1);
    if (!scratch) return -1;
    vf *cp = scratch, *hn = cp + H, *y = hn + H, *pc = y + P1, sq, zero = vsplat(0.0f);
    for (long m = m0; m < m1; ++m) {
        const float* Wi = wih + m * G * I;
        const float* Wh = whh + m * G * H;
        const float* bm = bias + m * G;
        const float* Pw = wp ? wp + m * 3 * H : NULL;
        const float* Wo = wo ? wo + m * P * H : NULL;
        for (long c = 0; c < C; ++c) {
            long b0 = c * LANES, nb = B - b0 < LANES ? B - b0 : LANES, s0 = m * B + b0;
            lanesel gx = lanes_of(sxb, nb), gk = lanes_of(SS, nb), gy = lanes_of(SS * P, nb), gh = lanes_of(SS * H, nb);
            lanesel gt = lanes_of(stb, nb);
            for (long q = 0; q < H; ++q) { hn[q] = zero; cp[q] = zero; }
            for (long l = 0; l < nb; ++l)
                for (long q = 0; q < H; ++q) { hn[q][l] = h0[(s0 + l) * H + q]; cp[q][l] = c0[(s0 + l) * H + q]; }
            if (feedback) {
                for (long o = 0; o < P; ++o) pc[o] = zero;
                for (long l = 0; l < nb; ++l)
                    for (long o = 0; o < P; ++o) pc[o][l] = p0[(s0 + l) * P + o];
            }
            sq = zero;
            for (long t = 0; t < T; ++t) {
                vf* in = work + ((m * C + c) * T + t) * NB;
                vf* hp = in + I;
                vf* a = in + K; vf* cn = a + G; vf* h = hn;
                long r0 = t * ST + s0 * SS;
                vf k = vsplat(1.0f);
                if (keep) k = vgather(keep + r0, &gk);
                for (long q = 0; q < H; ++q) { hp[q] = hn[q] * k; cp[q] *= k; }
                {
                    const float* xr = x + m * sxm + b0 * sxb + t * sxt;
                    for (long i = 0; i < Ix; ++i) in[i] = vgather(xr + i, &gx);
                }
                if (feedback) for (long o = 0; o < P; ++o) in[Ix + o] = pc[o];
                for (long j = 0; j < G; ++j) a[j] = vsplat(bm[j]);
                matvec(G, I, Wi, I, in, a);
                matvec(G, H, Wh, H, hp, a);
                vf* wahead = (m * C + c) * T + t + 2 < m1 * C * T ? in + 2 * NB : NULL;
                long w_lines = (long)(NB * sizeof(vf) / 64), w_per = (w_lines + H - 1) / H;
                for (long j = 0; j < H; ++j) {
                    if (wahead) for (long l = j * w_per; l < (j + 1) * w_per && l < w_lines; ++l) __builtin_prefetch((char*)wahead + 64 * l, 1, 3);
                    vf ai = a[j], af = a[H + j], ao = a[3 * H + j];
                    if (Pw) { ai += Pw[j] * cp[j]; af += Pw[H + j] * cp[j]; }
                    vf i = vsig(ai), f = vsig(af), g = vtanh(a[2 * H + j]);
                    vf cj = f * cp[j] + i * g;
                    if (Pw) ao += Pw[2 * H + j] * cj;
                    vf o = vsig(ao), tcj = vtanh(cj), hj = o * tcj;
                    a[j] = i; a[H + j] = f; a[2 * H + j] = g; a[3 * H + j] = o;
                    cn[j] = cj;
                    hn[j] = hj; cp[j] = cj;
                }
                if (Wo) {
                    for (long o = 0; o < P; ++o) y[o] = vsplat(bo[m * P + o]);
                    matvec(P, H, Wo, H, h, y);
                    if (residual) for (long o = 0; o < P; ++o) y[o] += in[I - P + o];
                    if (feedback) for (long o = 0; o < P; ++o) pc[o] = y[o];
                    if (tg) {  /* lanes past nb compare with 0 and are not read */
                        const float* tr = tg + m * stm + b0 * stb + t * stt;
                        for (long o = 0; o < P; ++o) { y[o] -= vgather(tr + o, &gt); sq += y[o] * y[o]; }
                    }
                    for (long o = 0; o < P; ++o) vscatter(ys + r0 * P + o, &gy, y[o]);
                }
                if (hs) for (long q = 0; q < H; ++q) {
                    vscatter(hs + r0 * H + q, &gh, h[q]);
                    vscatter(cs + r0 * H + q, &gh, cn[q]);
                }
            }
            for (long l = 0; l < nb; ++l)
                for (long q = 0; q < H; ++q) { hN[(s0 + l) * H + q] = hn[q][l]; cN[(s0 + l) * H + q] = cp[q][l]; }
            if (tg) for (long l = 0; l < nb; ++l) err[s0 + l] = sq[l];
        }
    }
    free(scratch);
    return 0;
}

/* sum over lanes */
static inline float vsum(vf v) {
    float s = 0.0f;
    for (long l = 0; l < LANES; ++l) s += v[l];
    return s;
}

/* out[j * ldo + q] += sum_t sum_lanes d_t[j] * in_t[q] for j < n, q < m: a weight gradient
   of one group, register-blocked 4 x 4 over (j, q) (fixed trip counts, so that the 16
   accumulators stay in registers); d_t = d + t * ldd, in_t = in + t * ldi */
static void outer_sum(long T, long n, long m, const vf* d, long ldd, const vf* in, long ldi, float* out, long ldo) {
    long j = 0;
    for (; j + 4 <= n; j += 4) {
        long q = 0;
        for (; q + 4 <= m; q += 4) {
            vf s[4][4] = {{{0}}};
            for (long t = 0; t < T; ++t) {
                const vf* dt = d + t * ldd + j;
                const vf* it = in + t * ldi + q;
                for (int u = 0; u < 4; ++u)
                    for (int v = 0; v < 4; ++v) s[u][v] += dt[u] * it[v];
            }
            for (int u = 0; u < 4; ++u)
                for (int v = 0; v < 4; ++v) out[(j + u) * ldo + q + v] += vsum(s[u][v]);
        }
        for (; q < m; ++q) {
            vf s[4] = {0};
            for (long t = 0; t < T; ++t)
                for (int u = 0; u < 4; ++u) s[u] += d[t * ldd + j + u] * in[t * ldi + q];
            for (int u = 0; u < 4; ++u) out[(j + u) * ldo + q] += vsum(s[u]);
        }
    }
    for (; j < n; ++j) {  /* rows left over (n not a multiple of 4) */
        long q = 0;
        for (; q + 4 <= m; q += 4) {
            vf s[4] = {0};
            for (long t = 0; t < T; ++t)
                for (int v = 0; v < 4; ++v) s[v] += d[t * ldd + j] * in[t * ldi + q + v];
            for (int v = 0; v < 4; ++v) out[j * ldo + q + v] += vsum(s[v]);
        }
        for (; q < m; ++q) {
            vf s = {0};
            for (long t = 0; t < T; ++t) s += d[t * ldd + j] * in[t * ldi + q];
            out[j * ldo + q] += vsum(s);
        }
    }
}

/* Writes (does not accumulate) dx ([M, B, T, I] contiguous, or NULL), dwih [M, 4H, I],
   dbias [M, 4H], dwhh [M, 4H, H], dwp [M, 3, H], dwo [M, P, H], dbo [M, P] (each may be
   NULL), dh0 and dc0 [M, B, H], dp0 [M, B, P] (free running, may be NULL). Incoming gradients
   (each may be NULL): dhs, dcs [rows, H], dys [rows, P], dhN, dcN [M, B, H]; or, for a forward
   pass with targets, derr [M, B] (that of err) with ydiff [rows, P] (its ys): then
   dys = 2 derr ydiff. dbuf: room for one group's gradients, [T, 5H + P] vectors. dx is
   [M, B, T, I - P] when free running. */
static int lane_bwd(long T, long B, long I, long H, long P, long feedback, long residual, long ST, long SS,
              long m0, long m1, const vf* work, const float* wih, const float* whh, const float* wp,
              const float* wo, const float* c0, const float* keep, const float* dhs, const float* dcs,
              const float* dys, const float* dhN, const float* dcN,
              float* dx, float* dwih, float* dbias, float* dwhh, float* dwp, float* dwo, float* dbo,
              float* dh0, float* dc0, float* dp0, vf* dbuf, const float* ydiff, const float* derr) {
    long G = 4 * H, K = I + H, C = (B + LANES - 1) / LANES, NB = BLOCK(I, H), Ix = feedback ? I - P : I;
    long P1 = P > 0 ? P : 1, NS = G * K + G + 3 * H + P * H + P;
    vf* scratch = vf_alloc(P1 + 3 * H + 5 * H + K + 1);
    float* sums = malloc((size_t)NS * sizeof(float));  /* d[W_ih W_hh] [G, K], bias, peepholes, W_o, b_o */
    if (!scratch || !sums) { free(scratch); free(sums); return -1; }
    vf* gp = scratch;  /* free running: the gradient of the pose input of step t + 1 (the prediction of t) */
    vf *dP = gp + P1, *dh = dP + 3 * H, *dc = dh + H, *cq = dc + H, *tc = cq + H, *nx = tc + H, *one = nx + K;
    vf zero = vsplat(0.0f);
    one[0] = vsplat(1.0f);
    for (long m = m1 - 1; m >= m0; --m) {  /* last written first: its state is still in cache */
        const float* Wi = wih + m * G * I;
        const float* Wh = whh + m * G * H;
        const float* Pw = wp ? wp + m * 3 * H : NULL;
        const float* Wo = wo ? wo + m * P * H : NULL;
        float* sW = sums; float* sB = sW + G * K; float* sP = sB + G; float* sO = sP + 3 * H; float* sOb = sO + P * H;
        for (long j = 0; j < NS; ++j) sums[j] = 0.0f;
        for (long j = 0; j < 3 * H; ++j) dP[j] = zero;
        for (long c = C - 1; c >= 0; --c) {
            long b0 = c * LANES, nb = B - b0 < LANES ? B - b0 : LANES, s0 = m * B + b0;
            const vf* grp = work + (m * C + c) * T * NB;
            lanesel gk = lanes_of(SS, nb), gy = lanes_of(SS * P, nb), gh = lanes_of(SS * H, nb), gx = lanes_of(T * Ix, nb);
            vf* Y = dbuf + T * G;  /* the readout's gradients [T, P] */
            vf* Hs = Y + T * P;    /* h, recomputed [T, H] */
            for (long q = 0; q < H; ++q) { dh[q] = zero; dc[q] = zero; }
            if (dhN) for (long l = 0; l < nb; ++l) for (long q = 0; q < H; ++q) dh[q][l] = dhN[(s0 + l) * H + q];
            if (dcN) for (long l = 0; l < nb; ++l) for (long q = 0; q < H; ++q) dc[q][l] = dcN[(s0 + l) * H + q];
            for (long o = 0; o < P; ++o) gp[o] = zero;
            vf we = zero;  /* 2 derr: dys = we * ydiff */
            if (derr) for (long l = 0; l < nb; ++l) we[l] = 2.0f * derr[s0 + l];
            for (long t = T - 1; t >= 0; --t) {
                const vf* in = grp + t * NB;
                const vf* a = in + K; const vf* cn = a + G;
                /* the block read two steps on, its lines asked for a few at a time across the gate loop
                   (a burst of them would stall on the core's few outstanding misses) */
                const char* ahead = (m * C + c) * T + t - 2 >= m0 * C * T ? (const char*)(in - 2 * NB) : NULL;
                long ahead_lines = (long)(NB * sizeof(vf) / 64), ahead_per = (ahead_lines + H - 1) / H;
                /* likewise the rows of the readout's gradient (or differences) four steps on, one line
                   or two of each lane's row (the gathers below would wait on them) */
                const float* yrows = derr ? ydiff : dys;
                const float* yahead = Wo && yrows && t >= 4 ? yrows + ((t - 4) * ST + s0 * SS) * P : NULL;
                long y_per = (nb + H - 1) / H;
                for (long q = 0; q < H; ++q) tc[q] = vtanh(cn[q]);
                if (Wo) for (long q = 0; q < H; ++q) Hs[t * H + q] = a[3 * H + q] * tc[q];
                vf* D = dbuf + t * G;
                long r0 = t * ST + s0 * SS;
                vf k = vsplat(1.0f);
                if (keep) k = vgather(keep + r0, &gk);
                if (t) {
                    const vf* pc = in - NB + K + G;  /* c(t-1) */
                    for (long q = 0; q < H; ++q) cq[q] = pc[q] * k;
                } else {
                    for (long q = 0; q < H; ++q) cq[q] = zero;
                    for (long l = 0; l < nb; ++l)
                        for (long q = 0; q < H; ++q) cq[q][l] = c0[(s0 + l) * H + q] * k[l];
                }
                if (dhs) for (long q = 0; q < H; ++q) dh[q] += vgather(dhs + r0 * H + q, &gh);
                if (dcs) for (long q = 0; q < H; ++q) dc[q] += vgather(dcs + r0 * H + q, &gh);
                if (Wo) {
                    vf* Yt = Y + t * P;
                    for (long o = 0; o < P; ++o) Yt[o] = zero;
                    if (dys) for (long o = 0; o < P; ++o) Yt[o] = vgather(dys + r0 * P + o, &gy);
                    if (derr) for (long o = 0; o < P; ++o) Yt[o] = we * vgather(ydiff + r0 * P + o, &gy);
                    if (feedback) for (long o = 0; o < P; ++o) Yt[o] += gp[o];
                    matvec_t(P, H, Wo, H, Yt, nx);
                    for (long q = 0; q < H; ++q) dh[q] += nx[q];
                }
                for (long j = 0; j < H; ++j) {
                    if (ahead) prefetch_lines(ahead, j * ahead_per, (j + 1) * ahead_per < ahead_lines ? (j + 1) * ahead_per : ahead_lines);
                    if (yahead)
                        for (long l = j * y_per; l < (j + 1) * y_per && l < nb; ++l) {
                            __builtin_prefetch(yahead + l * SS * P, 0, 3);
                            __builtin_prefetch(yahead + l * SS * P + P - 1, 0, 3);
                        }
                    vf i = a[j], f = a[H + j], g = a[2 * H + j], o = a[3 * H + j], tcj = tc[j], dhj = dh[j];
                    vf dao = dhj * tcj * o * (1.0f - o);
                    vf dcj = dc[j] + dhj * o * (1.0f - tcj * tcj);
                    if (Pw) dcj += dao * Pw[2 * H + j];
                    vf dai = dcj * g * i * (1.0f - i);
                    vf daf = dcj * cq[j] * f * (1.0f - f);
                    vf dag = dcj * i * (1.0f - g * g);
                    vf dcp = dcj * f;
                    if (Pw) dcp += dai * Pw[j] + daf * Pw[H + j];
                    D[j] = dai; D[H + j] = daf; D[2 * H + j] = dag; D[3 * H + j] = dao;
                    dc[j] = dcp * k;
                    dP[j] += dai * cq[j]; dP[H + j] += daf * cq[j]; dP[2 * H + j] += dao * cn[j];
                }
                /* the gradients of the inputs as read: h(t-1) (and x where wanted) = W^T D */
                if (dx) matvec_t(G, Ix, Wi, I, D, nx);
                if (feedback) matvec_t(G, P, Wi + Ix, I, D, nx + Ix);
                matvec_t(G, H, Wh, H, D, nx + I);
                for (long q = 0; q < H; ++q) dh[q] = nx[I + q] * k;
                if (dx && residual && !feedback && Wo)  /* the pose input, added to the prediction */
                    for (long o = 0; o < P; ++o) nx[I - P + o] += Y[t * P + o];
                if (dx) for (long q = 0; q < Ix; ++q) vscatter(dx + (s0 * T + t) * Ix + q, &gx, nx[q]);
                if (feedback)  /* the pose input is the last prediction: its gradient goes on to step t - 1 */
                    for (long o = 0; o < P; ++o) gp[o] = nx[Ix + o] + (residual ? dbuf[T * G + t * P + o] : zero);
            }
            outer_sum(T, G, K, dbuf, G, grp, NB, sW, K);  /* d[W_ih W_hh] += D [x; h(t-1)]^T */
            outer_sum(T, G, 1, dbuf, G, one, 0, sB, 1);   /* d bias += D */
            if (Wo) {
                outer_sum(T, P, H, Y, P, Hs, H, sO, H);  /* d W_o += dy h^T */
                outer_sum(T, P, 1, Y, P, one, 0, sOb, 1);
            }
            for (long l = 0; l < nb; ++l)
                for (long q = 0; q < H; ++q) { dh0[(s0 + l) * H + q] = dh[q][l]; dc0[(s0 + l) * H + q] = dc[q][l]; }
            if (feedback && dp0)
                for (long l = 0; l < nb; ++l)
                    for (long o = 0; o < P; ++o) dp0[(s0 + l) * P + o] = gp[o][l];
        }
        for (long j = 0; j < 3 * H; ++j) sP[j] = vsum(dP[j]);
        for (long j = 0; j < G; ++j) {
            if (dwih) for (long q = 0; q < I; ++q) dwih[(m * G + j) * I + q] = sW[j * K + q];
            if (dwhh) for (long q = 0; q < H; ++q) dwhh[(m * G + j) * H + q] = sW[j * K + I + q];
            if (dbias) dbias[m * G + j] = sB[j];
        }
        if (dwp) for (long j = 0; j < 3 * H; ++j) dwp[m * 3 * H + j] = sP[j];
        if (dwo) for (long j = 0; j < P * H; ++j) dwo[m * P * H + j] = sO[j];
        if (dbo) for (long j = 0; j < P; ++j) dbo[m * P + j] = sOb[j];
    }
    free(scratch);
    free(sums);
    return 0;
}

/* ---- the models of a stack on several threads ----
   A small pool of persistent worker threads: a call hands out parts [m0, m1) of the models
   and runs part 0 itself. Between calls the workers spin for at most POOL_SPIN_NS (a training
   step calls the kernel twice within a millisecond or so), then sleep on a condition
   variable: an idle process uses no CPU. One call at a time uses the pool (`busy`); a call
   made while another holds it runs all its models on its own thread. Each model's arithmetic
   is the same whichever thread runs it, so the results never depend on the split. A forked
   child starts with an empty pool (pthread_atfork). */
#include <pthread.h>
#include <sched.h>
#include <stdint.h>
#include <time.h>
#define POOL_MAX 64
#ifndef POOL_WAIT_SPIN_NS
#define POOL_WAIT_SPIN_NS 20000L  /* 20 us */
#endif
#ifndef POOL_SPIN_NS
#define POOL_SPIN_NS 200000L  /* 0.2 ms */
#endif
typedef int (*part_fn)(const void* ctx, long m0, long m1, long part);
static struct {
    pthread_mutex_t busy;   /* held by the call that uses the workers */
    pthread_mutex_t mu;     /* guards the job fields and gen */
    pthread_cond_t cv;      /* a new job */
    pthread_cond_t done;    /* the last part of a job finished */
    long started;           /* workers running */
    long gen;               /* job number (also read without the lock by spinning workers) */
    long pending;           /* parts not yet finished */
    long status;            /* nonzero once a part failed */
    long parts, M;
    part_fn fn;
    const void* ctx;
    long first_gen[POOL_MAX + 1];  /* the job number a worker was started at */
} pool = {PTHREAD_MUTEX_INITIALIZER, PTHREAD_MUTEX_INITIALIZER, PTHREAD_COND_INITIALIZER, PTHREAD_COND_INITIALIZER,
          0, 0, 0, 0, 0, 0, NULL, NULL, {0}};

static long now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long)ts.tv_sec * 1000000000L + ts.tv_nsec;
}
static inline void cpu_relax(void) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#endif
}

static void* pool_worker(void* arg) {
    long me = (long)(intptr_t)arg, seen = pool.first_gen[me];
    for (;;) {
        long t0 = now_ns();
        for (long spins = 0; __atomic_load_n(&pool.gen, __ATOMIC_ACQUIRE) == seen; ++spins) {
            cpu_relax();
            if ((spins & 255) == 255) {
                if (now_ns() - t0 > POOL_SPIN_NS) break;
                sched_yield();  /* let other threads waiting for this core run */
            }
        }
        pthread_mutex_lock(&pool.mu);
        while (pool.gen == seen) pthread_cond_wait(&pool.cv, &pool.mu);
        long g = pool.gen, parts = pool.parts, M = pool.M;  /* one consistent job */
        part_fn fn = pool.fn;
        const void* ctx = pool.ctx;
        pthread_mutex_unlock(&pool.mu);
        seen = g;
        if (me < parts) {
            if (fn(ctx, M * me / parts, M * (me + 1) / parts, me) != 0) __atomic_store_n(&pool.status, 1, __ATOMIC_RELEASE);
            if (__atomic_sub_fetch(&pool.pending, 1, __ATOMIC_ACQ_REL) == 0) {
                pthread_mutex_lock(&pool.mu);  /* the caller may be asleep on `done` */
                pthread_cond_broadcast(&pool.done);
                pthread_mutex_unlock(&pool.mu);
            }
        }
    }
    return NULL;
}

static void pool_after_fork(void) {  /* the child has none of the parent's threads */
    pthread_mutex_t busy = PTHREAD_MUTEX_INITIALIZER, mu = PTHREAD_MUTEX_INITIALIZER;
    pthread_cond_t cv = PTHREAD_COND_INITIALIZER, done = PTHREAD_COND_INITIALIZER;
    pool.busy = busy; pool.mu = mu; pool.cv = cv; pool.done = done;
    pool.started = 0; pool.pending = 0; pool.status = 0;
}

__attribute__((constructor)) static void pool_register(void) { pthread_atfork(NULL, NULL, pool_after_fork); }

/* runs fn over `parts` parts of [0, M), part 0 on the calling thread; where fewer worker
   threads could be started, or another call is using them, over fewer parts. 0 or -1. */
static int run_parts(part_fn fn, const void* ctx, long M, long parts) {
    if (parts > M) parts = M;
    if (parts > POOL_MAX) parts = POOL_MAX;
    if (parts <= 1 || pthread_mutex_trylock(&pool.busy) != 0) return fn(ctx, 0, M, 0);
    pthread_mutex_lock(&pool.mu);
    while (pool.started < parts - 1) {
        pthread_t th;
        long me = pool.started + 1;
        pool.first_gen[me] = pool.gen;
        if (pthread_create(&th, NULL, pool_worker, (void*)(intptr_t)me) != 0) break;
        pthread_detach(th);
        ++pool.started;
    }
    if (pool.started < parts - 1) parts = pool.started + 1;
    pool.fn = fn; pool.ctx = ctx; pool.M = M; pool.parts = parts; pool.status = 0;
    __atomic_store_n(&pool.pending, parts - 1, __ATOMIC_RELEASE);
    __atomic_add_fetch(&pool.gen, 1, __ATOMIC_ACQ_REL);
    pthread_cond_broadcast(&pool.cv);
    pthread_mutex_unlock(&pool.mu);
    int rc = parts > 1 ? fn(ctx, 0, M / parts, 0) : fn(ctx, 0, M, 0);
    /* the other parts: a short spin, then sleep (a spinning waiter would take the core a
       descheduled worker needs) */
    long t0 = now_ns();
    for (long spins = 0; __atomic_load_n(&pool.pending, __ATOMIC_ACQUIRE) > 0; ++spins) {
        cpu_relax();
        if ((spins & 255) == 255 && now_ns() - t0 > POOL_WAIT_SPIN_NS) {
            pthread_mutex_lock(&pool.mu);
            while (__atomic_load_n(&pool.pending, __ATOMIC_ACQUIRE) > 0) pthread_cond_wait(&pool.done, &pool.mu);
            pthread_mutex_unlock(&pool.mu);
        }
    }
    if (__atomic_load_n(&pool.status, __ATOMIC_ACQUIRE)) rc = -1;
    pthread_mutex_unlock(&pool.busy);
    return rc;
}

typedef struct {
    long T, M, B, I, H, P, feedback, residual, ST, SS;
    const float* x; long sxm, sxb, sxt;
    const float *wih, *bias, *whh, *wp, *wo, *bo, *h0, *c0, *p0, *keep;
    vf* work; float *hs, *cs, *ys, *hN, *cN;
    const float* tg; long stm, stb, stt; float* err;
} fwd_args;

static int fwd_part(const void* ctx, long m0, long m1, long part) {
    const fwd_args* a = ctx;
    (void)part;
    return lane_fwd(a->T, a->B, a->I, a->H, a->P, a->feedback, a->residual, a->ST, a->SS, m0, m1, a->x, a->sxm,
             a->sxb, a->sxt, a->wih, a->bias, a->whh, a->wp, a->wo, a->bo, a->h0, a->c0, a->p0, a->keep, a->work,
             a->hs, a->cs, a->ys, a->hN, a->cN, a->tg, a->stm, a->stb, a->stt, a->err);
}

/* lane_fwd over all M models, split in `parts` parts on as many threads */
int lane_fwd_mt(long parts, long T, long M, long B, long I, long H, long P, long feedback, long residual, long ST,
                 long SS, const float* x, long sxm, long sxb, long sxt, const float* wih, const float* bias,
                 const float* whh, const float* wp, const float* wo, const float* bo,
                 const float* h0, const float* c0, const float* p0, const float* keep,
                 vf* work, float* hs, float* cs, float* ys, float* hN, float* cN,
                 const float* tg, long stm, long stb, long stt, float* err) {
    fwd_args a = {T, M, B, I, H, P, feedback, residual, ST, SS, x, sxm, sxb, sxt, wih, bias, whh, wp, wo, bo,
                  h0, c0, p0, keep, work, hs, cs, ys, hN, cN, tg, stm, stb, stt, err};
    return run_parts(fwd_part, &a, M, parts);
}

typedef struct {
    long T, M, B, I, H, P, feedback, residual, ST, SS;
    const vf* work; const float *wih, *whh, *wp, *wo, *c0, *keep, *dhs, *dcs, *dys, *dhN, *dcN;
    float *dx, *dwih, *dbias, *dwhh, *dwp, *dwo, *dbo, *dh0, *dc0, *dp0;
    vf* dbuf; long dbuf_stride;
    const float *ydiff, *derr;
} bwd_args;

static int bwd_part(const void* ctx, long m0, long m1, long part) {
    const bwd_args* a = ctx;
    return lane_bwd(a->T, a->B, a->I, a->H, a->P, a->feedback, a->residual, a->ST, a->SS, m0, m1, a->work, a->wih,
             a->whh, a->wp, a->wo, a->c0, a->keep, a->dhs, a->dcs, a->dys, a->dhN, a->dcN, a->dx, a->dwih, a->dbias,
             a->dwhh, a->dwp, a->dwo, a->dbo, a->dh0, a->dc0, a->dp0, a->dbuf + part * a->dbuf_stride,
             a->ydiff, a->derr);
}

/* lane_bwd over all M models in `parts` parts; dbuf holds `parts` rooms of dbuf_stride vectors */
int lane_bwd_mt(long parts, long T, long M, long B, long I, long H, long P, long feedback, long residual, long ST,
                 long SS, const vf* work, const float* wih, const float* whh, const float* wp,
                 const float* wo, const float* c0, const float* keep, const float* dhs, const float* dcs,
                 const float* dys, const float* dhN, const float* dcN,
                 float* dx, float* dwih, float* dbias, float* dwhh, float* dwp, float* dwo, float* dbo,
                 float* dh0, float* dc0, float* dp0, vf* dbuf, long dbuf_stride,
                 const float* ydiff, const float* derr) {
    bwd_args a = {T, M, B, I, H, P, feedback, residual, ST, SS, work, wih, whh, wp, wo, c0, keep, dhs, dcs, dys,
                  dhN, dcN, dx, dwih, dbias, dwhh, dwp, dwo, dbo, dh0, dc0, dp0, dbuf, dbuf_stride, ydiff, derr};
    return run_parts(bwd_part, &a, M, parts);
}

/* The gate backward of cell j of the per-sequence kernels (scan and rollout): from the
   gradients of h(t) (dhj) and of c(t) (dcj: later steps, outside), with the gates a after
   their nonlinearities, tanh(c(t)) and c(t-1) as read (cp), writes the gradients of the
   gate pre-activations d[j], d[H + j], d[2H + j], d[3H + j] and returns that of c(t-1). */
#define DEFINE_GATE_BWD(T_, SUF)                                                                                  \
static inline T_ gate_bwd_##SUF(const T_* a, T_ tcj, T_ cp, T_ dhj, T_ dcj, const T_* P, long j, long H, T_* d) { \
    T_ i = a[j], f = a[H + j], g = a[2 * H + j], o = a[3 * H + j];                                                \
    T_ dao = dhj * tcj * o * ((T_)1 - o);                                                                         \
    dcj += dhj * o * ((T_)1 - tcj * tcj);                                                                         \
    if (P) dcj += dao * P[2 * H + j];                                                                             \
    T_ dai = dcj * g * i * ((T_)1 - i);                                                                           \
    T_ daf = dcj * cp * f * ((T_)1 - f);                                                                          \
    T_ dag = dcj * i * ((T_)1 - g * g);                                                                           \
    T_ dcp = dcj * f;                                                                                             \
    if (P) dcp += dai * P[j] + daf * P[H + j];                                                                    \
    d[j] = dai; d[H + j] = daf; d[2 * H + j] = dag; d[3 * H + j] = dao;                                           \
    return dcp;                                                                                                   \
}
DEFINE_GATE_BWD(float, f32)
DEFINE_GATE_BWD(double, f64)

/* The per-sequence scan's activations, in place over n contiguous values: float32 in lane
   vectors (the lane kernel's vsig / vtanh, NaN kept), float64 one by one through exp / tanh */
static void lanes_apply_f32(float* a, long n, vf (*fn)(vf)) {
    for (long k = 0; k < n; k += LANES) {
        long m = n - k < LANES ? n - k : LANES;
        vf v = {0};
        memcpy(&v, a + k, (size_t)m * sizeof(float));
        v = fn(v);
        memcpy(a + k, &v, (size_t)m * sizeof(float));
    }
}
static void sig_n_f32(float* a, long n) { lanes_apply_f32(a, n, vsig); }
static void tanh_n_f32(float* a, long n) { lanes_apply_f32(a, n, vtanh); }
static void sig_n_f64(double* a, long n) { for (long k = 0; k < n; ++k) a[k] = 1.0 / (1.0 + exp(-a[k])); }
static void tanh_n_f64(double* a, long n) { for (long k = 0; k < n; ++k) a[k] = tanh(a[k]); }

/* y[j] += w[j] * s for j < n: the matrix-vector products of the per-sequence kernels run over
   transposed weights, one input at a time, so that consecutive outputs fill the vectors; each
   output still adds its terms in the order of its inputs */
#define DEFINE_AXPY(T_, SUF)                                                                  \
static inline void axpy_##SUF(long n, T_* restrict y, const T_* restrict w, T_ s) {          \
    for (long j = 0; j < n; ++j) y[j] += w[j] * s;                                          \
}                                                                                           \
/* out[m][q][j] = in[m][j][q] for M matrices of n x k */                                   \
static void transpose_##SUF(long M, long n, long k, const T_* in, T_* out) {                \
    for (long m = 0; m < M; ++m)                                                            \
        for (long j = 0; j < n; ++j)                                                        \
            for (long q = 0; q < k; ++q) out[(m * k + q) * n + j] = in[(m * n + j) * k + q]; \
}
DEFINE_AXPY(float, f32)
DEFINE_AXPY(double, f64)

#define DEFINE_LSTM(T_, SUF)                                                                         \
int lstm_fwd_##SUF(long T, long M, long B, long H, long ST, long SS, const T_* xp, const T_* whh,            \
                    const T_* wp, const T_* h0, const T_* c0, const T_* keep,                \
                    T_* gates, T_* hs, T_* cs, T_* tcs) {                                    \
    long G = 4 * H;                                                                          \
    /* h(t-1), c(t-1) as read, then W_hh transposed ([M, H, 4H]) */                         \
    T_* hp = malloc((2 * (size_t)H + (size_t)M * G * H) * sizeof(T_));   if (!hp) return -1;  \
    T_* cp = hp + H;                                                                         \
    T_* wt = hp + 2 * H;                                                                     \
    transpose_##SUF(M, G, H, whh, wt);                                                       \
    for (long t = 0; t < T; ++t) {                                                           \
        for (long m = 0; m < M; ++m) {                                                       \
            const T_* W = wt + m * G * H;                                                    \
            const T_* P = wp ? wp + m * 3 * H : NULL;                                        \
            for (long b = 0; b < B; ++b) {                                                   \
                long s = m * B + b;                                                          \
                const T_* hq = t ? hs + ((t - 1) * ST + s * SS) * H : h0 + s * H;              \
                const T_* cq = t ? cs + ((t - 1) * ST + s * SS) * H : c0 + s * H;              \
                T_ k = keep ? keep[t * ST + s * SS] : (T_)1;                                   \
                for (long j = 0; j < H; ++j) { hp[j] = hq[j] * k; cp[j] = cq[j] * k; }       \
                const T_* x = xp + (t * ST + s * SS) * G;                                      \
                T_* a = gates + (t * ST + s * SS) * G;                                         \
                for (long j = 0; j < G; ++j) a[j] = x[j];  /* x may be a itself */          \
                for (long q = 0; q < H; ++q) axpy_##SUF(G, a, W + q * G, hp[q]);             \
                T_* c = cs + (t * ST + s * SS) * H;                                            \
                T_* tc = tcs + (t * ST + s * SS) * H;                                          \
                T_* h = hs + (t * ST + s * SS) * H;                                            \
                if (P) for (long j = 0; j < H; ++j) { a[j] += P[j] * cp[j]; a[H + j] += P[H + j] * cp[j]; } \
                sig_n_##SUF(a, 2 * H);                                                       \
                tanh_n_##SUF(a + 2 * H, H);                                                  \
                for (long j = 0; j < H; ++j) {                                               \
                    T_ cn = a[H + j] * cp[j] + a[j] * a[2 * H + j];                          \
                    c[j] = cn; tc[j] = cn;                                                   \
                    if (P) a[3 * H + j] += P[2 * H + j] * cn;                                \
                }                                                                            \
                sig_n_##SUF(a + 3 * H, H);                                                   \
                tanh_n_##SUF(tc, H);                                                         \
                for (long j = 0; j < H; ++j) h[j] = a[3 * H + j] * tc[j];                    \
            }                                                                                \
        }                                                                                    \
    }                                                                                        \
    free(hp);                                                                            \
    return 0;                                                                            \
}                                                                                            \
int lstm_bwd_##SUF(long T, long M, long B, long H, long ST, long SS, const T_* gates, const T_* cs,          \
                    const T_* tcs, const T_* whh, const T_* wp, const T_* c0,                \
                    const T_* keep, const T_* dhs, const T_* dcs, const T_* hs, const T_* h0, \
                    T_* da, T_* dh, T_* dc, T_* dwhh, T_* dwp) {                             \
    /* dh, dc: [M, B, H], dwhh [M, 4H, H], dwp [M, 3, H] (or NULL): zero on entry;          \
       on exit the gradients of h0, c0, W_hh and the peepholes */                           \
    long G = 4 * H;                                                                          \
    T_* nh = malloc(2 * (size_t)H * sizeof(T_));   if (!nh) return -1;  T_* hp = nh + H;                                                                           \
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
                    T_ cp = cq[j] * k;                                                       \
                    T_ dhj = dhv[j] + (dhs ? dhs[r * H + j] : (T_)0);                        \
                    T_ dcj = dcv[j] + (dcs ? dcs[r * H + j] : (T_)0);                        \
                    dcv[j] = gate_bwd_##SUF(a, tc[j], cp, dhj, dcj, P, j, H, d) * k;         \
                    if (dwp) {                                                               \
                        T_* Q = dwp + m * 3 * H;                                             \
                        Q[j] += d[j] * cp; Q[H + j] += d[H + j] * cp;                        \
                        Q[2 * H + j] += d[3 * H + j] * cs[r * H + j];                        \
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
    free(nh);                                                                            \
    return 0;                                                                            \
}

DEFINE_LSTM(float, f32)
DEFINE_LSTM(double, f64)
#define DEFINE_ROLLOUT(T_, SUF, EXP, TANH)                                                           \
int rollout_fwd_##SUF(long L, long M, long B, long H, long P, long residual,               \
                       const T_* xs, const T_* p0, const T_* wrec, const T_* wp,             \
                       const T_* wo, const T_* bo,                                           \
                       T_* gates, T_* hs, T_* cs, T_* tcs, T_* ps) {                         \
    long G = 4 * H, K = H + P;                                                               \
    T_* in = malloc((size_t)K * sizeof(T_)); if (!in) return -1;                                                                          \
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
    free(in);                                                                            \
    return 0;                                                                            \
}                                                                                            \
int rollout_bwd_##SUF(long L, long M, long B, long H, long P, long residual,               \
                       const T_* gates, const T_* cs, const T_* tcs, const T_* wrec,         \
                       const T_* wp, const T_* wo, const T_* dps,                            \
                       T_* da, T_* gps, T_* dh, T_* dc, T_* gc) {                            \
    /* dh, dc [M, B, H] and gc [M, B, P] zero on entry; gc ends as the gradient of p0 */    \
    long G = 4 * H, K = H + P;                                                               \
    T_* dhh = malloc((size_t)(H + K) * sizeof(T_)); if (!dhh) return -1; T_* nx = dhh + H;                                                                        \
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
                    T_ cp = t ? cs[r1 * H + j] : (T_)0;                                      \
                    dc[s * H + j] = gate_bwd_##SUF(a, tc[j], cp, dhh[j], dc[s * H + j], Pw, j, H, d); \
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
    free(dhh);                                                                           \
    return 0;                                                                            \
}

DEFINE_ROLLOUT(float, f32, expf, tanh_f32)
DEFINE_ROLLOUT(double, f64, exp, tanh)

/* ---- the per-sequence layer with its input projection and readout (float32 and float64) ----
   What a batch too small for the lanes runs: xp = bias + W_ih x, the scan of lstm_fwd_* on it,
   ys = b_o + W_o h, in one call, and the whole backward pass in one more. Buffers are
   batch-major [M, B, T, .]; the weights carry a leading [M] (a single model's may not: the
   same memory). */
#define DEFINE_SEQ(T_, SUF)                                                                          \
int seq_fwd_##SUF(long T, long M, long B, long I, long H, long P, const T_* x, const T_* wih,        \
                  const T_* bias, const T_* whh, const T_* wp, const T_* h0, const T_* c0,           \
                  const T_* keep, const T_* wo, const T_* bo, T_* gates, T_* hs, T_* cs, T_* tcs,    \
                  T_* ys, T_* hN, T_* cN) {                                                          \
    long G = 4 * H, R = B * T;                                                                       \
    T_* wt = malloc((size_t)M * G * (size_t)I * sizeof(T_));  /* W_ih transposed, [M, I, 4H] */      \
    if (!wt) return -1;                                                                              \
    transpose_##SUF(M, G, I, wih, wt);                                                               \
    for (long m = 0; m < M; ++m) {                                                                   \
        const T_* bb = bias + m * G;                                                                 \
        for (long r = 0; r < R; ++r) {                                                               \
            const T_* xr = x + (m * R + r) * I;                                                      \
            T_* a = gates + (m * R + r) * G;                                                         \
            for (long j = 0; j < G; ++j) a[j] = 0;                                                   \
            for (long q = 0; q < I; ++q) axpy_##SUF(G, a, wt + (m * I + q) * G, xr[q]);              \
            for (long j = 0; j < G; ++j) a[j] += bb[j];                                              \
        }                                                                                            \
    }                                                                                                \
    free(wt);                                                                                        \
    /* the scan reads each pre-activation before it writes that gate: in place is safe */          \
    int rc = lstm_fwd_##SUF(T, M, B, H, 1, T, gates, whh, wp, h0, c0, keep, gates, hs, cs, tcs);     \
    if (rc) return rc;                                                                               \
    for (long m = 0; m < M; ++m) {                                                                   \
        for (long r = 0; r < R; ++r) {                                                               \
            const T_* h = hs + (m * R + r) * H;                                                      \
            T_* y = ys + (m * R + r) * P;                                                            \
            for (long p = 0; p < P; ++p) {                                                           \
                const T_* w = wo + (m * P + p) * H;                                                  \
                T_ acc = 0;                                                                          \
                for (long q = 0; q < H; ++q) acc += w[q] * h[q];                                     \
                y[p] = acc + bo[m * P + p];                                                          \
            }                                                                                        \
        }                                                                                            \
        for (long b = 0; b < B; ++b) {                                                               \
            long s = m * B + b;                                                                      \
            memcpy(hN + s * H, hs + (s * T + T - 1) * H, (size_t)H * sizeof(T_));                    \
            memcpy(cN + s * H, cs + (s * T + T - 1) * H, (size_t)H * sizeof(T_));                    \
        }                                                                                            \
    }                                                                                                \
    return 0;                                                                                        \
}                                                                                                    \
/* Writes every gradient: dx [M, B, T, I] (or NULL: not wanted), dwih, dbias, dwhh, dwp (NULL      \
   without peepholes), dh0, dc0, dwo, dbo. dys, dhN, dcN may each be NULL (no gradient). */          \
int seq_bwd_##SUF(long T, long M, long B, long I, long H, long P, const T_* x, const T_* wih,        \
                  const T_* whh, const T_* wp, const T_* h0, const T_* c0, const T_* keep,           \
                  const T_* wo, const T_* gates, const T_* hs, const T_* cs, const T_* tcs,          \
                  const T_* dys, const T_* dhN, const T_* dcN, T_* dx, T_* dwih, T_* dbias,          \
                  T_* dwhh, T_* dwp, T_* dh0, T_* dc0, T_* dwo, T_* dbo) {                           \
    long G = 4 * H, R = B * T;                                                                       \
    size_t nd = (size_t)M * R * (size_t)G, nh = dys ? (size_t)M * R * (size_t)H : 0;                 \
    T_* da = malloc((nd + nh) * sizeof(T_));                                                         \
    if (!da) return -1;                                                                              \
    T_* dhs = dys ? da + nd : NULL;                                                                  \
    memset(dwo, 0, (size_t)M * P * H * sizeof(T_));                                                  \
    memset(dbo, 0, (size_t)M * P * sizeof(T_));                                                      \
    if (dys) {                                                                                       \
        for (long m = 0; m < M; ++m) {                                                               \
            for (long r = 0; r < R; ++r) {                                                           \
                const T_* g = dys + (m * R + r) * P;                                                 \
                const T_* h = hs + (m * R + r) * H;                                                  \
                T_* dh = dhs + (m * R + r) * H;                                                      \
                for (long q = 0; q < H; ++q) dh[q] = 0;                                              \
                for (long p = 0; p < P; ++p) {                                                       \
                    T_ gp = g[p];                                                                    \
                    const T_* w = wo + (m * P + p) * H;                                              \
                    T_* dw = dwo + (m * P + p) * H;                                                  \
                    dbo[m * P + p] += gp;                                                            \
                    for (long q = 0; q < H; ++q) { dw[q] += gp * h[q]; dh[q] += gp * w[q]; }         \
                }                                                                                    \
            }                                                                                        \
        }                                                                                            \
    }                                                                                                \
    size_t ns = (size_t)M * B * (size_t)H * sizeof(T_);                                              \
    if (dhN) memcpy(dh0, dhN, ns); else memset(dh0, 0, ns);                                          \
    if (dcN) memcpy(dc0, dcN, ns); else memset(dc0, 0, ns);                                          \
    memset(dwhh, 0, (size_t)M * G * H * sizeof(T_));                                                 \
    if (dwp) memset(dwp, 0, (size_t)M * 3 * H * sizeof(T_));                                         \
    /* the last step's state gradients enter as the scan's running ones */                         \
    int rc = lstm_bwd_##SUF(T, M, B, H, 1, T, gates, cs, tcs, whh, wp, c0, keep, dhs, NULL, hs, h0,  \
                            da, dh0, dc0, dwhh, dwp);                                                \
    if (rc) { free(da); return rc; }                                                                 \
    memset(dwih, 0, (size_t)M * G * I * sizeof(T_));                                                 \
    memset(dbias, 0, (size_t)M * G * sizeof(T_));                                                    \
    for (long m = 0; m < M; ++m) {                                                                   \
        const T_* W = wih + m * G * I;                                                               \
        T_* DW = dwih + m * G * I;                                                                   \
        T_* db = dbias + m * G;                                                                      \
        for (long r = 0; r < R; ++r) {                                                               \
            const T_* d = da + (m * R + r) * G;                                                      \
            const T_* xr = x + (m * R + r) * I;                                                      \
            for (long j = 0; j < G; ++j) {                                                           \
                T_ dj = d[j];                                                                        \
                T_* dw = DW + j * I;                                                                 \
                db[j] += dj;                                                                         \
                for (long q = 0; q < I; ++q) dw[q] += dj * xr[q];                                    \
            }                                                                                        \
            if (dx) {                                                                                \
                T_* o = dx + (m * R + r) * I;                                                        \
                for (long q = 0; q < I; ++q) o[q] = 0;                                               \
                for (long j = 0; j < G; ++j) {                                                       \
                    T_ dj = d[j];                                                                    \
                    const T_* w = W + j * I;                                                         \
                    for (long q = 0; q < I; ++q) o[q] += dj * w[q];                                  \
                }                                                                                    \
            }                                                                                        \
        }                                                                                            \
    }                                                                                                \
    free(da);                                                                                        \
    return 0;                                                                                        \
}

DEFINE_SEQ(float, f32)
DEFINE_SEQ(double, f64)
