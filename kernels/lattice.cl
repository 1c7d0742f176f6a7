/* Stage "lattice": voxel particles under F_vp = F_big + F_small (paper eq. 7), with
 * F_small = f_n + Pf_m (eq. 3), plus the tether (improved fidelity), damping and pinned base;
 * semi-implicit Euler. One work-item per particle; gathers its neighbours (no atomics).
 *
 * Inter-particle force Pf_m on i from neighbour j, d = |x_i - x_j| / L_ij (L_ij its rest length):
 *   f = k_link * L_ij * (1 - d) / d  along (x_i - x_j)/|x_i - x_j|  =  k_link L (L - |r|) / |r|^2  r
 * zero at d = 1, repulsive below (unbounded as d -> 0), attractive above (tending to k_link*L_ij);
 * for small strain it is a spring of stiffness k_link. Potential k_link L^2 (d - 1 - ln d) >= 0.
 * The lattice is regular: L_ij = h * {1, sqrt2, sqrt3} by the link's class (NEIGHBOR_OFFSETS lists
 * the 6 edges, then the 12 face and the 8 body diagonals), so no rest position is gathered and a
 * link costs one square root. Those nominal lengths differ from the float32 rest pose's by
 * round-off; particle_rest_link (the same sum on the rest pose, by lattice_rest_link) is taken
 * off before k_link scales it, so that rest stays an exact equilibrium whatever k_link. An absent neighbour reads the particle itself
 * (r = 0) and adds nothing: no branch in the link loop. The links are summed lane-wise then pairwise
 * (link_force), not in NEIGHBOR_OFFSETS order: the reference (float64) agrees to round-off.
 *
 * Buffers (P particles, T trees, Pt template particles over all templates, G gust nodes):
 *   particle_tree                 (P,)     int32    tree of each particle
 *   tree_particle_start           (T+1,)   int32    first particle of each tree
 *   tree_template_particle_start  (T,)     int32    first template particle of the tree's template
 *   template_particle_neighbors   (Pt,26)  int32    template-local neighbour index, -1 if absent
 *   template_particle_pinned      (Pt,)    uint8    1 for the pinned bottom layer
 *   tree_h                        (T,)     float32  voxel edge of each tree (m)
 *   particle_rest                 (P,3)    float32  rest positions (m)
 *   particle_rest_link            (P,3)    float32  link_force (Pf_m / k_link) on the rest pose (m)
 *   noise_prev, noise_value       (P,3)    float32  unit-variance 1/f^beta noise: the last two samples
 *   tree_gust_node_start          (T+1,)   int32    first gust node of each tree
 *   template_particle_gust_node   (Pt,8)   int32    tree-local gust nodes around each particle
 *   template_particle_gust_weight (Pt,8)   float32  their trilinear weights
 *   gust_prev, gust_value         (G,3)    float32  unit-variance 1/f^beta noise of every gust node: likewise
 *   particle_force_big            (P,3)    float32  wind force per unit mass (m/s^2)
 *   particle_pos, particle_vel    (P,3)    float32  state at the start of the step (m, m/s)
 *   particle_pos_next, particle_vel_next (P,3) float32  out: state at its end
 *   particle_accel                (P,3)    float32  out: a_vp = dv/dt this step (m/s^2)
 * lattice_rest_link writes particle_rest_link (its only output) once, after the build.
 * Scalars: dt (s), lattice_k_link (1/s^2), lattice_k_tether (1/s^2), lattice_damping (1/s),
 *          noise_amplitude and gust_amplitude (m/s^2; gust 0 skips the gust buffers), noise_blend w:
 *          the step's noise is (1 - w) prev + w value (w = 1, exactly the last sample, where the
 *          noise is sampled every step).
 */
#include "common.h"

/* Sum of Pf_m / k_link (m) over the links of particle i at the positions pos (the particle's own is x):
 * one inline function for the step and for the rest pose's force, so that both round alike. */
/* Sum of Pf_m / k_link (m) over the links of particle i at the positions pos (the particle's own is x):
 * one inline function for the step and for the rest pose's force, so that both round alike.
 * The 26 links are gathered into lanes of float16 vectors (the last 6 lanes r = 0, which adds
 * nothing) so that the square roots and divisions, most of the step's cost, run as vector
 * instructions: PoCL does not vectorise a gather loop across work-items. */
inline float3 link_force(const int i, const int base, const int t, const float3 x, const float h,
                         __global const int *template_particle_neighbors, __global const float *pos)
{
    __global const int *nb = template_particle_neighbors + t * NEIGHBOR_COUNT;
    float rx[32], ry[32], rz[32];
    for (int k = 0; k < 32; ++k) {
        float3 r = (float3)(0.0f);
        if (k < NEIGHBOR_COUNT) {
            const int j = nb[k];
            r = x - vload3(j < 0 ? i : base + j, pos);
        }
        rx[k] = r.x; ry[k] = r.y; rz[k] = r.z;
    }
    const float s2 = h * 1.41421356f, s3 = h * 1.73205081f;
    /* lanes 0-5 edges, 6-17 face diagonals, 18-25 body diagonals (NEIGHBOR_OFFSETS' order) */
    const float16 rest_a = (float16)(h, h, h, h, h, h, s2, s2, s2, s2, s2, s2, s2, s2, s2, s2);
    const float16 rest_b = (float16)(s2, s2, s3, s3, s3, s3, s3, s3, s3, s3, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f);
    const float16 ax = vload16(0, rx), ay = vload16(0, ry), az = vload16(0, rz);
    const float16 bx = vload16(1, rx), by = vload16(1, ry), bz = vload16(1, rz);
    const float16 a2 = ax * ax + ay * ay + az * az, b2 = bx * bx + by * by + bz * bz;
    const float16 ca = select((float16)(0.0f), rest_a * (rest_a - sqrt(a2)) / a2, a2 > 0.0f);
    const float16 cb = select((float16)(0.0f), rest_b * (rest_b - sqrt(b2)) / b2, b2 > 0.0f);
    const float16 sx = ca * ax + cb * bx, sy = ca * ay + cb * by, sz = ca * az + cb * bz;
    const float8 x8 = sx.lo + sx.hi, y8 = sy.lo + sy.hi, z8 = sz.lo + sz.hi;
    const float4 x4 = x8.lo + x8.hi, y4 = y8.lo + y8.hi, z4 = z8.lo + z8.hi;
    const float2 x2 = x4.lo + x4.hi, y2 = y4.lo + y4.hi, z2 = z4.lo + z4.hi;
    return (float3)(x2.x + x2.y, y2.x + y2.y, z2.x + z2.y);
}

__kernel void lattice_rest_link(const int count,
                                 __global const int *particle_tree,
                                 __global const int *tree_particle_start,
                                 __global const int *tree_template_particle_start,
                                 __global const int *template_particle_neighbors,
                                 __global const float *tree_h,
                                 __global const float *particle_rest,
                                 __global float *particle_rest_link)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = particle_tree[i];
    const int base = tree_particle_start[tree];
    const int t = template_index(i, tree, tree_particle_start, tree_template_particle_start);
    const float3 f = link_force(i, base, t, vload3(i, particle_rest), tree_h[tree], template_particle_neighbors,
                                particle_rest);
    vstore3(f, i, particle_rest_link);
}

__kernel void lattice_integrate(const int count,
                                const float dt,
                                const float lattice_k_link,
                                const float lattice_k_tether,
                                const float lattice_damping,
                                const float noise_amplitude,
                                const float gust_amplitude,
                                const float noise_blend,
                                __global const int *particle_tree,
                                __global const int *tree_particle_start,
                                __global const int *tree_template_particle_start,
                                __global const int *template_particle_neighbors,
                                __global const uchar *template_particle_pinned,
                                __global const float *tree_h,
                                __global const float *particle_rest,
                                __global const float *particle_rest_link,
                                __global const float *noise_prev,
                                __global const float *noise_value,
                                __global const int *tree_gust_node_start,
                                __global const int *template_particle_gust_node,
                                __global const float *template_particle_gust_weight,
                                __global const float *gust_prev,
                                __global const float *gust_value,
                                __global const float *particle_force_big,
                                __global const float *particle_pos,
                                __global const float *particle_vel,
                                __global float *particle_pos_next,
                                __global float *particle_vel_next,
                                __global float *particle_accel)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = particle_tree[i];
    const int base = tree_particle_start[tree];
    const int t = template_index(i, tree, tree_particle_start, tree_template_particle_start);
    const float3 x = vload3(i, particle_pos);
    const float3 v = vload3(i, particle_vel);
    const float3 x0 = vload3(i, particle_rest);
    if (template_particle_pinned[t]) {
        vstore3(x0, i, particle_pos_next);
        vstore3((float3)(0.0f), i, particle_vel_next);
        vstore3((float3)(0.0f), i, particle_accel);
        return;
    }
    const float keep = 1.0f - noise_blend;
    float3 f = noise_amplitude * (keep * vload3(i, noise_prev) + noise_blend * vload3(i, noise_value))
               + vload3(i, particle_force_big);
    if (gust_amplitude > 0.0f) {
        float3 g = (float3)(0.0f);
        for (int c = 0; c < GUST_CORNERS; ++c) {
            const int node = tree_gust_node_start[tree] + template_particle_gust_node[GUST_CORNERS * t + c];
            g += template_particle_gust_weight[GUST_CORNERS * t + c]
                 * (keep * vload3(node, gust_prev) + noise_blend * vload3(node, gust_value));
        }
        f += gust_amplitude * g;
    }
    f += lattice_k_link * (link_force(i, base, t, x, tree_h[tree], template_particle_neighbors, particle_pos)
                           - vload3(i, particle_rest_link));
    f -= lattice_k_tether * (x - x0);
    f -= lattice_damping * v;
    const float3 v_new = v + dt * f;
    vstore3(x + dt * v_new, i, particle_pos_next);
    vstore3(v_new, i, particle_vel_next);
    vstore3(f, i, particle_accel);
}
