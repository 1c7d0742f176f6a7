/* Shared definitions for every clsway kernel.
 *
 * Conventions: positions and vectors are packed float triples (vload3/vstore3 on float*),
 * metres and seconds; indices are int32; every kernel takes the element count first and
 * guards `if (i >= count) return;` because the host rounds the global size up.
 */
#ifndef CLSWAY_COMMON_H
#define CLSWAY_COMMON_H

/* Bitwise agreement with the NumPy references needs unfused multiply-adds. */
#pragma OPENCL FP_CONTRACT OFF

/* Apply a row-major 3x4 affine transform m (12 floats) to point p. */
inline float3 affine_apply(__global const float *m, float3 p)
{
    return (float3)(m[0] * p.x + m[1] * p.y + m[2] * p.z + m[3],
                    m[4] * p.x + m[5] * p.y + m[6] * p.z + m[7],
                    m[8] * p.x + m[9] * p.y + m[10] * p.z + m[11]);
}

#endif
