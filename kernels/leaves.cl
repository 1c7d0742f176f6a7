/* Stage "leaves" (paper section 2.3, steps 1-3): each leaf vertex feels F = a_vp / R from its voxel
 * particle (R in voxel edges); per leaf only the vertex with the largest |F| keeps it (the
 * driver); every vertex moves by the leaf's weighted mass-spring model (paper eq. 1) plus, in the
 * improved fidelity, the petiole row's tie to its twig (the stiffest spring, rest length 0, to
 * where the twig's bone carries the vertex's rest position). Semi-implicit Euler, in
 * leaf substeps of leaf_dt per simulation step dt.
 *
 * Improved fidelity adds the wind's flutter and the leaf's hold (docs/method.md, "Flutter"):
 * leaves_drive gives each leaf hit by the wind two accelerations along its rest normal, a flap
 * and a twist, each a = g P / (1 + g P / a_max) (g = leaves.flutter, a_max = leaves.flutter_max,
 * P = |F_big| of its petiole's voxel particle + leaves.flutter_crown x its crown's mean |F_big|,
 * which grow as the square of the wind's speed) x its own sample of one band-limited (1-6 Hz) unit signal
 * (flutter_table, read at the step, from an offset hashed from the tree's forest index and the
 * leaf's index in its tree: the same in every tile); leaves_integrate gives every non-petiole
 * vertex the flap plus the twist times its place across the leaf (-1 .. 1), and pulls it towards
 * where its twig carries its rest position (leaves.hold: the petiole's stiffness against bending
 * and twisting, which the springs, keeping only the leaf's shape, do not have).
 *
 * Buffers (L leaves and N leaf vertices over the forest; Lt, Nt, Et over all templates; T trees,
 * P voxel particles, B bones, F flutter samples):
 *   leaf_tree                        (L,)     int32    tree of each leaf
 *   tree_leaf_start                  (T+1,)   int32    first leaf of each tree
 *   tree_template_leaf_start         (T,)     int32    first template leaf of the tree's template
 *   template_leaf_vertex_start       (Lt+1,)  int32    first vertex of each template leaf, in the concatenated template vertex arrays
 *   template_leaf_bone               (Lt,)    int32    template-local bone each leaf grows on
 *   leaf_vertex_tree                 (N,)     int32    tree of each leaf vertex
 *   tree_leaf_vertex_start           (T+1,)   int32    first leaf vertex of each tree
 *   tree_template_leaf_vertex_start  (T,)     int32    first template leaf vertex of the tree's template
 *   template_leaf_vertex_particle    (Nt,)    int32    template-local voxel particle of each vertex
 *   template_leaf_vertex_R           (Nt,)    float32  rest distance to it (m, template frame)
 *   template_leaf_vertex_leaf        (Nt,)    int32    template-local leaf of each vertex
 *   template_leaf_vertex_petiole     (Nt,)    uint8    1 on the petiole row
 *   template_spring_start            (Nt+1,)  int32    springs of each vertex, into the arrays below
 *   template_spring_other            (Et,)    int32    template-local vertex at the other end
 *   template_spring_weight           (Et,)    float32  weight w: k = k0 (k_tip + (k_petiole - k_tip) w), D likewise
 *   template_spring_limited          (Et,)    uint8    1 for the springs the limiter holds (structural, shear)
 *   template_leaf_normal             (Lt,3)   float32  unit rest normal of each template leaf (template frame)
 *   template_leaf_vertex_across      (Nt,)    float32  place of each vertex across its leaf: -1 .. 1 (0 on the midrib)
 *   tree_key                         (T,)     uint32   each tree's index in the whole forest
 *   tree_transform                   (T,12)   float32  row-major 3x4 template frame -> world (m)
 *   flutter_table                    (F,)     float32  the flutter signal, unit RMS, one sample a step, periodic
 *   particle_force_big               (P,3)    float32  F_big this step (m/s^2)
 *   tree_push                        (T,)     int32    each tree's sum of |F_big| (m/s^2 / TREE_PUSH_QUANTUM)
 *   leaf_flutter, leaf_flutter_twist (L,3)    float32  out (drive) / in (integrate): flap and twist (m/s^2)
 *   tree_particle_start, tree_bone_start (T+1,) int32  first voxel particle and bone of each tree
 *   tree_scale                       (T,)     float32  uniform scale of each tree
 *   tree_h                           (T,)     float32  voxel edge of each tree (m)
 *   tree_leaves_carried              (T,)     uint8    1: a coarser level of detail; the tree's leaves ride
 *                                                      rigidly on their twigs' bones (no driver, springs or limiter)
 *   tree_leaf_lanes                  (T,)     uint8    1: all the tree's leaves have one topology (8 step as lanes)
 *   particle_accel                   (P,3)    float32  a_vp this step (m/s^2)
 *   bone_matrix_prev, bone_matrix    (B,12)   float32  SSD transforms at the start and end of the step (m)
 *   leaf_vertex_rest                 (N,3)    float32  world rest positions (m); a spring's rest length is the
 *                                                      distance of its ends here, in the same float32 arithmetic
 *                                                      as the current length, so that rest is an exact equilibrium
 *   leaf_driver                      (L,)     int32    out (drive) / in (integrate): forest index of the driver vertex, -1 none
 *   leaf_drive                       (L,3)    float32  out / in: the driver's force per unit mass (m/s^2)
 *   leaf_vertex_pos, leaf_vertex_vel (N,3)    float32  state before the substep (m, m/s)
 *   leaf_vertex_pos_next, leaf_vertex_vel_next (N,3) float32  out: after it (m, m/s; leaves_limit: in/out, in place;
 *                                                      leaves_integrate, leaf by leaf, sums the forces (m/s^2) in
 *                                                      vel_next first)
 * Scalars: drive_r_min (units of h; <= 0: the paper's F = 0 at R = 0); leaf_flutter_gain (0: no
 *          flutter), leaf_flutter_max (m/s^2), leaf_flutter_crown (0: none); flutter_step (the step, modulo flutter_samples = F); leaf_hold (1/s^2, 0: none);
 *          leaf_dt (s, one substep);
 *          leaf_alpha (how far through the step the substep ends, for the tie's moving target);
 *          dt (s, the simulation step); leaf_k0 (1/s^2), leaf_d0 (1/s) and the relative weights
 *          leaf_k_petiole, leaf_k_tip, leaf_d_petiole, leaf_d_tip; leaf_tie (0: no petiole tie);
 *          leaves_limit: leaf_strain_limit (relative, 0: off), leaf_petiole_slack (m, < 0: off),
 *          leaf_limit_iterations.
 */
#include "common.h"

/* The bone that leaf vertex t (template index) of `tree` grows on: its leaf's twig. */
inline int vertex_bone(int tree, int t, __global const int *tree_template_leaf_start, __global const int *tree_bone_start,
                       __global const int *template_leaf_vertex_leaf, __global const int *template_leaf_bone)
{
    return tree_bone_start[tree] + template_leaf_bone[tree_template_leaf_start[tree] + template_leaf_vertex_leaf[t]];
}

/* Where `bone` carries the rest point `rest` at the start (*before) and end (*after) of the step. */
inline void twig_carry(int bone, float3 rest, __global const float *bone_matrix_prev, __global const float *bone_matrix,
                       float3 *before, float3 *after)
{
    *before = affine_apply(bone_matrix_prev + 12 * bone, rest);
    *after = affine_apply(bone_matrix + 12 * bone, rest);
}

/* A well-mixed 32-bit hash (lowbias32): the flutter table's offset of a leaf. */
inline uint flutter_hash(uint x)
{
    x ^= x >> 16; x *= 0x7FEB352Du;
    x ^= x >> 15; x *= 0x846CA68Bu;
    x ^= x >> 16;
    return x;
}

__kernel void leaves_drive(const int count,
                           const float drive_r_min,
                           const float leaf_flutter_gain,
                           const float leaf_flutter_max,
                           const float leaf_flutter_crown,
                           const int flutter_step,
                           const int flutter_samples,
                           __global const int *leaf_tree,
                           __global const int *tree_leaf_start,
                           __global const int *tree_template_leaf_start,
                           __global const int *template_leaf_vertex_start,
                           __global const int *tree_leaf_vertex_start,
                           __global const int *tree_template_leaf_vertex_start,
                           __global const int *template_leaf_vertex_particle,
                           __global const float *template_leaf_vertex_R,
                           __global const int *tree_particle_start,
                           __global const float *tree_scale,
                           __global const float *tree_h,
                           __global const uchar *tree_leaves_carried,
                           __global const uint *tree_key,
                           __global const float *tree_transform,
                           __global const float *template_leaf_normal,
                           __global const float *flutter_table,
                           __global const float *particle_accel,
                           __global const float *particle_force_big,
                           __global const int *tree_push,
                           __global int *leaf_driver,
                           __global float *leaf_drive,
                           __global float *leaf_flutter,
                           __global float *leaf_flutter_twist)
{
    const int l = get_global_id(0);
    if (l >= count) return;
    const int tree = leaf_tree[l];
    if (tree_leaves_carried[tree]) {
        leaf_driver[l] = -1;
        store3((float3)(0.0f), l, leaf_drive);
        store3((float3)(0.0f), l, leaf_flutter);
        store3((float3)(0.0f), l, leaf_flutter_twist);
        return;
    }
    const int tl = template_index(l, tree, tree_leaf_start, tree_template_leaf_start);
    const int vbase = tree_template_leaf_vertex_start[tree];
    const int a = template_leaf_vertex_start[tl], b = template_leaf_vertex_start[tl + 1];
    const int pbase = tree_particle_start[tree];
    const float h = tree_h[tree], scale = tree_scale[tree];
    int best = -1;
    float best_norm = 0.0f;
    float3 best_force = (float3)(0.0f);
    for (int v = a; v < b; ++v) {
        const float3 acc = load3(pbase + template_leaf_vertex_particle[v], particle_accel);
        const float3 f = drive_gain(template_leaf_vertex_R[v] * scale, h, drive_r_min) * acc;
        const float n = dot3(f, f);
        if (n > best_norm) { best_norm = n; best = v - vbase; best_force = f; }
    }
    leaf_driver[l] = best < 0 ? -1 : tree_leaf_vertex_start[tree] + best;
    store3(best_force, l, leaf_drive);
    float3 flap = (float3)(0.0f), twist = (float3)(0.0f);
    if (leaf_flutter_gain > 0.0f) {
        /* the push on the leaf's own particle, and its crown's: a crown the wind hits stirs the air
         * through it, so its sheltered leaves flutter too (leaves.flutter_crown) */
        const float crown = (float)tree_push[tree] * (1.0f / TREE_PUSH_QUANTUM)
                            / (float)(tree_particle_start[tree + 1] - pbase);
        const float push = norm3(load3(pbase + template_leaf_vertex_particle[a], particle_force_big)) + leaf_flutter_crown * crown;
        if (push > 0.0f) {
            const uint in_tree = (uint)(l - tree_leaf_start[tree]);
            const int offset = (int)(flutter_hash(tree_key[tree] * 0x9E3779B9u + in_tree) % (uint)flutter_samples);
            int k1 = offset + flutter_step;
            if (k1 >= flutter_samples) k1 -= flutter_samples;
            int k2 = k1 + flutter_samples / 2;
            if (k2 >= flutter_samples) k2 -= flutter_samples;
            __global const float *m = tree_transform + 12 * tree;
            const float3 n0 = load3(tl, template_leaf_normal);
            const float3 n = unit3((float3)(m[0] * n0.x + m[1] * n0.y + m[2] * n0.z, m[4] * n0.x + m[5] * n0.y + m[6] * n0.z,
                                            m[8] * n0.x + m[9] * n0.y + m[10] * n0.z));
            const float drive = leaf_flutter_gain * push;
            const float scale = drive / (1.0f + drive / leaf_flutter_max);
            flap = (scale * flutter_table[k1]) * n;
            twist = (scale * flutter_table[k2]) * n;
        }
    }
    store3(flap, l, leaf_flutter);
    store3(twist, l, leaf_flutter_twist);
}

#if LEAF_LANES != 8
#error "leaves_integrate is written for blocks of 8 leaves (float8)"
#endif

/* Where leaf l of `tree` lies: its template leaf tl, whose vertices are the template entries
 * [a, b); entry t is forest vertex vbase + (t - tbase). */
typedef struct { int tl, tbase, vbase, a, b; } LeafPlace;

inline LeafPlace leaf_place(const int l, const int tree, __global const int *tree_leaf_start,
                            __global const int *tree_template_leaf_start, __global const int *template_leaf_vertex_start,
                            __global const int *tree_leaf_vertex_start,
                            __global const int *tree_template_leaf_vertex_start)
{
    LeafPlace p;
    p.tl = template_index(l, tree, tree_leaf_start, tree_template_leaf_start);
    p.tbase = tree_template_leaf_vertex_start[tree];
    p.vbase = tree_leaf_vertex_start[tree];
    p.a = template_leaf_vertex_start[p.tl];
    p.b = template_leaf_vertex_start[p.tl + 1];
    return p;
}

/* Whether the LEAF_LANES leaves from l0 on step as vector lanes: all there, one tree's, of one
 * topology (tree_leaf_lanes) and not carried. */
inline int leaves_as_lanes(const int l0, const int count, const int tree, __global const int *leaf_tree,
                           __global const uchar *tree_leaf_lanes, __global const uchar *tree_leaves_carried)
{
    return l0 + LEAF_LANES <= count && leaf_tree[l0 + LEAF_LANES - 1] == tree && tree_leaf_lanes[tree]
           && !tree_leaves_carried[tree];
}

/* affine_apply on lanes (the same operations in the same order); m: each lane's 12 entries. */
inline void affine_lanes(const float8 *m, const float8 x, const float8 y, const float8 z, float8 *ox, float8 *oy,
                         float8 *oz)
{
    *ox = m[0] * x + m[1] * y + m[2] * z + m[3];
    *oy = m[4] * x + m[5] * y + m[6] * z + m[7];
    *oz = m[8] * x + m[9] * y + m[10] * z + m[11];
}

inline void matrix_lanes(__global const float *bone_matrix, const int8 bone, float8 *m)
{
    for (int c = 0; c < 12; ++c)
        m[c] = (float8)(bone_matrix[12 * bone.s0 + c], bone_matrix[12 * bone.s1 + c], bone_matrix[12 * bone.s2 + c],
                        bone_matrix[12 * bone.s3 + c], bone_matrix[12 * bone.s4 + c], bone_matrix[12 * bone.s5 + c],
                        bone_matrix[12 * bone.s6 + c], bone_matrix[12 * bone.s7 + c]);
}

/* A leaf spring's stiffness k (1/s^2) and damping (1/s) from its weight w (1 at the petiole, 0 at the tip). */
inline void spring_strength(const float w, const float leaf_k0, const float leaf_k_petiole, const float leaf_k_tip,
                            const float leaf_d0, const float leaf_d_petiole, const float leaf_d_tip, float *k,
                            float *damp)
{
    *k = leaf_k0 * (leaf_k_tip + (leaf_k_petiole - leaf_k_tip) * w);
    *damp = leaf_d0 * (leaf_d_tip + (leaf_d_petiole - leaf_d_tip) * w);
}

/* The integrator's forces, written once over the type they work on: float3 for one leaf's vertex
 * (integrate_leaf; L, a length, is float), float8 for one axis of 8 leaves' vertices as lanes
 * (integrate_lanes; L is float8). Every operation is per component, so a lane does to its axis
 * exactly what the scalar path does to that component: each leaf gets the same bits either way.
 * Forces per unit mass (m/s^2); the hold and the tie are pulls, subtracted from a vertex's sum. */
#define LEAF_FORCES(V, L)                                                                                   \
    /* A spring's force on its lower end i (its upper end j takes the negative): damping of the ends' */   \
    /* relative velocity dv and, where they are apart, the spring along r = x_i - x_j of length d. */      \
    inline V spring_force_##V(const float k, const float damp, const V r, const L d, const L rest, const V dv) \
    {                                                                                                       \
        const V damping = -damp * dv;                                                                       \
        return d > 0.0f ? damping - k * (1.0f - rest / d) * r : damping;                                    \
    }                                                                                                       \
    /* Where the twig carries a rest point leaf_alpha of the way through the step. */                       \
    inline V carried_##V(const V before, const V after, const float leaf_alpha)                            \
    {                                                                                                       \
        return before + leaf_alpha * (after - before);                                                      \
    }                                                                                                       \
    inline V flutter_force_##V(const V flap, const V twist, const L across) { return flap + across * twist; } \
    /* The hold's pull off the petiole row towards where the twig carries the rest position. */            \
    inline V hold_force_##V(const float leaf_hold, const V x, const V before, const V after, const float leaf_alpha) \
    {                                                                                                       \
        return leaf_hold * (x - carried_##V(before, after, leaf_alpha));                                    \
    }                                                                                                       \
    /* The petiole row's tie to the same target, damped against the twig's velocity. */                    \
    inline V tie_force_##V(const float tie, const float tie_damp, const V x, const V v, const V before,    \
                           const V after, const float leaf_alpha, const float dt)                           \
    {                                                                                                       \
        return tie * (x - carried_##V(before, after, leaf_alpha)) + tie_damp * (v - (after - before) / dt); \
    }
LEAF_FORCES(float3, float)
LEAF_FORCES(float8, float8)

/* One leaf (its vertices are its own): each spring is evaluated once, from its lower end, and
 * given to both ends with opposite signs (exactly: the same r, length and coefficient), which
 * halves the square roots and divisions of a per-vertex gather. The forces are summed in the
 * leaf's rows of leaf_vertex_vel_next before its velocities overwrite them: for one leaf's
 * scalars a private array measured 1.4x slower on PoCL (for 8 leaves' lanes, below, faster). */
inline void integrate_leaf(const int l, const float leaf_dt, const float leaf_alpha, const float dt, const float leaf_k0,
                           const float leaf_k_petiole, const float leaf_k_tip, const float leaf_d0,
                           const float leaf_d_petiole, const float leaf_d_tip, const float leaf_tie,
                           const float leaf_flutter_gain, const float leaf_hold,
                           __global const float *template_leaf_vertex_across, __global const float *leaf_flutter,
                           __global const float *leaf_flutter_twist,
                           __global const uchar *tree_leaves_carried, __global const int *leaf_tree,
                           __global const int *tree_leaf_start, __global const int *tree_template_leaf_start,
                           __global const int *template_leaf_vertex_start, __global const int *tree_leaf_vertex_start,
                           __global const int *tree_template_leaf_vertex_start, __global const int *tree_bone_start,
                           __global const uchar *template_leaf_vertex_petiole, __global const int *template_leaf_bone,
                           __global const int *template_spring_start, __global const int *template_spring_other,
                           __global const float *template_spring_weight, __global const float *bone_matrix_prev,
                           __global const float *bone_matrix, __global const float *leaf_vertex_rest,
                           __global const int *leaf_driver, __global const float *leaf_drive,
                           __global const float *leaf_vertex_pos, __global const float *leaf_vertex_vel,
                           __global float *leaf_vertex_pos_next, __global float *leaf_vertex_vel_next)
{
    const int tree = leaf_tree[l];
    const LeafPlace place = leaf_place(l, tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                                       tree_leaf_vertex_start, tree_template_leaf_vertex_start);
    const int tbase = place.tbase, vbase = place.vbase, a = place.a, b = place.b;
    const int bone = tree_bone_start[tree] + template_leaf_bone[place.tl];
    if (tree_leaves_carried[tree]) {
        for (int t = a; t < b; ++t) {
            const int i = vbase + (t - tbase);
            float3 before, after;
            twig_carry(bone, load3(i, leaf_vertex_rest), bone_matrix_prev, bone_matrix, &before, &after);
            store3(carried_float3(before, after, leaf_alpha), i, leaf_vertex_pos_next);
            store3((after - before) / dt, i, leaf_vertex_vel_next);
        }
        return;
    }
    for (int t = a; t < b; ++t) store3((float3)(0.0f), vbase + (t - tbase), leaf_vertex_vel_next);
    for (int t = a; t < b; ++t) {
        const int li = t - tbase;
        const int i = vbase + li;
        const float3 x = load3(i, leaf_vertex_pos), v = load3(i, leaf_vertex_vel), rest_i = load3(i, leaf_vertex_rest);
        float3 f = load3(i, leaf_vertex_vel_next);
        for (int e = template_spring_start[t]; e < template_spring_start[t + 1]; ++e) {
            const int lj = template_spring_other[e];
            if (lj <= li) continue;
            const int j = vbase + lj;
            float k, damp;
            spring_strength(template_spring_weight[e], leaf_k0, leaf_k_petiole, leaf_k_tip, leaf_d0, leaf_d_petiole,
                            leaf_d_tip, &k, &damp);
            const float3 r = x - load3(j, leaf_vertex_pos);
            const float3 spring = spring_force_float3(k, damp, r, norm3(r), norm3(rest_i - load3(j, leaf_vertex_rest)),
                                                      v - load3(j, leaf_vertex_vel));
            f += spring;
            store3(load3(j, leaf_vertex_vel_next) - spring, j, leaf_vertex_vel_next);
        }
        store3(f, i, leaf_vertex_vel_next);
    }
    const int driver = leaf_driver[l];
    const float3 flap = leaf_flutter_gain > 0.0f ? load3(l, leaf_flutter) : (float3)(0.0f);
    const float3 twist = leaf_flutter_gain > 0.0f ? load3(l, leaf_flutter_twist) : (float3)(0.0f);
    const float tie = leaf_tie * leaf_k0 * leaf_k_petiole, tie_damp = leaf_d0 * leaf_d_petiole;
    for (int t = a; t < b; ++t) {
        const int i = vbase + (t - tbase);
        const float3 x = load3(i, leaf_vertex_pos), v = load3(i, leaf_vertex_vel);
        float3 f = load3(i, leaf_vertex_vel_next);
        if (driver == i) f += load3(l, leaf_drive);
        if (!template_leaf_vertex_petiole[t]) {
            if (leaf_flutter_gain > 0.0f) f += flutter_force_float3(flap, twist, template_leaf_vertex_across[t]);
            if (leaf_hold > 0.0f) {
                float3 before, after;
                twig_carry(bone, load3(i, leaf_vertex_rest), bone_matrix_prev, bone_matrix, &before, &after);
                f -= hold_force_float3(leaf_hold, x, before, after, leaf_alpha);
            }
        }
        if (leaf_tie > 0.0f && template_leaf_vertex_petiole[t]) {
            float3 before, after;
            twig_carry(bone, load3(i, leaf_vertex_rest), bone_matrix_prev, bone_matrix, &before, &after);
            f -= tie_force_float3(tie, tie_damp, x, v, before, after, leaf_alpha, dt);
        }
        const float3 v_new = v + leaf_dt * f;
        store3(x + leaf_dt * v_new, i, leaf_vertex_pos_next);
        store3(v_new, i, leaf_vertex_vel_next);
    }
}

/* One field (x, y, z) of 8 leaves' n vertices as lanes, in or out of private arrays: vertex m of
 * lane e is row first + m + e n. Read once: each vertex takes part in several springs, and a lane
 * gather is 8 loads where a private vector is one. */
inline void leaf_lanes_load(__global const float *field, const int first, const int n, float8 *x, float8 *y, float8 *z)
{
    const size_t stride = 3 * (size_t)n;
    for (int m = 0; m < n; ++m) {
        __global const float *p = field + 3 * (size_t)(first + m);
        x[m] = load8_strided(p, stride); y[m] = load8_strided(p + 1, stride); z[m] = load8_strided(p + 2, stride);
    }
}

inline void leaf_lanes_store(const float8 *x, const float8 *y, const float8 *z, const int first, const int n,
                             __global float *field)
{
    const size_t stride = 3 * (size_t)n;
    for (int m = 0; m < n; ++m) {
        __global float *p = field + 3 * (size_t)(first + m);
        store8_strided(x[m], p, stride); store8_strided(y[m], p + 1, stride); store8_strided(z[m], p + 2, stride);
    }
}

/* 8 consecutive leaves of one tree and one topology of at most LEAF_LANE_VERTICES vertices
 * (tree_leaf_lanes), one per lane: every operation of integrate_leaf in the same order on lanes, so
 * that each leaf gets the same bits in either path (tested), and the square roots, divisions and
 * sums vectorise. */
inline void integrate_lanes(const int l0, const int tree, const float leaf_dt, const float leaf_alpha, const float dt,
                            const float leaf_k0, const float leaf_k_petiole, const float leaf_k_tip, const float leaf_d0,
                            const float leaf_d_petiole, const float leaf_d_tip, const float leaf_tie,
                            const float leaf_flutter_gain, const float leaf_hold,
                            __global const float *template_leaf_vertex_across, __global const float *leaf_flutter,
                            __global const float *leaf_flutter_twist,
                            __global const int *tree_leaf_start, __global const int *tree_template_leaf_start,
                            __global const int *template_leaf_vertex_start, __global const int *tree_leaf_vertex_start,
                            __global const int *tree_template_leaf_vertex_start, __global const int *tree_bone_start,
                            __global const uchar *template_leaf_vertex_petiole, __global const int *template_leaf_bone,
                            __global const int *template_spring_start, __global const int *template_spring_other,
                            __global const float *template_spring_weight, __global const float *bone_matrix_prev,
                            __global const float *bone_matrix, __global const float *leaf_vertex_rest,
                            __global const int *leaf_driver, __global const float *leaf_drive,
                            __global const float *leaf_vertex_pos, __global const float *leaf_vertex_vel,
                            __global float *leaf_vertex_pos_next, __global float *leaf_vertex_vel_next)
{
    const LeafPlace place = leaf_place(l0, tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                                       tree_leaf_vertex_start, tree_template_leaf_vertex_start);
    const int tl = place.tl, tbase = place.tbase, vbase = place.vbase, a = place.a, b = place.b;
    const int n = b - a;
    const size_t stride = 3 * (size_t)n;
    float8 px[LEAF_LANE_VERTICES], py[LEAF_LANE_VERTICES], pz[LEAF_LANE_VERTICES];
    float8 ux[LEAF_LANE_VERTICES], uy[LEAF_LANE_VERTICES], uz[LEAF_LANE_VERTICES];
    float8 qx[LEAF_LANE_VERTICES], qy[LEAF_LANE_VERTICES], qz[LEAF_LANE_VERTICES];
    float8 fx[LEAF_LANE_VERTICES], fy[LEAF_LANE_VERTICES], fz[LEAF_LANE_VERTICES];
    const int lbase = a - tbase;  /* template-local index of the leaf's first vertex */
    leaf_lanes_load(leaf_vertex_pos, vbase + lbase, n, px, py, pz);
    leaf_lanes_load(leaf_vertex_vel, vbase + lbase, n, ux, uy, uz);
    leaf_lanes_load(leaf_vertex_rest, vbase + lbase, n, qx, qy, qz);
    for (int m = 0; m < n; ++m) fx[m] = fy[m] = fz[m] = (float8)(0.0f);
    for (int t = a; t < b; ++t) {
        const int li = t - tbase, mi = t - a;
        for (int e = template_spring_start[t]; e < template_spring_start[t + 1]; ++e) {
            const int lj = template_spring_other[e];
            if (lj <= li) continue;
            const int mj = lj - lbase;
            float k, damp;
            spring_strength(template_spring_weight[e], leaf_k0, leaf_k_petiole, leaf_k_tip, leaf_d0, leaf_d_petiole,
                            leaf_d_tip, &k, &damp);
            const float8 rx = px[mi] - px[mj], ry = py[mi] - py[mj], rz = pz[mi] - pz[mj];
            const float8 d = root8(rx * rx + ry * ry + rz * rz);
            const float8 ex = qx[mi] - qx[mj], ey = qy[mi] - qy[mj], ez = qz[mi] - qz[mj];
            const float8 rest = root8(ex * ex + ey * ey + ez * ez);
            const float8 sx = spring_force_float8(k, damp, rx, d, rest, ux[mi] - ux[mj]);
            const float8 sy = spring_force_float8(k, damp, ry, d, rest, uy[mi] - uy[mj]);
            const float8 sz = spring_force_float8(k, damp, rz, d, rest, uz[mi] - uz[mj]);
            fx[mi] += sx; fy[mi] += sy; fz[mi] += sz;
            fx[mj] -= sx; fy[mj] -= sy; fz[mj] -= sz;
        }
    }
    const int8 lane = (int8)(0, 1, 2, 3, 4, 5, 6, 7);
    const int8 driver = load8_int(0, leaf_driver + l0);
    float8 dx, dy, dz;
    load_lanes(leaf_drive, l0, &dx, &dy, &dz);
    float8 before_m[12], after_m[12];
    if (leaf_tie > 0.0f || leaf_hold > 0.0f) {
        const int8 bone = (int8)(tree_bone_start[tree]) + load8_int(0, template_leaf_bone + tl);
        matrix_lanes(bone_matrix_prev, bone, before_m);
        matrix_lanes(bone_matrix, bone, after_m);
    }
    float8 ex = (float8)(0.0f), ey = ex, ez = ex, tx = ex, ty = ex, tz = ex;
    if (leaf_flutter_gain > 0.0f) {
        load_lanes(leaf_flutter, l0, &ex, &ey, &ez);
        load_lanes(leaf_flutter_twist, l0, &tx, &ty, &tz);
    }
    const float tie = leaf_tie * leaf_k0 * leaf_k_petiole, tie_damp = leaf_d0 * leaf_d_petiole;
    for (int t = a; t < b; ++t) {
        const int li = t - tbase, m = t - a;
        const int8 drives = driver == (int8)(vbase + li) + lane * n;
        float8 gx = pick8(fx[m], fx[m] + dx, drives), gy = pick8(fy[m], fy[m] + dy, drives);
        float8 gz = pick8(fz[m], fz[m] + dz, drives);
        if (!template_leaf_vertex_petiole[t]) {
            if (leaf_flutter_gain > 0.0f) {
                const float8 c = load8_strided(template_leaf_vertex_across + t, (size_t)n);  /* lane e: leaf tl + e */
                gx += flutter_force_float8(ex, tx, c);
                gy += flutter_force_float8(ey, ty, c);
                gz += flutter_force_float8(ez, tz, c);
            }
            if (leaf_hold > 0.0f) {
                float8 bx, by, bz, ax, ay, az;
                affine_lanes(before_m, qx[m], qy[m], qz[m], &bx, &by, &bz);
                affine_lanes(after_m, qx[m], qy[m], qz[m], &ax, &ay, &az);
                gx -= hold_force_float8(leaf_hold, px[m], bx, ax, leaf_alpha);
                gy -= hold_force_float8(leaf_hold, py[m], by, ay, leaf_alpha);
                gz -= hold_force_float8(leaf_hold, pz[m], bz, az, leaf_alpha);
            }
        }
        if (leaf_tie > 0.0f && template_leaf_vertex_petiole[t]) {
            float8 bx, by, bz, ax, ay, az;
            affine_lanes(before_m, qx[m], qy[m], qz[m], &bx, &by, &bz);
            affine_lanes(after_m, qx[m], qy[m], qz[m], &ax, &ay, &az);
            gx -= tie_force_float8(tie, tie_damp, px[m], ux[m], bx, ax, leaf_alpha, dt);
            gy -= tie_force_float8(tie, tie_damp, py[m], uy[m], by, ay, leaf_alpha, dt);
            gz -= tie_force_float8(tie, tie_damp, pz[m], uz[m], bz, az, leaf_alpha, dt);
        }
        const float8 wx = ux[m] + leaf_dt * gx, wy = uy[m] + leaf_dt * gy, wz = uz[m] + leaf_dt * gz;
        __global float *p = leaf_vertex_pos_next + 3 * (size_t)(vbase + li);
        store8_strided(px[m] + leaf_dt * wx, p, stride);
        store8_strided(py[m] + leaf_dt * wy, p + 1, stride);
        store8_strided(pz[m] + leaf_dt * wz, p + 2, stride);
        __global float *q = leaf_vertex_vel_next + 3 * (size_t)(vbase + li);
        store8_strided(wx, q, stride);
        store8_strided(wy, q + 1, stride);
        store8_strided(wz, q + 2, stride);
    }
}

/* One work-item per LEAF_LANES consecutive leaves: as vector lanes where leaves_as_lanes, else
 * leaf by leaf. */
__kernel void leaves_integrate(const int count,
                               const float leaf_dt,
                               const float leaf_alpha,
                               const float dt,
                               const float leaf_k0,
                               const float leaf_k_petiole,
                               const float leaf_k_tip,
                               const float leaf_d0,
                               const float leaf_d_petiole,
                               const float leaf_d_tip,
                               const float leaf_tie,
                               const float leaf_flutter_gain,
                               const float leaf_hold,
                               __global const uchar *tree_leaves_carried,
                               __global const uchar *tree_leaf_lanes,
                               __global const int *leaf_tree,
                               __global const int *tree_leaf_start,
                               __global const int *tree_template_leaf_start,
                               __global const int *template_leaf_vertex_start,
                               __global const int *tree_leaf_vertex_start,
                               __global const int *tree_template_leaf_vertex_start,
                               __global const int *tree_bone_start,
                               __global const uchar *template_leaf_vertex_petiole,
                               __global const int *template_leaf_bone,
                               __global const int *template_spring_start,
                               __global const int *template_spring_other,
                               __global const float *template_spring_weight,
                               __global const float *template_leaf_vertex_across,
                               __global const float *bone_matrix_prev,
                               __global const float *bone_matrix,
                               __global const float *leaf_vertex_rest,
                               __global const int *leaf_driver,
                               __global const float *leaf_drive,
                               __global const float *leaf_flutter,
                               __global const float *leaf_flutter_twist,
                               __global const float *leaf_vertex_pos,
                               __global const float *leaf_vertex_vel,
                               __global float *leaf_vertex_pos_next,
                               __global float *leaf_vertex_vel_next)
{
    const int l0 = LEAF_LANES * get_global_id(0);
    if (l0 >= count) return;
    const int tree = leaf_tree[l0];
    if (leaves_as_lanes(l0, count, tree, leaf_tree, tree_leaf_lanes, tree_leaves_carried)) {
        integrate_lanes(l0, tree, leaf_dt, leaf_alpha, dt, leaf_k0, leaf_k_petiole, leaf_k_tip, leaf_d0, leaf_d_petiole,
                        leaf_d_tip, leaf_tie, leaf_flutter_gain, leaf_hold, template_leaf_vertex_across, leaf_flutter,
                        leaf_flutter_twist, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                        tree_leaf_vertex_start, tree_template_leaf_vertex_start, tree_bone_start,
                        template_leaf_vertex_petiole, template_leaf_bone, template_spring_start, template_spring_other,
                        template_spring_weight, bone_matrix_prev, bone_matrix, leaf_vertex_rest, leaf_driver, leaf_drive,
                        leaf_vertex_pos, leaf_vertex_vel, leaf_vertex_pos_next, leaf_vertex_vel_next);
        return;
    }
    for (int l = l0; l < least(l0 + LEAF_LANES, count); ++l)
        integrate_leaf(l, leaf_dt, leaf_alpha, dt, leaf_k0, leaf_k_petiole, leaf_k_tip, leaf_d0, leaf_d_petiole,
                       leaf_d_tip, leaf_tie, leaf_flutter_gain, leaf_hold, template_leaf_vertex_across, leaf_flutter,
                       leaf_flutter_twist, tree_leaves_carried, leaf_tree, tree_leaf_start, tree_template_leaf_start,
                       template_leaf_vertex_start, tree_leaf_vertex_start, tree_template_leaf_vertex_start,
                       tree_bone_start, template_leaf_vertex_petiole, template_leaf_bone, template_spring_start,
                       template_spring_other, template_spring_weight, bone_matrix_prev, bone_matrix, leaf_vertex_rest,
                       leaf_driver, leaf_drive, leaf_vertex_pos, leaf_vertex_vel, leaf_vertex_pos_next,
                       leaf_vertex_vel_next);
}

inline void limit_leaf(const int l, const float leaf_dt, const float leaf_alpha, const float leaf_strain_limit,
                       const float leaf_petiole_slack, const int leaf_limit_iterations,
                       __global const int *leaf_tree, __global const int *tree_leaf_start,
                       __global const int *tree_template_leaf_start, __global const int *template_leaf_vertex_start,
                       __global const int *tree_leaf_vertex_start, __global const int *tree_template_leaf_vertex_start,
                       __global const uchar *template_leaf_vertex_petiole, __global const int *template_leaf_bone,
                       __global const int *tree_bone_start, __global const int *template_spring_start,
                       __global const int *template_spring_other, __global const uchar *template_spring_limited,
                       __global const float *bone_matrix_prev, __global const float *bone_matrix,
                       __global const float *leaf_vertex_rest, __global float *leaf_vertex_pos,
                       __global float *leaf_vertex_vel)
{
    const int tree = leaf_tree[l];
    const LeafPlace place = leaf_place(l, tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                                       tree_leaf_vertex_start, tree_template_leaf_vertex_start);
    const int tl = place.tl, tbase = place.tbase, vbase = place.vbase, a = place.a, b = place.b;
    const float inv_dt = 1.0f / leaf_dt;
    if (leaf_petiole_slack >= 0.0f) {
        const int bone = tree_bone_start[tree] + template_leaf_bone[tl];
        for (int t = a; t < b; ++t) {
            if (!template_leaf_vertex_petiole[t]) continue;
            const int i = vbase + (t - tbase);
            const float3 rest = load3(i, leaf_vertex_rest);
            float3 before, after;
            twig_carry(bone, rest, bone_matrix_prev, bone_matrix, &before, &after);
            const float3 target = carried_float3(before, after, leaf_alpha);
            const float3 x = load3(i, leaf_vertex_pos);
            const float3 d = x - target;
            const float dl = norm3(d);
            if (dl <= leaf_petiole_slack) continue;
            const float3 moved = target + (leaf_petiole_slack / dl) * d;
            store3(load3(i, leaf_vertex_vel) + (moved - x) * inv_dt, i, leaf_vertex_vel);
            store3(moved, i, leaf_vertex_pos);
        }
    }
    if (leaf_strain_limit <= 0.0f) return;
    const float hi2 = (1.0f + leaf_strain_limit) * (1.0f + leaf_strain_limit);
    const float lo2 = (1.0f - leaf_strain_limit) * (1.0f - leaf_strain_limit);
    for (int pass = 0; pass < leaf_limit_iterations; ++pass) {
        int violated = 0;  /* constraints beyond the limit by more than LIMIT_TOLERANCE of their length */
        /* alternate sweeps (symmetric Gauss-Seidel): the error does not pile up at one end */
        for (int k = 0; k < b - a; ++k) {
            const int t = (pass & 1) ? b - 1 - k : a + k;
            const int li = t - tbase;
            const int i = vbase + li;
            const float wi = template_leaf_vertex_petiole[t] ? 0.0f : 1.0f;
            const float3 rest_i = load3(i, leaf_vertex_rest);
            for (int e = template_spring_start[t]; e < template_spring_start[t + 1]; ++e) {
                const int lj = template_spring_other[e];
                if (!template_spring_limited[e] || lj <= li) continue;
                const int j = vbase + lj;
                const float wj = template_leaf_vertex_petiole[tbase + lj] ? 0.0f : 1.0f;
                if (wi + wj == 0.0f) continue;
                const float3 xi = load3(i, leaf_vertex_pos), xj = load3(j, leaf_vertex_pos);
                const float3 d = xi - xj;
                const float3 rest_d = rest_i - load3(j, leaf_vertex_rest);
                /* most edges of most leaves are within the limit: squared lengths tell without a root */
                const float len2 = dot3(d, d), rest2 = dot3(rest_d, rest_d);
                if (len2 <= rest2 * hi2 && len2 >= rest2 * lo2) continue;
                const float rest = root(rest2);
                const float len = root(len2);
                if (len <= 0.0f) continue;
                const float hi = rest * (1.0f + leaf_strain_limit), lo = rest * (1.0f - leaf_strain_limit);
                const float excess = len > hi ? len - hi : (len < lo ? len - lo : 0.0f);
                if (excess == 0.0f) continue;
                violated += magnitude(excess) > LIMIT_TOLERANCE * rest;
                const float3 corr = (excess / (len * (wi + wj))) * d;
                store3(xi - wi * corr, i, leaf_vertex_pos);
                store3(xj + wj * corr, j, leaf_vertex_pos);
                store3(load3(i, leaf_vertex_vel) - (wi * inv_dt) * corr, i, leaf_vertex_vel);
                store3(load3(j, leaf_vertex_vel) + (wj * inv_dt) * corr, j, leaf_vertex_vel);
            }
        }
        if (!violated) break;  /* most leaves: after one pass; a folded leaf takes more */
    }
}

/* Any lane set in a comparison's mask. */
inline int any8(const int8 m)
{
    const int4 a = m.lo | m.hi;
    const int2 b = a.lo | a.hi;
    return (b.x | b.y) != 0;
}

/* limit_leaf on 8 consecutive leaves of one tree and one topology (tree_leaf_lanes), one per lane,
 * their vertices in private arrays: the same operations in the same order wherever a lane's leaf
 * would do them (the others keep their values: picks), and each lane leaves the passes after its
 * own pass without a violation, so every leaf gets the same bits in either path (tested). */
inline void limit_lanes(const int l0, const int tree, const float leaf_dt, const float leaf_alpha,
                        const float leaf_strain_limit, const float leaf_petiole_slack, const int leaf_limit_iterations,
                        __global const int *tree_leaf_start, __global const int *tree_template_leaf_start,
                        __global const int *template_leaf_vertex_start, __global const int *tree_leaf_vertex_start,
                        __global const int *tree_template_leaf_vertex_start,
                        __global const uchar *template_leaf_vertex_petiole, __global const int *template_leaf_bone,
                        __global const int *tree_bone_start, __global const int *template_spring_start,
                        __global const int *template_spring_other, __global const uchar *template_spring_limited,
                        __global const float *bone_matrix_prev, __global const float *bone_matrix,
                        __global const float *leaf_vertex_rest, __global float *leaf_vertex_pos,
                        __global float *leaf_vertex_vel)
{
    const LeafPlace place = leaf_place(l0, tree, tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start,
                                       tree_leaf_vertex_start, tree_template_leaf_vertex_start);
    const int tl = place.tl, tbase = place.tbase, vbase = place.vbase, a = place.a, b = place.b;
    const int n = b - a, lbase = a - tbase;
    const float inv_dt = 1.0f / leaf_dt;
    float8 px[LEAF_LANE_VERTICES], py[LEAF_LANE_VERTICES], pz[LEAF_LANE_VERTICES];
    float8 ux[LEAF_LANE_VERTICES], uy[LEAF_LANE_VERTICES], uz[LEAF_LANE_VERTICES];
    float8 qx[LEAF_LANE_VERTICES], qy[LEAF_LANE_VERTICES], qz[LEAF_LANE_VERTICES];
    leaf_lanes_load(leaf_vertex_pos, vbase + lbase, n, px, py, pz);
    leaf_lanes_load(leaf_vertex_vel, vbase + lbase, n, ux, uy, uz);
    leaf_lanes_load(leaf_vertex_rest, vbase + lbase, n, qx, qy, qz);
    if (leaf_petiole_slack >= 0.0f) {
        float8 before_m[12], after_m[12];
        const int8 bone = (int8)(tree_bone_start[tree]) + load8_int(0, template_leaf_bone + tl);
        matrix_lanes(bone_matrix_prev, bone, before_m);
        matrix_lanes(bone_matrix, bone, after_m);
        for (int t = a; t < b; ++t) {
            if (!template_leaf_vertex_petiole[t]) continue;
            const int m = t - a;
            float8 bx, by, bz, ax, ay, az;
            affine_lanes(before_m, qx[m], qy[m], qz[m], &bx, &by, &bz);
            affine_lanes(after_m, qx[m], qy[m], qz[m], &ax, &ay, &az);
            const float8 tx = carried_float8(bx, ax, leaf_alpha), ty = carried_float8(by, ay, leaf_alpha);
            const float8 tz = carried_float8(bz, az, leaf_alpha);
            const float8 dx = px[m] - tx, dy = py[m] - ty, dz = pz[m] - tz;
            const float8 dl = root8(dx * dx + dy * dy + dz * dz);
            const int8 far = dl > leaf_petiole_slack;
            const float8 scale = leaf_petiole_slack / dl;
            const float8 mx = tx + scale * dx, my = ty + scale * dy, mz = tz + scale * dz;
            ux[m] = pick8(ux[m], ux[m] + (mx - px[m]) * inv_dt, far);
            uy[m] = pick8(uy[m], uy[m] + (my - py[m]) * inv_dt, far);
            uz[m] = pick8(uz[m], uz[m] + (mz - pz[m]) * inv_dt, far);
            px[m] = pick8(px[m], mx, far); py[m] = pick8(py[m], my, far); pz[m] = pick8(pz[m], mz, far);
        }
    }
    if (leaf_strain_limit > 0.0f) {
        const float hi2 = (1.0f + leaf_strain_limit) * (1.0f + leaf_strain_limit);
        const float lo2 = (1.0f - leaf_strain_limit) * (1.0f - leaf_strain_limit);
        int8 active = (int8)(-1);
        for (int pass = 0; pass < leaf_limit_iterations; ++pass) {
            int8 violated = (int8)(0);
            for (int k = 0; k < n; ++k) {
                const int t = (pass & 1) ? b - 1 - k : a + k;
                const int li = t - tbase, mi = t - a;
                const float wi = template_leaf_vertex_petiole[t] ? 0.0f : 1.0f;
                for (int e = template_spring_start[t]; e < template_spring_start[t + 1]; ++e) {
                    const int lj = template_spring_other[e];
                    if (!template_spring_limited[e] || lj <= li) continue;
                    const int mj = lj - lbase;
                    const float wj = template_leaf_vertex_petiole[tbase + lj] ? 0.0f : 1.0f;
                    if (wi + wj == 0.0f) continue;
                    const float8 dx = px[mi] - px[mj], dy = py[mi] - py[mj], dz = pz[mi] - pz[mj];
                    const float8 ex = qx[mi] - qx[mj], ey = qy[mi] - qy[mj], ez = qz[mi] - qz[mj];
                    const float8 len2 = dx * dx + dy * dy + dz * dz, rest2 = ex * ex + ey * ey + ez * ez;
                    int8 act = active & !(len2 <= rest2 * hi2 && len2 >= rest2 * lo2);
                    if (!any8(act)) continue;
                    const float8 rest = root8(rest2), len = root8(len2);
                    act &= len > 0.0f;
                    const float8 hi = rest * (1.0f + leaf_strain_limit), lo = rest * (1.0f - leaf_strain_limit);
                    const float8 excess = pick8(pick8((float8)(0.0f), len - lo, len < lo), len - hi, len > hi);
                    act &= excess != 0.0f;
                    violated |= act & (pick8(excess, -excess, excess < 0.0f) > LIMIT_TOLERANCE * rest);
                    const float8 share = excess / (len * (wi + wj));
                    const float8 cx = share * dx, cy = share * dy, cz = share * dz;
                    px[mi] = pick8(px[mi], px[mi] - wi * cx, act); py[mi] = pick8(py[mi], py[mi] - wi * cy, act);
                    pz[mi] = pick8(pz[mi], pz[mi] - wi * cz, act);
                    px[mj] = pick8(px[mj], px[mj] + wj * cx, act); py[mj] = pick8(py[mj], py[mj] + wj * cy, act);
                    pz[mj] = pick8(pz[mj], pz[mj] + wj * cz, act);
                    const float vi = wi * inv_dt, vj = wj * inv_dt;
                    ux[mi] = pick8(ux[mi], ux[mi] - vi * cx, act); uy[mi] = pick8(uy[mi], uy[mi] - vi * cy, act);
                    uz[mi] = pick8(uz[mi], uz[mi] - vi * cz, act);
                    ux[mj] = pick8(ux[mj], ux[mj] + vj * cx, act); uy[mj] = pick8(uy[mj], uy[mj] + vj * cy, act);
                    uz[mj] = pick8(uz[mj], uz[mj] + vj * cz, act);
                }
            }
            active &= violated;
            if (!any8(active)) break;
        }
    }
    leaf_lanes_store(px, py, pz, vbase + lbase, n, leaf_vertex_pos);
    leaf_lanes_store(ux, uy, uz, vbase + lbase, n, leaf_vertex_vel);
}

/* After a substep, per leaf (a leaf's vertices are its own; LEAF_LANES leaves a work-item, as
 * lanes where leaves_as_lanes, else one by one): the petiole row
 * brought within leaf_petiole_slack of where its twig carries it (< 0: off), then
 * up to leaf_limit_iterations Gauss-Seidel passes that bring every limited spring (structural
 * and shear: the triangle edges) back within leaf_strain_limit of its rest length (0: off),
 * stopping after a pass that found none beyond it by more than LIMIT_TOLERANCE of its length. Petiole
 * vertices do not move in the passes (their inverse mass is 0). Each move dx also changes the
 * vertex's velocity by dx / leaf_dt (position-based dynamics), so no energy of the stretch is
 * kept. Springs are visited from their lower end, in CSR order, vertices forwards in even passes
 * and backwards in odd ones: deterministic. */
__kernel void leaves_limit(const int count,
                           const float leaf_dt,
                           const float leaf_alpha,
                           const float leaf_strain_limit,
                           const float leaf_petiole_slack,
                           const int leaf_limit_iterations,
                           __global const uchar *tree_leaves_carried,
                           __global const uchar *tree_leaf_lanes,
                           __global const int *leaf_tree,
                           __global const int *tree_leaf_start,
                           __global const int *tree_template_leaf_start,
                           __global const int *template_leaf_vertex_start,
                           __global const int *tree_leaf_vertex_start,
                           __global const int *tree_template_leaf_vertex_start,
                           __global const uchar *template_leaf_vertex_petiole,
                           __global const int *template_leaf_bone,
                           __global const int *tree_bone_start,
                           __global const int *template_spring_start,
                           __global const int *template_spring_other,
                           __global const uchar *template_spring_limited,
                           __global const float *bone_matrix_prev,
                           __global const float *bone_matrix,
                           __global const float *leaf_vertex_rest,
                           __global float *leaf_vertex_pos,
                           __global float *leaf_vertex_vel)
{
    const int l0 = LEAF_LANES * get_global_id(0);
    if (l0 >= count) return;
    const int tree = leaf_tree[l0];
    if (leaves_as_lanes(l0, count, tree, leaf_tree, tree_leaf_lanes, tree_leaves_carried)) {
        limit_lanes(l0, tree, leaf_dt, leaf_alpha, leaf_strain_limit, leaf_petiole_slack, leaf_limit_iterations,
                    tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start, tree_leaf_vertex_start,
                    tree_template_leaf_vertex_start, template_leaf_vertex_petiole, template_leaf_bone, tree_bone_start,
                    template_spring_start, template_spring_other, template_spring_limited, bone_matrix_prev,
                    bone_matrix, leaf_vertex_rest, leaf_vertex_pos, leaf_vertex_vel);
        return;
    }
    for (int l = l0; l < least(l0 + LEAF_LANES, count); ++l)
        if (!tree_leaves_carried[leaf_tree[l]])  /* carried: on their twigs' pose, no strain, no slack */
            limit_leaf(l, leaf_dt, leaf_alpha, leaf_strain_limit, leaf_petiole_slack, leaf_limit_iterations, leaf_tree,
                       tree_leaf_start, tree_template_leaf_start, template_leaf_vertex_start, tree_leaf_vertex_start,
                       tree_template_leaf_vertex_start, template_leaf_vertex_petiole, template_leaf_bone,
                       tree_bone_start, template_spring_start, template_spring_other, template_spring_limited,
                       bone_matrix_prev, bone_matrix, leaf_vertex_rest, leaf_vertex_pos, leaf_vertex_vel);
}

/* Every leaf vertex where its twig's bone carries its rest position, at rest: the leaves' start
 * in equilibrium with their twigs (the settle before the first step, improved fidelity). */
__kernel void leaves_carry(const int count,
                           __global const int *leaf_vertex_tree,
                           __global const int *tree_leaf_vertex_start,
                           __global const int *tree_template_leaf_vertex_start,
                           __global const int *tree_template_leaf_start,
                           __global const int *tree_bone_start,
                           __global const int *template_leaf_vertex_leaf,
                           __global const int *template_leaf_bone,
                           __global const float *bone_matrix,
                           __global const float *leaf_vertex_rest,
                           __global float *leaf_vertex_pos,
                           __global float *leaf_vertex_vel)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = leaf_vertex_tree[i];
    const int t = template_index(i, tree, tree_leaf_vertex_start, tree_template_leaf_vertex_start);
    const int bone = vertex_bone(tree, t, tree_template_leaf_start, tree_bone_start, template_leaf_vertex_leaf, template_leaf_bone);
    store3(affine_apply(bone_matrix + 12 * bone, load3(i, leaf_vertex_rest)), i, leaf_vertex_pos);
    store3((float3)(0.0f), i, leaf_vertex_vel);
}
