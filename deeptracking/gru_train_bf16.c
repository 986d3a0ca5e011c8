/* The elementwise part of the bf16 ConvGRU training step (deeptracking/fused.py), fused into one
 * pass per stage, forward and backward.
 *
 * Why: between its convolutions a bf16 ConvGRU cell does about a dozen elementwise passes as torch
 * operations (sigmoid, r h, tanh, the update; in the backward the tanh and sigmoid derivatives,
 * the products of the gates, three accumulations of the state's gradient).  On channels-last maps
 * the gate halves z and r are channel slices, strided views on which each torch operation runs
 * its slow path (2026-12-25: 0.4-0.8 ms a pass at 4 x 16 x 101 x 101, ~40 % of a training step).
 * Here each stage reads its operands once, computes in float32 and writes bf16 (round to nearest
 * even), five passes a cell a frame.  Loaded by deeptracking/trainkernels.py; the tests compare the
 * fused path with the reference autograd path.
 *
 * Layout: every map is channels-last (NHWC) bf16, with its pixels evenly spaced: pixel p of the
 * whole batch (p < npix = B H W) at base + p * stride, its channels contiguous from there.  Bias
 * maps (static memory) hold one image of hw pixels, contiguous, and repeat over the batch.
 * Parallel over pixels with OpenMP (in torch's own thread pool where torch's libgomp is loaded).
 */
#include "gru_math.h"

typedef uint16_t bf16;

int dt_train_version(void) { return 4; }

DT_INLINE float f32(bf16 v) {
    uint32_t u = (uint32_t)v << 16;
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

/* round to nearest even (gru_math.h) */
DT_INLINE bf16 b16(float f) { return dt_round_bf16(f); }

/* ---- forward ------------------------------------------------------------------------------- */

/* g = [z_pre | r_pre] (2C channels, stride gs) from the gate convolution, m its bias map (2C
 * channels, or none): g <- sigmoid(g + m) in place; the candidate convolution's input
 * q = [x, r h] (cin + C channels, stride qs) from x (cin channels, stride xs) and h (stride hs). */
DT_INLINE void fwd_gates_body(long npix, long hw, const int C, const int cin, const int has_map,
                              bf16 *g, long gs, const bf16 *m, const bf16 *x, long xs,
                              const bf16 *h, long hs, bf16 *q, long qs) {
    #pragma omp for schedule(static)
    for (long p = 0; p < npix; ++p) {
        bf16 *gp = g + p * gs, *qp = q + p * qs;
        const bf16 *hp = h + p * hs, *xp = x + p * xs;
        const bf16 *mp = has_map ? m + (p % hw) * 2 * C : 0;
        for (int k = 0; k < cin; ++k) qp[k] = xp[k];
        #pragma omp simd
        for (int k = 0; k < C; ++k) {
            float zp = f32(gp[k]), rp = f32(gp[C + k]);
            if (has_map) { zp += f32(mp[k]); rp += f32(mp[C + k]); }
            bf16 r = b16(dt_sigmoid(rp));
            gp[k] = b16(dt_sigmoid(zp));
            gp[C + k] = r;
            qp[cin + k] = b16(f32(r) * f32(hp[k]));
        }
    }
}

/* c (C channels, stride cs) from the candidate convolution, m its bias map (or none), z in g's
 * first C channels: c <- tanh(c + m) in place, o = h + z (c - h), copied into o2 (the decoder's
 * input slot) where given. */
DT_INLINE void fwd_update_body(long npix, long hw, const int C, const int has_map, const int has_o2,
                               bf16 *c, long cs, const bf16 *m, const bf16 *g, long gs, const bf16 *h,
                               long hs, bf16 *o, long os, bf16 *o2, long o2s) {
    #pragma omp for schedule(static)
    for (long p = 0; p < npix; ++p) {
        bf16 *cp = c + p * cs, *op = o + p * os, *qp = has_o2 ? o2 + p * o2s : 0;
        const bf16 *zp = g + p * gs, *hp = h + p * hs;
        const bf16 *mp = has_map ? m + (p % hw) * C : 0;
        #pragma omp simd
        for (int k = 0; k < C; ++k) {
            float a = f32(cp[k]);
            if (has_map) a += f32(mp[k]);
            float cc = f32(b16(dt_tanh(a)));  /* the saved candidate, as the backward will read it */
            float hh = f32(hp[k]);
            bf16 hn = b16(hh + f32(zp[k]) * (cc - hh));
            cp[k] = b16(cc);
            op[k] = hn;
            if (has_o2) qp[k] = hn;
        }
    }
}

/* ---- forward, AVX-512, C = 16: one pixel's 16 channels are one vector ----------------------
 * The outputs are bf16 (8 bits of mantissa), so exp needs less than the float32 kernels' 2e-7:
 * a degree-5 polynomial and _mm512_scalef_ps for 2^n (relative error ~3e-6), and the reciprocal
 * of sigmoid and tanh is rcp14 (relative error below 2^-14, a hundredth of a bf16 ulp) instead of a
 * division, which on this CPU's double-pumped AVX-512 bound the portable kernels.  Rounding to bf16
 * by vcvtneps2bf16 where the compiler targets AVX512-BF16 (round to nearest even, as b16). */
#if defined(__AVX512F__)
#include <immintrin.h>
#define DT_AVX512 1

DT_INLINE __m512 ld16(const bf16 *p) {
    return _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(_mm256_loadu_si256((const __m256i *)p)), 16));
}

DT_INLINE void st16(bf16 *p, __m512 v) {
#if defined(__AVX512BF16__)
    _mm256_storeu_si256((__m256i *)p, (__m256i)_mm512_cvtneps_pbh(v));
#else
    __m512i u = _mm512_castps_si512(v);
    __m512i odd = _mm512_and_si512(_mm512_srli_epi32(u, 16), _mm512_set1_epi32(1));
    u = _mm512_add_epi32(u, _mm512_add_epi32(_mm512_set1_epi32(0x7fff), odd));
    _mm256_storeu_si256((__m256i *)p, _mm512_cvtepi32_epi16(_mm512_srli_epi32(u, 16)));
#endif
}

/* exp(x) for x in [-30, 30] (callers clamp) */
DT_INLINE __m512 exp16(__m512 x) {
    __m512 fn = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    __m512 r = _mm512_fnmadd_ps(fn, _mm512_set1_ps(0.693359375f), x);
    r = _mm512_fnmadd_ps(fn, _mm512_set1_ps(-2.12194440e-4f), r);
    __m512 p = _mm512_set1_ps(1.3981999507e-3f);
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.3334519073e-3f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.1665795894e-2f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.6666665459e-1f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(5.0000001201e-1f));
    p = _mm512_fmadd_ps(_mm512_mul_ps(p, r), r, _mm512_add_ps(r, _mm512_set1_ps(1.0f)));
    return _mm512_scalef_ps(p, fn);
}

DT_INLINE __m512 clamp16(__m512 x, float lim) {
    return _mm512_min_ps(_mm512_max_ps(x, _mm512_set1_ps(-lim)), _mm512_set1_ps(lim));
}

DT_INLINE __m512 sigmoid16(__m512 a) {  /* 1 / (1 + e^-a) */
    __m512 e = exp16(clamp16(_mm512_sub_ps(_mm512_setzero_ps(), a), 30.0f));
    return _mm512_rcp14_ps(_mm512_add_ps(e, _mm512_set1_ps(1.0f)));
}

DT_INLINE __m512 tanh16(__m512 a) {  /* (e - 1) / (e + 1), e = e^2a; tanh(9) is 1 in float32 */
    __m512 e = exp16(_mm512_add_ps(clamp16(a, 9.0f), clamp16(a, 9.0f)));
    __m512 one = _mm512_set1_ps(1.0f);
    return _mm512_mul_ps(_mm512_sub_ps(e, one), _mm512_rcp14_ps(_mm512_add_ps(e, one)));
}

DT_INLINE void fwd_gates16(long npix, long hw, const int cin, const int has_map, bf16 *g, long gs, const bf16 *m,
                           const bf16 *x, long xs, const bf16 *h, long hs, bf16 *q, long qs) {
    #pragma omp for schedule(static)
    for (long p = 0; p < npix; ++p) {
        bf16 *gp = g + p * gs, *qp = q + p * qs;
        const bf16 *xp = x + p * xs;
        __m512 zp = ld16(gp), rp = ld16(gp + 16);
        if (has_map) {
            const bf16 *mp = m + (p % hw) * 32;
            zp = _mm512_add_ps(zp, ld16(mp));
            rp = _mm512_add_ps(rp, ld16(mp + 16));
        }
        if (cin == 16) memcpy(qp, xp, 32);
        else for (int k = 0; k < cin; ++k) qp[k] = xp[k];
        st16(gp, sigmoid16(zp));
        st16(gp + 16, sigmoid16(rp));
        st16(qp + cin, _mm512_mul_ps(ld16(gp + 16), ld16(h + p * hs)));  /* r as saved (rounded) */
    }
}

DT_INLINE void fwd_update16(long npix, long hw, const int has_map, const int has_o2, bf16 *c, long cs, const bf16 *m,
                            const bf16 *g, long gs, const bf16 *h, long hs, bf16 *o, long os, bf16 *o2, long o2s) {
    #pragma omp for schedule(static)
    for (long p = 0; p < npix; ++p) {
        bf16 *cp = c + p * cs;
        __m512 a = ld16(cp);
        if (has_map) a = _mm512_add_ps(a, ld16(m + (p % hw) * 16));
        st16(cp, tanh16(a));
        __m512 cc = ld16(cp), hh = ld16(h + p * hs);  /* the candidate as saved */
        __m512 hn = _mm512_fmadd_ps(ld16(g + p * gs), _mm512_sub_ps(cc, hh), hh);
        st16(o + p * os, hn);
        if (has_o2) memcpy(o2 + p * o2s, o + p * os, 32);
    }
}
#endif

/* ---- backward ------------------------------------------------------------------------------ */

/* The gradient reaching the new state, d = dh (from the next frame; stride ds) + xa + xb (the
 * input gradients of the layer above, through its two convolutions; strides xas, xbs) + dy w (the
 * decoder's: dy one channel a pixel, w this layer's C decoder weights, float32); each term
 * optional.  From d, g = [z | r], c and h: the candidate's pre-activation gradient
 * dc = d z (1 - c^2) (C channels, stride C), the update gate's dg[:C] = d (c - h) z (1 - z) (dg: 2C
 * channels, stride 2C), and the direct path of the state's gradient acc = (1 - z) d (C channels,
 * stride C: the state gradient's buffer, completed by the next two passes).
 * The backward passes stream maps saved in the forward, long out of cache: they are bound by
 * memory traffic, so the partial state gradient is bf16 (as the reference path's every step). */
DT_INLINE void bwd_update_body(long npix, const int C, const int has_dh, const int has_x, const int has_y,
                               const bf16 *dh, long ds, const bf16 *xa, long xas, const bf16 *xb, long xbs,
                               const bf16 *dy, const float *w, const bf16 *g, long gs, const bf16 *c, long cs,
                               const bf16 *h, long hs, bf16 *dc, bf16 *dg, bf16 *acc) {
    #pragma omp for schedule(static)
    for (long p = 0; p < npix; ++p) {
        const bf16 *dp = has_dh ? dh + p * ds : 0, *ap = has_x ? xa + p * xas : 0, *bp = has_x ? xb + p * xbs : 0;
        const bf16 *zp = g + p * gs, *cp = c + p * cs, *hp = h + p * hs;
        const float yv = has_y ? f32(dy[p]) : 0.0f;
        bf16 *dcp = dc + p * C, *dgp = dg + p * 2 * C, *accp = acc + p * C;
        #pragma omp simd
        for (int k = 0; k < C; ++k) {
            float d = 0.0f;
            if (has_dh) d += f32(dp[k]);
            if (has_x) d += f32(ap[k]) + f32(bp[k]);
            if (has_y) d += yv * w[k];
            float z = f32(zp[k]), cc = f32(cp[k]), hh = f32(hp[k]);
            float dz = d * z;
            dcp[k] = b16(dz * (1.0f - cc * cc));
            dgp[k] = b16(dz * (cc - hh) * (1.0f - z));
            accp[k] = b16(d - dz);
        }
    }
}

/* From d(r h) (C channels, stride rs: the candidate input gradient's state part), h and r in g's
 * last C channels: the reset gate's dg[C:] = d(rh) h r (1 - r), and acc += d(rh) r. */
DT_INLINE void bwd_reset_body(long npix, const int C, const bf16 *drh, long rs, const bf16 *g, long gs,
                              const bf16 *h, long hs, bf16 *dg, bf16 *acc) {
    #pragma omp for schedule(static)
    for (long p = 0; p < npix; ++p) {
        const bf16 *dp = drh + p * rs, *rp = g + p * gs + C, *hp = h + p * hs;
        bf16 *dgp = dg + p * 2 * C + C, *ap = acc + p * C;
        #pragma omp simd
        for (int k = 0; k < C; ++k) {
            float d = f32(dp[k]), r = f32(rp[k]);
            float dr = d * r;
            dgp[k] = b16(dr * f32(hp[k]) * (1.0f - r));
            ap[k] = b16(f32(ap[k]) + dr);
        }
    }
}

/* The state's gradient, in place: acc += a (a: the gate convolution's input gradient, state part;
 * C channels, stride as), C channels, stride C. */
DT_INLINE void bwd_state_body(long npix, const int C, const bf16 *a, long as, bf16 *acc) {
    #pragma omp for schedule(static)
    for (long p = 0; p < npix; ++p) {
        const bf16 *ap = a + p * as;
        bf16 *hp = acc + p * C;
        #pragma omp simd
        for (int k = 0; k < C; ++k) hp[k] = b16(f32(hp[k]) + f32(ap[k]));
    }
}

/* ---- entry points: open the parallel region, dispatch to bodies specialised for C = 16 (every
 * ConvGRU of the paper; one vector of float32 wide) and for the optional operands. ------------- */

void dt_train_fwd_gates(long npix, long hw, int C, int cin, bf16 *g, long gs, const bf16 *m,
                        const bf16 *x, long xs, const bf16 *h, long hs, bf16 *q, long qs) {
    #pragma omp parallel
    {
        if (C == 16) {
#ifdef DT_AVX512
            if (m) fwd_gates16(npix, hw, cin, 1, g, gs, m, x, xs, h, hs, q, qs);
            else fwd_gates16(npix, hw, cin, 0, g, gs, m, x, xs, h, hs, q, qs);
#else
            if (m) fwd_gates_body(npix, hw, 16, cin, 1, g, gs, m, x, xs, h, hs, q, qs);
            else fwd_gates_body(npix, hw, 16, cin, 0, g, gs, m, x, xs, h, hs, q, qs);
#endif
        } else {
            if (m) fwd_gates_body(npix, hw, C, cin, 1, g, gs, m, x, xs, h, hs, q, qs);
            else fwd_gates_body(npix, hw, C, cin, 0, g, gs, m, x, xs, h, hs, q, qs);
        }
    }
}

#define DT_FWD_UPDATE(CC, MAP, O2) fwd_update_body(npix, hw, CC, MAP, O2, c, cs, m, g, gs, h, hs, o, os, o2, o2s)

void dt_train_fwd_update(long npix, long hw, int C, bf16 *c, long cs, const bf16 *m, const bf16 *g,
                         long gs, const bf16 *h, long hs, bf16 *o, long os, bf16 *o2, long o2s) {
    #pragma omp parallel
    {
        if (C == 16) {
#ifdef DT_AVX512
#define DT_FWD_UPDATE16(MAP, O2) fwd_update16(npix, hw, MAP, O2, c, cs, m, g, gs, h, hs, o, os, o2, o2s)
            if (m) { if (o2) DT_FWD_UPDATE16(1, 1); else DT_FWD_UPDATE16(1, 0); }
            else   { if (o2) DT_FWD_UPDATE16(0, 1); else DT_FWD_UPDATE16(0, 0); }
#else
            if (m) { if (o2) DT_FWD_UPDATE(16, 1, 1); else DT_FWD_UPDATE(16, 1, 0); }
            else   { if (o2) DT_FWD_UPDATE(16, 0, 1); else DT_FWD_UPDATE(16, 0, 0); }
#endif
        } else {
            if (m) { if (o2) DT_FWD_UPDATE(C, 1, 1); else DT_FWD_UPDATE(C, 1, 0); }
            else   { if (o2) DT_FWD_UPDATE(C, 0, 1); else DT_FWD_UPDATE(C, 0, 0); }
        }
    }
}

#define DT_BWD_UPDATE(CC, DH, X, Y) \
    bwd_update_body(npix, CC, DH, X, Y, dh, ds, xa, xas, xb, xbs, dy, w, g, gs, c, cs, h, hs, dc, dg, acc)
#define DT_BWD_UPDATE_FLAGS(CC)                                                          \
    do {                                                                                 \
        if (dh) { if (xa) { if (dy) DT_BWD_UPDATE(CC, 1, 1, 1); else DT_BWD_UPDATE(CC, 1, 1, 0); } \
                  else    { if (dy) DT_BWD_UPDATE(CC, 1, 0, 1); else DT_BWD_UPDATE(CC, 1, 0, 0); } } \
        else    { if (xa) { if (dy) DT_BWD_UPDATE(CC, 0, 1, 1); else DT_BWD_UPDATE(CC, 0, 1, 0); } \
                  else    { if (dy) DT_BWD_UPDATE(CC, 0, 0, 1); else DT_BWD_UPDATE(CC, 0, 0, 0); } } \
    } while (0)

void dt_train_bwd_update(long npix, int C, const bf16 *dh, long ds, const bf16 *xa, long xas, const bf16 *xb,
                         long xbs, const bf16 *dy, const float *w, const bf16 *g, long gs, const bf16 *c, long cs,
                         const bf16 *h, long hs, bf16 *dc, bf16 *dg, bf16 *acc) {
    #pragma omp parallel
    {
        if (C == 16) DT_BWD_UPDATE_FLAGS(16);
        else DT_BWD_UPDATE_FLAGS(C);
    }
}

void dt_train_bwd_reset(long npix, int C, const bf16 *drh, long rs, const bf16 *g, long gs,
                        const bf16 *h, long hs, bf16 *dg, bf16 *acc) {
    #pragma omp parallel
    {
        if (C == 16) bwd_reset_body(npix, 16, drh, rs, g, gs, h, hs, dg, acc);
        else bwd_reset_body(npix, C, drh, rs, g, gs, h, hs, dg, acc);
    }
}

void dt_train_bwd_state(long npix, int C, const bf16 *a, long as, bf16 *acc) {
    #pragma omp parallel
    {
        if (C == 16) bwd_state_body(npix, 16, a, as, acc);
        else bwd_state_body(npix, C, a, as, acc);
    }
}
