/* Stage "noise": 1/f^beta noise, three independent signals (x, y, z) per voxel particle,
 * advanced once per simulation step; one work-item per particle.
 *
 * White Philox/Box-Muller normals go through a cascade of K first-order sections
 * (out = in - zero*in_prev + pole*out_prev): pole-zero pairs spaced geometrically over the band
 * shape the spectrum to f^-beta, and for beta >= 2 one leaky integrator section (zero 0) adds
 * the last f^-2 (clsway/noise.py designs them). Same seed, step and particle -> same numbers.
 *
 * Buffers (P particles, K sections):
 *   section_zero  (K,)        float32  zero of each section (z-plane, dimensionless)
 *   section_pole  (K,)        float32  pole of each section
 *   noise_state   (P,3,K+1)   float32  in/out: [k<K] previous input of section k, [K] previous output
 *   noise_value   (P,3)       float32  out: this step's sample per axis, unit standard deviation
 * Scalars: seed (uint32), step (uint32), sections K, gain (input scale for unit output variance).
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

__kernel void noise_advance(const int count,
                            const uint seed,
                            const uint step,
                            const int sections,
                            const float gain,
                            __global const float *section_zero,
                            __global const float *section_pole,
                            __global float *noise_state,
                            __global float *noise_value)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    philox4x32_key_t key = {{seed, 0x6E6F6973u}};
    philox4x32_ctr_t c0 = {{(uint)i, step, 0u, 0u}};
    philox4x32_ctr_t c1 = {{(uint)i, step, 1u, 0u}};
    const philox4x32_ctr_t r0 = philox4x32(c0, key);
    const philox4x32_ctr_t r1 = philox4x32(c1, key);
    const float2 n01 = normal_pair(r0.v[0], r0.v[1]);
    const float2 n2 = normal_pair(r1.v[0], r1.v[1]);
    const float white[3] = {n01.x, n01.y, n2.x};
    for (int axis = 0; axis < 3; ++axis) {
        __global float *s = noise_state + ((size_t)i * 3 + axis) * (sections + 1);
        float x = gain * white[axis];
        for (int k = 0; k < sections; ++k) {
            const float y = x - section_zero[k] * s[k] + section_pole[k] * s[k + 1];
            s[k] = x;
            x = y;
        }
        s[sections] = x;
        noise_value[(size_t)i * 3 + axis] = x;
    }
}
