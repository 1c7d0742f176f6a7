/* Stage "forest": expand tree templates into world space at build time, one work-item per world
 * element (particles, bone heads and tails, branch and leaf vertices all go through it).
 *
 * Buffers (T trees, V template elements over all templates, N world elements):
 *   place_tree               (N,)    int32   tree of each world element
 *   tree_place_start         (T+1,)  int32   first world element of each tree
 *   tree_template_place_start (T,)   int32   first template element of each tree's template
 *   tree_transform           (T,12)  float32 row-major 3x4 tree-local -> world (m)
 *   template_place_pos       (V,3)   float32 tree-local rest positions (m)
 *   place_pos                (N,3)   float32 out: world rest positions (m)
 */
#include "common.h"

__kernel void forest_place(const int count,
                           __global const int *place_tree,
                           __global const int *tree_place_start,
                           __global const int *tree_template_place_start,
                           __global const float *tree_transform,
                           __global const float *template_place_pos,
                           __global float *place_pos)
{
    const int i = get_global_id(0);
    if (i >= count) return;
    const int tree = place_tree[i];
    const int source = tree_template_place_start[tree] + (i - tree_place_start[tree]);
    const float3 p = load3(source, template_place_pos);
    store3(affine_apply(tree_transform + 12 * tree, p), i, place_pos);
}
