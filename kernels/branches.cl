/* Stage "branches" (paper section 2.3, step 4): bone tips (end effectors) driven by their voxel
 * particle, IK over each tree's bones, SSD skinning of the branch vertices. A child bone's head
 * rides on its parent (the parent's transform applied to the child's rest head); in the backward
 * pass only a stem's continuing segment (head at the parent's tail) pulls on the parent's tail.
 *
 * Buffers (B bones over the forest, T trees, Bt template bones over all templates, Nb branch
 * vertices, Nbt template branch vertices, P particles):
 *   bone_tree                  (B,)     int32    tree of each bone
 *   tree_bone_start            (T+1,)   int32    first bone of each tree (and the total)
 *   tree_template_bone_start   (T,)     int32    first template bone of the tree's template
 *   tree_particle_start        (T+1,)   int32    first particle of each tree
 *   tree_scale                 (T,)     float32  uniform scale of each tree
 *   tree_h                     (T,)     float32  voxel edge of each tree (m)
 *   template_bone_parent       (Bt,)    int32    template-local parent bone, -1 for the root
 *   template_bone_tip_particle (Bt,)    int32    template-local voxel particle each tip is registered to
 *   template_bone_tip_R        (Bt,)    float32  rest distance to it (m, template frame)
 *   bone_rest_head/tail        (B,3)    float32  world rest pose (m)
 *   particle_accel             (P,3)    float32  a_vp this step (m/s^2)
 *   particle_pos, particle_rest (P,3)   float32  voxel particles now and at rest (m)
 *   tip_home                   (B,3)    float32  out (drive) / in (solve): rest tip moved by its particle's displacement (m)
 *   tip_pos, tip_vel           (B,3)    float32  in/out: effector state (m, m/s)
 *   tip_target                 (B,3)    float32  out (drive) / in-out (solve): predicted tip, then IK tail target (m)
 *   bone_sum                   (B,4)    float32  scratch: sum (m) and count of children's heads
 *   bone_head                  (B,3)    float32  in/out: solved heads (m)
 *   bone_matrix_next           (B,12)   float32  out of solve: row-major 3x4 SSD transform, rest world -> now (m)
 *   bone_matrix                (B,12)   float32  in to skin: this step's transforms (m)
 *   branch_vertex_tree         (Nb,)    int32    tree of each branch vertex
 *   tree_branch_vertex_start   (T+1,)   int32    first branch vertex of each tree
 *   tree_template_branch_vertex_start (T,) int32 first template branch vertex of the tree's template
 *   template_branch_vertex_bones   (Nbt,4) int32   template-local bones of each vertex
 *   template_branch_vertex_weights (Nbt,4) float32 their skin weights (rows sum to 1)
 *   template_branch_vertex_anchor (Nbt,) float32 share of its rest position a vertex keeps (1 at the
 *                                              ground, 0 from bones.root_height up: the trunk is rooted)
 *   branch_vertex_rest, branch_vertex_pos (Nb,3) float32  world rest pose / out: skinned now (m)
 * Scalars: dt (s); drive_r_min (units of h; <= 0: the paper's F = 0 at R = 0); bone_damping (1/s);
 *          bone_return_rate (1/s: each tip target is pulled towards its home, the rest tip moved
 *          by its voxel particle's displacement, so that the tree deforms with its box (paper
 *          Fig. 10) and returns to rest when the box does; 0 for none. A parent-relative angular
 *          spring was tried and is unstable here: IK keeps children's tips where they were while
 *          their heads ride on the returning parents, and the crown's short bones over-rotate);
 *          bone_keep_length (1: IK keeps bone lengths; 0: bones stretch, as in the paper).
 */
#include "common.h"

__kernel void branches_drive(const int count,
                             const float dt,
                             const float drive_r_min,
                             const float bone_damping,
                             __global const int *bone_tree,
                             __global const int *tree_bone_start,
                             __global const int *tree_template_bone_start,
                             __global const int *tree_particle_start,
                             __global const float *tree_scale,
                             __global const float *tree_h,
                             __global const int *template_bone_tip_particle,
                             __global const float *template_bone_tip_R,
                             __global const float *particle_accel,
                             __global const float *particle_pos,
                             __global const float *particle_rest,
                             __global const float *bone_rest_tail,
                             __global const float *tip_pos,
                             __global float *tip_vel,
                             __global float *tip_target,
                             __global float *tip_home)
{
    const int b = get_global_id(0);
    if (b >= count) return;
    const int tree = bone_tree[b];
    const int t = template_index(b, tree, tree_bone_start, tree_template_bone_start);
    const int p = tree_particle_start[tree] + template_bone_tip_particle[t];
    const float3 a = load3(p, particle_accel);
    store3(load3(b, bone_rest_tail) + (load3(p, particle_pos) - load3(p, particle_rest)), b, tip_home);
    const float gain = drive_gain(template_bone_tip_R[t] * tree_scale[tree], tree_h[tree], drive_r_min);
    float3 v = load3(b, tip_vel);
    v = v + dt * (gain * a - bone_damping * v);
    store3(v, b, tip_vel);
    store3(load3(b, tip_pos) + dt * v, b, tip_target);
}

/* Rotation matrix (row-major 3x3) turning unit vector a onto unit vector b. */
inline void rotation_between(float3 a, float3 b, float *m)
{
    const float3 v = cross(a, b);
    const float c = dot(a, b);
    if (c < -0.999999f) {  /* opposite: half a turn about any axis perpendicular to a */
        float3 axis = fabs(a.x) < 0.9f ? (float3)(1.0f, 0.0f, 0.0f) : (float3)(0.0f, 1.0f, 0.0f);
        axis = normalize(axis - dot(axis, a) * a);
        m[0] = 2 * axis.x * axis.x - 1; m[1] = 2 * axis.x * axis.y;     m[2] = 2 * axis.x * axis.z;
        m[3] = 2 * axis.y * axis.x;     m[4] = 2 * axis.y * axis.y - 1; m[5] = 2 * axis.y * axis.z;
        m[6] = 2 * axis.z * axis.x;     m[7] = 2 * axis.z * axis.y;     m[8] = 2 * axis.z * axis.z - 1;
        return;
    }
    const float k = 1.0f / (1.0f + c);
    m[0] = c + v.x * v.x * k;   m[1] = v.x * v.y * k - v.z; m[2] = v.x * v.z * k + v.y;
    m[3] = v.y * v.x * k + v.z; m[4] = c + v.y * v.y * k;   m[5] = v.y * v.z * k - v.x;
    m[6] = v.z * v.x * k - v.y; m[7] = v.z * v.y * k + v.x; m[8] = c + v.z * v.z * k;
}

inline float3 mat3_apply(const float *m, float3 p)
{
    return (float3)(m[0] * p.x + m[1] * p.y + m[2] * p.z,
                    m[3] * p.x + m[4] * p.y + m[5] * p.z,
                    m[6] * p.x + m[7] * p.y + m[8] * p.z);
}

inline void mat3_mul(const float *a, const float *b, float *out)
{
    for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c)
            out[3 * r + c] = a[3 * r] * b[c] + a[3 * r + 1] * b[3 + c] + a[3 * r + 2] * b[6 + c];
}

/* One work-item per tree: FABRIK-style pass over its bones (children before parents: targets;
 * parents before children: placement), the angular spring, and the SSD matrices. */
__kernel void branches_solve(const int count,
                             const float dt,
                             const float bone_return_rate,
                             const int bone_keep_length,
                             __global const int *tree_bone_start,
                             __global const int *tree_template_bone_start,
                             __global const int *template_bone_parent,
                             __global const float *bone_rest_head,
                             __global const float *bone_rest_tail,
                             __global const float *tip_home,
                             __global float *tip_target,
                             __global float *bone_sum,
                             __global float *tip_pos,
                             __global float *tip_vel,
                             __global float *bone_head,
                             __global float *bone_matrix_next)
{
    const int tree = get_global_id(0);
    if (tree >= count) return;
    const int first = tree_bone_start[tree], last = tree_bone_start[tree + 1];
    const int tfirst = tree_template_bone_start[tree];
    const float relax = 1.0f - exp(-bone_return_rate * dt);
    for (int b = first; b < last; ++b) {
        store4((float4)(0.0f), b, bone_sum);
        if (relax > 0.0f) {
            const float3 target = load3(b, tip_target);
            store3(target + relax * (load3(b, tip_home) - target), b, tip_target);
        }
    }
    if (bone_keep_length) {
        /* Backward: a bone's tail target is the mean of its own effector's and its children's heads. */
        for (int b = last - 1; b >= first; --b) {
            const float4 s = load4(b, bone_sum);
            const float3 target = (load3(b, tip_target) + s.xyz) / (1.0f + s.w);
            store3(target, b, tip_target);
            const int parent = template_bone_parent[tfirst + (b - first)];
            if (parent < 0) continue;
            const float3 head0 = load3(b, bone_rest_head), tail0 = load3(b, bone_rest_tail);
            const float len = length(tail0 - head0);
            /* Only a stem's next segment pulls on its parent's tail; side branches ride along. */
            if (length(head0 - load3(first + parent, bone_rest_tail)) > 1e-4f * len) continue;
            const float3 head_now = load3(b, bone_head);
            float3 dir = target - head_now;
            const float dl = length(dir);
            dir = dl > 0.0f ? dir / dl : (tail0 - head0) / len;
            const int pb = first + parent;
            store4(load4(pb, bone_sum) + (float4)(target - len * dir, 1.0f), pb, bone_sum);
        }
    }
    /* Forward: place every bone from its parent's tail, build its SSD matrix. */
    for (int b = first; b < last; ++b) {
        const int parent = template_bone_parent[tfirst + (b - first)];
        const float3 head0 = load3(b, bone_rest_head), tail0 = load3(b, bone_rest_tail);
        const float len0 = length(tail0 - head0);
        const float3 dir0 = (tail0 - head0) / len0;
        const int pb = first + parent;
        /* A child's head is where its parent now carries the child's rest head. */
        const float3 head = parent < 0 ? head0 : affine_apply(bone_matrix_next + 12 * pb, head0);
        const float3 target = load3(b, tip_target);
        float3 dir = target - head;
        float len = length(dir);
        dir = len > 0.0f ? dir / len : dir0;
        if (bone_keep_length) len = len0;
        const float3 tail = head + len * dir;
        /* SSD transform: v' = head + R S (v - head0), S stretching along dir0 by len/len0. */
        float rot[9];
        rotation_between(dir0, dir, rot);
        const float s = len / len0;
        float stretch[9] = {1 + (s - 1) * dir0.x * dir0.x, (s - 1) * dir0.x * dir0.y, (s - 1) * dir0.x * dir0.z,
                            (s - 1) * dir0.y * dir0.x, 1 + (s - 1) * dir0.y * dir0.y, (s - 1) * dir0.y * dir0.z,
                            (s - 1) * dir0.z * dir0.x, (s - 1) * dir0.z * dir0.y, 1 + (s - 1) * dir0.z * dir0.z};
        float m[9];
        mat3_mul(rot, stretch, m);
        const float3 moved = head - mat3_apply(m, head0);
        for (int k = 0; k < 3; ++k) {
            bone_matrix_next[12 * b + 4 * k] = m[3 * k];
            bone_matrix_next[12 * b + 4 * k + 1] = m[3 * k + 1];
            bone_matrix_next[12 * b + 4 * k + 2] = m[3 * k + 2];
        }
        bone_matrix_next[12 * b + 3] = moved.x;
        bone_matrix_next[12 * b + 7] = moved.y;
        bone_matrix_next[12 * b + 11] = moved.z;
        /* The effector follows its solved tail; its velocity is what the solve made of it. */
        store3((tail - load3(b, tip_pos)) / dt, b, tip_vel);
        store3(tail, b, tip_pos);
        store3(head, b, bone_head);
    }
}

/* SSD (linear blend skinning): v' = sum_k w_k M_{b_k} v, one work-item per branch vertex; a vertex
 * near the ground keeps its share `anchor` of its rest position (the trunk is rooted). */
__kernel void branches_skin(const int count,
                            __global const int *branch_vertex_tree,
                            __global const int *tree_branch_vertex_start,
                            __global const int *tree_template_branch_vertex_start,
                            __global const int *tree_bone_start,
                            __global const int *template_branch_vertex_bones,
                            __global const float *template_branch_vertex_weights,
                            __global const float *template_branch_vertex_anchor,
                            __global const float *bone_matrix,
                            __global const float *branch_vertex_rest,
                            __global float *branch_vertex_pos)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = branch_vertex_tree[i];
    const int t = template_index(i, tree, tree_branch_vertex_start, tree_template_branch_vertex_start);
    const float3 p = load3(i, branch_vertex_rest);
    float3 out = (float3)(0.0f);
    SKIN_BLEND(out, b, affine_apply(bone_matrix + 12 * b, p), tree, t, tree_bone_start, template_branch_vertex_bones,
               template_branch_vertex_weights);
    const float anchor = template_branch_vertex_anchor[t];
    if (anchor > 0.0f) out += anchor * (p - out);
    store3(out, i, branch_vertex_pos);
}
