/* Stage "lattice": voxel particles under F_vp = F_big + F_small (paper eq. 7), with
 * F_small = f_n + Pf_m (eq. 3), plus the tether (improved fidelity), damping and pinned base;
 * semi-implicit Euler. One work-item per block of particles; gathers their neighbours (no atomics).
 *
 * Inter-particle force Pf_m on i from neighbour j, d = |x_i - x_j| / L_ij (L_ij its rest length):
 *   f = k_link * L_ij * (1 - d) / d  along (x_i - x_j)/|x_i - x_j|  =  k_link L (L - |r|) / |r|^2  r
 * zero at d = 1, repulsive below, attractive above (tending to k_link*L_ij); for small strain it
 * is a spring of stiffness k_link. Potential k_link L^2 (d - 1 - ln d) >= 0. Below d = LINK_FIRM
 * (0.8) it goes on linearly at its stiffness there, k_link / LINK_FIRM^2 (at most 1.5 k_link
 * L at d = 0): every link stays within the explicit step's bound at any squeeze
 * (clsway.reference.lattice.link_law).
 * The lattice is regular: L_ij = h * {1, sqrt2, sqrt3} by the link's class (NEIGHBOR_OFFSETS lists
 * the 6 edges, then the 12 face and the 8 body diagonals), so no rest position is gathered and a
 * link costs one square root. Those nominal lengths differ from the float32 rest pose's by
 * round-off; particle_rest_link (the same sum on the rest pose, by lattice_rest_link) is taken
 * off before k_link scales it, so that rest stays an exact equilibrium whatever k_link.
 *
 * One work-item steps a block of LATTICE_LANES consecutive particles of one tree (blocks never
 * straddle trees: a tree steps the same wherever it lies in the forest), one per lane of floatL
 * vectors (common.h): float8 where LATTICE_LANES is 8 (a CPU's default), float16 where it is 16
 * (CLSWAY_LATTICE_LANES=16, for a CPU with 512-bit vectors: not the default, 1.2x as long as 8
 * on the AVX-512 Zen 5 here, its blocks wrapping to the next column twice as often), or one
 * particle where it is 1 (a GPU's, clsway.runtime.default_lattice_lanes: the particle-by-particle
 * path below). The particles of a lattice are numbered in C order of their
 * corners (z fastest), so along most of a column a neighbour slot's indices run on with the
 * lanes' (72% of the slot loads of the paper's trees at 8 lanes, 42% at 16): such a slot is one
 * contiguous load of the lanes' packed triples, split into x, y, z by swizzles, instead of a
 * gather a lane; the other slots gather lane by lane through the per-particle table. Which slots
 * run on is decided once per template block at the build (clsway.lattice.block_table). A tree's
 * last block, when partial, steps particle by particle through the very same sequence of
 * operations (links summed in NEIGHBOR_OFFSETS order, one link_coefficient, no fused
 * multiply-adds), so every lane count rounds alike: the same bits at 1, 8 and 16
 * (tests/test_lanes.py).
 *
 * Buffers (P particles, T trees, Pt template particles over all templates, B lattice blocks, Bt
 * template lattice blocks over all templates, G gust nodes):
 *   tree_particle_start           (T+1,)   int32    first particle of each tree
 *   tree_template_particle_start  (T,)     int32    first template particle of the tree's template
 *   template_particle_neighbors   (Pt,26)  int32    template-local neighbour index, -1 if absent
 *   lattice_block_tree            (B,)     int32    tree of each block
 *   tree_lattice_block_start      (T+1,)   int32    first block of each tree
 *   tree_template_lattice_block_start (T,) int32    first template block of the tree's template
 *   template_lattice_block_first  (Bt,26)  int32    per slot: template-local neighbour of lane 0 where every
 *                                                   present lane's is it + lane, else LATTICE_BLOCK_GATHER
 *   template_lattice_block_present (Bt,26) uint16   per slot: bit e set where lane e has that neighbour
 *   template_particle_pinned      (Pt,)    uint8    1 for the pinned bottom layer
 *   tree_h                        (T,)     float32  voxel edge of each tree (m)
 *   particle_rest                 (P,3)    float32  rest positions (m)
 *   particle_rest_link            (P,3)    float32  link_force (Pf_m / k_link) on the rest pose (m)
 *   tree_link_scale, tree_noise_scale (T,) float32  multipliers of k_link and noise_amplitude (1 at full
 *                                                    resolution; a coarser level of detail's, clsway.lod)
 *   noise_prev, noise_value       (P,3)    float32  unit-variance 1/f^beta noise: the last two samples
 *   tree_gust_node_start          (T+1,)   int32    first gust node of each tree
 *   template_particle_gust_node   (Pt,8)   int32    tree-local gust nodes around each particle
 *   template_particle_gust_weight (Pt,8)   float32  their trilinear weights
 *   gust_prev, gust_value         (G,3)    float32  unit-variance 1/f^beta noise of every gust node: likewise
 *   particle_force_big            (P,3)    float32  wind force per unit mass (m/s^2)
 *   particle_pos, particle_vel    (P,3)    float32  state at the start of the step (m, m/s)
 *   particle_pos_next, particle_vel_next (P,3) float32  out: state at its end (m, m/s)
 *   particle_accel                (P,3)    float32  out: a_vp = dv/dt this step (m/s^2)
 * lattice_rest_link writes particle_rest_link (its only output) once, after the build.
 * Scalars: count (P, for the byte floor), lattice_blocks (B: the work-items), dt (s),
 *          lattice_k_link (1/s^2), lattice_k_tether (1/s^2), lattice_damping (1/s),
 *          noise_amplitude and gust_amplitude (m/s^2; gust 0 skips the gust buffers), noise_blend w:
 *          the step's noise is (1 - w) prev + w value (w = 1, exactly the last sample, where the
 *          noise is sampled every step).
 */
#include "common.h"

/* Nominal rest length of neighbour slot k in voxel edges (NEIGHBOR_OFFSETS' classes). */
inline float slot_rest(const int k, const float h)
{
    return k < 6 ? h : (k < 18 ? h * 1.41421356f : h * 1.73205081f);
}

/* Pf_m / k_link of one link, r = x_i - x_j: L (L - |r|) / |r|^2 r, zero for r = 0 (an absent
 * neighbour reads the particle itself); squeezed below d = LINK_FIRM, where that law's stiffness
 * k / d^2 would pass what the explicit step holds, the push grows on linearly at the stiffness
 * it has there, k / LINK_FIRM^2: (FIRM_LINK_REACH L - |r|) |r| / (LINK_FIRM^2 |r|^2) r. Both
 * numerators share the one division, so that an ordinary link rounds as the paper's law alone
 * would. The one formula of both paths below (a macro: the scalar path gives it floats and a
 * scalar choice, the lanes floatL and pickL). */
#define FIRM_LINK_SQUARE (LINK_FIRM * LINK_FIRM)
#define FIRM_LINK_REACH (LINK_FIRM * (2.0f - LINK_FIRM))  /* where the linear push would reach zero, in L */
#define LINK_COEFFICIENT(d2, rest, square_root, choose)                                              \
    (choose((rest) * ((rest) - square_root(d2)),                                                     \
            (FIRM_LINK_REACH * (rest) - square_root(d2)) * square_root(d2) * (1.0f / FIRM_LINK_SQUARE), \
            (d2) < FIRM_LINK_SQUARE * (rest) * (rest)) / (d2))

inline float choose_scalar(const float a, const float b, const int take_b) { return take_b ? b : a; }

inline float link_coefficient(const float d2, const float rest)
{
    return d2 > 0.0f ? LINK_COEFFICIENT(d2, rest, root, choose_scalar) : 0.0f;
}

/* Sum of Pf_m / k_link (m) over the links of one particle i (template entry t, own position x). */
inline float3 link_force(const int i, const int base, const int t, const float3 x, const float h,
                         __global const int *template_particle_neighbors, __global const float *pos)
{
    __global const int *nb = template_particle_neighbors + t * NEIGHBOR_COUNT;
    float3 f = (float3)(0.0f);
    for (int k = 0; k < NEIGHBOR_COUNT; ++k) {
        const int j = nb[k];
        const float3 r = x - load3(j < 0 ? i : base + j, pos);
        const float c = link_coefficient(r.x * r.x + r.y * r.y + r.z * r.z, slot_rest(k, h));
        f += c * r;
    }
    return f;
}

#if LATTICE_LANES > 1
/* The link sums of the LATTICE_LANES particles i0.. of one block (template block tb, template
 * entries t0.., the tree's first particle base), own positions x, y, z. */
inline void link_force_lanes(const int i0, const int base, const int tb, const int t0, const floatL x, const floatL y,
                             const floatL z, const float h, __global const int *template_particle_neighbors,
                             __global const int *template_lattice_block_first,
                             __global const ushort *template_lattice_block_present, __global const float *pos,
                             floatL *fx, floatL *fy, floatL *fz)
{
    floatL sx = (floatL)(0.0f), sy = (floatL)(0.0f), sz = (floatL)(0.0f);
    __global const int *first = template_lattice_block_first + tb * NEIGHBOR_COUNT;
    __global const ushort *mask = template_lattice_block_present + tb * NEIGHBOR_COUNT;
    for (int k = 0; k < NEIGHBOR_COUNT; ++k) {
        const int m = mask[k];
        if (m == 0)
            continue;
        const intL present = ((((intL)(m)) >> LANE_INDEX) & 1) != 0;
        floatL nx, ny, nz;
        if (first[k] != LATTICE_BLOCK_GATHER) {
            load_lanesL(pos, base + first[k], &nx, &ny, &nz);
            nx = pickL(x, nx, present);   /* an absent neighbour is the particle itself: r = 0 */
            ny = pickL(y, ny, present);
            nz = pickL(z, nz, present);
        } else {
            __global const int *nb = template_particle_neighbors + t0 * NEIGHBOR_COUNT + k;
            float3 p[LATTICE_LANES];
            for (int e = 0; e < LATTICE_LANES; ++e) {
                const int j = nb[e * NEIGHBOR_COUNT];
                p[e] = load3(j < 0 ? i0 + e : base + j, pos);
            }
            split_lanesL(p, &nx, &ny, &nz);
        }
        const floatL rx = x - nx, ry = y - ny, rz = z - nz;
        const floatL d2 = rx * rx + ry * ry + rz * rz;
        const float rest = slot_rest(k, h);
        const floatL c = pickL((floatL)(0.0f), LINK_COEFFICIENT(d2, rest, rootL, pickL), d2 > 0.0f);
        sx += c * rx; sy += c * ry; sz += c * rz;
    }
    *fx = sx; *fy = sy; *fz = sz;
}
#endif

/* Where block b lies: its tree, the tree's first particle, the block's first particle i0, its
 * template block tb and template entry t0; returns how many of its lanes hold particles. */
inline int block_place(const int b, __global const int *lattice_block_tree, __global const int *tree_lattice_block_start,
                       __global const int *tree_template_lattice_block_start, __global const int *tree_particle_start,
                       __global const int *tree_template_particle_start, int *tree, int *base, int *i0, int *tb, int *t0)
{
    *tree = lattice_block_tree[b];
    const int in_tree = b - tree_lattice_block_start[*tree];
    *base = tree_particle_start[*tree];
    *i0 = *base + in_tree * LATTICE_LANES;
    *tb = tree_template_lattice_block_start[*tree] + in_tree;
    *t0 = tree_template_particle_start[*tree] + in_tree * LATTICE_LANES;
    return least(LATTICE_LANES, tree_particle_start[*tree + 1] - *i0);
}

__kernel void lattice_rest_link(const int count,
                                 const int lattice_blocks,
                                 __global const int *tree_particle_start,
                                 __global const int *tree_template_particle_start,
                                 __global const int *template_particle_neighbors,
                                 __global const int *lattice_block_tree,
                                 __global const int *tree_lattice_block_start,
                                 __global const int *tree_template_lattice_block_start,
                                 __global const int *template_lattice_block_first,
                                 __global const ushort *template_lattice_block_present,
                                 __global const float *tree_h,
                                 __global const float *particle_rest,
                                 __global float *particle_rest_link)
{
    const int b = get_global_id(0);
    if (b >= lattice_blocks) return;
    int tree, base, i0, tb, t0;
    const int lanes = block_place(b, lattice_block_tree, tree_lattice_block_start, tree_template_lattice_block_start,
                                  tree_particle_start, tree_template_particle_start, &tree, &base, &i0, &tb, &t0);
#if LATTICE_LANES > 1
    if (lanes == LATTICE_LANES) {
        floatL x, y, z, fx, fy, fz;
        load_lanesL(particle_rest, i0, &x, &y, &z);
        link_force_lanes(i0, base, tb, t0, x, y, z, tree_h[tree], template_particle_neighbors,
                         template_lattice_block_first, template_lattice_block_present, particle_rest, &fx, &fy, &fz);
        store_lanesL(particle_rest_link, i0, fx, fy, fz);
        return;
    }
#endif
    for (int e = 0; e < lanes; ++e)
        store3(link_force(i0 + e, base, t0 + e, load3(i0 + e, particle_rest), tree_h[tree], template_particle_neighbors,
                           particle_rest), i0 + e, particle_rest_link);
}

/* The gust force (before gust_amplitude) on particle i of tree `tree`, template entry t. */
inline float3 gust_force(const int tree, const int t, const float keep, const float noise_blend,
                         __global const int *tree_gust_node_start, __global const int *template_particle_gust_node,
                         __global const float *template_particle_gust_weight, __global const float *gust_prev,
                         __global const float *gust_value)
{
    float3 g = (float3)(0.0f);
    for (int c = 0; c < GUST_CORNERS; ++c) {
        const int node = tree_gust_node_start[tree] + template_particle_gust_node[GUST_CORNERS * t + c];
        g += template_particle_gust_weight[GUST_CORNERS * t + c]
             * (keep * load3(node, gust_prev) + noise_blend * load3(node, gust_value));
    }
    return g;
}

__kernel void lattice_integrate(const int count,
                                const int lattice_blocks,
                                const float dt,
                                const float lattice_k_link,
                                const float lattice_k_tether,
                                const float lattice_damping,
                                const float noise_amplitude,
                                const float gust_amplitude,
                                const float noise_blend,
                                __global const int *tree_particle_start,
                                __global const int *tree_template_particle_start,
                                __global const int *template_particle_neighbors,
                                __global const int *lattice_block_tree,
                                __global const int *tree_lattice_block_start,
                                __global const int *tree_template_lattice_block_start,
                                __global const int *template_lattice_block_first,
                                __global const ushort *template_lattice_block_present,
                                __global const uchar *template_particle_pinned,
                                __global const float *tree_h,
                                __global const float *tree_link_scale,
                                __global const float *tree_noise_scale,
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
    const int b = get_global_id(0);
    if (b >= lattice_blocks) return;
    int tree, base, i0, tb, t0;
    const int lanes = block_place(b, lattice_block_tree, tree_lattice_block_start, tree_template_lattice_block_start,
                                  tree_particle_start, tree_template_particle_start, &tree, &base, &i0, &tb, &t0);
    const float keep = 1.0f - noise_blend;
    const float k_link = lattice_k_link * tree_link_scale[tree], amplitude = noise_amplitude * tree_noise_scale[tree];
#if LATTICE_LANES > 1
    if (lanes == LATTICE_LANES) {
        floatL x, y, z, vx, vy, vz, rx, ry, rz, ax, ay, az, bx, by, bz, fx, fy, fz, lx, ly, lz, kx, ky, kz;
        load_lanesL(particle_pos, i0, &x, &y, &z);
        load_lanesL(particle_vel, i0, &vx, &vy, &vz);
        load_lanesL(noise_prev, i0, &ax, &ay, &az);
        load_lanesL(noise_value, i0, &bx, &by, &bz);
        load_lanesL(particle_force_big, i0, &fx, &fy, &fz);
        fx = amplitude * (keep * ax + noise_blend * bx) + fx;
        fy = amplitude * (keep * ay + noise_blend * by) + fy;
        fz = amplitude * (keep * az + noise_blend * bz) + fz;
        if (gust_amplitude > 0.0f) {
            float gx[LATTICE_LANES], gy[LATTICE_LANES], gz[LATTICE_LANES];
            for (int e = 0; e < LATTICE_LANES; ++e) {
                const float3 g = gust_force(tree, t0 + e, keep, noise_blend, tree_gust_node_start,
                                            template_particle_gust_node, template_particle_gust_weight, gust_prev,
                                            gust_value);
                gx[e] = g.x; gy[e] = g.y; gz[e] = g.z;
            }
            fx += gust_amplitude * loadL_private(gx);
            fy += gust_amplitude * loadL_private(gy);
            fz += gust_amplitude * loadL_private(gz);
        }
        link_force_lanes(i0, base, tb, t0, x, y, z, tree_h[tree], template_particle_neighbors,
                         template_lattice_block_first, template_lattice_block_present, particle_pos, &lx, &ly, &lz);
        load_lanesL(particle_rest_link, i0, &kx, &ky, &kz);
        fx += k_link * (lx - kx);
        fy += k_link * (ly - ky);
        fz += k_link * (lz - kz);
        load_lanesL(particle_rest, i0, &rx, &ry, &rz);
        fx -= lattice_k_tether * (x - rx);
        fy -= lattice_k_tether * (y - ry);
        fz -= lattice_k_tether * (z - rz);
        fx -= lattice_damping * vx;
        fy -= lattice_damping * vy;
        fz -= lattice_damping * vz;
        const intL free = convert_intL(loadL_uchar(0, template_particle_pinned + t0)) == 0;
        const floatL zero = (floatL)(0.0f);
        vx = pickL(zero, vx + dt * fx, free);
        vy = pickL(zero, vy + dt * fy, free);
        vz = pickL(zero, vz + dt * fz, free);
        store_lanesL(particle_pos_next, i0, pickL(rx, x + dt * vx, free), pickL(ry, y + dt * vy, free),
                     pickL(rz, z + dt * vz, free));
        store_lanesL(particle_vel_next, i0, vx, vy, vz);
        store_lanesL(particle_accel, i0, pickL(zero, fx, free), pickL(zero, fy, free), pickL(zero, fz, free));
        return;
    }
#endif
    for (int e = 0; e < lanes; ++e) {
        const int i = i0 + e, t = t0 + e;
        const float3 x = load3(i, particle_pos);
        const float3 v = load3(i, particle_vel);
        const float3 x0 = load3(i, particle_rest);
        if (template_particle_pinned[t]) {
            store3(x0, i, particle_pos_next);
            store3((float3)(0.0f), i, particle_vel_next);
            store3((float3)(0.0f), i, particle_accel);
            continue;
        }
        float3 f = amplitude * (keep * load3(i, noise_prev) + noise_blend * load3(i, noise_value))
                   + load3(i, particle_force_big);
        if (gust_amplitude > 0.0f)
            f += gust_amplitude * gust_force(tree, t, keep, noise_blend, tree_gust_node_start, template_particle_gust_node,
                                             template_particle_gust_weight, gust_prev, gust_value);
        f += k_link * (link_force(i, base, t, x, tree_h[tree], template_particle_neighbors, particle_pos)
                               - load3(i, particle_rest_link));
        f -= lattice_k_tether * (x - x0);
        f -= lattice_damping * v;
        const float3 v_new = v + dt * f;
        store3(x + dt * v_new, i, particle_pos_next);
        store3(v_new, i, particle_vel_next);
        store3(f, i, particle_accel);
    }
}
