/* Shared definitions for every clsway kernel.
 *
 * Conventions: positions and vectors are packed float triples (load3/store3 below, on float*),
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

/* Loads, stores and a few built-ins of our own, written out so that they always inline. PoCL
 * links each kernel against a built-in library compiled for one CPU of a family (haswell for
 * AVX2) and compiles the kernel for the host's own (znver3 on an AMD EPYC); where the two
 * differ in any feature bit LLVM will not inline across them, and every vload3, select or sqrt
 * became a function call per lane, which also stopped the work-group loop from vectorising
 * (docs/method.md, "Built-ins"). Element by element, so no alignment is assumed; bit for bit
 * what the built-ins give. Plain C, one name per type: overloading is a clang extension that not
 * every OpenCL compiler has. */
inline float3 load3(size_t i, __global const float *p) { p += 3 * i; return (float3)(p[0], p[1], p[2]); }
inline int3 load3_int(size_t i, __global const int *p) { p += 3 * i; return (int3)(p[0], p[1], p[2]); }
inline float4 load4(size_t i, __global const float *p) { p += 4 * i; return (float4)(p[0], p[1], p[2], p[3]); }
inline float8 load8(size_t i, __global const float *p)
{
    p += 8 * i;
    return (float8)(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]);
}
inline float8 load8_private(const float *p) { return (float8)(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]); }
inline uchar8 load8_uchar(size_t i, __global const uchar *p)
{
    p += 8 * i;
    return (uchar8)(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]);
}
inline uint8 load8_uint(size_t i, __global const uint *p)
{
    p += 8 * i;
    return (uint8)(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]);
}
inline int8 load8_int(size_t i, __global const int *p)
{
    p += 8 * i;
    return (int8)(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7]);
}
inline void store3(float3 v, size_t i, __global float *p) { p += 3 * i; p[0] = v.x; p[1] = v.y; p[2] = v.z; }
inline void store4(float4 v, size_t i, __global float *p) { p += 4 * i; p[0] = v.x; p[1] = v.y; p[2] = v.z; p[3] = v.w; }
inline void store8(float8 v, size_t i, __global float *p)
{
    p += 8 * i;
    p[0] = v.s0; p[1] = v.s1; p[2] = v.s2; p[3] = v.s3; p[4] = v.s4; p[5] = v.s5; p[6] = v.s6; p[7] = v.s7;
}
/* 8 packed triples from row i0 on, as x, y, z lanes. Three 8-wide loads, never a 16-wide value:
 * PoCL 3.0 on an AVX-512 host compiles for a target without it, and a program that passes
 * 512-bit vectors between functions builds, but its cached binary loses its kernels
 * (clCreateKernel: INVALID_KERNEL_NAME in the next process). */
inline void load_lanes(__global const float *a, const int i0, float8 *x, float8 *y, float8 *z)
{
    const float8 p = load8(0, a + 3 * i0), q = load8(0, a + 3 * i0 + 8), r = load8(0, a + 3 * i0 + 16);
    *x = (float8)(p.s0, p.s3, p.s6, q.s1, q.s4, q.s7, r.s2, r.s5);
    *y = (float8)(p.s1, p.s4, p.s7, q.s2, q.s5, r.s0, r.s3, r.s6);
    *z = (float8)(p.s2, p.s5, q.s0, q.s3, q.s6, r.s1, r.s4, r.s7);
}

inline void store_lanes(__global float *a, const int i0, const float8 x, const float8 y, const float8 z)
{
    store8((float8)(x.s0, y.s0, z.s0, x.s1, y.s1, z.s1, x.s2, y.s2), 0, a + 3 * i0);
    store8((float8)(z.s2, x.s3, y.s3, z.s3, x.s4, y.s4, z.s4, x.s5), 0, a + 3 * i0 + 8);
    store8((float8)(y.s5, z.s5, x.s6, y.s6, z.s6, x.s7, y.s7, z.s7), 0, a + 3 * i0 + 16);
}
/* The lattice's lanes (kernels/lattice.cl and collide.cl step LATTICE_LANES particles a
 * work-item): one type and helper name a width, so that the kernels are written once. 16 lanes
 * are two halves of 8 through the 8-lane helpers: the same loads, roots and conversions lane for
 * lane, so the same bits, where the compiler packs them into 512-bit registers. */
inline float16 load16_private(const float *p) { return (float16)(load8_private(p), load8_private(p + 8)); }
inline uchar16 load16_uchar(size_t i, __global const uchar *p)
{
    return (uchar16)(load8_uchar(2 * i, p), load8_uchar(2 * i + 1, p));
}
inline void load_lanes16(__global const float *a, const int i0, float16 *x, float16 *y, float16 *z)
{
    float8 xl, yl, zl, xh, yh, zh;
    load_lanes(a, i0, &xl, &yl, &zl);
    load_lanes(a, i0 + 8, &xh, &yh, &zh);
    *x = (float16)(xl, xh); *y = (float16)(yl, yh); *z = (float16)(zl, zh);
}
inline void store_lanes16(__global float *a, const int i0, const float16 x, const float16 y, const float16 z)
{
    store_lanes(a, i0, x.lo, y.lo, z.lo);
    store_lanes(a, i0 + 8, x.hi, y.hi, z.hi);
}
/* 8 (16) triples as x, y, z lanes. */
inline void split_lanes8(const float3 *p, float8 *x, float8 *y, float8 *z)
{
    *x = (float8)(p[0].x, p[1].x, p[2].x, p[3].x, p[4].x, p[5].x, p[6].x, p[7].x);
    *y = (float8)(p[0].y, p[1].y, p[2].y, p[3].y, p[4].y, p[5].y, p[6].y, p[7].y);
    *z = (float8)(p[0].z, p[1].z, p[2].z, p[3].z, p[4].z, p[5].z, p[6].z, p[7].z);
}
inline void split_lanes16(const float3 *p, float16 *x, float16 *y, float16 *z)
{
    float8 xl, yl, zl, xh, yh, zh;
    split_lanes8(p, &xl, &yl, &zl);
    split_lanes8(p + 8, &xh, &yh, &zh);
    *x = (float16)(xl, xh); *y = (float16)(yl, yh); *z = (float16)(zl, zh);
}
/* 8 values `stride` floats apart, as lanes (an element's field of 8 consecutive elements stored whole). */
inline float8 load8_strided(__global const float *p, const size_t stride)
{
    return (float8)(p[0], p[stride], p[2 * stride], p[3 * stride], p[4 * stride], p[5 * stride], p[6 * stride],
                    p[7 * stride]);
}
inline void store8_strided(const float8 v, __global float *p, const size_t stride)
{
    p[0] = v.s0; p[stride] = v.s1; p[2 * stride] = v.s2; p[3 * stride] = v.s3;
    p[4 * stride] = v.s4; p[5 * stride] = v.s5; p[6 * stride] = v.s6; p[7 * stride] = v.s7;
}
/* select(a, b, c) of a comparison's mask: b where c is true */
inline float8 pick8(float8 a, float8 b, int8 c) { return c ? b : a; }
/* IEEE square root, absolute value, fmax and fmin: on PoCL (which defines POCL_DEVICE_ADDRESS_BITS)
 * the LLVM intrinsics its built-ins wrap; elsewhere the built-ins themselves, since not every
 * OpenCL compiler takes clang's __builtin_ names (Oclgrind does not know llvm.sqrt). */
#ifdef POCL_DEVICE_ADDRESS_BITS
#define CLSWAY_SQRT __builtin_sqrtf
#define CLSWAY_FABS __builtin_fabsf
#define CLSWAY_FMAX __builtin_fmaxf
#define CLSWAY_FMIN __builtin_fminf
#else
#define CLSWAY_SQRT sqrt
#define CLSWAY_FABS fabs
#define CLSWAY_FMAX fmax
#define CLSWAY_FMIN fmin
#endif
inline float root(float x) { return CLSWAY_SQRT(x); }
inline float8 root8(float8 x)
{
    return (float8)(CLSWAY_SQRT(x.s0), CLSWAY_SQRT(x.s1), CLSWAY_SQRT(x.s2), CLSWAY_SQRT(x.s3),
                    CLSWAY_SQRT(x.s4), CLSWAY_SQRT(x.s5), CLSWAY_SQRT(x.s6), CLSWAY_SQRT(x.s7));
}
inline float16 pick16(float16 a, float16 b, int16 c) { return c ? b : a; }
inline float16 root16(float16 x) { return (float16)(root8(x.lo), root8(x.hi)); }
/* The OR of a lane mask's lanes (nonzero where any lane is). */
inline int any_lane8(int8 m)
{
    const int4 q = m.lo | m.hi;
    const int2 d = q.lo | q.hi;
    return d.x | d.y;
}
inline int any_lane16(int16 m) { return any_lane8(m.lo | m.hi); }
/* Three long lanes as the packed triples of their lanes (x0, y0, z0, x1, ...) into f. */
inline void store_long_lanes8(const long8 x, const long8 y, const long8 z, long *f)
{
    f[0] = x.s0; f[1] = y.s0; f[2] = z.s0; f[3] = x.s1; f[4] = y.s1; f[5] = z.s1; f[6] = x.s2; f[7] = y.s2;
    f[8] = z.s2; f[9] = x.s3; f[10] = y.s3; f[11] = z.s3; f[12] = x.s4; f[13] = y.s4; f[14] = z.s4;
    f[15] = x.s5; f[16] = y.s5; f[17] = z.s5; f[18] = x.s6; f[19] = y.s6; f[20] = z.s6; f[21] = x.s7;
    f[22] = y.s7; f[23] = z.s7;
}
inline void store_long_lanes16(const long16 x, const long16 y, const long16 z, long *f)
{
    store_long_lanes8(x.lo, y.lo, z.lo, f);
    store_long_lanes8(x.hi, y.hi, z.hi, f + 24);
}
inline void store_long_lanes1(const long x, const long y, const long z, long *f) { f[0] = x; f[1] = y; f[2] = z; }

/* LATTICE_LANES wide: floatL, intL, longL and the helpers of that width (1: plain scalars, a
 * particle a work-item on a GPU). */
#if LATTICE_LANES == 16
typedef float16 floatL;
typedef int16 intL;
typedef long16 longL;
#define LANE_INDEX ((int16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15))
#define pickL pick16
#define rootL root16
#define loadL_private load16_private
#define loadL_uchar load16_uchar
#define load_lanesL load_lanes16
#define store_lanesL store_lanes16
#define split_lanesL split_lanes16
#define any_laneL any_lane16
#define store_long_lanesL store_long_lanes16
#define convert_intL convert_int16
#define convert_longL convert_long16
#define convert_longL_rte convert_long16_rte
#elif LATTICE_LANES == 8
typedef float8 floatL;
typedef int8 intL;
typedef long8 longL;
#define LANE_INDEX ((int8)(0, 1, 2, 3, 4, 5, 6, 7))
#define pickL pick8
#define rootL root8
#define loadL_private load8_private
#define loadL_uchar load8_uchar
#define load_lanesL load_lanes
#define store_lanesL store_lanes
#define split_lanesL split_lanes8
#define any_laneL any_lane8
#define store_long_lanesL store_long_lanes8
#define convert_intL convert_int8
#define convert_longL convert_long8
#define convert_longL_rte convert_long8_rte
#elif LATTICE_LANES == 1
typedef float floatL;
typedef int intL;
typedef long longL;
#define LANE_INDEX 0
#define loadL_private(p) ((p)[0])
#define any_laneL(m) (m)
#define store_long_lanesL store_long_lanes1
#define convert_longL convert_long
#define convert_longL_rte convert_long_rte
#else
#error "LATTICE_LANES must be 1, 8 or 16"
#endif
inline float dot3(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline float norm3(float3 a) { return root(dot3(a, a)); }
/* a / |a| (a divided by its length: the NumPy references' normalisation; no rescaling for huge or tiny a). */
inline float3 unit3(float3 a) { return a / norm3(a); }
inline float magnitude(float x) { return CLSWAY_FABS(x); }
inline float3 cross3(float3 a, float3 b) { return (float3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x); }
inline float3 fmin3(float3 a, float3 b) { return (float3)(CLSWAY_FMIN(a.x, b.x), CLSWAY_FMIN(a.y, b.y), CLSWAY_FMIN(a.z, b.z)); }
inline float3 fmax3(float3 a, float3 b) { return (float3)(CLSWAY_FMAX(a.x, b.x), CLSWAY_FMAX(a.y, b.y), CLSWAY_FMAX(a.z, b.z)); }
inline float clampf(float x, float lo, float hi) { return CLSWAY_FMIN(CLSWAY_FMAX(x, lo), hi); }
inline int least(int a, int b) { return a < b ? a : b; }
inline int3 least3(int3 a, int3 b) { return b < a ? b : a; }
inline int3 most3(int3 a, int3 b) { return a < b ? b : a; }
inline int3 clamp3_int(int3 x, int3 lo, int3 hi) { return least3(most3(x, lo), hi); }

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

/* Linear blend skinning over a branch vertex's skin (row t of the template skin arrays, in tree
 * `tree`): sum += w * (value) for each of its SKIN_BONES slots of nonzero weight w, in slot order,
 * with `bone` naming the slot's forest bone inside `value`; a slot of weight 0 is unused and its
 * bone is never read. A macro because what is blended is an expression of the bone, and OpenCL C
 * passes no functions: the bone's transform of the rest position (branches_skin) or its contact
 * push (contacts_skin). */
#define SKIN_BLEND(sum, bone, value, tree, t, tree_bone_start, template_branch_vertex_bones,                 \
                   template_branch_vertex_weights)                                                          \
    for (int skin_slot = 0; skin_slot < SKIN_BONES; ++skin_slot) {                                          \
        const float skin_weight = (template_branch_vertex_weights)[SKIN_BONES * (t) + skin_slot];           \
        if (skin_weight == 0.0f) continue;                                                                  \
        const int bone = (tree_bone_start)[tree] + (template_branch_vertex_bones)[SKIN_BONES * (t) + skin_slot]; \
        (sum) += skin_weight * (value);                                                                     \
    }

/* Gain h/R of F = a_vp / R with R in voxel edges; the improved fidelity
 * clamps R below at r_min. */
inline float drive_gain(float R, float h, float r_min)
{
    if (r_min > 0.0f) return h / CLSWAY_FMAX(R, r_min * h);
    return R > 0.0f ? h / R : 0.0f;
}

#endif
