/* The elementwise part of one float32 ConvGRU step, fused into one pass per gate set.
 *
 * After the two convolutions of a layer, the eager step streams the gate and state maps through
 * memory eight times (bias map, sigmoid, r*h, bias map, tanh, the update, two copies, the
 * decoder); these kernels do the same arithmetic in two passes.  Compiled and loaded by
 * deeptracking/ckernels.py; the tests compare every kernel with the torch path.
 *
 * Layout: every map is channels-last (NHWC), so pixel p's C channels are contiguous at
 * base + p * stride; a batch is `batch` images of `hw` pixels, image b starting at
 * base + b * hw * stride.  Bias maps (static memory) hold one image, contiguous.
 * Parallel over pixels with OpenMP: loaded into a process that has torch's libgomp, the kernels run
 * in torch's own thread pool, with torch.set_num_threads' thread count.
 */
#include "gru_math.h"

/* Gates: g = [z_pre | r_pre] (2C channels, pixel stride gs) from the gate convolution, m its bias
 * map (2C contiguous, or none); writes z = sigmoid(z_pre + m) over g's first C channels and
 * q = sigmoid(r_pre + m) * h into q (the candidate convolution's input slot). */
DT_INLINE void gates_body(long hw, const int C, const int has_map, float *g, long gs, const float *m,
                          const float *h, long hs, float *q, long qs) {
    #pragma omp for schedule(static)
    for (long p = 0; p < hw; ++p) {
        float *gp = g + p * gs;
        const float *mp = has_map ? m + p * 2 * C : 0;
        const float *hp = h + p * hs;
        float *qp = q + p * qs;
        #pragma omp simd
        for (int k = 0; k < C; ++k) {
            float zp = gp[k], rp = gp[C + k];
            if (has_map) { zp += mp[k]; rp += mp[C + k]; }
            gp[k] = dt_sigmoid(zp);
            qp[k] = dt_sigmoid(rp) * hp[k];
        }
    }
}

/* Update: c (C channels, stride cs) from the candidate convolution, m its bias map (or none),
 * z in g's first C channels; h <- h + z (tanh(c + m) - h) in place, copied into o1 and o2 (the next
 * layer's two input slots) when outs, and logits[p] += w . h_new when dec (the 1x1 decoder). */
DT_INLINE void update_body(long hw, const int C, const int has_map, const int outs, const int dec,
                           const float *c, long cs, const float *m, const float *g, long gs,
                           float *h, long hs, float *o1, long o1s, float *o2, long o2s,
                           const float *w, float *logits) {
    #pragma omp for schedule(static)
    for (long p = 0; p < hw; ++p) {
        const float *cp = c + p * cs, *zp = g + p * gs;
        const float *mp = has_map ? m + p * C : 0;
        float *hp = h + p * hs;
        float *ap = outs ? o1 + p * o1s : 0, *bp = outs ? o2 + p * o2s : 0;
        float acc = 0.0f;
        #pragma omp simd reduction(+ : acc)
        for (int k = 0; k < C; ++k) {
            float cand = cp[k];
            if (has_map) cand += mp[k];
            float hn = hp[k] + zp[k] * (dt_tanh(cand) - hp[k]);
            hp[k] = hn;
            if (outs) { ap[k] = hn; bp[k] = hn; }
            if (dec) acc += w[k] * hn;
        }
        if (dec) logits[p] += acc;
    }
}

/* The public entry points open the parallel region and dispatch, inside it, to bodies
 * specialised for C = 16 (every ConvGRU of the paper) and for which optional operands are
 * present, so that the inner loops are one vector wide with no branches.  (Inside the region:
 * the compiler outlines a region's body into its own function before it inlines, so constants
 * passed from outside a region would not reach the loops.) */
void dt_gru_gates(long batch, long hw, int C, float *g, long gs, const float *m, const float *h,
                  long hs, float *q, long qs) {
    for (long b = 0; b < batch; ++b) {
        float *gb = g + b * hw * gs, *qb = q + b * hw * qs;
        const float *hb = h + b * hw * hs;
        #pragma omp parallel
        {
            if (C == 16) {
                if (m) gates_body(hw, 16, 1, gb, gs, m, hb, hs, qb, qs);
                else gates_body(hw, 16, 0, gb, gs, m, hb, hs, qb, qs);
            } else {
                if (m) gates_body(hw, C, 1, gb, gs, m, hb, hs, qb, qs);
                else gates_body(hw, C, 0, gb, gs, m, hb, hs, qb, qs);
            }
        }
    }
}

#define DT_UPDATE(CC, MAP, OUTS, DEC) \
    update_body(hw, CC, MAP, OUTS, DEC, cb, cs, m, gb, gs, hb, hs, ab, o1s, bb, o2s, w, lb)
#define DT_UPDATE_FLAGS(CC)                                                   \
    do {                                                                      \
        if (m) {                                                              \
            if (outs) { if (w) DT_UPDATE(CC, 1, 1, 1); else DT_UPDATE(CC, 1, 1, 0); } \
            else      { if (w) DT_UPDATE(CC, 1, 0, 1); else DT_UPDATE(CC, 1, 0, 0); } \
        } else {                                                              \
            if (outs) { if (w) DT_UPDATE(CC, 0, 1, 1); else DT_UPDATE(CC, 0, 1, 0); } \
            else      { if (w) DT_UPDATE(CC, 0, 0, 1); else DT_UPDATE(CC, 0, 0, 0); } \
        }                                                                     \
    } while (0)

void dt_gru_update(long batch, long hw, int C, const float *c, long cs, const float *m,
                   const float *g, long gs, float *h, long hs, float *o1, long o1s, float *o2,
                   long o2s, const float *w, float *logits) {
    const int outs = o1 != 0 && o2 != 0;
    for (long b = 0; b < batch; ++b) {
        const float *cb = c + b * hw * cs, *gb = g + b * hw * gs;
        float *hb = h + b * hw * hs;
        float *ab = outs ? o1 + b * hw * o1s : 0, *bb = outs ? o2 + b * hw * o2s : 0;
        float *lb = logits ? logits + b * hw : 0;
        #pragma omp parallel
        {
            if (C == 16) DT_UPDATE_FLAGS(16);
            else DT_UPDATE_FLAGS(C);
        }
    }
}

/* Copies the input x (batch images of hw pixels and C channels, any layout: element (b, k, q) at
 * src[b * bs + k * cs + q * ps]) into two channels-last slots (the first layer's two inputs). */
void dt_copy2(long batch, long hw, int C, const float *src, long bs, long cs, long ps,
              float *d1, long d1s, float *d2, long d2s) {
    for (long b = 0; b < batch; ++b) {
        const float *sb = src + b * bs;
        float *ab = d1 + b * hw * d1s, *bb = d2 + b * hw * d2s;
        #pragma omp parallel for schedule(static)
        for (long q = 0; q < hw; ++q) {
            for (int k = 0; k < C; ++k) {
                float v = sb[k * cs + q * ps];
                ab[q * d1s + k] = v;
                bb[q * d2s + k] = v;
            }
        }
    }
}

/* The bf16 step (dt_bf16_*), where the compiler targets AVX512-BF16. */
#include "gru_bf16.c"

/* The kernels' interface version: ckernels.py checks it after loading. */
int dt_version(void) { return 3; }
