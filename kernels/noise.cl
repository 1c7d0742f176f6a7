/* Stage "noise": 1/f^beta noise, three independent signals (x, y, z) per element of a noise bank,
 * advanced once per noise interval (every noise_stride simulation steps: 1 in paper fidelity, the
 * paper's noise every step; improved fidelity samples it at noise.rate and the lattice interpolates
 * linearly between the last two samples, noise_prev and noise_value); one work-item per element. Two banks use these kernels: the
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
                         __global const float *noise_state_factor,
                         __global float *noise_state)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int n = noise_sections + 1;
    philox4x32_key_t k = {{seed, NOISE_INIT_KEY}};
    for (int axis = 0; axis < 3; ++axis) {
        float z[STATE_RANK];
        for (int q = 0; 2 * q < noise_rank; ++q) {
            philox4x32_ctr_t ctr = {{noise_key[i], 0xFFFFFFFFu, 512u * stream_base + (uint)(2 + 8 * axis + q),
                                     (uint)noise_tree[i]}};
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

__kernel void noise_advance(const int count,
                            const uint seed,
                            const uint stream_base,
                            const uint step,
                            const int noise_sections,
                            const float noise_gain,
                            __global const uint *noise_key,
                            __global const int *noise_tree,
                            __global const float *noise_zero,
                            __global const float *noise_pole,
                            __global float *noise_state,
                            __global float *noise_value,
                            __global float *noise_prev)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    store3(load3(i, noise_value), i, noise_prev);
    const float3 w = white3(noise_key[i], (uint)noise_tree[i], seed, step, stream_base);
    const float white[3] = {w.x, w.y, w.z};
    for (int axis = 0; axis < 3; ++axis) {
        __global float *s = noise_state + ((size_t)i * 3 + axis) * (noise_sections + 1);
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
