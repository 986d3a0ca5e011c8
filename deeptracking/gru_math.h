/* What the C kernels share (gru_kernels.c with its #included gru_bf16.c, and gru_train_bf16.c): the
 * inline attribute, a vectorisable float32 exp with the sigmoid and tanh built on it, and float32 ->
 * bf16 rounding.  Part of each library's build key (deeptracking/ckernels.py, trainkernels.py). */
#ifndef DT_GRU_MATH_H
#define DT_GRU_MATH_H

#include <stdint.h>
#include <string.h>

#define DT_INLINE static inline __attribute__((always_inline))

/* exp(x): x = n ln2 + r with |r| <= ln2 / 2, exp(r) by Cephes' degree-6 polynomial, 2^n from the
 * exponent bits; written so that the compiler vectorises it (no libm call).  Relative error below
 * 2e-7 on [-87, 88]; inputs outside are clamped (to exp ~1.6e-38 / ~1.7e38, never inf), so
 * sigmoid saturates to 1 and to below 1e-38, tanh to exactly -1 and 1. */
DT_INLINE float dt_exp(float x) {
    x = __builtin_fminf(__builtin_fmaxf(x, -87.0f), 88.0f);
    float fn = __builtin_floorf(x * 1.44269504088896341f + 0.5f);
    int32_t n = (int32_t)fn;
    float r = x - fn * 0.693359375f;
    r = r - fn * -2.12194440e-4f;
    float p = 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * r * r + r + 1.0f;
    int32_t bits = (n + 127) << 23;
    float scale;
    memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

DT_INLINE float dt_sigmoid(float a) { return 1.0f / (1.0f + dt_exp(-a)); }
DT_INLINE float dt_tanh(float a) { return 1.0f - 2.0f / (dt_exp(2.0f * a) + 1.0f); }

/* float32 -> bf16 bits, rounded to nearest even, as vcvtneps2bf16 (inputs are finite: no NaN handling) */
DT_INLINE uint16_t dt_round_bf16(float f) {
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return (uint16_t)((u + 0x7fffu + ((u >> 16) & 1u)) >> 16);
}

#endif
