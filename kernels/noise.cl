/* Stage "noise": 1/f^beta noise, three independent signals (x, y, z) per element of a noise bank,
 * advanced once per noise interval (every noise_stride simulation steps: 1 in paper fidelity, the
 * paper's noise every step; improved fidelity samples it at noise.rate and the lattice interpolates
 * linearly between the last two samples, noise_prev and noise_value); one work-item per element
 * (noise_advance: per 8 consecutive elements). Two banks use these kernels: the
 * voxel particles' (noise_*) and, with gusts on, the gust nodes' (gust_*); the host binds the
 * bank's fields to the noise_* parameters.
 *
 * White Philox numbers (uniform, unit variance) go through a cascade of K first-order sections
 * (out = in - zero*in_prev + pole*out_prev): pole-zero pairs spaced geometrically over the band
 * shape the spectrum to f^-beta, and for beta >= 2 one leaky integrator section (zero 0) adds
 * the last f^-2 (clsway/stages/noise.py designs them). A particle's numbers are keyed by (tree,
 * its corner's index in the tree's dense box), not by its place in the sparse arrays: the same
 * corner gets the same signal however sparse the lattice. Same seed -> the same white input on
 * any device, bit for bit (the stationary start drawn by noise_init uses Box-Muller normals).
 *
 * Buffers (n elements of the bank, K sections, R = noise_rank):
 *   noise_key           (n,)        uint32   key of each element (dense-box corner index of a particle)
 *   noise_tree          (n,)        int32    tree of each element
 *   tree_key            (T,)        uint32   each tree's index in the whole forest (keys its numbers:
 *                                            a tile of trees draws what the whole forest does)
 *   noise_state_factor  (K+1,R)     float32  L with L L^T ~ the filter's stationary state covariance
 *                                            (its top R eigenvectors: > 99.999% of the variance)
 *   noise_zero          (K,)        float32  zero of each section (z-plane, dimensionless)
 *   noise_pole          (K,)        float32  pole of each section
 *   noise_state         (n,3,K+1)   float32  in/out: [k<K] previous input of section k, [K] previous output
 *   noise_value         (n,3)       float32  in/out: the interval's sample per axis, unit standard deviation
 *   noise_prev          (n,3)       float32  out: the sample before it (noise_value as it was)
 * Scalars: seed (uint32), step (uint32: the noise interval's number), noise_sections K, noise_rank R, noise_gain (input scale
 *          for unit output variance), stream_base (0: voxel particles, 2: gust nodes; keeps their
 *          random numbers apart). noise_init fills noise_state; noise_advance steps it and writes
 *          noise_value.
 */
#include "common.h"
#include <pyopencl-random123/philox.cl>

#if NOISE_LANES != 8
#error "noise_advance is written for blocks of 8 lanes (float8)"
#endif

/* Two standard normals from two 32-bit words (Box-Muller; u in (0,1], never 0). */
inline float2 normal_pair(uint a, uint b)
{
    const float u1 = ((float)(a >> 8) + 1.0f) * 0x1.0p-24f;
    const float u2 = (float)(b >> 8) * 0x1.0p-24f;
    const float r = sqrt(-2.0f * log(u1));
    const float t = 6.283185307179586f * u2;
    return (float2)(r * cos(t), r * sin(t));
}

/* The white input of (element, step): three uniform numbers of unit variance from one Philox
 * call (words 0-2 of the counter (key, step, stream_base, tree)). Uniform, not normal: the
 * filters sum many past inputs, so their output is Gaussian anyway (central limit), and the
 * white spectrum is the same; Box-Muller's log/sin/cos cost 3x the rest of the stage on PoCL.
 * Exact in float32 on every device: 23-bit integers, a half, powers of two, one rounding. */
inline float uniform_unit_variance(uint word)
{
    return (((float)(word >> 9) + 0.5f) * 0x1.0p-23f - 0.5f) * 3.4641016151377544f;  /* sqrt(12) */
}

inline float3 white3(uint key0, uint tree, uint seed, uint step, uint stream_base)
{
    philox4x32_key_t k = {{seed, NOISE_KEY}};
    philox4x32_ctr_t c = {{key0, step, stream_base, tree}};
    const philox4x32_ctr_t r = philox4x32(c, k);
    return (float3)(uniform_unit_variance(r.v[0]), uniform_unit_variance(r.v[1]), uniform_unit_variance(r.v[2]));
}

/* Draw each element's filter state from the stationary distribution: s = L n, n standard
 * normal; normal pair q of an axis from the counter (key, 0xFFFFFFFF, 512 stream_base + 2 + 8 axis
 * + q, tree). */
__kernel void noise_init(const int count,
                         const uint seed,
                         const uint stream_base,
                         const int noise_sections,
                         const int noise_rank,
                         __global const uint *noise_key,
                         __global const int *noise_tree,
                         __global const uint *tree_key,
                         __global const float *noise_state_factor,
                         __global float *noise_state)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int n = noise_sections + 1;
    philox4x32_key_t k = {{seed, NOISE_INIT_KEY}};
    const uint tree = tree_key[noise_tree[i]];
    for (int axis = 0; axis < 3; ++axis) {
        float z[STATE_RANK];
        for (int q = 0; 2 * q < noise_rank; ++q) {
            philox4x32_ctr_t ctr = {{noise_key[i], 0xFFFFFFFFu, 512u * stream_base + (uint)(2 + 8 * axis + q), tree}};
            const philox4x32_ctr_t w = philox4x32(ctr, k);
            const float2 pair = normal_pair(w.v[0], w.v[1]);
            z[2 * q] = pair.x;
            if (2 * q + 1 < noise_rank) z[2 * q + 1] = pair.y;
        }
        __global float *s = noise_state + ((size_t)i * 3 + axis) * n;
        for (int r = 0; r < n; ++r) {
            float acc = 0.0f;
            for (int c = 0; c < noise_rank; ++c) acc += noise_state_factor[r * noise_rank + c] * z[c];
            s[r] = acc;
        }
    }
}

/* mul_hi of 8 lanes by a constant, in plain integer arithmetic (the built-in mul_hi is a call per
 * lane on PoCL, common.h). */
/* in halves: no 512-bit vector (ulong8) crosses a function (see load_lanes in common.h) */
inline uint4 mul_hi4(const uint4 a, const uint m) { return convert_uint4((convert_ulong4(a) * (ulong)m) >> 32); }
inline uint8 mul_hi8(const uint8 a, const uint m) { return (uint8)(mul_hi4(a.lo, m), mul_hi4(a.hi, m)); }

/* Philox4x32-10 of 8 counters under one key: bit for bit Random123's philox4x32 (pyopencl's,
 * which white3 and the tail of noise_advance call), its rounds written out on lanes. */
inline void philox8(uint8 *c0, uint8 *c1, uint8 *c2, uint8 *c3, uint k0, uint k1)
{
    for (int r = 0; r < 10; ++r) {
        if (r) { k0 += 0x9E3779B9u; k1 += 0xBB67AE85u; }
        const uint8 hi0 = mul_hi8(*c0, 0xD2511F53u), lo0 = *c0 * 0xD2511F53u;
        const uint8 hi1 = mul_hi8(*c2, 0xCD9E8D57u), lo1 = *c2 * 0xCD9E8D57u;
        *c0 = hi1 ^ *c1 ^ k0;
        *c1 = lo1;
        *c2 = hi0 ^ *c3 ^ k1;
        *c3 = lo0;
    }
}

/* uniform_unit_variance of 8 words; the 23-bit integer becomes a float through its bits (2^23 + m,
 * less 2^23: exact, as the scalar conversion is). */
inline float8 uniform_unit_variance8(const uint8 word)
{
    const float8 m = as_float8((word >> 9) | 0x4B000000u) - 8388608.0f;
    return ((m + 0.5f) * 0x1.0p-23f - 0.5f) * 3.4641016151377544f;
}

/* The tree keys of 8 consecutive elements: elements are stored tree after tree, so where the first
 * and last share a tree, all do (nearly every block). */
inline uint8 tree_keys8(__global const int *noise_tree, __global const uint *tree_key)
{
    const int8 t = load8_int(0, noise_tree);
    if (t.s0 == t.s7) return (uint8)(tree_key[t.s0]);
    return (uint8)(tree_key[t.s0], tree_key[t.s1], tree_key[t.s2], tree_key[t.s3],
                   tree_key[t.s4], tree_key[t.s5], tree_key[t.s6], tree_key[t.s7]);
}

/* One work-item per 8 consecutive elements, as the lanes of 8-wide vectors: the Philox rounds and
 * the sections' arithmetic vectorise (PoCL did not vectorise the one-element loop across
 * work-items: its random numbers came from a called function). The state keeps its layout, an
 * element's taps together: read through 8 strides, it measured faster than tap-major arrays, whose
 * 3 (K+1) streams a work-group reads and writes at once. The last, partial block steps element by
 * element through the very same operations, so every element gets the same bits in either path. */
__kernel void noise_advance(const int count,
                            const uint seed,
                            const uint stream_base,
                            const uint step,
                            const int noise_sections,
                            const float noise_gain,
                            __global const uint *noise_key,
                            __global const int *noise_tree,
                            __global const uint *tree_key,
                            __global const float *noise_zero,
                            __global const float *noise_pole,
                            __global float *noise_state,
                            __global float *noise_value,
                            __global float *noise_prev)
{
    const int i0 = NOISE_LANES * get_global_id(0);
    if (i0 >= count) return;
    const int taps = noise_sections + 1;
    if (i0 + NOISE_LANES <= count) {
        float8 vx, vy, vz;
        load_lanes(noise_value, i0, &vx, &vy, &vz);
        store_lanes(noise_prev, i0, vx, vy, vz);
        uint8 c0 = load8_uint(0, noise_key + i0), c1 = (uint8)(step), c2 = (uint8)(stream_base);
        uint8 c3 = tree_keys8(noise_tree + i0, tree_key);
        philox8(&c0, &c1, &c2, &c3, seed, NOISE_KEY);
        const float8 white[3] = {uniform_unit_variance8(c0), uniform_unit_variance8(c1), uniform_unit_variance8(c2)};
        float8 out[3];
        const size_t stride = 3 * (size_t)taps;
        for (int axis = 0; axis < 3; ++axis) {
            __global float *s = noise_state + ((size_t)i0 * 3 + axis) * taps;
            float8 x = noise_gain * white[axis];
            float8 next = load8_strided(s, stride);
            for (int k = 0; k < noise_sections; ++k) {
                const float8 previous_input = next;
                next = load8_strided(s + k + 1, stride);
                const float8 y = x - noise_zero[k] * previous_input + noise_pole[k] * next;
                store8_strided(x, s + k, stride);
                x = y;
            }
            store8_strided(x, s + noise_sections, stride);
            out[axis] = x;
        }
        store_lanes(noise_value, i0, out[0], out[1], out[2]);
        return;
    }
    for (int i = i0; i < count; ++i) {
        store3(load3(i, noise_value), i, noise_prev);
        const float3 w = white3(noise_key[i], tree_key[noise_tree[i]], seed, step, stream_base);
        const float white[3] = {w.x, w.y, w.z};
        for (int axis = 0; axis < 3; ++axis) {
            __global float *s = noise_state + ((size_t)i * 3 + axis) * taps;
            float x = noise_gain * white[axis];
            for (int k = 0; k < noise_sections; ++k) {
                const float y = x - noise_zero[k] * s[k] + noise_pole[k] * s[k + 1];
                s[k] = x;
                x = y;
            }
            s[noise_sections] = x;
            noise_value[(size_t)i * 3 + axis] = x;
        }
    }
}

/* The bank's current value without a step: the filter's last output (its state's last tap), as
 * both samples, so that the lattice can be settled against the forcing of the moment before the
 * first step. */
__kernel void noise_current(const int count,
                            const int noise_sections,
                            __global const float *noise_state,
                            __global float *noise_value,
                            __global float *noise_prev)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    for (int axis = 0; axis < 3; ++axis) {
        const float x = noise_state[((size_t)i * 3 + axis) * (noise_sections + 1) + noise_sections];
        noise_value[(size_t)i * 3 + axis] = x;
        noise_prev[(size_t)i * 3 + axis] = x;
    }
}
