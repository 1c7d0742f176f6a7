/* Stage "forest": expand tree templates into world space, one work-item per world vertex.
 *
 * Buffers (T trees, V template vertices over all templates, N world vertices):
 *   vertex_tree          (N,)    int32   tree of each world vertex
 *   tree_vertex_start    (T,)    int32   first world vertex of each tree
 *   tree_template_start  (T,)    int32   first template vertex of each tree's template
 *   tree_transform       (T,12)  float32 row-major 3x4 tree-local -> world (m)
 *   template_pos         (V,3)   float32 tree-local rest positions (m)
 *   world_pos            (N,3)   float32 out: world rest positions (m)
 */
#include "common.h"

__kernel void forest_place(const int count,
                           __global const int *vertex_tree,
                           __global const int *tree_vertex_start,
                           __global const int *tree_template_start,
                           __global const float *tree_transform,
                           __global const float *template_pos,
                           __global float *world_pos)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = vertex_tree[i];
    const int source = tree_template_start[tree] + (i - tree_vertex_start[tree]);
    const float3 p = vload3(source, template_pos);
    vstore3(affine_apply(tree_transform + 12 * tree, p), i, world_pos);
}
