/* Shared definitions for every clsway kernel.
 *
 * Conventions: positions and vectors are packed float triples (vload3/vstore3 on float*),
 * metres and seconds; indices are int32; every kernel takes the element count first and
 * guards `if (i >= count) return;` because the host rounds the global size up (a kernel whose
 * work-item steps several elements, launched with `items`, guards on its own work-item count,
 * a scalar parameter beside it). Parameters are
 * named after the host's declared fields (clsway/model.py), which bind to them by name; inputs
 * (const) come before outputs. A parameter X_next is the back buffer of a double-buffered X.
 *
 * Constants shared with Python come from clsway/constants.py as -D defines.
 */
#ifndef CLSWAY_COMMON_H
#define CLSWAY_COMMON_H

#if !defined(FORCE_QUANTUM) || !defined(LATTICE_LANES) || !defined(LATTICE_BLOCK_GATHER) || !defined(STATE_RANK) || !defined(NEIGHBOR_COUNT) || \
    !defined(GUST_CORNERS) || !defined(SKIN_BONES) || !defined(NOISE_KEY) || !defined(NOISE_INIT_KEY) || !defined(WIND_KEY) || \
    !defined(LIMIT_TOLERANCE) || !defined(CONTACT_MARGIN) || !defined(CONTACT_QUANTUM) || \
    !defined(CONTACT_ROUNDS) || !defined(CONTACT_BISECTIONS) || !defined(CONTACT_TURN_SAMPLES) || \
    !defined(WATCH_BLOCK)
#error "build with the -D defines of clsway.constants.kernel_defines()"
#endif

/* Bitwise agreement with the NumPy references needs unfused multiply-adds. */
#pragma OPENCL FP_CONTRACT OFF

/* Apply a row-major 3x4 affine transform m (12 floats) to point p. */
inline float3 affine_apply(__global const float *m, float3 p)
{
    return (float3)(m[0] * p.x + m[1] * p.y + m[2] * p.z + m[3],
                    m[4] * p.x + m[5] * p.y + m[6] * p.z + m[7],
                    m[8] * p.x + m[9] * p.y + m[10] * p.z + m[11]);
}

/* Index of forest-wide element i (of tree `tree`) in its template's shared arrays. */
inline int template_index(int i, int tree, __global const int *tree_start, __global const int *tree_template_start)
{
    return tree_template_start[tree] + (i - tree_start[tree]);
}

/* Gain h/R of F = a_vp / R with R in voxel edges; the improved fidelity
 * clamps R below at r_min. */
inline float drive_gain(float R, float h, float r_min)
{
    if (r_min > 0.0f) return h / fmax(R, r_min * h);
    return R > 0.0f ? h / R : 0.0f;
}

#endif
