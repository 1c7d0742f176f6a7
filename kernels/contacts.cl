/* Stage "contacts" (improved fidelity; docs/method.md, "Contacts"): crowns that do not pass
 * through each other. The paper tests no polygons, and neighbouring trees' crowns interpenetrate.
 *
 * Once per frame, on the positions the frame shows, and never fed back into the dynamics: a
 * tree's frame then depends on its own state and on its neighbours' only, so that a tile of trees
 * with a one-ring halo gives the same frames, bit for bit, as the whole forest (the scale-out).
 * Every test is an exact geometric one against every candidate a grid cell lists, and the deepest
 * contact wins with a geometric tie-break, so neither the grid's extent nor the atomics' order
 * can change a bit.
 *
 *  1. contacts_capsules: each bone as a capsule, its rest head and tail moved by its SSD transform
 *     (the skinned mesh's own axis), radius template_bone_radius x tree_scale.
 *  2. contacts_count, then collide's two scan kernels, then contacts_scatter: a counting sort of
 *     the capsules into a world-aligned grid, each capsule into every cell its box touches (a
 *     point only looks in its own cell; a capsule in the cells of its box).
 *  3. contacts_branches: per bone, every capsule of another tree it intersects pushes it half
 *     the depth (plus CONTACT_MARGIN) along their normal (the other bone takes the other half),
 *     and every capsule of its own tree that it did not touch at rest (a twig swung into its
 *     trunk) pushes it its share r_other / (r_own + r_other) of the depth: the thinner moves;
 *     the pushes are summed in fixed point (steps of 1/CONTACT_QUANTUM m), each pair once: in
 *     the cell of the low corner of the two boxes' overlap.
 *  4. contacts_shift: each capsule moved by its push (the branches as the frame shows them), then
 *     binned again as in 2.
 *  5. contacts_leaves: per leaf, moved with its bone's push, then in up to CONTACT_ROUNDS rounds:
 *     the deepest capsule any of its vertices off the petiole row lies in (another tree's, or its
 *     own tree's but for the bone it grows on, that bone's parent and children (a leaf at a joint
 *     lies on both of its bones) and any capsule that holds the vertex at rest),
 *     then the whole leaf turned about its petiole row until all those vertices are
 *     CONTACT_MARGIN out of that capsule (the way the contact pushes, else the other way); where
 *     no turn of up to 90 degrees either way does it, the leaf stays as it is. It is never slid:
 *     the petiole stays on its twig (slid out along the contact's normal, leaves left their twigs
 *     by up to 12 cm in the wind corridor; moved vertex by vertex, a leaf across a branch was
 *     torn in two: edge strain 31). A petiole row inside a capsule is the twig's contact.
 *  6. contacts_skin: per branch vertex, its bones' pushes blended by the skin weights (a pushed
 *     bone moves alone: carried down to its twigs, the push moved them into other capsules; the
 *     skin weights blend it across the joints).
 *
 * Buffers (B bones over the forest, T trees, Bt template bones, C grid cells, E entry capacity,
 * L leaves, Nl leaf vertices, Lt template leaves, Nlt template leaf vertices, Nb branch vertices, Nbt
 * template branch vertices):
 *   bone_tree                  (B,)     int32    tree of each bone
 *   tree_bone_start            (T+1,)   int32    first bone of each tree
 *   tree_template_bone_start   (T,)     int32    first template bone of the tree's template
 *   template_bone_radius       (Bt,)    float32  capsule radius (m, template frame)
 *   tree_scale                 (T,)     float32  uniform scale of each tree
 *   bone_rest_head/tail        (B,3)    float32  world rest pose (m)
 *   bone_matrix                (B,12)   float32  row-major 3x4 SSD transform, rest world -> now (m)
 *   bone_capsule               (B,8)    float32  out of capsules: head xyz, radius, tail xyz, 0 (m);
 *                                                moved by the pushes in contacts_shift
 *   contact_grid_lo            (3,)     float32  grid corner, a multiple of the cell edge (m)
 *   contact_grid_dims          (3,)     int32    cells along x, y, z (cells)
 *   contact_cell_count         (C,)     int32    count: in/out (+1 per capsule); scatter: in/out (back to 0)
 *   contact_cell_start         (C+1,)   int32    first entry of each cell; [C] = entries in all
 *   contact_cell_entry         (E,)     int32    bones, grouped by cell
 *   bone_contact_push          (B,3)    float32  out of branches: the summed pushes of its contacts (m)
 *   bone_contact_pairs         (B,)     int32    out of branches: intersecting capsules of other trees
 *                                                (each pair counted at one of its two bones)
 *   leaf_tree                  (L,)     int32    tree of each leaf
 *   tree_leaf_start            (T+1,)   int32    first leaf of each tree
 *   tree_template_leaf_start   (T,)     int32    first template leaf of the tree's template
 *   template_leaf_vertex_start (Lt+1,)  int32    first vertex of each template leaf (concatenated templates)
 *   template_leaf_vertex_petiole (Nlt,) uint8    1 on the petiole row
 *   template_leaf_bone         (Lt,)    int32    template-local bone each leaf grows on
 *   template_bone_parent       (Bt,)    int32    template-local parent bone, -1 for the root
 *   tree_leaf_vertex_start     (T+1,)   int32    first leaf vertex of each tree
 *   tree_template_leaf_vertex_start (T,) int32   first template leaf vertex of the tree's template
 *   leaf_vertex_rest           (Nl,3)   float32  world rest positions (m)
 *   leaf_vertex_pos            (Nl,3)   float32  simulated positions (m)
 *   leaf_vertex_contact_pos    (Nl,3)   float32  out: what the frame shows (m)
 *   leaf_vertex_contact        (Nl,)    int32    out: 1 where the vertex lay in a capsule
 *   branch_vertex_tree         (Nb,)    int32    tree of each branch vertex
 *   tree_branch_vertex_start   (T+1,)   int32    first branch vertex of each tree
 *   tree_template_branch_vertex_start (T,) int32 first template branch vertex of the tree's template
 *   template_branch_vertex_bones   (Nbt,4) int32   template-local skin bones
 *   template_branch_vertex_weights (Nbt,4) float32 their weights
 *   branch_vertex_pos          (Nb,3)   float32  skinned positions (m)
 *   branch_vertex_contact_pos  (Nb,3)   float32  out: what the frame shows (m)
 * Scalars: contact_inv_edge (1/m), contact_entry_capacity (E).
 */
#include "common.h"

inline float3 capsule_head(int b, __global const float *bone_capsule) { return load3(0, bone_capsule + 8 * b); }
inline float3 capsule_tail(int b, __global const float *bone_capsule) { return load3(0, bone_capsule + 8 * b + 4); }
inline float capsule_radius(int b, __global const float *bone_capsule) { return bone_capsule[8 * b + 3]; }

/* Cell of a point, clamped into the grid: monotone in each coordinate, so a box's cell range
 * holds the cell of every point inside it, whatever the grid's extent. */
inline int3 grid_cell(float3 p, __global const float *contact_grid_lo, float inv_edge, __global const int *contact_grid_dims)
{
    const int3 n = load3_int(0, contact_grid_dims);
    return clamp3_int(convert_int3_sat_rtn((p - load3(0, contact_grid_lo)) * inv_edge), (int3)(0), n - 1);
}

inline int grid_index(int3 c, __global const int *contact_grid_dims)
{
    return (c.z * contact_grid_dims[1] + c.y) * contact_grid_dims[0] + c.x;
}

inline void capsule_box(int b, __global const float *bone_capsule, float3 *lo, float3 *hi)
{
    const float3 a = capsule_head(b, bone_capsule), t = capsule_tail(b, bone_capsule);
    const float r = capsule_radius(b, bone_capsule);
    *lo = fmin3(a, t) - r;
    *hi = fmax3(a, t) + r;
}

/* The first and last cells (x, y, z) of capsule i's box. */
inline void capsule_cells(int i, __global const float *bone_capsule, __global const float *contact_grid_lo, float inv_edge,
                          __global const int *contact_grid_dims, int3 *first, int3 *last)
{
    float3 lo, hi;
    capsule_box(i, bone_capsule, &lo, &hi);
    *first = grid_cell(lo, contact_grid_lo, inv_edge, contact_grid_dims);
    *last = grid_cell(hi, contact_grid_lo, inv_edge, contact_grid_dims);
}

/* Closest point to p on segment a-b. */
inline float3 closest_on_segment(float3 p, float3 a, float3 b)
{
    const float3 d = b - a;
    const float dd = dot3(d, d);
    const float s = dd > 0.0f ? clampf(dot3(p - a, d) / dd, 0.0f, 1.0f) : 0.0f;
    return a + s * d;
}

/* Closest points c1 on p1-q1 and c2 on p2-q2 (Ericson, Real-Time Collision Detection 5.1.9). */
inline void closest_between_segments(float3 p1, float3 q1, float3 p2, float3 q2, float3 *c1, float3 *c2)
{
    const float3 d1 = q1 - p1, d2 = q2 - p2, r = p1 - p2;
    const float a = dot3(d1, d1), e = dot3(d2, d2), f = dot3(d2, r);
    float s = 0.0f, t = 0.0f;
    if (a <= 1e-12f && e <= 1e-12f) {
    } else if (a <= 1e-12f) {
        t = clampf(f / e, 0.0f, 1.0f);
    } else {
        const float c = dot3(d1, r);
        if (e <= 1e-12f) {
            s = clampf(-c / a, 0.0f, 1.0f);
        } else {
            const float b = dot3(d1, d2);
            const float denom = a * e - b * b;
            s = denom > 0.0f ? clampf((b * f - c * e) / denom, 0.0f, 1.0f) : 0.0f;
            t = (b * s + f) / e;
            if (t < 0.0f) {
                t = 0.0f;
                s = clampf(-c / a, 0.0f, 1.0f);
            } else if (t > 1.0f) {
                t = 1.0f;
                s = clampf((b - c) / a, 0.0f, 1.0f);
            }
        }
    }
    *c1 = p1 + s * d1;
    *c2 = p2 + t * d2;
}

/* Unit vector from q to p; +y where they coincide. */
inline float3 away(float3 p, float3 q, float *distance)
{
    const float3 d = p - q;
    const float len = norm3(d);
    *distance = len;
    return len > 0.0f ? d / len : (float3)(0.0f, 1.0f, 0.0f);
}

/* Deeper contact first, then the larger normal, component by component: an order on the
 * geometry alone, so the winner is the same whichever order the candidates come in. */
inline int deeper(float depth, float3 n, float best, float3 best_n)
{
    if (depth != best) return depth > best;
    if (n.x != best_n.x) return n.x > best_n.x;
    if (n.y != best_n.y) return n.y > best_n.y;
    return n.z > best_n.z;
}

__kernel void contacts_capsules(const int count,
                                __global const int *bone_tree,
                                __global const int *tree_bone_start,
                                __global const int *tree_template_bone_start,
                                __global const float *template_bone_radius,
                                __global const float *tree_scale,
                                __global const float *bone_rest_head,
                                __global const float *bone_rest_tail,
                                __global const float *bone_matrix,
                                __global float *bone_capsule)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = bone_tree[i];
    const int t = template_index(i, tree, tree_bone_start, tree_template_bone_start);
    store4((float4)(affine_apply(bone_matrix + 12 * i, load3(i, bone_rest_head)), template_bone_radius[t] * tree_scale[tree]),
            0, bone_capsule + 8 * i);
    store4((float4)(affine_apply(bone_matrix + 12 * i, load3(i, bone_rest_tail)), 0.0f), 0, bone_capsule + 8 * i + 4);
}

__kernel void contacts_count(const int count,
                             const float contact_inv_edge,
                             __global const float *bone_capsule,
                             __global const float *contact_grid_lo,
                             __global const int *contact_grid_dims,
                             __global int *contact_cell_count)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    int3 a, b;
    capsule_cells(i, bone_capsule, contact_grid_lo, contact_inv_edge, contact_grid_dims, &a, &b);
    for (int z = a.z; z <= b.z; ++z)
        for (int y = a.y; y <= b.y; ++y)
            for (int x = a.x; x <= b.x; ++x)
                atomic_inc(&contact_cell_count[grid_index((int3)(x, y, z), contact_grid_dims)]);
}

__kernel void contacts_scatter(const int count,
                               const float contact_inv_edge,
                               const int contact_entry_capacity,
                               __global const float *bone_capsule,
                               __global const float *contact_grid_lo,
                               __global const int *contact_grid_dims,
                               __global const int *contact_cell_start,
                               __global int *contact_cell_count,
                               __global int *contact_cell_entry)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    int3 a, b;
    capsule_cells(i, bone_capsule, contact_grid_lo, contact_inv_edge, contact_grid_dims, &a, &b);
    for (int z = a.z; z <= b.z; ++z)
        for (int y = a.y; y <= b.y; ++y)
            for (int x = a.x; x <= b.x; ++x) {
                const int cell = grid_index((int3)(x, y, z), contact_grid_dims);
                const int slot = contact_cell_start[cell] + atomic_dec(&contact_cell_count[cell]) - 1;
                if (slot < contact_entry_capacity) contact_cell_entry[slot] = i;  /* the host refuses an overflow */
            }
}

/* Whether bones i and j of one tree touch in the rest pose (joints and forks do). */
inline int rest_touch(int i, int j, int tree, __global const int *tree_bone_start,
                      __global const int *tree_template_bone_start, __global const float *template_bone_radius,
                      __global const float *tree_scale, __global const float *bone_rest_head,
                      __global const float *bone_rest_tail)
{
    float3 c1, c2;
    closest_between_segments(load3(i, bone_rest_head), load3(i, bone_rest_tail), load3(j, bone_rest_head),
                             load3(j, bone_rest_tail), &c1, &c2);
    const float reach = (template_bone_radius[template_index(i, tree, tree_bone_start, tree_template_bone_start)]
                         + template_bone_radius[template_index(j, tree, tree_bone_start, tree_template_bone_start)])
                        * tree_scale[tree];
    return norm3(c1 - c2) < reach;
}

__kernel void contacts_branches(const int count,
                                const float contact_inv_edge,
                                __global const int *bone_tree,
                                __global const int *tree_bone_start,
                                __global const int *tree_template_bone_start,
                                __global const float *template_bone_radius,
                                __global const float *tree_scale,
                                __global const float *bone_rest_head,
                                __global const float *bone_rest_tail,
                                __global const float *bone_capsule,
                                __global const float *contact_grid_lo,
                                __global const int *contact_grid_dims,
                                __global const int *contact_cell_start,
                                __global const int *contact_cell_entry,
                                __global float *bone_contact_push,
                                __global int *bone_contact_pairs)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = bone_tree[i];
    const float3 p1 = capsule_head(i, bone_capsule), q1 = capsule_tail(i, bone_capsule);
    const float r1 = capsule_radius(i, bone_capsule);
    float3 lo, hi;  /* the box's low corner places each pair's home cell */
    capsule_box(i, bone_capsule, &lo, &hi);
    int3 a, b;
    capsule_cells(i, bone_capsule, contact_grid_lo, contact_inv_edge, contact_grid_dims, &a, &b);
    long px = 0, py = 0, pz = 0;
    int pairs = 0;
    for (int z = a.z; z <= b.z; ++z)
        for (int y = a.y; y <= b.y; ++y)
            for (int x = a.x; x <= b.x; ++x) {
                const int cell = grid_index((int3)(x, y, z), contact_grid_dims);
                for (int e = contact_cell_start[cell]; e < contact_cell_start[cell + 1]; ++e) {
                    const int j = contact_cell_entry[e];
                    const int same = bone_tree[j] == tree;
                    if (j == i) continue;
                    float3 jlo, jhi;
                    capsule_box(j, bone_capsule, &jlo, &jhi);
                    /* a pair is listed in every cell both boxes touch: it counts in one, the cell
                     * of the low corner of their overlap */
                    const int3 home = grid_cell(fmax3(lo, jlo), contact_grid_lo, contact_inv_edge, contact_grid_dims);
                    if (home.x != x || home.y != y || home.z != z) continue;
                    float3 c1, c2;
                    closest_between_segments(p1, q1, capsule_head(j, bone_capsule), capsule_tail(j, bone_capsule), &c1, &c2);
                    float distance;
                    const float3 n = away(c1, c2, &distance);
                    const float r2 = capsule_radius(j, bone_capsule);
                    const float depth = r1 + r2 - distance;
                    if (depth <= 0.0f) continue;
                    if (same && rest_touch(i, j, tree, tree_bone_start, tree_template_bone_start, template_bone_radius,
                                           tree_scale, bone_rest_head, bone_rest_tail))
                        continue;  /* bones of one tree that touch at rest (a joint, a fork): as modelled */
                    pairs += !same && i < j;  /* seen from both bones: counted at the lower */
                    /* other trees' bones take half the depth each; one tree's, the thinner the more */
                    const float share = same ? r2 / (r1 + r2) : 0.5f;
                    const float3 push = (share * depth + CONTACT_MARGIN) * n;
                    px += convert_long_rte(push.x * CONTACT_QUANTUM);
                    py += convert_long_rte(push.y * CONTACT_QUANTUM);
                    pz += convert_long_rte(push.z * CONTACT_QUANTUM);
                }
            }
    store3((float3)(convert_float(px), convert_float(py), convert_float(pz)) * (1.0f / CONTACT_QUANTUM), i, bone_contact_push);
    bone_contact_pairs[i] = pairs;
}

/* The deepest capsule that leaf vertex x (rest position `rest`) of tree `tree` lies in, by the
 * leaves' rules; 0 when none. */
/* Whether bones a and b of one tree meet at a joint (one is the other's parent). */
inline int joint_neighbours(int a, int b, int tree, __global const int *tree_bone_start,
                            __global const int *tree_template_bone_start, __global const int *template_bone_parent)
{
    const int base = tree_bone_start[tree];
    const int pa = template_bone_parent[template_index(a, tree, tree_bone_start, tree_template_bone_start)];
    const int pb = template_bone_parent[template_index(b, tree, tree_bone_start, tree_template_bone_start)];
    return (pa >= 0 && base + pa == b) || (pb >= 0 && base + pb == a);
}

inline float leaf_vertex_deepest(float3 x, float3 rest, int tree, int own_bone, float inv_edge,
                                 __global const int *tree_bone_start, __global const int *tree_template_bone_start,
                                 __global const int *template_bone_parent, __global const int *bone_tree, __global const float *template_bone_radius,
                                 __global const float *tree_scale, __global const float *bone_rest_head,
                                 __global const float *bone_rest_tail, __global const float *bone_capsule,
                                 __global const float *contact_grid_lo, __global const int *contact_grid_dims,
                                 __global const int *contact_cell_start, __global const int *contact_cell_entry,
                                 float3 *best_n, int *best_capsule)
{
    const int cell = grid_index(grid_cell(x, contact_grid_lo, inv_edge, contact_grid_dims), contact_grid_dims);
    float best = 0.0f;
    for (int e = contact_cell_start[cell]; e < contact_cell_start[cell + 1]; ++e) {
        const int j = contact_cell_entry[e];
        if (j == own_bone) continue;
        if (bone_tree[j] == tree && joint_neighbours(j, own_bone, tree, tree_bone_start, tree_template_bone_start,
                                                     template_bone_parent))
            continue;  /* a leaf at a joint lies on both of its bones */
        float distance;
        const float3 n = away(x, closest_on_segment(x, capsule_head(j, bone_capsule), capsule_tail(j, bone_capsule)), &distance);
        const float depth = capsule_radius(j, bone_capsule) - distance;
        if (depth <= 0.0f || !deeper(depth, n, best, *best_n)) continue;
        if (bone_tree[j] == tree) {  /* a capsule of its own tree that holds it at rest: as modelled */
            const float r = template_bone_radius[template_index(j, tree, tree_bone_start, tree_template_bone_start)] * tree_scale[tree];
            if (norm3(rest - closest_on_segment(rest, load3(j, bone_rest_head), load3(j, bone_rest_tail))) < r) continue;
        }
        best = depth;
        *best_n = n;
        *best_capsule = j;
    }
    return best;
}

/* Whether x lies within CONTACT_MARGIN of capsule j. */
inline int near_capsule(float3 x, int j, __global const float *bone_capsule)
{
    const float3 c = closest_on_segment(x, capsule_head(j, bone_capsule), capsule_tail(j, bone_capsule));
    return norm3(x - c) < capsule_radius(j, bone_capsule) + CONTACT_MARGIN;
}

inline float3 hinge_turn(float3 x, float3 p, float3 u, float angle)
{
    const float3 d = x - p;
    const float c = cos(angle), s = sin(angle);
    return p + c * d + s * cross3(u, d) + ((1.0f - c) * dot3(u, d)) * u;
}

/* Whether, turned by `angle` about the hinge (p, u), every vertex of the leaf [first, last) off
 * the petiole row is out of capsule j (past it by CONTACT_MARGIN). */
inline int leaf_out(int first, int last, int offset, __global const uchar *template_leaf_vertex_petiole,
                    __global const float *leaf_vertex_contact_pos, float3 p, float3 u, float angle, int j,
                    __global const float *bone_capsule)
{
    for (int v = first; v < last; ++v)
        if (!template_leaf_vertex_petiole[v - offset]
            && near_capsule(hinge_turn(load3(v, leaf_vertex_contact_pos), p, u, angle), j, bone_capsule))
            return 0;
    return 1;
}

/* The least turn about the hinge, the way `sign`, that takes the whole leaf out of capsule j: the
 * first of CONTACT_TURN_SAMPLES angles up to pi/2 at which it is out (a turn that frees the
 * deepest vertex can carry another into the capsule), then bisected against the angle before;
 * -1 when it is still in at pi/2. */
inline float leaf_exit_turn(int first, int last, int offset, __global const uchar *template_leaf_vertex_petiole,
                            __global const float *leaf_vertex_contact_pos, float3 p, float3 u, float sign, int j,
                            __global const float *bone_capsule)
{
    float lo = 0.0f, hi = -1.0f;
    for (int k = 1; k <= CONTACT_TURN_SAMPLES && hi < 0.0f; ++k) {
        const float t = (float)k * (M_PI_2_F / CONTACT_TURN_SAMPLES);
        if (leaf_out(first, last, offset, template_leaf_vertex_petiole, leaf_vertex_contact_pos, p, u, sign * t, j,
                     bone_capsule))
            hi = t;
        else
            lo = t;
    }
    if (hi < 0.0f) return -1.0f;
    for (int k = 0; k < CONTACT_BISECTIONS; ++k) {
        const float t = 0.5f * (lo + hi);
        if (leaf_out(first, last, offset, template_leaf_vertex_petiole, leaf_vertex_contact_pos, p, u, sign * t, j,
                     bone_capsule))
            hi = t;
        else
            lo = t;
    }
    return hi;
}

/* count = bones: each capsule moved by its bone's push, so that leaves are resolved against the
 * branches as the frame shows them (the host then bins the moved capsules again). */
__kernel void contacts_shift(const int count,
                             __global const float *bone_contact_push,
                             __global float *bone_capsule)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const float3 push = load3(i, bone_contact_push);
    store3(capsule_head(i, bone_capsule) + push, 0, bone_capsule + 8 * i);
    store3(capsule_tail(i, bone_capsule) + push, 0, bone_capsule + 8 * i + 4);
}

/* count = leaves: a leaf moves as a whole, so that pushing it out does not tear it. */
__kernel void contacts_leaves(const int count,
                              const float contact_inv_edge,
                              __global const int *leaf_tree,
                              __global const int *tree_leaf_start,
                              __global const int *tree_template_leaf_start,
                              __global const int *template_leaf_vertex_start,
                              __global const uchar *template_leaf_vertex_petiole,
                              __global const int *template_leaf_bone,
                              __global const int *tree_leaf_vertex_start,
                              __global const int *tree_template_leaf_vertex_start,
                              __global const int *tree_bone_start,
                              __global const int *tree_template_bone_start,
                              __global const int *template_bone_parent,
                              __global const int *bone_tree,
                              __global const float *template_bone_radius,
                              __global const float *tree_scale,
                              __global const float *bone_rest_head,
                              __global const float *bone_rest_tail,
                              __global const float *bone_capsule,
                              __global const float *contact_grid_lo,
                              __global const int *contact_grid_dims,
                              __global const int *contact_cell_start,
                              __global const int *contact_cell_entry,
                              __global const float *bone_contact_push,
                              __global const float *leaf_vertex_rest,
                              __global const float *leaf_vertex_pos,
                              __global float *leaf_vertex_contact_pos,
                              __global int *leaf_vertex_contact)
{
    const int l = get_global_id(0);
    if (l >= count) return;
    const int tree = leaf_tree[l];
    const int tl = template_index(l, tree, tree_leaf_start, tree_template_leaf_start);
    const int own_bone = tree_bone_start[tree] + template_leaf_bone[tl];
    const int offset = tree_leaf_vertex_start[tree] - tree_template_leaf_vertex_start[tree];  /* template -> forest */
    const int first = offset + template_leaf_vertex_start[tl], last = offset + template_leaf_vertex_start[tl + 1];
    /* the hinge: the line through the petiole row's first and last vertices */
    int hinge_a = -1, hinge_b = -1;
    const float3 push = load3(own_bone, bone_contact_push);  /* the leaf moves with its twig */
    for (int v = first; v < last; ++v) {
        store3(load3(v, leaf_vertex_pos) + push, v, leaf_vertex_contact_pos);  /* the working copy */
        if (template_leaf_vertex_petiole[v - offset]) {
            if (hinge_a < 0) hinge_a = v;
            hinge_b = v;
        }
    }
    const float3 p = hinge_a >= 0 ? load3(hinge_a, leaf_vertex_contact_pos) : (float3)(0.0f);
    const float3 along = hinge_a >= 0 ? load3(hinge_b, leaf_vertex_contact_pos) - p : (float3)(0.0f);
    const float hinge_length = norm3(along);
    const float3 u = hinge_length > 1e-6f ? along / hinge_length : (float3)(0.0f);
    /* Each round: the leaf's deepest contact off the petiole row; the leaf turned about its
     * petiole row until all its vertices are out of that capsule (the way the contact pushes,
     * else the other way), or, where no turn of up to 90 degrees does it, left as it is (the
     * petiole stays on its twig). */
    for (int round = 0; round < CONTACT_ROUNDS; ++round) {
        float best = 0.0f;
        float3 best_n = (float3)(0.0f);
        int capsule = -1, deepest = -1;
        for (int v = first; v < last; ++v) {
            float3 n = (float3)(0.0f);
            int j = -1;
            const float depth = leaf_vertex_deepest(load3(v, leaf_vertex_contact_pos), load3(v, leaf_vertex_rest), tree,
                                                    own_bone, contact_inv_edge, tree_bone_start, tree_template_bone_start,
                                                    template_bone_parent, bone_tree, template_bone_radius, tree_scale, bone_rest_head, bone_rest_tail,
                                                    bone_capsule, contact_grid_lo, contact_grid_dims, contact_cell_start,
                                                    contact_cell_entry, &n, &j);
            if (round == 0) leaf_vertex_contact[v] = depth > 0.0f;
            if (depth > 0.0f && !template_leaf_vertex_petiole[v - offset] && deeper(depth, n, best, best_n)) {
                best = depth;
                best_n = n;
                capsule = j;
                deepest = v;
            }
        }
        if (capsule < 0) break;
        const float3 lever = cross3(u, load3(deepest, leaf_vertex_contact_pos) - p);
        const float toward = dot3(lever, best_n) >= 0.0f ? 1.0f : -1.0f;  /* the way the contact pushes */
        float turn = -1.0f, sign = toward;
        for (int way = 0; way < 2 && turn <= 0.0f && norm3(lever) > 1e-6f; ++way) {
            sign = way == 0 ? toward : -toward;  /* else the other way round the capsule */
            turn = leaf_exit_turn(first, last, offset, template_leaf_vertex_petiole, leaf_vertex_contact_pos, p, u, sign,
                                  capsule, bone_capsule);
        }
        if (turn <= 0.0f) break;
        for (int v = first; v < last; ++v)
            store3(hinge_turn(load3(v, leaf_vertex_contact_pos), p, u, sign * turn), v, leaf_vertex_contact_pos);
    }
}

__kernel void contacts_skin(const int count,
                            __global const int *branch_vertex_tree,
                            __global const int *tree_branch_vertex_start,
                            __global const int *tree_template_branch_vertex_start,
                            __global const int *tree_bone_start,
                            __global const int *template_branch_vertex_bones,
                            __global const float *template_branch_vertex_weights,
                            __global const float *bone_contact_push,
                            __global const float *branch_vertex_pos,
                            __global float *branch_vertex_contact_pos)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = branch_vertex_tree[i];
    const int t = template_index(i, tree, tree_branch_vertex_start, tree_template_branch_vertex_start);
    float3 push = (float3)(0.0f);
    SKIN_BLEND(push, b, load3(b, bone_contact_push), tree, t, tree_bone_start, template_branch_vertex_bones,
               template_branch_vertex_weights);
    store3(load3(i, branch_vertex_pos) + push, i, branch_vertex_contact_pos);
}
