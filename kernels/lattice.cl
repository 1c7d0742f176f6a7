/* Stage "lattice": voxel particles under F_vp = F_big + F_small (paper eq. 7), with
 * F_small = f_n + Pf_m (eq. 3), plus the tether (improved fidelity), damping and pinned base;
 * semi-implicit Euler. One work-item per particle; gathers its neighbours (no atomics).
 *
 * Inter-particle force Pf_m on i from neighbour j, d = |x_i - x_j| / L_ij (L_ij its rest length):
 *   f = k_link * L_ij * (1 - d) / d  along (x_i - x_j)/|x_i - x_j|
 * L_ij is measured on particle_rest in the same float32 arithmetic as |x_i - x_j|, so that rest is
 * an exact equilibrium (a nominal h * {1, sqrt2, sqrt3} would leave round-off forces).
 * zero at d = 1, repulsive below (unbounded as d -> 0), attractive above (tending to k_link*L_ij);
 * for small strain it is a spring of stiffness k_link. Potential k_link L^2 (d - 1 - ln d) >= 0.
 *
 * Buffers (P particles, T trees, Pt template particles over all templates):
 *   particle_tree                (P,)     int32    tree of each particle
 *   tree_particle_start          (T,)     int32    first particle of each tree
 *   tree_template_particle_start (T,)     int32    first template particle of the tree's template
 *   template_neighbors           (Pt,26)  int32    template-local neighbour index, -1 if absent
 *   template_pinned              (Pt,)    uint8    1 for the pinned bottom layer
 *   particle_rest                (P,3)    float32  rest positions (m)
 *   noise_value                  (P,3)    float32  unit-variance 1/f^beta noise this step
 *   tree_gust_start              (T,)     int32    first gust node of each tree
 *   template_gust_node           (Pt,8)   int32    tree-local gust nodes around each particle
 *   template_gust_weight         (Pt,8)   float32  their trilinear weights
 *   gust_value                   (G,3)    float32  unit-variance 1/f^beta noise of every gust node
 *   force_big                    (P,3)    float32  wind force per unit mass (m/s^2)
 *   pos_in, vel_in               (P,3)    float32  state at the start of the step (m, m/s)
 *   pos_out, vel_out             (P,3)    float32  out: state at its end
 *   accel_out                    (P,3)    float32  out: a_vp = dv/dt this step (m/s^2)
 * Scalars: dt (s), k_link (1/s^2), k_tether (1/s^2), damping (1/s), noise_amplitude and
 *          gust_amplitude (m/s^2; 0 skips the gust buffers).
 */
#include "common.h"

__kernel void lattice_integrate(const int count,
                                const float dt,
                                const float k_link,
                                const float k_tether,
                                const float damping,
                                const float noise_amplitude,
                                const float gust_amplitude,
                                __global const int *particle_tree,
                                __global const int *tree_particle_start,
                                __global const int *tree_template_particle_start,
                                __global const int *template_neighbors,
                                __global const uchar *template_pinned,
                                __global const float *particle_rest,
                                __global const float *noise_value,
                                __global const int *tree_gust_start,
                                __global const int *template_gust_node,
                                __global const float *template_gust_weight,
                                __global const float *gust_value,
                                __global const float *force_big,
                                __global const float *pos_in,
                                __global const float *vel_in,
                                __global float *pos_out,
                                __global float *vel_out,
                                __global float *accel_out)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = particle_tree[i];
    const int base = tree_particle_start[tree];
    const int t = template_index(i, tree, tree_particle_start, tree_template_particle_start);
    const float3 x = vload3(i, pos_in);
    const float3 v = vload3(i, vel_in);
    if (template_pinned[t]) {
        vstore3(vload3(i, particle_rest), i, pos_out);
        vstore3((float3)(0.0f), i, vel_out);
        vstore3((float3)(0.0f), i, accel_out);
        return;
    }
    const float3 x0 = vload3(i, particle_rest);
    float3 f = noise_amplitude * vload3(i, noise_value) + vload3(i, force_big);
    if (gust_amplitude > 0.0f) {
        float3 g = (float3)(0.0f);
        for (int c = 0; c < 8; ++c)
            g += template_gust_weight[8 * t + c] * vload3(tree_gust_start[tree] + template_gust_node[8 * t + c], gust_value);
        f += gust_amplitude * g;
    }
    for (int k = 0; k < 26; ++k) {
        const int j = template_neighbors[t * 26 + k];
        if (j < 0) continue;
        const float3 r = x - vload3(base + j, pos_in);
        const float dist = length(r);
        if (dist <= 0.0f) continue;
        const float rest = length(x0 - vload3(base + j, particle_rest));
        const float d = dist / rest;
        f += (k_link * rest * (1.0f - d) / d / dist) * r;
    }
    f -= k_tether * (x - x0);
    f -= damping * v;
    const float3 v_new = v + dt * f;
    vstore3(x + dt * v_new, i, pos_out);
    vstore3(v_new, i, vel_out);
    vstore3(f, i, accel_out);
}
