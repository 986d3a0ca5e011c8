/* One bf16 ConvGRU step on a CPU with AVX512-BF16: convolutions and elementwise work in one pass each.
 *
 * Why not oneDNN: the paper's layers are narrow (16 hidden maps, 18-32 input channels), and at that
 * width oneDNN's bf16 convolutions reach 1.37x its float32 ones, and the casts, concatenations,
 * sigmoid, tanh and update between them, as separate torch operations, cost more than the
 * convolutions (docs/findings.md).  Here each layer is two passes over the grid:
 *
 *   gates:  [z | r] = sigmoid(W_g * [x | h] + b_g + map)   z kept (bf16) for the update, bf16(r h)
 *           written straight into the candidate convolution's input;
 *   update: c = tanh(W_c * [x | r h] + b_c + map), h <- h + z (c - h) in float32, bf16(h) written
 *           into this layer's input (for the next frame) and the next layer's, and the 1x1
 *           decoder's dot product added to the logits.
 *
 * The convolutions are direct: a block of PB output pixels of one row keeps PB x NZ accumulators
 * of 16 float32 outputs in registers, and each tap and input-channel pair adds, with one
 * vdpbf16ps, the pair's two bf16 products to all 16 outputs of a vector (weights laid out
 * [tap][pair][output][2]).  Accumulation is float32, as in oneDNN's bf16 kernels; the state and
 * the update stay float32.  Rounded to bf16: the convolutions' inputs and weights, the bias maps
 * and z (each halves the bytes streamed; the step is bound by them once the convolutions run near
 * the bf16 rate).  Its logits are closer to float32's than those of the torch bf16 path, which
 * also rounds every convolution's output.
 *
 * Layout: the input of a layer of dilation d is one bf16 NHWC buffer, [h | x | r h] a pixel (see
 * dt_bf16_layer), with a zero border of d cells on every side and DT_PB_MAX spare columns on the
 * right (blocks that run past the grid's last column read zeros; their outputs are dropped).
 * States and logits are unpadded float32 NHWC, z unpadded bf16 NHWC.  Included by gru_kernels.c (one library);
 * compiled only where the compiler targets AVX512-BF16 (-march=native on such a CPU), else
 * dt_bf16_supported() returns 0 and the step keeps its torch path.
 */
#if defined(__AVX512F__) && defined(__AVX512BW__) && defined(__AVX512VL__) && defined(__AVX512BF16__)
#include <immintrin.h>

typedef uint16_t dt_bf16;
typedef int32_t __attribute__((may_alias)) dt_pair;  /* two bf16 channels read as one 32-bit word */

/* exp, sigmoid and tanh on 16 lanes: the scalar dt_exp's range reduction and polynomial, 2^n by vscalefps.
 * (A degree-4 exp and a bare vrcp14ps for the gates, which are rounded to bf16 anyway, made the step
 * slower on this CPU, 3.4 against 2.9 ms on one thread: kept float32-accurate.) */
DT_INLINE __m512 v_exp(__m512 x) {
    x = _mm512_min_ps(_mm512_max_ps(x, _mm512_set1_ps(-87.0f)), _mm512_set1_ps(88.0f));
    __m512 fn = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                     _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    __m512 r = _mm512_fnmadd_ps(fn, _mm512_set1_ps(0.693359375f), x);
    r = _mm512_fnmadd_ps(fn, _mm512_set1_ps(-2.12194440e-4f), r);
    __m512 p = _mm512_set1_ps(1.9875691500e-4f);
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.3981999507e-3f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.3334519073e-3f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.1665795894e-2f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.6666665459e-1f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(5.0000001201e-1f));
    p = _mm512_fmadd_ps(_mm512_mul_ps(p, r), r, _mm512_add_ps(r, _mm512_set1_ps(1.0f)));
    return _mm512_scalef_ps(p, fn);
}
/* 1 / d by vrcp14ps and one Newton step (relative error ~1e-7; d >= 1 here, so no zero or denormal) */
DT_INLINE __m512 v_recip(__m512 d) {
    __m512 y = _mm512_rcp14_ps(d);
    return _mm512_mul_ps(y, _mm512_fnmadd_ps(d, y, _mm512_set1_ps(2.0f)));
}
/* sigmoid for the gates, whose values are rounded to bf16 (8 bits) right after: exp by a degree-4
 * polynomial (relative error below 6e-5) and 1 / d by vrcp14ps alone (2^-14); an infinite exp
 * gives 1 / inf = 0.  About half the
 * operations of the float32-accurate one, in a pass bound by them. */
DT_INLINE __m512 v_sigmoid(__m512 a) {
    return v_recip(_mm512_add_ps(_mm512_set1_ps(1.0f), v_exp(_mm512_sub_ps(_mm512_setzero_ps(), a))));
}
DT_INLINE __m512 v_tanh(__m512 a) {
    const __m512 one = _mm512_set1_ps(1.0f);
    __m512 r = v_recip(_mm512_add_ps(v_exp(_mm512_add_ps(a, a)), one));
    return _mm512_fnmadd_ps(_mm512_set1_ps(2.0f), r, one);
}
DT_INLINE void store_bf16(dt_bf16 *dst, __m512 v) {
    _mm256_storeu_si256((__m256i *)dst, (__m256i)_mm512_cvtneps_pbh(v));
}

DT_INLINE __m512 load_bf16(const dt_bf16 *src) {  /* 16 bf16 -> float32 (exact) */
    return _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(_mm256_loadu_si256((const __m256i *)src)), 16));
}

#define DT_PB_MAX 16  /* the widest pixel block: the spare columns each padded row must have */

/* out[j][16 n + i] = start + sum over the 9 taps and the `pairs` channel pairs, for the PB pixels of a row
 * block whose top-left input (tap 0) is at `in` (pixels `ps` bf16 apart, rows `row`); start is the bias
 * map with the bias added (bf16, the block's first pixel at `map`, NZ x 16 outputs a pixel) or,
 * without a map, the bias.  PB and NZ are constants after inlining (the callers are inlined into the
 * parallel region, see dt_bf16_step), so the loops unroll and the PB x NZ accumulators (16 of the 32
 * zmm) stay in registers; they are stored once, at the end. */
DT_INLINE void conv_block(const int PB, const int NZ, float *out, const dt_bf16 *in, long pairs, long ps, long row,
                          int d, const dt_bf16 *w, const float *bias, const dt_bf16 *map) {
    __m512 acc[DT_PB_MAX][2];
    #pragma GCC unroll 16
    for (int j = 0; j < PB; ++j)
        #pragma GCC unroll 2
        for (int n = 0; n < NZ; ++n)
            acc[j][n] = map ? load_bf16(map + (j * NZ + n) * 16) : _mm512_loadu_ps(bias + 16 * n);
    for (int t = 0; t < 9; ++t) {
        const dt_bf16 *base = in + (t / 3) * d * row + (t % 3) * d * ps;
        const dt_bf16 *wt = w + (long)t * pairs * NZ * 32;
        for (long p = 0; p < pairs; ++p) {
            __m512i wv[2];
            #pragma GCC unroll 2
            for (int n = 0; n < NZ; ++n) wv[n] = _mm512_loadu_si512((const void *)(wt + (p * NZ + n) * 32));
            #pragma GCC unroll 16
            for (int j = 0; j < PB; ++j) {
                __m512i x = _mm512_set1_epi32(*(const dt_pair *)(base + j * ps + 2 * p));
                #pragma GCC unroll 2
                for (int n = 0; n < NZ; ++n) acc[j][n] = _mm512_dpbf16_ps(acc[j][n], (__m512bh)x, (__m512bh)wv[n]);
            }
        }
    }
    #pragma GCC unroll 16
    for (int j = 0; j < PB; ++j)
        #pragma GCC unroll 2
        for (int n = 0; n < NZ; ++n) _mm512_storeu_ps(out + (j * NZ + n) * 16, acc[j][n]);
}

/* One layer's operands, as deeptracking/fast.py packs them (a ctypes Structure of the same fields).
 * The layer's input buffer B holds, per pixel, [h | x | r h]: C + ci + C bf16 channels (ps), so that
 * the gate convolution reads [h | x] (its first C + ci channels) and the candidate convolution
 * [x | r h] (from channel C on), each a contiguous run, and a new h is written once for this layer's
 * next frame and once into the next layer's x. */
typedef struct {
    long d, ps, wp, ci, C;     /* dilation; bf16 channels a pixel of B (2 C + ci); B's row stride (pixels); x's channels; h's */
    dt_bf16 *B;                /* the layer's input, with a zero border of d cells and DT_PB_MAX spare columns */
    const dt_bf16 *wg, *wc;    /* packed weights [tap][pair][output][2], over [h | x] and [x | r h] */
    const float *bg, *bc;      /* biases */
    const dt_bf16 *mg, *mc;    /* bias maps plus bias (rows, cols, outputs), or NULL */
    float *h;                  /* the state (batch, rows, cols, C) */
    const float *wdec;         /* the decoder's weights for this layer's maps, or NULL */
} dt_bf16_layer;

/* The gate pass of one layer, inside a parallel region; NZ = 2C / 16.  r h is taken from the bf16
 * copy of h the convolution just read (in cache; the product is rounded to bf16 anyway); z is kept
 * in bf16 for the update pass. */
DT_INLINE void gates_rows(const int PB, const int NZ, long batch, int H, int W, const dt_bf16_layer *l, dt_bf16 *z) {
    const int C = NZ * 8, half = NZ / 2;
    const long ps = l->ps, row = l->wp * ps, image = (H + 2L * l->d) * row, pairs = (C + l->ci) / 2;
    #pragma omp for collapse(2) schedule(static)
    for (long b = 0; b < batch; ++b)
        for (int y = 0; y < H; ++y)
            for (int x0 = 0; x0 < W; x0 += PB) {
                float acc[DT_PB_MAX * 32] __attribute__((aligned(64)));
                conv_block(PB, NZ, acc, l->B + b * image + y * row + x0 * ps, pairs, ps, row, l->d, l->wg, l->bg,
                           l->mg ? l->mg + ((long)y * W + x0) * NZ * 16 : 0);
                const int m = W - x0 < PB ? W - x0 : PB;
                for (int j = 0; j < m; ++j) {
                    const long px = (b * H + y) * (long)W + x0 + j;
                    dt_bf16 *centre = l->B + b * image + (y + l->d) * row + (x0 + j + l->d) * ps;
                    #pragma GCC unroll 2
                    for (int n = 0; n < half; ++n) {
                        __m512 zg = v_sigmoid(_mm512_load_ps(acc + (j * NZ + n) * 16));
                        __m512 rg = v_sigmoid(_mm512_load_ps(acc + (j * NZ + half + n) * 16));
                        store_bf16(z + px * C + 16 * n, zg);
                        store_bf16(centre + C + l->ci + 16 * n, _mm512_mul_ps(rg, load_bf16(centre + 16 * n)));
                    }
                }
            }
}

/* The update pass of one layer, inside a parallel region; NZ = C / 16.  next: the layer above (its
 * x is this layer's new h), or NULL for the top one. */
DT_INLINE void update_rows(const int PB, const int NZ, long batch, int H, int W, const dt_bf16_layer *l,
                           const dt_bf16_layer *next, const dt_bf16 *z, float *logits) {
    const int C = NZ * 16;
    const long ps = l->ps, row = l->wp * ps, image = (H + 2L * l->d) * row, pairs = (l->ci + C) / 2;
    const long dn = next ? next->d : 0, psn = next ? next->ps : 0, rown = next ? next->wp * psn : 0;
    const long imagen = (H + 2L * dn) * rown;
    float *h = l->h;
    const float *wdec = l->wdec;
    #pragma omp for collapse(2) schedule(static)
    for (long b = 0; b < batch; ++b)
        for (int y = 0; y < H; ++y)
            for (int x0 = 0; x0 < W; x0 += PB) {
                float acc[DT_PB_MAX * 32] __attribute__((aligned(64)));
                conv_block(PB, NZ, acc, l->B + b * image + y * row + x0 * ps + C, pairs, ps, row, l->d, l->wc, l->bc,
                           l->mc ? l->mc + ((long)y * W + x0) * NZ * 16 : 0);
                const int m = W - x0 < PB ? W - x0 : PB;
                for (int j = 0; j < m; ++j) {
                    const long px = (b * H + y) * (long)W + x0 + j;
                    dt_bf16 *own = l->B + b * image + (y + l->d) * row + (x0 + j + l->d) * ps;  /* its h channels */
                    dt_bf16 *up = next ? next->B + b * imagen + (y + dn) * rown + (x0 + j + dn) * psn + next->C : 0;  /* next's x */
                    __m512 dot = _mm512_setzero_ps();
                    #pragma GCC unroll 2
                    for (int n = 0; n < NZ; ++n) {
                        __m512 c = v_tanh(_mm512_load_ps(acc + (j * NZ + n) * 16));
                        __m512 hv = _mm512_loadu_ps(h + px * C + 16 * n);
                        __m512 hn = _mm512_fmadd_ps(load_bf16(z + px * C + 16 * n), _mm512_sub_ps(c, hv), hv);
                        _mm512_storeu_ps(h + px * C + 16 * n, hn);
                        store_bf16(own + 16 * n, hn);
                        if (up) store_bf16(up + 16 * n, hn);
                        if (wdec) dot = _mm512_fmadd_ps(hn, _mm512_loadu_ps(wdec + 16 * n), dot);
                    }
                    if (wdec) logits[px] += _mm512_reduce_add_ps(dot);
                }
            }
}

/* The frame x (batch images, ci channels; element (b, c, y, x) at x[b bs + c cs + (y W + x) ps]) into
 * the first layer's x channels, as bf16; inside a parallel region. */
DT_INLINE void input_rows(long batch, int H, int W, const dt_bf16_layer *l, const float *x, long bs, long cs, long xps) {
    const long row = l->wp * l->ps, image = (H + 2 * l->d) * row;
    #pragma omp for collapse(2) schedule(static)
    for (long b = 0; b < batch; ++b)
        for (int y = 0; y < H; ++y)
            for (int xx = 0; xx < W; ++xx) {
                dt_bf16 *dst = l->B + b * image + (y + l->d) * row + (xx + l->d) * l->ps + l->C;
                for (int c = 0; c < l->ci; ++c) {
                    dst[c] = dt_round_bf16(x[b * bs + c * cs + ((long)y * W + xx) * xps]);  /* inputs are checked frames: finite */
                }
            }
}

int dt_bf16_supported(void) { return 1; }

/* One step of an n-layer stack: the frame x in, each layer's gate and update passes, logits += the
 * decoder's dot products (the caller starts them at its bias and map).  z: scratch (batch, rows,
 * cols, 16) bf16.  Layers of C = 16 (every ConvGRU of the paper) and an even ci: the gates (NZ = 2
 * vectors a pixel) in blocks of 8 pixels, the candidate (NZ = 1) in blocks of 16; any other layer
 * returns -1 before computing anything, and the caller keeps its torch path.  One parallel region
 * for the step (the omp for loops' barriers order the passes), its bodies inlined into it with
 * their constants (the compiler outlines a region's body before it inlines: constants passed into a
 * function that opens its own region would not reach the loops). */
int dt_bf16_step(long batch, int H, int W, int n, const dt_bf16_layer *L, dt_bf16 *z,
                 const float *x, long bs, long cs, long xps, float *logits) {
    for (int i = 0; i < n; ++i)
        if (L[i].C != 16 || L[i].ci % 2 || L[i].ps != 2 * L[i].C + L[i].ci || (i + 1 < n && L[i + 1].ci != L[i].C)) return -1;
    #pragma omp parallel
    {
        input_rows(batch, H, W, &L[0], x, bs, cs, xps);
        for (int i = 0; i < n; ++i) {
            gates_rows(8, 2, batch, H, W, &L[i], z);
            update_rows(16, 1, batch, H, W, &L[i], i + 1 < n ? &L[i + 1] : 0, z, logits);
        }
    }
    return 0;
}

#else
int dt_bf16_supported(void) { return 0; }
int dt_bf16_step(void) { return -1; }
#endif
